"""The rotor's supervision: its speed command, its brake, and how long it coasts.

:class:`RotorWatch` runs every tick after the phase has chosen the rotor's command. With a speed
command (spin-up, steady, profile, arrest, a ramped spin-down) Ω must stay within
``esc.tracking_error_max_rad_s`` below it; a longer lag than ``esc.tracking_time_s`` is a stalled
or failing rotor, found in the phase where it happens. While the rotor is braked, Ω must fall by
``esc.brake_decel_min_rad_s2`` on average over every ``esc.brake_check_s``; otherwise the brake has
no effect (a faulted ESC releases its motor). :func:`coast_time_s` estimates how long a released
rotor takes to stop, for the report of a run that ends with it spinning.
"""

from __future__ import annotations

import math

from rig.config import CmgSection, EscSection
from rig.hal.base import RotorMode


class RotorWatch:
    """Tracking and braking checks over time (one per run).

    Args:
        esc: The ESC section of the rig profile (the thresholds).
    """

    def __init__(self, esc: EscSection) -> None:
        self.lag_max_rad_s = esc.tracking_error_max_rad_s
        self.lag_time_s = esc.tracking_time_s
        self.brake_window_s = esc.brake_check_s
        self.brake_drop_rad_s = esc.brake_decel_min_rad_s2 * esc.brake_check_s
        self._lag_since: float | None = None
        self._brake_t0: float | None = None
        self._brake_omega0 = math.nan

    def step(self, t: float, mode: RotorMode, omega: float, omega_ref: float) -> str | None:
        """Check this tick's rotor against its command; the reason to stop, or None.

        Args:
            t: Run clock, s.
            mode: The rotor's command this tick.
            omega: Measured Ω, rad/s (NaN: no sample yet; then nothing is checked).
            omega_ref: The speed command (``speed`` mode), rad/s.
        """
        if mode == "speed":
            self._brake_t0 = None
            return self._tracking(t, omega, omega_ref)
        self._lag_since = None
        if mode == "brake":
            return self._braking(t, omega)
        self._brake_t0 = None
        return None

    def _tracking(self, t: float, omega: float, omega_ref: float) -> str | None:
        lag = omega_ref - omega
        if not lag > self.lag_max_rad_s:  # NaN (no sample) passes
            self._lag_since = None
            return None
        if self._lag_since is None:
            self._lag_since = t
        if t - self._lag_since < self.lag_time_s:
            return None
        return (f"ESC: rotor at {omega:.0f} rad/s, {lag:.0f} rad/s below its command of "
                f"{omega_ref:.0f} rad/s for {self.lag_time_s:g} s (limit "
                f"{self.lag_max_rad_s:g} rad/s): stalled or failing?")

    def _braking(self, t: float, omega: float) -> str | None:
        if not math.isfinite(omega):
            return None
        if self._brake_t0 is None:
            self._brake_t0, self._brake_omega0 = t, omega
            return None
        if t - self._brake_t0 < self.brake_window_s:
            return None
        drop = self._brake_omega0 - omega
        self._brake_t0, self._brake_omega0 = t, omega
        if drop >= self.brake_drop_rad_s:
            return None
        return (f"ESC: the brake has no effect: Ω fell {drop:.1f} rad/s in "
                f"{self.brake_window_s:g} s (at least {self.brake_drop_rad_s:g} rad/s expected; "
                f"now {omega:.0f} rad/s): is the ESC faulted?")


def coast_time_s(cmg: CmgSection, omega_rad_s: float) -> float | None:
    """How long a released rotor at ``omega_rad_s`` takes to stop, from its inertia and friction.

    J·dΩ/dt = −c − b·Ω gives t = (J/b)·ln(1 + b·Ω/c) (J·Ω/c without viscous friction). None when
    the profile gives no friction (the rotor would never stop) or the speed is unknown.
    """
    J, c, b = cmg.J_Ws, cmg.rotor_coulomb_nm, cmg.rotor_viscous_nm_s_rad
    w = abs(omega_rad_s)
    if not math.isfinite(w):
        return None
    if b > 0 and c > 0:
        return J / b * math.log1p(b * w / c)
    if c > 0:
        return J * w / c
    if b > 0:
        return None  # exponential decay: never quite at rest
    return None


def describe_duration(seconds: float) -> str:
    """``45 s``, ``11 min``, ``1.5 h``: a coast time for a person."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"
