"""``rig spin``: the rotor up to Ω with the profile's ramp, held for a time, and down.

The gimbal is held where it was (on the drive's angle) the whole time. The rotor's command
ramps at ``esc.spin_up_rate_rad_s2`` to Ω (``SPINUP``), is held for ``--hold`` seconds
(``STEADY``), then the rotor is spun down as at the end of a run (``esc.spin_down``: brake or
ramp; ``SPINDOWN``) and the run ends. Once a second the console shows Ω and its command, the
ESC's motor current, the bus voltage and the temperatures (the drive's and the ESC's; the ESC's
poll asks for its temperatures during a spin). The session's rotor watch, overspeed check and
safe stop apply as in a run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from drivers.vesc_uart import ValuesField
from rig.bringup.procedure import GimbalSteps, HoldDrive, Procedure, Settle, hold_on_drive
from rig.config import RigProfile
from rig.errors import ConfigError
from rig.experiments.phases import PhaseHandler, RunContext
from rig.experiments.states import Fail, Phase
from rig.hal import Backend
from rig.hal.rig_backend import DriverBackend

#: Longest ``--hold``, s.
HOLD_MAX_S = 600.0


@dataclass(frozen=True)
class SpinPlan:
    """What a spin does.

    Attributes:
        omega_rad_s: The rotor speed to hold, rad/s.
        hold_s: How long it is held, s.
    """

    omega_rad_s: float
    hold_s: float

    @classmethod
    def from_options(cls, rig: RigProfile, *, omega: float | None, hold_s: float) -> SpinPlan:
        """Check the options against the profile (Ω below its overspeed limit).

        Raises:
            ConfigError: One line naming the option, its value and the allowed range.
        """
        top = rig.limits.rotor_speed_max_rad_s
        w = rig.cmg.Omega_rad_s if omega is None else omega
        if not (math.isfinite(w) and 0 < w < top):
            raise ConfigError(f"command line: --omega = {w:g}: allowed: 0 < omega < {top:g} "
                              "rad/s (the rig profile's limits.rotor_speed_max_rad_s)")
        if not (math.isfinite(hold_s) and 0 <= hold_s <= HOLD_MAX_S):
            raise ConfigError(f"command line: --hold = {hold_s:g}: allowed: 0 to {HOLD_MAX_S:g} s")
        return cls(w, hold_s)


class _Spin(PhaseHandler):
    """``SPINUP`` (the ramp) and ``STEADY`` (the hold) of a spin, the gimbal held on the drive."""

    def __init__(self, proc: Spin) -> None:
        self.proc = proc
        self._target = math.nan
        self._hold_t0: float | None = None

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        m, rig, plan = ctx.meas, ctx.rig, self.proc.plan
        if math.isnan(self._target):
            self._target = m.gamma_drive
        hold_on_drive(ctx, self._target, 0.0)
        w = plan.omega_rad_s
        ctx.omega_ref = min(w, ctx.omega_ref + rig.esc.spin_up_rate_rad_s2 * ctx.dt)
        ctx.cmd.rotor_mode = "speed"
        ctx.cmd.rotor_speed_rad_s = ctx.omega_ref
        self.proc.record(ctx, t)
        if ctx.phase == Phase.SPINUP:
            if ctx.omega_ref >= w:
                ctx.enter(Phase.STEADY, t)
            return
        if self._hold_t0 is None:
            if abs(m.Omega - w) <= rig.esc.steady_tolerance * w:
                self._hold_t0 = t  # the hold counts from when Ω reached its band
            elif t - ctx.phase_t0 > rig.sequence.steady_timeout_s:
                raise Fail(f"ESC: rotor not at {w:g} rad/s {rig.sequence.steady_timeout_s:g} s "
                           f"after the ramp (at {m.Omega:.1f} rad/s)")
            return
        if t - self._hold_t0 >= self.proc.plan.hold_s:
            self.proc.reached_rad_s = m.Omega
            ctx.enter(Phase.SPINDOWN, t)


class Spin(Procedure):
    """The procedure of ``rig spin`` (see the module docstring).

    Attributes:
        plan: What to do.
        reached_rad_s: Ω at the end of the hold (NaN: not reached).
    """

    name = "spin"
    phase_text = {Phase.MOVE: "holding the gimbal",  # noqa: RUF012
                  Phase.STEADY: "holding the rotor speed"}

    def __init__(self, plan: SpinPlan) -> None:
        super().__init__()
        self.plan = plan
        self.reached_rad_s = math.nan

    def handlers(self) -> dict[Phase, PhaseHandler]:
        """See :class:`Procedure`."""
        spin = _Spin(self)
        return {Phase.MOVE: GimbalSteps([Settle(0.2)], self, then=Phase.SPINUP),
                Phase.SPINUP: spin, Phase.STEADY: spin, Phase.SPINDOWN: HoldDrive(self)}

    def duration_s(self, rig: RigProfile) -> float:
        """See :class:`Procedure`."""
        ramp = self.plan.omega_rad_s / rig.esc.spin_up_rate_rad_s2
        return 2 * ramp + self.plan.hold_s + 5.0

    def lengths(self, rig: RigProfile) -> dict[Phase, float]:
        """See :class:`Procedure`."""
        ramp = self.plan.omega_rad_s / rig.esc.spin_up_rate_rad_s2
        return {Phase.ARM: 0.1, Phase.MOVE: 0.2, Phase.SPINUP: ramp,
                Phase.STEADY: self.plan.hold_s + rig.esc.steady_time_s, Phase.SPINDOWN: ramp,
                Phase.SAFE_STOP: ramp}

    def describe(self) -> dict[str, Any]:
        """See :class:`Procedure`."""
        return {"name": self.name, "omega_rad_s": self.plan.omega_rad_s,
                "hold_s": self.plan.hold_s}

    def prepare(self, backend: Backend) -> None:
        """Ask the ESC for its temperatures too (4 bytes more per poll)."""
        if isinstance(backend, DriverBackend):
            backend.esc_poll_mask |= int(ValuesField.TEMP_FET | ValuesField.TEMP_MOTOR)

    def reading(self, ctx: RunContext) -> tuple[float, ...] | None:
        """``(Ω, Ω command, ESC current, bus V, drive FET, drive motor, ESC FET, ESC motor °C)``."""
        m = ctx.meas
        ref = ctx.omega_ref if ctx.cmd.rotor_mode == "speed" else math.nan
        return (m.Omega, ref, m.esc_current_a, m.bus_v, m.drive_fet_c,
                m.drive_motor_c, m.esc_fet_c, m.esc_motor_c)

    def format_reading(self, values: tuple[float, ...]) -> str:
        """See :class:`Procedure`."""
        w, ref, amps, volts, dfet, dmot, efet, emot = values

        def c(x: float) -> str:
            return f"{x:5.1f}" if math.isfinite(x) else "  n/a"

        command = f"command {ref:6.1f}" if math.isfinite(ref) else "braked/released"
        return (f"Ω {w:7.1f} rad/s ({command})   ESC current {amps:+6.2f} A   bus "
                f"{volts:5.1f} V   temperatures °C: drive FET {c(dfet)} motor {c(dmot)}, ESC "
                f"FET {c(efet)} motor {c(emot)}")
