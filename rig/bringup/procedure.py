"""Procedures: short runs that are not experiments (jog, spin, calibrate, identify).

A procedure is a run like any other — the same loop, the same session
(:class:`~rig.experiments.session.Session`), the same safety checks every tick, the same safe
stop on any fault, and a normal run folder (telemetry, traffic logs, manifest) — whose phases
after ``ARM`` are the procedure's own handlers instead of the experiment's. It keeps the phase
codes of a run (so the telemetry, the console and ``rig logs`` read it as usual):

- ``ARM``: the experiment's own (zero setpoint until the drive is armed and every sample fresh);
- ``MOVE``: the gimbal moves with the rotor at rest (a jog, the steps of a calibration, an
  excitation);
- ``SPINUP`` / ``STEADY``: the rotor ramps up and is held, the gimbal held;
- ``SPINDOWN``: the rotor down, the gimbal held, then ``DONE`` (the procedure's normal end);
- ``SAFE_STOP``: the experiment's own, on any fault.

A procedure subclasses :class:`Procedure` and says which handlers replace the experiment's
(:meth:`Procedure.handlers`); :func:`run_procedure` runs it through
:func:`rig.experiments.runner.run_one`. The helpers here hold the gimbal on the *drive's*
angle (``Measurements.gamma_drive``, the motor encoder through the gear), never on the absolute
encoder's γ: bring-up and calibration run before the encoder is known to be right, and a hold
on an encoder of the wrong sign would push the gimbal away.

Readings for the console (γ every second, Ω …) are appended by the handlers as numbers, once a
second of run time (:meth:`Procedure.record`); the console thread formats and prints them
(:meth:`Procedure.format_reading`). Nothing here does I/O on the loop's thread.

Example (a procedure that moves the gimbal by +0.1 rad and ends)::

    class Nudge(Procedure):
        name = "nudge"

        def handlers(self):
            return {Phase.MOVE: GimbalSteps([MoveBy(0.1, rate_rad_s=0.2), Settle(0.3)], self)}

    result = run_procedure(Nudge(), rig_profile, rig_path, out=Path("logs"), echo=print)
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from rig.config import ExperimentProfile, RigProfile
from rig.experiments.guard import hold_setpoints
from rig.experiments.phases import PhaseHandler, RunContext
from rig.experiments.states import Fail, Phase
from rig.hal import Backend
from rig.terminal import Echo, Terminal

__all__ = ["GimbalSteps", "HoldDrive", "MoveAt", "MoveBy", "Procedure", "ProcedureResult",
           "Settle", "Step", "hold_on_drive", "procedure_rig", "run_procedure"]


class Procedure(ABC):
    """A short run with steps of its own (see the module docstring).

    Attributes:
        name: Names the run folder (``<stamp>_<name>_procedure``) and the manifest's
            ``experiment``.
        gimbal_mode: The drive's control mode for this run (``velocity`` for a jog: the drive's
            own velocity loop), or None: the rig profile's.
        phase_text: The console's line when a phase begins, where it differs from a run's.
        readings: ``(t, values)`` recorded by the handlers (once a second), printed by the
            console thread through :meth:`format_reading`.
    """

    name: str = "procedure"
    gimbal_mode: Literal["torque", "velocity"] | None = "velocity"
    #: What the console says when a phase begins, where it differs from a run's.
    phase_text: dict[Phase, str] = {}  # noqa: RUF012 - read only

    def __init__(self) -> None:
        self.readings: list[tuple[float, tuple[float, ...]]] = []
        self._next_reading = 0.0

    @abstractmethod
    def handlers(self) -> dict[Phase, PhaseHandler]:
        """Fresh handlers for the phases this procedure replaces (called once per run)."""

    def duration_s(self, rig: RigProfile) -> float:
        """How long the procedure is expected to take on the run clock, s (sizes the ring)."""
        return 60.0

    def lengths(self, rig: RigProfile) -> dict[Phase, float]:
        """Expected length of each phase, s (for the progress bar)."""
        return {Phase.ARM: 0.1, Phase.MOVE: self.duration_s(rig)}

    def describe(self) -> dict[str, Any]:
        """What the manifest records under ``procedure`` (the options it ran with)."""
        return {"name": self.name}

    def format_reading(self, values: tuple[float, ...]) -> str:
        """One console line of a reading (called on the console thread)."""
        return " ".join(f"{v:.4g}" for v in values)

    def reading(self, ctx: RunContext) -> tuple[float, ...] | None:
        """The values of a reading now (None: this procedure prints none)."""
        return None

    def record(self, ctx: RunContext, t: float, every_s: float = 1.0) -> None:
        """Record a reading if ``every_s`` of run time passed since the last one."""
        if t + 1e-9 < self._next_reading:
            return
        values = self.reading(ctx)
        if values is not None:
            self.readings.append((t, values))
        self._next_reading = t + every_s

    def prepare(self, backend: Backend) -> None:
        """Called once the backend is made, before it is opened (e.g. a wider ESC poll)."""
        return None

    def finish(self, ctx: RunContext) -> None:
        """Called after the loop, on the runner's thread, with the run's context."""
        return None


# ---------------------------------------------------------------------------------- the gimbal


def hold_on_drive(ctx: RunContext, target_rad: float, rate_rad_s: float) -> None:
    """Hold the gimbal at a drive angle (and rate), with the session's PD hold, through the guard.

    The angle is the drive's (``Measurements.gamma_drive``), whatever the absolute encoder says.
    """
    m = ctx.meas
    g = m.gamma_drive
    if not math.isfinite(g):
        ctx.set_gimbal(0.0, 0.0)
        return
    ctx.set_gimbal(*hold_setpoints(ctx.guard, g, m.gamma_dot, target_rad, rate_rad_s,
                                   ctx.rig.cmg.J_Tg, ctx.rig.sequence.hold_bandwidth_hz))


class Step:
    """One step of :class:`GimbalSteps` (subclasses: :class:`MoveBy`, :class:`MoveAt`, ...)."""

    def begin(self, ctx: RunContext, t: float, target_rad: float) -> float:
        """Start at ``t`` from the drive angle ``target_rad``; return the new hold target."""
        return target_rad

    @abstractmethod
    def step(self, ctx: RunContext, t: float) -> tuple[float, float, bool]:
        """``(drive target, rate feed-forward, done)`` of this tick."""


class MoveBy(Step):
    """Move the gimbal by ``delta_rad`` (drive angle) on a cosine profile, peak rate ``rate``.

    Args:
        delta_rad: How far, rad (a callable: computed when the step begins, from the context).
        rate_rad_s: Peak rate, rad/s.
    """

    def __init__(self, delta_rad: float | Any, rate_rad_s: float) -> None:
        self.delta = delta_rad
        self.rate = abs(rate_rad_s)
        self._from = self._d = self._T = self._t0 = 0.0

    def begin(self, ctx: RunContext, t: float, target_rad: float) -> float:
        """See :class:`Step`."""
        d = self.delta(ctx) if callable(self.delta) else float(self.delta)
        self._from, self._d, self._t0 = target_rad, d, t
        # A cosine profile of peak rate (π/2)·d/T: T = (π/2)·|d|/rate.
        self._T = max(0.5 * math.pi * abs(d) / self.rate, 0.2)
        return target_rad

    def step(self, ctx: RunContext, t: float) -> tuple[float, float, bool]:
        """See :class:`Step`."""
        tau = min((t - self._t0) / self._T, 1.0)
        g = self._from + self._d * 0.5 * (1.0 - math.cos(math.pi * tau))
        r = self._d * 0.5 * math.pi / self._T * math.sin(math.pi * tau) if tau < 1 else 0.0
        return g, r, tau >= 1.0


class MoveAt(Step):
    """Move the gimbal at a constant rate for a time (with a 0.2 s ramp at either end)."""

    RAMP_S = 0.2

    def __init__(self, rate_rad_s: float, duration_s: float) -> None:
        self.rate = rate_rad_s
        self.duration = duration_s
        self._from = self._t0 = 0.0

    def begin(self, ctx: RunContext, t: float, target_rad: float) -> float:
        """See :class:`Step`."""
        self._from, self._t0 = target_rad, t
        return target_rad

    def step(self, ctx: RunContext, t: float) -> tuple[float, float, bool]:
        """See :class:`Step`."""
        a, T, w = self.RAMP_S, self.duration, self.rate
        s = min(max(t - self._t0, 0.0), T + 2 * a)
        # Trapezoidal rate: up over a, held for T, down over a; its integral is the angle.
        if s < a:
            r, x = w * s / a, 0.5 * w * s * s / a
        elif s < a + T:
            r, x = w, 0.5 * w * a + w * (s - a)
        else:
            q = s - a - T
            r, x = w * (1 - q / a), 0.5 * w * a + w * T + w * (q - 0.5 * q * q / a)
        return self._from + x, r, s >= T + 2 * a


@dataclass
class Average:
    """Means of the encoder's γ and the drive's angle over a settle window.

    Attributes:
        gamma: Mean encoder γ, rad.
        gamma_drive: Mean drive angle, rad.
        gamma_true: Mean plant γ (the mock only; NaN on hardware).
        n: Samples.
        spread_rad: Largest minus smallest encoder γ in the window.
    """

    gamma: float = math.nan
    gamma_drive: float = math.nan
    gamma_true: float = math.nan
    n: int = 0
    spread_rad: float = math.nan


class Settle(Step):
    """Hold still for ``duration_s``; the last ``average_s`` of it averaged into ``into``."""

    def __init__(self, duration_s: float, into: Average | None = None,
                 average_s: float = 0.2) -> None:
        self.duration = duration_s
        self.into = into
        self.average_s = min(average_s, duration_s)
        self._t0 = 0.0
        self._target = 0.0
        self._sums = [0.0, 0.0, 0.0]
        self._lo, self._hi = math.inf, -math.inf

    def begin(self, ctx: RunContext, t: float, target_rad: float) -> float:
        """See :class:`Step`."""
        self._t0, self._target = t, target_rad
        self._sums = [0.0, 0.0, 0.0]
        self._lo, self._hi = math.inf, -math.inf
        if self.into is not None:
            self.into.n = 0
        return target_rad

    def step(self, ctx: RunContext, t: float) -> tuple[float, float, bool]:
        """See :class:`Step`."""
        a = self.into
        if a is not None and t - self._t0 >= self.duration - self.average_s and (
                ctx.meas.encoder_ok):
            m = ctx.meas
            self._sums[0] += m.gamma
            self._sums[1] += m.gamma_drive
            self._sums[2] += m.gamma_true
            self._lo, self._hi = min(self._lo, m.gamma), max(self._hi, m.gamma)
            a.n += 1
            a.gamma, a.gamma_drive, a.gamma_true = (s / a.n for s in self._sums)
            a.spread_rad = self._hi - self._lo
        return self._target, 0.0, t - self._t0 >= self.duration


class GimbalSteps(PhaseHandler):
    """The ``MOVE`` phase of a procedure: its steps in order, the gimbal held on the drive angle.

    The rotor coasts (at rest). When the last step is done the hold target is kept in
    ``ctx.hold`` (the encoder's γ then) and the phase goes to ``then`` (``SPINDOWN`` by default:
    the normal end, with the rotor already at rest). A step that takes longer than
    ``timeout_s`` stops the run.

    Args:
        steps: The steps.
        proc: The procedure (its readings are recorded every second).
        then: The phase after the last step.
        timeout_s: Longest time of one step, s.
    """

    def __init__(self, steps: Sequence[Step], proc: Procedure, then: Phase = Phase.SPINDOWN,
                 timeout_s: float = 600.0) -> None:
        self.steps = list(steps)
        self.proc = proc
        self.then = then
        self.timeout_s = timeout_s
        self._i = -1
        self._target = math.nan
        self._t_step = 0.0

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        m = ctx.meas
        if self._i < 0:
            self._target = m.gamma_drive
            self._i = 0
            if self.steps:
                self._target = self.steps[0].begin(ctx, t, self._target)
            self._t_step = t
        ctx.cmd.rotor_mode = "coast"
        self.proc.record(ctx, t)
        if self._i >= len(self.steps):
            self._end(ctx, t)
            return
        target, rate, done = self.steps[self._i].step(ctx, t)
        hold_on_drive(ctx, target, rate)
        if done:
            self._target = target
            self._i += 1
            if self._i < len(self.steps):
                self._target = self.steps[self._i].begin(ctx, t, target)
                self._t_step = t
            else:
                self._end(ctx, t)
        elif t - self._t_step > self.timeout_s:
            raise Fail(f"procedure {self.proc.name}: step {self._i + 1} not done within "
                       f"{self.timeout_s:g} s")

    def _end(self, ctx: RunContext, t: float) -> None:
        ctx.hold = ctx.meas.gamma
        ctx.enter(self.then, t)


class HoldDrive(PhaseHandler):
    """``SPINDOWN`` of a procedure: the rotor down (brake or ramp), the gimbal held on the drive.

    Then the gimbal torque zero and ``DONE``; ``sequence.spin_down_timeout_s`` as in a run.
    """

    def __init__(self, proc: Procedure) -> None:
        self.proc = proc
        self._target = math.nan

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        m = ctx.meas
        if math.isnan(self._target):
            self._target = m.gamma_drive
        hold_on_drive(ctx, self._target, 0.0)
        ctx.spin_down_rotor()
        self.proc.record(ctx, t)
        limit = ctx.rig.sequence.spin_down_timeout_s
        if not math.isfinite(m.Omega) or m.Omega < ctx.rotor_stopped_rad_s():
            ctx.cmd.rotor_mode = "coast"
            ctx.set_gimbal(0.0, 0.0)
            ctx.enter(Phase.DONE, t)
        elif t - ctx.phase_t0 > limit:
            raise Fail(f"rotor still at {m.Omega:.0f} rad/s {limit:g} s into spin-down")


# ---------------------------------------------------------------------------------- running


@dataclass
class ProcedureResult:
    """What a procedure's run left.

    Attributes:
        run_dir: Its run folder.
        outcome: ``completed`` or ``aborted``.
        reason: Why it aborted (None when completed).
        procedure: The procedure (its readings and results).
    """

    run_dir: Path
    outcome: Literal["completed", "aborted"]
    reason: str | None
    procedure: Procedure
    details: dict[str, Any] = field(default_factory=dict)


def procedure_rig(rig: RigProfile, proc: Procedure) -> RigProfile:
    """The rig profile as the procedure runs it: the drive in the procedure's control mode."""
    mode = proc.gimbal_mode
    if mode is None or mode == rig.drive.control_mode:
        return rig
    return rig.model_copy(update={"drive": rig.drive.model_copy(update={"control_mode": mode})})


