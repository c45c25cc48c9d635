"""The bridge from the experiment runner to the control core, for the single-CMG rig.

:class:`LawAdapter` builds the control parameters (Table I 'exp' column, with the rig profile's
physical values and limits and the experiment's per-law gains on top), the rig geometry, the law
(a built-in or a plugin law, :func:`rig.control.plugins.resolve_law`, with its own parameters
from ``[controller.params.<law>]``) and the moment reference, and turns one tick's scalar
measurements into one allocation step, exposing the outputs as plain floats for the session and
the telemetry row. A law that raises during a step is a fault of the run (the safe stop).
"""

from __future__ import annotations

import difflib
import re
import time
from typing import Any

import numpy as np
from pydantic import BaseModel

from rig.config import ExperimentProfile, RigProfile, validate
from rig.config.fields import allowed_range, check_numbers
from rig.control.geometry import rig_geometry
from rig.control.params import TABLE_I_EXP, ControlParams
from rig.control.plugins import (
    ENTRY_POINT_GROUP,
    LawSpec,
    build_law,
    installed_laws,
    resolve_law,
)
from rig.errors import ConfigError, FieldError
from rig.experiments.moment_source import MomentSource, make_moment_source
from rig.experiments.states import Fail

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


def describe_plugins() -> list[str]:
    """``rig list``'s lines on the installed plugin laws: name, description, where from."""
    entries = installed_laws()
    lines = [f"plugin laws (entry points in {ENTRY_POINT_GROUP!r}; also --controller "
             "module:Class):"]
    if not entries:
        lines.append("  (none installed; docs/control.md says how to write and install one)")
    for e in entries:
        where = f"[{e.value} from {e.dist}]"
        if e.shadowed:
            lines.append(f"  {e.name:<10} (hidden by the built-in law of that name) {where}")
        elif e.spec is None:
            lines.append(f"  {e.name:<10} (broken: {e.error}) {where}")
        else:
            own = (f"; parameters: {', '.join(e.spec.Params.model_fields)}"
                   if e.spec.Params is not None and e.spec.Params.model_fields else "")
            lines.append(f"  {e.name:<10} {e.spec.description}{own} {where}")
    return lines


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


def _key(name: str) -> str:
    """A law's name as a TOML key (quoted unless it is a bare key: ``"mypkg.laws:MyLaw"``)."""
    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else f'"{name}"'


def law_params(spec: LawSpec, exp: ExperimentProfile,
               source: str = "experiment profile") -> BaseModel | None:
    """The law's own parameters: ``[controller.params.<law>]`` validated by its ``Params``.

    Every key must be a field of the model (a typo is an error even if the plugin's model
    would ignore it), a number may not be a boolean, and a bad value is one line naming the
    file, the key, the value and the field's range.

    Returns:
        The validated ``Params`` instance (its defaults if the table is absent), or None for a
        law that declares no ``Params``.

    Raises:
        ConfigError: A table for a law without ``Params``, an unknown key or a bad value.
    """
    data = exp.controller.params.get(spec.name, {})
    where = f"controller.params.{_key(spec.name)}"
    if spec.Params is None:
        if data:
            raise ConfigError(f"{source}: key {where} = {data!r}: law {spec.name!r} declares "
                              "no parameters (no Params model); its control gains go in "
                              f"[gains.{_key(spec.name)}]")
        return None
    model = spec.Params
    fields = model.model_fields
    known = set(fields) | {f.alias for f in fields.values() if f.alias}
    for key in data:
        if key not in known:
            close = difflib.get_close_matches(key, sorted(known), n=1)
            hint = f"; did you mean {close[0]}?" if close else ""
            raise ConfigError(f"{source}: unknown key {where}.{key} (allowed: "
                              f"{', '.join(sorted(known)) or 'none'}){hint}")
    try:
        check_numbers(model, data)
    except FieldError as err:
        raise ConfigError(f"{source}: key {where}.{err.field} = {err.value!r}: "
                          f"{err.allowed}") from err
    try:
        return validate(model, data, source, prefix=f"{where}.")
    except ConfigError as err:
        line = str(err)
        bad = next((k for k in data if f"{where}.{k} " in line + " "), None)
        if bad is not None and "allowed:" not in line:
            rng = allowed_range(fields.get(bad))
            if rng != "allowed: a number":
                line = f"{line} ({rng})"
        raise ConfigError(line) from err


