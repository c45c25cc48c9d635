"""The outer balance loop: the moment about the pivot that keeps the pendulum upright.

The allocation laws below it are unchanged: this only turns the pendulum's state into the moment
reference M_ref along +x each tick (the pendulum receives −M, so a positive tilt asks for a
positive M).

The design model treats the CMG as an ideal moment source M = ḣ_x (the laws' rate loop,
k_γ̇ = 378 1/s, is some 30 times faster than the pendulum) with the stored momentum along the pivot
axis h_x = J_Ws·Ω·cos γ as a third state:

    J θ̈ = m g l θ − b θ̇ − M,      ḣ_x = M,      J = J_p + (J_Ts + J_Tt)/2

(J_T(γ) = J_Ts cos²γ + J_Tt sin²γ averaged over γ). The state is x = (θ, θ̇, h_x − h_ref) and
the law M = −K x. With the momentum weight ``q_h`` > 0 the loop also brings h_x back to
``h_ref`` (0: the gimbal at ±π/2, in the middle of its momentum budget) by leaning the pendulum
against gravity for a while; with ``q_h`` = 0 it is the two-state design on (θ, θ̇) (h_x then is
neither weighted nor fed back: the Riccati equation of the three-state model would have an
undetectable mode on the imaginary axis).

The LQR gain comes from SciPy's continuous algebraic Riccati solver
(:func:`scipy.linalg.solve_continuous_are`): one call at the start of a run for a model of three
states, no time-domain machinery needed, and SciPy is a smaller dependency than python-control
(whose ``lqr`` calls the same kind of solver, through slycot when it is installed). The PD
alternative is M = k_p θ + k_d θ̇.

The momentum budget: between the saturation singularity (γ = 0, h_x = +J_Ws Ω) and the
anti-saturation one (γ = π, h_x = −J_Ws Ω) the CMG can absorb 2·J_Ws·Ω of angular momentum
about the pivot, half of it from γ = ±π/2. Everything gravity and the pushes put into the
pendulum (∫ m g l sin θ dt plus the pushes' impulses) and that the loop takes out goes there;
at the end of the budget the gimbal sits at saturation and no moment along +x is left
(docs/control.md works the numbers for the rig).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

BalanceKind = Literal["lqr", "pd"]


@dataclass(frozen=True, slots=True)
class PendulumModel:
    """The linear design model of the pendulum carrying the CMG.

    Attributes:
        J: Inertia about the pivot (pendulum + J_T averaged over γ), kg m².
        mgl: Gravity's torque per radian of tilt, N m/rad.
        b: Pivot viscous friction, N m s/rad.
        h_max: The rotor's momentum J_Ws·Ω, N m s.
    """

    J: float
    mgl: float
    b: float
    h_max: float

    @classmethod
    def of(cls, inertia_kg_m2: float, mgl: float, viscous: float, J_Ts: float, J_Tt: float,
           J_Ws: float, Omega: float) -> PendulumModel:
        """From the rig profile's pendulum and CMG parameters."""
        return cls(J=inertia_kg_m2 + 0.5 * (J_Ts + J_Tt), mgl=mgl, b=viscous, h_max=J_Ws * Omega)

    @property
    def fall_rate(self) -> float:
        """The unstable pole of the free pendulum, √(mgl/J) (b neglected), 1/s."""
        return math.sqrt(max(self.mgl, 0.0) / self.J) if self.J > 0 else math.inf

    def matrices(self, with_momentum: bool) -> tuple[FloatArray, FloatArray]:
        """(A, B) of the model, on (θ, θ̇) or on (θ, θ̇, h_x)."""
        a = np.array([[0.0, 1.0], [self.mgl / self.J, -self.b / self.J]])
        bb = np.array([[0.0], [-1.0 / self.J]])
        if not with_momentum:
            return a, bb
        A = np.zeros((3, 3))
        A[:2, :2] = a
        B = np.vstack([bb, [[1.0]]])
        return A, B


@dataclass(frozen=True, slots=True)
class BalanceDesign:
    """What a design gives: the gains and what they came from (for the manifest).

    Attributes:
        kind: ``lqr`` or ``pd``.
        k_theta: Gain on θ, N m/rad (M = k_theta θ + k_theta_dot θ̇ + k_h (h_x − h_ref)).
        k_theta_dot: Gain on θ̇, N m s/rad.
        k_h: Gain on the stored momentum's deviation, N m/(N m s) = 1/s.
        poles: The closed-loop poles of the design model (real and imaginary parts), 1/s.
        weights: The design weights (LQR: q_theta, q_theta_dot, q_h, r), or the PD's gains.
        solver: What computed the gains.
    """

    kind: BalanceKind
    k_theta: float
    k_theta_dot: float
    k_h: float
    poles: tuple[tuple[float, float], ...]
    weights: dict[str, float]
    solver: str

    def as_dict(self) -> dict[str, object]:
        """For the manifest."""
        return {"controller": self.kind, "k_theta_nm_rad": self.k_theta,
                "k_theta_dot_nm_s_rad": self.k_theta_dot, "k_h_1_s": self.k_h,
                "closed_loop_poles": [list(p) for p in self.poles], "weights": self.weights,
                "solver": self.solver}


