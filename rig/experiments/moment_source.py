"""Where the allocation law's moment reference comes from each tick: the seam above the law.

A :class:`MomentSource` fills the reference moment vector M_ref for one tick of the profile. Two
sources exist:

* :class:`ProfileReference`: the experiment's ``[moment]`` profile (ramp, step, sine) as a
  function of time only, exactly as before (:func:`rig.control.reference.make_reference`);
* :class:`BalanceSource`: the outer balance loop (:mod:`rig.control.balance`) on the free
  pendulum's measured state, along the tracked axis.

The law below never knows which: :class:`~rig.experiments.law_adapter.LawAdapter` asks its
source, then steps the law with the result. A new source (a recorded human's fall, a
disturbance observer) is a class with these three methods and a branch in
:func:`make_moment_source`.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from rig.config import ExperimentProfile, RigProfile
from rig.control.balance import (
    BalanceDesign,
    BalanceLoop,
    PendulumModel,
    design_lqr,
    design_pd,
)
from rig.control.reference import RampHoldSpec, SineSpec, StepSpec, make_reference
from rig.errors import ConfigError

FloatArray = npt.NDArray[np.float64]


class MomentSource(Protocol):
    """What gives the law its M_ref (see the module docstring)."""

    #: True when the source asked for a moment the CMG could not deliver this tick.
    unmet: bool

    def reset(self) -> None:
        """Forget the state (before the profile starts)."""

    def evaluate(self, t: float, gamma: float, Omega: float, theta: float, theta_dot: float,
                 out: FloatArray) -> FloatArray:
        """M_ref (3-vector, N m) at profile time ``t`` for this tick's state, into ``out``."""

    def describe(self) -> dict[str, Any]:
        """What it is, for the manifest."""


class ProfileReference:
    """The experiment's ``[moment]`` profile: M_ref(t), whatever the state."""

    unmet = False

    def __init__(self, exp: ExperimentProfile) -> None:
        m = exp.moment
        spec: RampHoldSpec | StepSpec | SineSpec
        if m.kind == "ramp":
            spec = RampHoldSpec(rate_nm_s=m.rate_nm_s, peak_nm=m.peak_nm, start_s=m.start_s,
                                direction=m.direction)
        elif m.kind == "step":
            spec = StepSpec(peak_nm=m.peak_nm, start_s=m.start_s, direction=m.direction)
        else:
            spec = SineSpec(peak_nm=m.peak_nm, frequency_hz=m.frequency_hz, start_s=m.start_s,
                            direction=m.direction)
        self.reference = make_reference(spec)
        self._kind = m.kind

    def reset(self) -> None:
        """Nothing to forget: the profile is a function of time."""

    def evaluate(self, t: float, gamma: float, Omega: float, theta: float, theta_dot: float,
                 out: FloatArray) -> FloatArray:
        """See :class:`MomentSource`."""
        return self.reference.evaluate(t, out)

    def describe(self) -> dict[str, Any]:
        """See :class:`MomentSource`."""
        return {"kind": "profile", "moment": self._kind}


def balance_design(rig: RigProfile, exp: ExperimentProfile) -> tuple[PendulumModel,
                                                                     BalanceDesign]:
    """The design model of the rig's pendulum and the balance loop's gains.

    Raises:
        ConfigError: The experiment has no ``[balance]`` table, or its LQR has no stabilising
            solution (one line).
    """
    b = exp.balance
    if b is None:
        raise ConfigError(f"experiment {exp.name}: no [balance] table")
    p, c = rig.pendulum, rig.cmg
    model = PendulumModel.of(p.inertia_kg_m2, p.mgl, p.viscous_nm_s_rad, c.J_Ts, c.J_Tt, c.J_Ws,
                             c.Omega_rad_s)
    try:
        if b.controller == "lqr":
            design = design_lqr(model, b.q_theta, b.q_theta_dot, b.q_h, b.r)
        else:
            design = design_pd(model, b.k_p, b.k_d)
    except ValueError as err:
        raise ConfigError(f"experiment {exp.name}: [balance] {err}") from err
    return model, design


class BalanceSource:
    """The outer balance loop as the law's moment source (along the tracked axis).

    Args:
        rig: The rig profile (pendulum and CMG parameters, the gimbal's rate limit).
        exp: The experiment profile (its ``[balance]`` table).
        axis: The tracked axis (unit vector).

    Raises:
        ConfigError: See :func:`balance_design`.
    """

    def __init__(self, rig: RigProfile, exp: ExperimentProfile, axis: FloatArray) -> None:
        b = exp.balance
        if b is None:
            raise ConfigError(f"experiment {exp.name}: no [balance] table")
        self.model, self.design = balance_design(rig, exp)
        self.loop = BalanceLoop(self.design, b.h_ref_nms, b.M_max_nm,
                                rig.limits.gimbal_rate_max_rad_s, b.unmet_tolerance_nm)
        self._J_Ws = rig.cmg.J_Ws
        self._ax = (float(axis[0]), float(axis[1]), float(axis[2]))
        self.unmet = False
        #: The tilt the loop holds the pendulum at (0: upright; the LOWER phase moves it).
        self.theta_ref = 0.0

    def reset(self) -> None:
        """See :class:`MomentSource`."""
        self.loop.reset()
        self.unmet = False
        self.theta_ref = 0.0

    def evaluate(self, t: float, gamma: float, Omega: float, theta: float, theta_dot: float,
                 out: FloatArray) -> FloatArray:
        """See :class:`MomentSource`."""
        m = self.loop.step(theta - self.theta_ref, theta_dot, gamma, Omega, self._J_Ws)
        self.unmet = self.loop.unmet
        ax, ay, az = self._ax
        out[0] = m * ax
        out[1] = m * ay
        out[2] = m * az
        return out

    def describe(self) -> dict[str, Any]:
        """See :class:`MomentSource`: the gains, the weights, the model and the budget."""
        mo = self.model
        return {"kind": "balance", **self.design.as_dict(),
                "model": {"J_kg_m2": mo.J, "mgl_nm_rad": mo.mgl, "b_nm_s_rad": mo.b,
                          "h_max_nms": mo.h_max, "fall_rate_1_s": mo.fall_rate},
                "h_ref_nms": self.loop.h_ref, "M_max_nm": self.loop.M_max,
                "momentum_budget_nms": 2.0 * mo.h_max}


def make_moment_source(rig: RigProfile, exp: ExperimentProfile,
                       axis: FloatArray) -> MomentSource:
    """The balance loop when the experiment has a ``[balance]`` table, else its profile."""
    if exp.balance is not None:
        return BalanceSource(rig, exp, axis)
    return ProfileReference(exp)