def laws_to_check(exp: ExperimentProfile, controllers: list[str] | None = None) -> list[str]:
    """Every law the profile names (its list, its gains, its params), then ``controllers``."""
    names: list[str] = []
    for name in [*exp.controllers, *exp.gains, *exp.controller.params, *(controllers or ())]:
        if name not in names:
            names.append(name)
    return names


def check_gains(exp: ExperimentProfile, rig: RigProfile, source: str,
                controllers: list[str] | None = None) -> None:
    """Validate every law the profile names, run or not: it resolves, its gains, its params.

    A typo in ``[gains.sw]`` is an error even with ``--controller dsr``: the profile is wrong
    either way, and the next run with ``sw`` would stop on it. A plugin law is also found
    (entry point or ``module:Class``), built and stepped once at rest, so that a broken plugin
    is one line before any run folder exists.

    Args:
        exp: The experiment profile.
        rig: The rig profile (its physics and limits are the base of the parameters).
        source: The experiment profile's file, named by an error.
        controllers: Laws to check besides those the profile names (the ones to run).

    Raises:
        ConfigError: The first bad law, gain or parameter, as one line.
    """
    named = laws_to_check(exp)
    for name in laws_to_check(exp, controllers):
        # A law only the command line names is the command line's error, not the profile's.
        where = source if name in named else f"command line: --controller = {name!r}"
        try:
            spec = resolve_law(name)
        except ConfigError as err:
            raise ConfigError(f"{where}: {err}") from err
        params = control_params(name, rig, exp, source)
        own = law_params(spec, exp, source)
        try:
            build_law(spec, params, rig_geometry(), own, probe=spec.kind != "built-in")
        except ConfigError as err:
            raise ConfigError(f"{where}: {err}") from err


#: How many of the law's latest step times a run keeps (a power of two: 131 s at 500 Hz).
STEP_TIMES = 1 << 16


class LawAdapter:
    """One allocation law on the rig (N = 1, tracked axis +x), fed with scalars.

    Args:
        name: ``sw``, ``dsr``, ``sr``, ``sda``, a plugin law's entry-point name or
            ``module:Class`` (:func:`rig.control.plugins.resolve_law`).
        rig: The rig profile.
        exp: The experiment profile (moment reference, gains, the law's own parameters).
    """

    def __init__(self, name: str, rig: RigProfile, exp: ExperimentProfile) -> None:
        self.name = name
        source = f"experiment {exp.name}"
        self.spec = resolve_law(name)
        self.params = control_params(name, rig, exp, source)
        self.law_params = law_params(self.spec, exp, source)
        self.geometry = rig_geometry()
        self.law = build_law(self.spec, self.params, self.geometry, self.law_params)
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
        #: The wall time of the law's latest steps (its ``step`` alone), s; ring of
        #: :data:`STEP_TIMES`. Lockstep does not wait for a slow law, so this is how a run
        #: on virtual time tells a law that would not fit the period on the rig.
        self.step_times_s = np.zeros(STEP_TIMES)
        self.steps = 0
        self.reset()

    def step_timing(self) -> dict[str, float | int] | None:
        """The law's step times so far (p50, p99, max in s; the count), None before a step."""
        n = min(self.steps, STEP_TIMES)
        if n == 0:
            return None
        t = self.step_times_s[:n]
        return {"steps": self.steps, "p50_s": float(np.percentile(t, 50)),
                "p99_s": float(np.percentile(t, 99)), "max_s": float(t.max())}

    def params_dump(self) -> dict[str, Any]:
        """The resolved control parameters, for the manifest."""
        return self.params.model_dump(mode="json")

    def law_dump(self) -> dict[str, Any]:
        """The law for the manifest: its name, class, where it came from, its own parameters."""
        return self.spec.describe(self.law_params)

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
        ax, ay, az = self._ax
        self.M_ref = float(M[0]) * ax + float(M[1]) * ay + float(M[2]) * az  # before the law
        try:
            t0 = time.perf_counter()
            r = self.law.step(st, M)
            self.step_times_s[self.steps & (STEP_TIMES - 1)] = time.perf_counter() - t0
            self.steps += 1
            self.gamma_dot_ref = float(r.gamma_dot_ref[0])
            self.u_cmd = float(r.u[0])
            self.delta_O = r.delta_O
            self.delta_sat = r.delta_sat
            self.delta_uns = r.delta_uns
            self.delta_SR = r.delta_SR
            self.w_sat_inv = r.w_sat_inv
            self.W_uns = r.w_uns
            self.limit_active = bool(r.clipped)
        except Exception as err:  # any law, built-in or plugin: a fault, so the safe stop
            raise Fail(f"law {self.name}: its step raised {type(err).__name__}: {err}") from err
