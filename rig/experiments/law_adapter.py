"""The bridge from the experiment runner to the control core, for the single-CMG rig.

:class:`LawAdapter` builds the control parameters (Table I 'exp' column, with the rig profile's
physical values and limits and the experiment's per-law gains on top), the rig geometry and the
moment reference, and turns one tick's scalar measurements into one allocation step, exposing
the outputs as plain floats for the session and the telemetry row.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rig.config import CONTROLLERS, ExperimentProfile, RigProfile, validate
from rig.control.geometry import rig_geometry
from rig.control.laws import make_law
from rig.control.params import TABLE_I_EXP, ControlParams
from rig.errors import ConfigError
from rig.experiments.moment_source import MomentSource, make_moment_source

_DESCRIPTIONS = {
    "sw": "static weights, eq. (9)-(18), with the hard limits of eq. (19)",
    "dsr": "directional singularity-robust law, eq. (21)-(27), with eq. (19)",
    "sr": "Bedrossian's singularity-robust inverse (baseline), with eq. (19)",
    "sda": "Ford & Hall's singular direction avoidance (baseline), with eq. (19)",
}


#: Control parameters that describe the rig, not the law: set in the rig profile only.
_RIG_OWNED = frozenset({"N", "Omega_rad_s", "J_Ws", "J_Ts", "J_Tt", "J_Tg", "u_max_nm",
                        "p_max_w"})


def describe_controllers() -> dict[str, str]:
    """One line per controller for ``rig list``."""
    return dict(_DESCRIPTIONS)


def control_params(name: str, rig: RigProfile, exp: ExperimentProfile,
                   source: str = "experiment profile") -> ControlParams:
    """Table I 'exp' with the rig's physics and limits and the experiment's gains for ``name``.

    Raises:
        ConfigError: A gain override is unknown, a boolean, not finite or out of range (one
            line naming ``<source>: key gains.<law>.<key>``).
    """
    base = TABLE_I_EXP.model_dump()
    base.update(
        Omega_rad_s=rig.cmg.Omega_rad_s, J_Ws=rig.cmg.J_Ws, J_Ts=rig.cmg.J_Ts,
        J_Tt=rig.cmg.J_Tt, J_Tg=rig.cmg.J_Tg, u_max_nm=rig.limits.u_max_nm,
        p_max_w=rig.limits.p_max_w,
    )
    overrides = exp.gains.get(name, {})
    for key in overrides:
        if key in _RIG_OWNED:
            raise ConfigError(f"{source}: key gains.{name}.{key} = {overrides[key]!r}: belongs "
                              "to the rig profile ([cmg] or [limits]), not to an experiment's "
                              "gains")
    base.update(overrides)
    return validate(ControlParams, base, source, prefix=f"gains.{name}.")


def check_gains(exp: ExperimentProfile, rig: RigProfile, source: str,
                controllers: list[str] | None = None) -> None:
    """Validate the ``[gains.<law>]`` table of every law the profile names, run or not.

    A typo in ``[gains.sw]`` is an error even with ``--controller dsr``: the profile is wrong
    either way, and the next run with ``sw`` would stop on it.

    Args:
        exp: The experiment profile.
        rig: The rig profile (its physics and limits are the base of the parameters).
        source: The experiment profile's file, named by an error.
        controllers: Laws to check besides those with a gains table (the ones to run).

    Raises:
        ConfigError: The first bad gain, as one line.
    """
    for name in CONTROLLERS:
        if name in exp.gains or name in (controllers or ()):
            control_params(name, rig, exp, source)


class LawAdapter:
    """One allocation law on the rig (N = 1, tracked axis +x), fed with scalars.

    Args:
        name: ``sw``, ``dsr``, ``sr`` or ``sda``.
        rig: The rig profile.
        exp: The experiment profile (moment reference, gains).
    """

    def __init__(self, name: str, rig: RigProfile, exp: ExperimentProfile) -> None:
        self.name = name
        self.params = control_params(name, rig, exp, f"experiment {exp.name}")
        self.geometry = rig_geometry()
        self.law = make_law(name, self.params, self.geometry)
        self.state = self.law.new_state()
        self.result = self.law.result
        m = exp.moment
        d = np.asarray(m.direction, dtype=float)
        self.axis = d / np.linalg.norm(d)
        self._ax = (float(self.axis[0]), float(self.axis[1]), float(self.axis[2]))
        #: Where M_ref comes from: the ``[moment]`` profile or the balance loop.
        self.source: MomentSource = make_moment_source(rig, exp, self.axis)
        self.M_ref_vec = np.zeros(3)
        self.k_gamma = self.params.k_gamma_dot
        self.reset()

    def params_dump(self) -> dict[str, Any]:
        """The resolved control parameters, for the manifest."""
        return self.params.model_dump(mode="json")

    def source_dump(self) -> dict[str, Any]:
        """The moment source (the balance loop's gains and design weights), for the manifest."""
        return self.source.describe()

    def reset(self) -> None:
        """Zero the outputs (before a profile starts)."""
        self.M_ref = 0.0
        self.gamma_dot_ref = 0.0
        self.u_cmd = 0.0
        self.delta_O = self.delta_sat = self.delta_uns = self.delta_SR = 0.0
        self.w_sat_inv = self.W_uns = 0.0
        self.limit_active = False
        self.source.reset()

    def step(self, t: float, gamma: float, gamma_dot: float, Omega: float,
             theta_dot: float = 0.0, theta: float = 0.0) -> None:
        """One allocation step at profile time ``t`` (outputs in the attributes).

        Args:
            t: Time since the profile started, s.
            gamma: Gimbal angle, rad (0 at the saturation singularity).
            gamma_dot: Measured gimbal rate, rad/s.
            Omega: Measured rotor speed, rad/s.
            theta_dot: Pendulum rate about +x (0 when held), rad/s.
            theta: Pendulum tilt (0 upright or held), rad (for the balance loop).
        """
        st = self.state
        st.t = t
        st.gamma[0] = gamma
        st.gamma_dot[0] = gamma_dot
        st.Omega[0] = Omega
        st.omega[0] = theta_dot
        M = self.source.evaluate(t, gamma, Omega, theta, theta_dot, self.M_ref_vec)
        r = self.law.step(st, M)
        ax, ay, az = self._ax
        self.M_ref = float(M[0]) * ax + float(M[1]) * ay + float(M[2]) * az
        self.gamma_dot_ref = float(r.gamma_dot_ref[0])
        self.u_cmd = float(r.u[0])
        self.delta_O = r.delta_O
        self.delta_sat = r.delta_sat
        self.delta_uns = r.delta_uns
        self.delta_SR = r.delta_SR
        self.w_sat_inv = r.w_sat_inv
        self.W_uns = r.w_uns
        self.limit_active = r.clipped
