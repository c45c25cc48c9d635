"""Estimates of the gimbal torque, power and output moment from the measured states.

The rig has no torque or force sensor on the output (the paper's Sec. V.B), so, as PAPER-NOTES
point 12 says, with the pendulum held (ω = d = 0):

* γ̈_f: a filtered derivative of the measured γ̇ (first-order low-pass at ``cutoff_hz``),
* û = J_Tg·γ̈_f (eq. 3 with ω = 0),
* p̂ = γ̇·û,
* M̂ = J_Ws·Ω·γ̇·(ĝ_t·ê) + J_Tg·γ̈_f·(ĝ_g·ê) along the tracked axis ê (eq. 1 with ω = 0).

With the rig geometry of docs/architecture.md (ĝ_g = +z, ĝ_s(0) = +x, ê = +x) that is
M̂_x = −J_Ws·Ω·γ̇·sin γ. When a pendulum encoder reports a rate θ̇ about +x, the ω terms of
eq. (2)-(3) are added.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(slots=True)
class Estimate:
    """One tick's estimates (gimbal side, SI units)."""

    gamma_ddot_f: float = 0.0
    u_est: float = 0.0
    p_est: float = 0.0
    M_est: float = 0.0


class RigEstimator:
    """Filtered-derivative estimator of û, p̂ and M̂ for the single-CMG rig.

    Args:
        J_Ws: Rotor spin inertia, kg m².
        J_Ts: Gimbal + rotor inertia about ĝ_s, kg m².
        J_Tt: Gimbal + rotor inertia about ĝ_t, kg m².
        J_Tg: Gimbal + rotor inertia about ĝ_g, kg m².
        dt_s: Loop period.
        cutoff_hz: Corner of the derivative's low-pass filter.
    """

    def __init__(self, J_Ws: float, J_Ts: float, J_Tt: float, J_Tg: float, dt_s: float,
                 cutoff_hz: float = 40.0) -> None:
        self.J_Ws = J_Ws
        self.J_Ts = J_Ts
        self.J_Tt = J_Tt
        self.J_Tg = J_Tg
        self.dt = dt_s
        tau = 1.0 / (2.0 * math.pi * cutoff_hz)
        self.alpha = dt_s / (tau + dt_s)
        self.out = Estimate()
        self._prev_rate: float | None = None

    def reset(self) -> None:
        """Forget the filter state (call when a new phase starts)."""
        self._prev_rate = None
        self.out.gamma_ddot_f = 0.0

    def update(self, gamma: float, gamma_dot: float, Omega: float,
               theta_dot: float = 0.0) -> Estimate:
        """Advance the filter by one tick and return the estimates (the same object each tick).

        Args:
            gamma: Gimbal angle, rad.
            gamma_dot: Measured gimbal rate, rad/s.
            Omega: Rotor speed, rad/s.
            theta_dot: Pendulum rate about +x, rad/s (0 when held).
        """
        e = self.out
        if self._prev_rate is None:
            raw = 0.0
        else:
            raw = (gamma_dot - self._prev_rate) / self.dt
        self._prev_rate = gamma_dot
        e.gamma_ddot_f += self.alpha * (raw - e.gamma_ddot_f)
        s, c = math.sin(gamma), math.cos(gamma)
        # Body rate ω = θ̇·x̂ in gimbal components: ω_s = θ̇ cos γ, ω_t = −θ̇ sin γ, ω_g = 0.
        w_s = theta_dot * c
        w_t = -theta_dot * s
        # eq. (3): u = J_Tg(ĝ_gᵀω̇ + γ̈) − (J_Ts − J_Tt) ω_s ω_t − J_Ws Ω ω_t; ĝ_g ⟂ x̂, so
        # ĝ_gᵀω̇ = 0 for the rig.
        e.u_est = (self.J_Tg * e.gamma_ddot_f - (self.J_Ts - self.J_Tt) * w_s * w_t
                   - self.J_Ws * Omega * w_t)
        e.p_est = gamma_dot * e.u_est
        # eq. (1)-(2) projected on x̂: ĝ_s·x̂ = cos γ, ĝ_t·x̂ = −sin γ, ĝ_g·x̂ = 0.
        a_x = (c * (self.J_Ts - self.J_Tt + self.J_Tg) * w_t
               - s * ((self.J_Ts - self.J_Tt - self.J_Tg) * w_s + self.J_Ws * Omega))
        # d = J_Ws Ω (ĝ_t ω_g − ĝ_g ω_t): ω_g = 0 and ĝ_g·x̂ = 0, so d·x̂ = 0.
        e.M_est = a_x * gamma_dot
        return e
