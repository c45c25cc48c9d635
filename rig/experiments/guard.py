"""The last guard before the drive, and the gimbal's PD hold.

The allocation law already keeps |u| ≤ u_max and |γ̇·u| ≤ p_max; :meth:`Guard.set_gimbal`
catches every other source (holds, the arrest, a law's bug): nothing beyond a limit, and nothing
that is not a finite number, is ever sent. It counts what it clipped, for the run's warnings.
"""

from __future__ import annotations

import math

from rig.config import LimitsSection
from rig.hal.base import Command


def wrap_pi(x: float) -> float:
    """Wrap an angle to [−π, π)."""
    return (x + math.pi) % (2.0 * math.pi) - math.pi


class Guard:
    """Limits every gimbal setpoint and counts the clips.

    Args:
        limits: The rig's hard limits.

    Attributes:
        guard_clips: Setpoints clipped to u_max or p_max, or replaced because not finite.
        rate_clips: Velocity setpoints clipped to the gimbal's rate limit.
    """

    def __init__(self, limits: LimitsSection) -> None:
        self.u_max_nm = limits.u_max_nm
        self.p_max_w = limits.p_max_w
        self.rate_max_rad_s = limits.gimbal_rate_max_rad_s
        self.guard_clips = 0
        self.rate_clips = 0

    def saturate(self, u: float, gamma_dot: float) -> float:
        """Saturate a torque that is meant to saturate (holds, arrest) at u_max and p_max.

        Just inside p_max, so that :meth:`set_gimbal` does not count it as a clip.
        """
        umax = self.u_max_nm
        u = max(-umax, min(umax, u))
        rate = abs(gamma_dot)
        if rate > 1e-9 and abs(u) * rate > self.p_max_w:
            u = math.copysign(self.p_max_w / rate * (1.0 - 1e-9), u)
        return u

    def set_gimbal(self, cmd: Command, u: float, vel: float, gamma_dot: float) -> None:
        """Put torque ``u`` (N m) and velocity ``vel`` (rad/s) in ``cmd``, within the limits."""
        umax = self.u_max_nm
        if not math.isfinite(u):
            u = 0.0
            self.guard_clips += 1
        if abs(u) > umax:
            u = math.copysign(umax, u)
            self.guard_clips += 1
        if math.isfinite(gamma_dot) and abs(u * gamma_dot) > self.p_max_w:
            u = math.copysign(self.p_max_w / abs(gamma_dot), u)
            self.guard_clips += 1
        vmax = self.rate_max_rad_s
        if not math.isfinite(vel):
            vel = 0.0
            self.guard_clips += 1
        if abs(vel) > vmax:
            vel = math.copysign(vmax, vel)
            self.rate_clips += 1
        cmd.gimbal_torque_nm = u
        cmd.gimbal_velocity_rad_s = vel


def hold_setpoints(guard: Guard, gamma: float, gamma_dot: float, gamma_target: float,
                   rate_target: float, J_Tg: float, bandwidth_hz: float) -> tuple[float, float]:
    """A critically damped PD hold towards an angle and a rate.

    Args:
        guard: Saturates the torque.
        gamma: Measured γ, rad.
        gamma_dot: Measured γ̇, rad/s.
        gamma_target: Target angle, rad (the error is wrapped to [−π, π)).
        rate_target: Target rate, rad/s (feed-forward of a trajectory).
        J_Tg: Gimbal inertia about its axis, kg m².
        bandwidth_hz: Natural frequency of the hold.

    Returns:
        ``(torque, velocity)`` setpoints: the torque for torque mode, the velocity for the
        drive's velocity loop.
    """
    err = wrap_pi(gamma_target - gamma)
    wn = 2.0 * math.pi * bandwidth_hz
    u = guard.saturate(J_Tg * (wn * wn * err + 2.0 * wn * (rate_target - gamma_dot)), gamma_dot)
    return u, rate_target + wn * err