def _lockstep(rig: RigProfile) -> bool:
    """The default clock of a procedure: lockstep on the mock, real time on hardware.

    Real time too for a mock whose devices run in a process of their own (real time only).
    """
    return rig.backend_kind == "mock" and getattr(rig.backend, "devices", "") != "process"


def run_procedure(proc: Procedure, rig: RigProfile, rig_path: Path, *, out: Path,
                  echo: Echo | Terminal, lockstep: bool | None = None) -> ProcedureResult:
    """Run ``proc`` on the rig: check (hardware), one run folder, the loop, the usual end.

    Args:
        proc: The procedure.
        rig: The rig profile (on the backend it names).
        rig_path: Where the profile came from (for the manifest and messages).
        out: Parent folder of the run folder.
        echo: The console.
        lockstep: Virtual time (default: on the mock; hardware is always real time).

    Raises:
        HardwareError: On hardware, the rig did not answer (nothing made).
    """
    from rig.experiments.runner import (
        RunRequest,
        _signals,
        _StopFlag,
        as_terminal,
        require_rig_answers,
        run_one,
    )

    require_rig_answers(rig, rig_path)
    kind = rig.backend_kind
    prof = procedure_rig(rig, proc)
    duration = min(600.0, max(1.0, proc.duration_s(prof)))
    exp = ExperimentProfile(name=proc.name, description=f"procedure {proc.name}",
                            start_angle_rad=0.0, duration_s=duration, controllers=["sw"])
    seed = int(getattr(prof.backend, "seed", 0))
    req = RunRequest(experiment=exp, experiment_path=Path(f"<procedure {proc.name}>"), rig=prof,
                     rig_path=Path(rig_path), controllers=["sw"], backend=kind,
                     lockstep=_lockstep(prof) if lockstep is None else lockstep and kind == "mock",
                     duration_s=duration, seed=seed, out=out)
    term = as_terminal(echo)
    stop = _StopFlag()
    with _signals(stop):
        r = run_one(req, "sw", term, stop, procedure=proc)
    return ProcedureResult(r.run_dir, r.outcome, r.reason, proc)
