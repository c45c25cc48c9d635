"""The identification runs: procedures (:mod:`rig.bringup.procedure`) with handlers of their own.

``identify-gimbal``: the rotor at rest, the drive in torque mode, the gimbal excited by the
chirp of ``[identify]`` on top of a weak PD hold about where it started (on the drive's angle),
within the torque budget; a gimbal that leaves ``identify.angle_rad`` stops the run (the usual
safe stop). ``identify-rotor``: the gimbal held, the rotor driven at ``+rotor_current_a`` up to
``rotor_speed_rad_s``, left to coast for ``coast_s``, driven at ``-rotor_current_a`` down to
``rotor_low_rad_s``, left to coast again, then braked to rest as every run ends.

Both run in the ``MOVE`` phase (the procedure's own steps) and end through ``SPINDOWN``; the
times the excitation and the rotor's segments began are kept in the procedure (appended once
per segment, never per tick) and go into the manifest after the run, where the fit finds them.
Nothing here does I/O.
"""

from __future__ import annotations

import math
from typing import Any

from rig.bringup.procedure import HoldDrive, Procedure, hold_on_drive
from rig.config import RigProfile
from rig.experiments.phases import PhaseHandler, RunContext
from rig.experiments.states import Fail, Phase
from rig.identify.excitation import Chirp, hold_torque

#: Rest before and after the chirp, s (the gimbal held, the drive's latency settles).
SETTLE_S = 0.3


class IdentifyGimbal(Procedure):
    """``rig identify gimbal`` (see the module docstring).

    Attributes:
        chirp: The excitation.
        window: ``(t0, t1)``: when the chirp ran, run clock, s (None before).
    """

    name = "identify-gimbal"
    gimbal_mode = "torque"
    phase_text = {Phase.MOVE: "identifying the gimbal: torque chirp, rotor at rest",  # noqa: RUF012
                  Phase.SPINDOWN: "excitation done: gimbal held, torque to zero"}

    def __init__(self, chirp: Chirp) -> None:
        super().__init__()
        self.chirp = chirp
        self.window: tuple[float, float] | None = None

    def handlers(self) -> dict[Phase, PhaseHandler]:
        """See :class:`Procedure`."""
        return {Phase.MOVE: GimbalExcitation(self), Phase.SPINDOWN: HoldDrive(self)}

    def duration_s(self, rig: RigProfile) -> float:
        """See :class:`Procedure`."""
        return self.chirp.T + 2 * SETTLE_S + 2.0

    def lengths(self, rig: RigProfile) -> dict[Phase, float]:
        """See :class:`Procedure`."""
        return {Phase.ARM: 0.1, Phase.MOVE: self.chirp.T + 2 * SETTLE_S}

    def describe(self) -> dict[str, Any]:
        """See :class:`Procedure`."""
        c = self.chirp
        return {"name": self.name, "excitation": "chirp", "amplitude_nm": c.amplitude,
                "f_lo_hz": c.f0, "f_hi_hz": c.f1, "duration_s": c.T, "fade_s": c.fade}

    def reading(self, ctx: RunContext) -> tuple[float, ...] | None:
        """``(γ, γ̇, torque)``."""
        m = ctx.meas
        return (m.gamma, m.gamma_dot, ctx.cmd.gimbal_torque_nm)

    def format_reading(self, values: tuple[float, ...]) -> str:
        """See :class:`Procedure`."""
        g, gd, u = values
        return f"γ {math.degrees(g):+8.2f}°   γ̇ {gd:+6.2f} rad/s   torque {u:+6.3f} N m"


class GimbalExcitation(PhaseHandler):
    """``MOVE`` of ``identify-gimbal``: settle, the chirp plus the centring hold, settle."""

    def __init__(self, proc: IdentifyGimbal) -> None:
        self.proc = proc
        self._t0 = math.nan
        self._g0 = math.nan

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        m, ident, proc = ctx.meas, ctx.rig.identify, self.proc
        chirp = proc.chirp
        if math.isnan(self._t0):
            if math.isfinite(m.Omega) and m.Omega >= ctx.rotor_stopped_rad_s():
                raise Fail(f"identify gimbal: the rotor is spinning ({m.Omega:.0f} rad/s): the "
                           "gimbal is identified with the rotor at rest")
            self._t0 = t
            self._g0 = m.gamma_drive
            proc.window = (t + SETTLE_S, t + SETTLE_S + chirp.T)
        ctx.cmd.rotor_mode = "coast"
        g = m.gamma_drive
        te = t - self._t0 - SETTLE_S
        if not math.isfinite(g):
            raise Fail("identify gimbal: no angle from the drive's encoder")
        err = self._g0 - g
        if abs(err) > ident.angle_rad:
            raise Fail(f"identify gimbal: the gimbal left its angle budget ({-err:+.3f} rad from "
                       f"where it started; identify.angle_rad = {ident.angle_rad:g})")
        u = chirp(te) + hold_torque(ctx.rig.cmg.J_Tg, ident.hold_bandwidth_hz, err,
                                    m.gamma_dot if math.isfinite(m.gamma_dot) else 0.0)
        lim = ident.torque_nm
        u = lim if u > lim else (-lim if u < -lim else u)
        ctx.set_gimbal(u, 0.0)
        proc.record(ctx, t)
        if te >= chirp.T + SETTLE_S:
            ctx.hold = m.gamma
            ctx.enter(Phase.SPINDOWN, t)