def _poles(A: FloatArray, B: FloatArray, K: FloatArray) -> tuple[tuple[float, float], ...]:
    ev = np.linalg.eigvals(A - B @ K)
    ev = ev[np.lexsort((ev.imag, ev.real))]
    return tuple((float(e.real), float(e.imag)) for e in ev)


def design_lqr(model: PendulumModel, q_theta: float, q_theta_dot: float, q_h: float,
               r: float) -> BalanceDesign:
    """The LQR gains of the design model (cost ∫ xᵀQx + r M² dt, Q = diag(q_theta, …)).

    Raises:
        ValueError: ``r`` is not positive, a weight is negative, or the Riccati equation has no
            stabilising solution.
    """
    from scipy.linalg import solve_continuous_are  # one call per run, not on the tick path

    if not r > 0 or min(q_theta, q_theta_dot, q_h) < 0:
        raise ValueError("LQR: r must be > 0 and the state weights >= 0")
    with_h = q_h > 0
    A, B = model.matrices(with_h)
    Q = np.diag([q_theta, q_theta_dot] + ([q_h] if with_h else []))
    R = np.array([[r]])
    try:
        P = solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise ValueError(f"LQR: no stabilising solution ({err})") from err
    K = np.linalg.solve(R, B.T @ P)
    poles = _poles(A, B, K)
    if max(p[0] for p in poles) >= 0:
        raise ValueError(f"LQR: the design is not stable (poles {poles})")
    # M = −K x: the gains in the form M = k_theta θ + k_theta_dot θ̇ + k_h (h − h_ref).
    k = -K[0]
    return BalanceDesign(kind="lqr", k_theta=float(k[0]), k_theta_dot=float(k[1]),
                         k_h=float(k[2]) if with_h else 0.0, poles=poles,
                         weights={"q_theta": q_theta, "q_theta_dot": q_theta_dot, "q_h": q_h,
                                  "r": r},
                         solver="scipy.linalg.solve_continuous_are")


def design_pd(model: PendulumModel, k_p: float, k_d: float) -> BalanceDesign:
    """The PD law M = k_p θ + k_d θ̇ (its poles on the design model, momentum left free)."""
    A, B = model.matrices(False)
    K = np.array([[-k_p, -k_d]])
    return BalanceDesign(kind="pd", k_theta=k_p, k_theta_dot=k_d, k_h=0.0,
                         poles=_poles(A, B, K), weights={"k_p": k_p, "k_d": k_d},
                         solver="none (PD gains as given)")


class BalanceLoop:
    """M_ref from (θ, θ̇, h_x) each tick, clipped to ±``M_max``; what it could not get said.

    Args:
        design: The gains.
        h_ref: The momentum the loop brings h_x back to (with k_h ≠ 0), N m s.
        M_max: The largest |M_ref| asked for, N m.
        rate_max: The gimbal's rate limit, for the moment the CMG can deliver now, rad/s.
        tolerance: A demand within this of what the CMG can deliver counts as met, N m.

    Attributes (outputs of :meth:`step`):
        M_demand: The loop's moment before the clip, N m.
        M_ref: The moment asked of the allocation law, N m.
        M_avail: The largest |M_x| the CMG can make at this γ at the gimbal's rate limit
            (J_Ws·Ω·|sin γ|·rate_max), N m.
        unmet: True when |M_ref| exceeds ``M_avail`` by more than ``tolerance`` (at a
            singularity, or the momentum budget spent).
    """

    def __init__(self, design: BalanceDesign, h_ref: float, M_max: float,
                 rate_max: float, tolerance: float = 0.0) -> None:
        self.design = design
        self._k = (design.k_theta, design.k_theta_dot, design.k_h)
        self.h_ref = h_ref
        self.M_max = M_max
        self.rate_max = rate_max
        self.tolerance = tolerance
        self.reset()

    def reset(self) -> None:
        """Zero the outputs."""
        self.M_demand = 0.0
        self.M_ref = 0.0
        self.M_avail = 0.0
        self.h_x = 0.0
        self.unmet = False

    def step(self, theta: float, theta_dot: float, gamma: float, Omega: float,
             J_Ws: float) -> float:
        """One tick: returns M_ref (also in the attributes)."""
        kt, kd, kh = self._k
        h = J_Ws * Omega * math.cos(gamma)
        self.h_x = h
        m = kt * theta + kd * theta_dot
        if kh != 0.0:
            m += kh * (h - self.h_ref)
        self.M_demand = m
        lim = self.M_max
        m = lim if m > lim else (-lim if m < -lim else m)
        self.M_ref = m
        avail = J_Ws * Omega * abs(math.sin(gamma)) * self.rate_max
        self.M_avail = avail
        self.unmet = abs(m) > avail + self.tolerance
        return m
