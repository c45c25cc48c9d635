"""The safety checks of every tick: a pure function of the measurements, the limits and the phase.

:func:`check` returns the reason to stop (one line naming the device, the value and the limit)
or None. The session calls it every tick before the phase's logic; the fault matrix tests call
it directly. It allocates nothing unless a check fails. Order matters only for which reason is
reported when several fail: links first, then the encoder, then (after arming) the drive, the
supply, the ESC and the rates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.config import RigProfile
from rig.experiments.states import Phase
from rig.hal.base import Measurements

#: The gimbal's rate may overshoot its commanded limit by this factor before the run stops.
GIMBAL_RATE_TRIP_FACTOR = 1.25


@dataclass(frozen=True, slots=True)
class SafetyLimits:
    """What :func:`check` compares against (from the rig profile; see its sections for units).

    Attributes:
        encoder_errors_max: Consecutive failed encoder reads tolerated.
        encoder_jump_max_rad: Largest change of γ between two good readings.
        drive_stale_after_s: Oldest drive sample allowed.
        heartbeat_lost_s: Oldest drive heartbeat allowed.
        bus_voltage_min_v: Lowest drive bus voltage.
        bus_voltage_max_v: Highest drive bus voltage.
        esc_stale_after_s: Oldest ESC sample allowed.
        rotor_speed_min_rad_s: Lowest rotor speed while the profile runs.
        rotor_speed_max_rad_s: Overspeed.
        gimbal_rate_max_rad_s: The commanded rate limit (the trip is 1.25 × this).
        stall_max_s: Lateness of one tick that stops the run.
        window_ticks: Ticks in the overrun window.
        window_overruns_max: Overruns tolerated in any window of ``window_ticks``.
        overrun_share_max: The share behind ``window_overruns_max`` (for the message).
        overrun_window_s: The window, s (for the message).
        pendulum: The run balances the free pendulum: its encoder and its tilt are checked.
        tilt_limit_rad: The largest tilt while the balance loop runs (PROFILE).
        theta_jump_max_rad: Largest change of θ between two good readings.
        theta_errors_max: Consecutive failed pendulum encoder reads tolerated.
    """

    encoder_errors_max: int
    encoder_jump_max_rad: float
    drive_stale_after_s: float
    heartbeat_lost_s: float
    bus_voltage_min_v: float
    bus_voltage_max_v: float
    esc_stale_after_s: float
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float
    gimbal_rate_max_rad_s: float
    stall_max_s: float
    window_ticks: int
    window_overruns_max: int
    overrun_share_max: float
    overrun_window_s: float
    pendulum: bool = False
    tilt_limit_rad: float = math.inf
    theta_jump_max_rad: float = math.inf
    theta_errors_max: int = 2

    @classmethod
    def from_profile(cls, rig: RigProfile, pendulum: bool = False) -> SafetyLimits:
        """The limits a rig profile sets (``pendulum``: for a run on the free pendulum)."""
        return cls(
            encoder_errors_max=rig.encoder.checkbit_errors_max,
            encoder_jump_max_rad=rig.encoder.max_jump_rad,
            drive_stale_after_s=rig.drive.stale_after_s,
            heartbeat_lost_s=rig.drive.heartbeat_lost_s,
            bus_voltage_min_v=rig.limits.bus_voltage_min_v,
            bus_voltage_max_v=rig.limits.bus_voltage_max_v,
            esc_stale_after_s=rig.esc.stale_after_s,
            rotor_speed_min_rad_s=rig.limits.rotor_speed_min_rad_s,
            rotor_speed_max_rad_s=rig.limits.rotor_speed_max_rad_s,
            gimbal_rate_max_rad_s=rig.limits.gimbal_rate_max_rad_s,
            stall_max_s=rig.loop.stall_max_s,
            window_ticks=max(1, round(rig.loop.overrun_window_s * rig.loop.rate_hz)),
            window_overruns_max=math.floor(rig.loop.overrun_share_max * max(
                1, round(rig.loop.overrun_window_s * rig.loop.rate_hz))),
            overrun_share_max=rig.loop.overrun_share_max,
            overrun_window_s=rig.loop.overrun_window_s,
            pendulum=pendulum,
            tilt_limit_rad=rig.pendulum.tilt_limit_rad,
            theta_jump_max_rad=rig.pendulum.max_jump_rad,
            theta_errors_max=rig.pendulum.encoder_errors_max,
        )


class OverrunWindow:
    """Overruns in a sliding window of ticks, in O(1) a tick and without allocation.

    The counts are kept in a plain list (a NumPy array's item access costs about three times
    as much, every tick).

    Args:
        ticks: The window's length in ticks.
        period_s: The loop period (a tick later than this is an overrun, as the loop counts).
    """

    def __init__(self, ticks: int, period_s: float) -> None:
        self._after = [0] * ticks  # overruns up to tick j, at j % ticks
        self._n = ticks
        self._period_s = period_s

    def update(self, k: int, before: int, late_s: float) -> int:
        """Overruns in ticks k - ticks + 1 … k (this one included).

        Args:
            k: This tick's number.
            before: The loop's overruns before this tick.
            late_s: This tick's lateness.
        """
        after = before + (1 if late_s > self._period_s else 0)
        counts = self._after
        i = k % self._n
        window = after - counts[i]
        counts[i] = after
        return window


# Looked up once (an enum member's lookup costs about 0.1 µs here, every tick).
_ARM, _PROFILE = Phase.ARM, Phase.PROFILE

#: What to try when the loop cannot keep its rate (in both loop messages).
LOOP_HINT = ("try --lockstep (virtual time: no deadline to miss), a quieter machine, or the rig "
             "profile's [loop] stall_max_s / overrun_share_max (docs/safety.md)")


def check(m: Measurements, limits: SafetyLimits, phase: Phase, *,
          prev_gamma: float = math.nan, late_s: float = 0.0, window_overruns: int = 0,
          prev_theta: float = math.nan) -> str | None:
    """Why the run must stop now, or None.

    While ``ARM`` runs only the links and the encoder are checked (the drive's state and the
    samples' ages are what arming waits for); ``PROFILE`` adds the rotor's lower speed limit.
    On the free pendulum (``limits.pendulum``) the pendulum encoder is checked like the gimbal's
    in every phase, and in ``PROFILE``, where the balance loop holds the pendulum, its tilt.

    Args:
        m: This tick's measurements.
        limits: The limits.
        phase: The phase whose logic runs this tick.
        prev_gamma: The last good encoder reading (NaN: none yet), for the jump check.
        late_s: How late this tick started (a stall beyond ``stall_max_s`` stops the run).
        window_overruns: Overruns in the last ``window_ticks`` ticks, this one included.
        prev_theta: The last good pendulum reading (NaN: none yet), for its jump check.
    """
    lim = limits
    if not m.drive_link_ok:
        return f"drive: CAN link lost ({m.link_error})"
    if not m.esc_link_ok:
        return f"ESC: serial link lost ({m.link_error})"
    if lim.pendulum and m.theta_errors >= lim.theta_errors_max:
        if m.encoder_errors >= m.theta_errors:  # both at once: a reply missing on the bus
            return (f"pendulum or gimbal encoder: {m.theta_errors} ticks in a row with a reply "
                    f"missing on the shared RS-485 bus, whose is not known (limit "
                    f"{lim.theta_errors_max})")
        return (f"pendulum encoder: {m.theta_errors} consecutive failed reads "
                f"(limit {lim.theta_errors_max})")
    if m.encoder_errors >= lim.encoder_errors_max:
        return (f"encoder: {m.encoder_errors} consecutive failed reads "
                f"(limit {lim.encoder_errors_max})")
    if not math.isnan(prev_gamma) and m.encoder_ok:
        jump = abs(m.gamma - prev_gamma)
        if jump > lim.encoder_jump_max_rad:
            return (f"encoder: jump of {jump:.3f} rad in one tick "
                    f"(limit {lim.encoder_jump_max_rad:g} rad)")
    if lim.pendulum:
        reason = _check_pendulum(m, lim, phase, prev_theta)
        if reason is not None:
            return reason
    if phase == _ARM:
        return None
    if m.age_drive_s > lim.drive_stale_after_s:
        return (f"drive: encoder estimates stale ({m.age_drive_s * 1e3:.1f} ms "
                f"old, limit {lim.drive_stale_after_s * 1e3:.1f} ms)")
    if m.age_heartbeat_s > lim.heartbeat_lost_s:
        return (f"drive: heartbeat lost ({m.age_heartbeat_s * 1e3:.0f} ms, "
                f"limit {lim.heartbeat_lost_s * 1e3:.0f} ms)")
    if m.drive_error:
        return f"drive: axis error {m.drive_error_text or 'UNKNOWN'} (0x{m.drive_error:x})"
    if not m.drive_armed:
        return f"drive: axis left closed-loop control (state {m.drive_state})"
    if not math.isnan(m.bus_v) and not (lim.bus_voltage_min_v <= m.bus_v
                                        <= lim.bus_voltage_max_v):
        return (f"drive: bus voltage {m.bus_v:.1f} V outside "
                f"[{lim.bus_voltage_min_v:g}, {lim.bus_voltage_max_v:g}] V")
    if m.esc_fault:
        return f"ESC: fault {m.esc_fault_text} ({m.esc_fault})"
    if m.age_esc_s > lim.esc_stale_after_s:
        return (f"ESC: no telemetry for {m.age_esc_s * 1e3:.0f} ms "
                f"(limit {lim.esc_stale_after_s * 1e3:.0f} ms)")
    if m.Omega > lim.rotor_speed_max_rad_s:
        return (f"ESC: rotor overspeed {m.Omega:.0f} rad/s "
                f"(limit {lim.rotor_speed_max_rad_s:g} rad/s)")
    if phase == _PROFILE and m.Omega < lim.rotor_speed_min_rad_s:
        return (f"ESC: rotor speed {m.Omega:.0f} rad/s below the window "
                f"({lim.rotor_speed_min_rad_s:g} rad/s): stall?")
    if abs(m.gamma_dot) > GIMBAL_RATE_TRIP_FACTOR * lim.gimbal_rate_max_rad_s:
        return (f"gimbal rate {m.gamma_dot:.2f} rad/s beyond {GIMBAL_RATE_TRIP_FACTOR:g} × "
                f"{lim.gimbal_rate_max_rad_s:g} rad/s")
    if late_s > lim.stall_max_s:
        return (f"loop: a stall of {late_s * 1e3:.1f} ms (limit loop.stall_max_s = "
                f"{lim.stall_max_s * 1e3:g} ms); {LOOP_HINT}")
    if window_overruns > lim.window_overruns_max:
        return (f"loop: {window_overruns} overruns in the last {lim.overrun_window_s:g} s "
                f"({window_overruns / lim.window_ticks:.0%} of the ticks; limit "
                f"loop.overrun_share_max = {lim.overrun_share_max:.0%}); {LOOP_HINT}")
    return None


def _check_pendulum(m: Measurements, lim: SafetyLimits, phase: Phase,
                    prev_theta: float) -> str | None:
    """The free pendulum's encoder jumps and, in PROFILE, its tilt."""
    if m.theta_ok and not math.isnan(prev_theta):
        jump = abs(m.theta - prev_theta)
        if jump > lim.theta_jump_max_rad:
            return (f"pendulum encoder: jump of {jump:.3f} rad in one tick "
                    f"(limit {lim.theta_jump_max_rad:g} rad)")
    if phase == Phase.PROFILE and abs(m.theta) > lim.tilt_limit_rad:
        return (f"pendulum: tilt {m.theta:+.3f} rad ({math.degrees(m.theta):+.1f}°) beyond the "
                f"limit ±{lim.tilt_limit_rad:g} rad (pendulum.tilt_limit_rad)")
    return None