#: The rotor's segments, in order (their index is the fit's segment label).
ROTOR_SEGMENTS = ("spin-up", "coast", "brake", "coast-low")


class IdentifyRotor(Procedure):
    """``rig identify rotor`` (see the module docstring).

    Attributes:
        current_a: The spin-up (and braking) current, A.
        segments: ``(t, name)`` when each segment began, run clock, s.
    """

    name = "identify-rotor"
    gimbal_mode = None
    phase_text = {Phase.MOVE: "identifying the rotor: spin-up at a known current, "  # noqa: RUF012
                              "coast-downs (gimbal held)",
                  Phase.SPINDOWN: "rotor identification done: braking the rotor"}

    def __init__(self, current_a: float) -> None:
        super().__init__()
        self.current_a = current_a
        self.segments: list[tuple[float, str]] = []

    def handlers(self) -> dict[Phase, PhaseHandler]:
        """See :class:`Procedure`."""
        return {Phase.MOVE: RotorSegments(self), Phase.SPINDOWN: HoldDrive(self)}

    def duration_s(self, rig: RigProfile) -> float:
        """See :class:`Procedure`: from the profile's J_Ws and Kt, with room to spare."""
        i = rig.identify
        accel = i.rotor_kt_nm_a * self.current_a / rig.cmg.J_Ws
        up = i.rotor_speed_rad_s / accel
        down = (i.rotor_speed_rad_s - i.rotor_low_rad_s) / accel
        brake = i.rotor_low_rad_s / max(1.0, rig.esc.brake_current_a * i.rotor_kt_nm_a
                                        / rig.cmg.J_Ws)
        return 1.5 * (up + down + brake) + 2 * i.coast_s + 5.0

    def lengths(self, rig: RigProfile) -> dict[Phase, float]:
        """See :class:`Procedure`."""
        return {Phase.ARM: 0.1, Phase.MOVE: self.duration_s(rig) - 5.0}

    def describe(self) -> dict[str, Any]:
        """See :class:`Procedure`."""
        return {"name": self.name, "current_a": self.current_a}

    def reading(self, ctx: RunContext) -> tuple[float, ...] | None:
        """``(Ω, ESC current)``."""
        m = ctx.meas
        return (m.Omega, m.esc_current_a)

    def format_reading(self, values: tuple[float, ...]) -> str:
        """See :class:`Procedure`."""
        om, cur = values
        seg = self.segments[-1][1] if self.segments else "arming"
        return f"Ω {om:6.1f} rad/s   ESC current {cur:+6.2f} A   ({seg})"


class RotorSegments(PhaseHandler):
    """``MOVE`` of ``identify-rotor``: the four segments, the gimbal held on the drive."""

    def __init__(self, proc: IdentifyRotor) -> None:
        self.proc = proc
        self._i = -1
        self._t_seg = 0.0
        self._hold = math.nan

    def _begin(self, i: int, t: float) -> None:
        self._i, self._t_seg = i, t
        if i < len(ROTOR_SEGMENTS):
            self.proc.segments.append((t, ROTOR_SEGMENTS[i]))

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        m, ident, cmd = ctx.meas, ctx.rig.identify, ctx.cmd
        if self._i < 0:
            self._hold = m.gamma_drive
            self._begin(0, t)
        hold_on_drive(ctx, self._hold, 0.0)
        self.proc.record(ctx, t)
        om = m.Omega
        i = self._i
        elapsed = t - self._t_seg
        current = self.proc.current_a
        if i == 0:  # spin-up at +I
            cmd.rotor_mode, cmd.rotor_current_a = "current", current
            if math.isfinite(om) and om >= ident.rotor_speed_rad_s:
                self._begin(1, t)
        elif i == 1 or i == 3:  # coast
            cmd.rotor_mode, cmd.rotor_current_a = "coast", 0.0
            if elapsed >= ident.coast_s:
                self._begin(i + 1, t)
        elif i == 2:  # driven down at -I
            cmd.rotor_mode, cmd.rotor_current_a = "current", -current
            if math.isfinite(om) and om <= ident.rotor_low_rad_s:
                self._begin(3, t)
        if self._i >= len(ROTOR_SEGMENTS):
            cmd.rotor_mode, cmd.rotor_current_a = "coast", 0.0
            ctx.omega_ref = om if math.isfinite(om) else 0.0
            ctx.hold = m.gamma
            ctx.enter(Phase.SPINDOWN, t)
            return
        if i in (0, 2) and elapsed > ident.rotor_timeout_s:
            target = ident.rotor_speed_rad_s if i == 0 else ident.rotor_low_rad_s
            raise Fail(f"identify rotor: {ROTOR_SEGMENTS[i]} at {current if i == 0 else -current:g}"
                       f" A did not reach {target:g} rad/s within identify.rotor_timeout_s = "
                       f"{ident.rotor_timeout_s:g} s (at {om:.1f} rad/s)")
