"""``rig jog``: the gimbal to an angle, by an angle or at a slow rate, with the rotor at rest.

The drive runs its velocity loop (the procedure's ``gimbal_mode``), held on its own angle by the
session's PD hold; the guard keeps every setpoint within the profile's rate and torque limits.
Once a second the console shows γ from the absolute encoder and from the drive side by side
(the drive's angle is relative: it is shown from where the encoder was when the jog began) and
their difference, so a user sees at once whether they agree in sign and scale. The run ends as
every procedure does: gimbal torque zero, the drive idled, the rotor (at rest) left coasting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rig.bringup.procedure import (
    GimbalSteps,
    HoldDrive,
    MoveAt,
    MoveBy,
    Procedure,
    Settle,
    Step,
)
from rig.config import RigProfile
from rig.errors import ConfigError
from rig.experiments.phases import PhaseHandler, RunContext
from rig.experiments.states import Phase

#: Largest ``--to`` / ``--by``, degrees (one turn either way from 0).
ANGLE_MAX_DEG = 360.0
#: Longest ``--for``, s.
FOR_MAX_S = 120.0
#: ``--rate`` when only an angle is given, deg/s (at most half the profile's rate limit).
DEFAULT_RATE_DEG_S = 10.0


def default_rate_rad_s(rig: RigProfile) -> float:
    """The peak rate of a jog or calibration move when ``--rate`` is not given, rad/s."""
    return min(math.radians(DEFAULT_RATE_DEG_S), 0.5 * rig.limits.gimbal_rate_max_rad_s)


@dataclass(frozen=True)
class JogPlan:
    """What a jog does (validated against the profile by :meth:`from_options`).

    Attributes:
        to_rad: Target angle on the encoder's γ, rad (None: not an angle jog).
        by_rad: Relative move on the drive's angle, rad (None: not a relative jog).
        rate_rad_s: Peak rate (angle jogs) or the constant rate (rate jogs), rad/s.
        for_s: Duration of a rate jog, s (None: an angle jog).
    """

    to_rad: float | None
    by_rad: float | None
    rate_rad_s: float
    for_s: float | None

    @classmethod
    def from_options(cls, rig: RigProfile, *, to_deg: float | None, by_deg: float | None,
                     rate_deg_s: float | None, for_s: float | None) -> JogPlan:
        """Check the options against the rig profile's limits.

        Raises:
            ConfigError: One line naming the option, its value and the allowed range.
        """
        vmax_deg = math.degrees(rig.limits.gimbal_rate_max_rad_s)
        given = [n for n, v in (("--to", to_deg), ("--by", by_deg), ("--for", for_s))
                 if v is not None]
        if (to_deg is not None) + (by_deg is not None) + (for_s is not None) != 1:
            raise ConfigError("command line: give one of --to DEG, --by DEG or --rate DEG/S "
                              f"--for S (got {', '.join(given) or 'none'})")
        for name, v in (("--to", to_deg), ("--by", by_deg)):
            if v is not None and not (math.isfinite(v) and abs(v) <= ANGLE_MAX_DEG):
                raise ConfigError(f"command line: {name} = {v:g}: allowed: -{ANGLE_MAX_DEG:g} "
                                  f"to {ANGLE_MAX_DEG:g} degrees")
        if rate_deg_s is not None and not (math.isfinite(rate_deg_s) and rate_deg_s != 0
                                           and abs(rate_deg_s) <= vmax_deg):
            raise ConfigError(f"command line: --rate = {rate_deg_s:g}: allowed: 0 < |rate| <= "
                              f"{vmax_deg:.4g} deg/s (the rig profile's "
                              f"limits.gimbal_rate_max_rad_s = "
                              f"{rig.limits.gimbal_rate_max_rad_s:g} rad/s)")
        if for_s is not None:
            if rate_deg_s is None:
                raise ConfigError("command line: --for needs --rate DEG/S")
            if not (math.isfinite(for_s) and 0 < for_s <= FOR_MAX_S):
                raise ConfigError(f"command line: --for = {for_s:g}: allowed: 0 < for <= "
                                  f"{FOR_MAX_S:g} s")
            return cls(None, None, math.radians(rate_deg_s), for_s)
        rate = (abs(math.radians(rate_deg_s)) if rate_deg_s is not None
                else default_rate_rad_s(rig))
        return cls(None if to_deg is None else math.radians(to_deg),
                   None if by_deg is None else math.radians(by_deg), rate, None)


class Jog(Procedure):
    """The procedure of ``rig jog`` (see the module docstring).

    Attributes:
        plan: What to do.
        start: ``(γ encoder, γ drive)`` when the jog began (NaN before).
        end: ``(γ encoder, γ drive)`` when it ended.
    """

    name = "jog"
    phase_text = {Phase.MOVE: "jogging the gimbal (rotor at rest)",  # noqa: RUF012
                  Phase.SPINDOWN: "jog done: gimbal torque zero"}

    def __init__(self, plan: JogPlan, extra_steps: list[Step] | None = None) -> None:
        super().__init__()
        self.plan = plan
        self.extra_steps = extra_steps or []
        self.start = (math.nan, math.nan)
        self.end = (math.nan, math.nan)

    def handlers(self) -> dict[Phase, PhaseHandler]:
        """See :class:`Procedure`."""
        p = self.plan
        step: Step
        if p.for_s is not None:
            step = MoveAt(p.rate_rad_s, p.for_s)
        elif p.to_rad is not None:
            to = p.to_rad
            step = MoveBy(lambda ctx: to - ctx.meas.gamma, p.rate_rad_s)
        else:
            step = MoveBy(p.by_rad or 0.0, p.rate_rad_s)
        return {Phase.MOVE: GimbalSteps([step, Settle(0.3), *self.extra_steps], self),
                Phase.SPINDOWN: HoldDrive(self)}

    def duration_s(self, rig: RigProfile) -> float:
        """See :class:`Procedure`."""
        p = self.plan
        if p.for_s is not None:
            return p.for_s + 2.0
        d = 2 * math.pi if p.to_rad is not None else abs(p.by_rad or 0.0)
        return 0.5 * math.pi * d / p.rate_rad_s + 2.0

    def describe(self) -> dict[str, Any]:
        """See :class:`Procedure`."""
        p = self.plan
        return {"name": self.name, "to_rad": p.to_rad, "by_rad": p.by_rad,
                "rate_rad_s": p.rate_rad_s, "for_s": p.for_s}

    def reading(self, ctx: RunContext) -> tuple[float, ...] | None:
        """``(γ encoder, γ drive from the encoder's start, their difference, γ̇)``, rad."""
        m = ctx.meas
        if math.isnan(self.start[0]):
            self.start = (m.gamma, m.gamma_drive)
        drive = m.gamma_drive - self.start[1] + self.start[0]
        return (m.gamma, drive, m.gamma - drive, m.gamma_dot)

    def format_reading(self, values: tuple[float, ...]) -> str:
        """See :class:`Procedure`."""
        enc, drive, diff, rate = (math.degrees(v) for v in values)
        return (f"γ encoder {enc:+9.3f}°   γ drive {drive:+9.3f}°   difference {diff:+8.3f}°   "
                f"γ̇ {rate:+7.2f}°/s")

    def finish(self, ctx: RunContext) -> None:
        """Keep where the jog ended."""
        m = ctx.meas
        self.end = (m.gamma, m.gamma_drive)

    def moved(self) -> tuple[float, float]:
        """How far the gimbal moved, ``(by the encoder, by the drive)``, rad."""
        return (self.end[0] - self.start[0], self.end[1] - self.start[1])


def agreement(enc_rad: float, drive_rad: float, tolerance: float = 0.1) -> str:
    """One line: do the encoder's and the drive's moves agree in sign and scale?"""
    e, d = math.degrees(enc_rad), math.degrees(drive_rad)
    if not (math.isfinite(e) and math.isfinite(d)):
        return "no comparison: a reading is missing"
    if abs(d) < 0.5:
        return (f"moved too little to compare (encoder {e:+.2f}°, drive {d:+.2f}°); jog "
                "further")
    ratio = e / d
    if ratio < 0:
        return (f"DISAGREE IN SIGN: encoder {e:+.2f}°, drive {d:+.2f}°: the encoder's direction "
                "is wrong; run rig calibrate encoder")
    if abs(ratio - 1.0) > tolerance:
        return (f"DISAGREE IN SCALE: encoder {e:+.2f}°, drive {d:+.2f}° (ratio {ratio:.3f}): "
                "check drive.gear_ratio and encoder.bits")
    return f"agree: encoder {e:+.2f}°, drive {d:+.2f}° (ratio {ratio:.3f})"
