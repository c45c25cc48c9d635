"""One run of an experiment with one allocation law, tick by tick: the orchestration.

All phases run in the same fixed-rate loop, so every tick of every phase is logged and checked
(the phases and what each does: :mod:`rig.experiments.phases`). Each tick: read the backend,
check the background threads and the operator's stop request, run the safety checks
(:func:`rig.experiments.safety.check`), run the phase's handler, watch the rotor against its
command (:class:`rig.experiments.rotor.RotorWatch`), write the command, fill and push the
telemetry row (:func:`rig.experiments.row.fill_row`).

Any fault — a stale or failed sample, a device fault, a limit, an overrun storm, a thread's
exception, the operator's Ctrl-C or SIGTERM — switches to ``SAFE_STOP``: gimbal torque zero on
the same tick, the drive idled on the next (through the same command path,
``Command.drive_enabled``), the rotor braked (or left to coast when the ESC link is gone) until it
has spun down, then ``DONE``. The reason and the tick are recorded. The first fault is latched:
the safe stop runs to its end (or its own time limit, ``sequence.safe_stop_timeout_s``)
whatever else fails meanwhile, and what does is noted once. Nothing here does file I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from rig.config import ExperimentProfile, RigProfile
from rig.experiments.estimator import RigEstimator
from rig.experiments.guard import Guard
from rig.experiments.law_adapter import LawAdapter
from rig.experiments.phases import PhaseHandler, RunContext, SafeStop, make_handlers
from rig.experiments.rotor import RotorWatch
from rig.experiments.row import COMPUTE, FloatArray, fill_row
from rig.experiments.safety import OverrunWindow, SafetyLimits, check
from rig.experiments.states import Fail, Fault, FaultDetectedError, Phase
from rig.hal.base import Backend, Command, Measurements
from rig.loop import LoopStats
from rig.telemetry.schema import COLUMNS

__all__ = ["Fail", "Fault", "FaultDetectedError", "Phase", "Session"]

# The phases a tick compares with, looked up once (an enum member's lookup costs about 0.1 µs
# here, a few times a tick).
_ARM, _SAFE_STOP, _DONE = Phase.ARM, Phase.SAFE_STOP, Phase.DONE


class Session:
    """The tick function of one run (:meth:`tick`) and what it leaves behind.

    Args:
        rig: The rig profile.
        exp: The experiment profile.
        law: The allocation law to run in the PROFILE phase.
        backend: The opened, configured and armed backend.
        push_row: Appends one telemetry row (the ring's ``push``).
        checks: Called every tick; raises :class:`Fail` on a background thread's failure.
        stats: The loop's lateness statistics (for the overrun check).
        clock_now: The run's clock.
        duration_s: Profile duration (the experiment's unless overridden).
        handlers: Handlers that replace the experiment's for some phases (a procedure's own
            steps, :mod:`rig.bringup.procedure`); the others, ARM and SAFE_STOP among them,
            stay :func:`~rig.experiments.phases.make_handlers`'.
    """

    def __init__(self, rig: RigProfile, exp: ExperimentProfile, law: LawAdapter,
                 backend: Backend, push_row: Callable[[FloatArray], bool],
                 checks: Callable[[], None], stats: LoopStats, clock_now: Callable[[], float],
                 duration_s: float,
                 handlers: Mapping[Phase, PhaseHandler] | None = None) -> None:
        self.backend = backend
        self._push = push_row
        self._checks = checks
        self._stats = stats
        self._now = clock_now
        self.limits = SafetyLimits.from_profile(rig, pendulum=exp.balance is not None)
        dt = 1.0 / rig.loop.rate_hz
        self.ctx = RunContext(
            rig=rig, exp=exp, law=law,
            est=RigEstimator(rig.cmg.J_Ws, rig.cmg.J_Ts, rig.cmg.J_Tt, rig.cmg.J_Tg, dt),
            guard=Guard(rig.limits), meas=Measurements(),
            cmd=Command(gimbal_mode=rig.drive.control_mode), dt=dt, duration_s=duration_s,
            pendulum=exp.balance is not None)
        if getattr(rig.backend, "steady_start", False):
            # The mock's rotor starts at Ω (rig sweep --steady-start): SPINUP's ramp begins
            # there, so STEADY follows at once and waits only for its band.
            self.ctx.omega_ref = rig.cmg.Omega_rad_s
        self._handlers = make_handlers()
        if handlers is not None:
            self._handlers.update(handlers)
        self.row: FloatArray = np.full(len(COLUMNS), math.nan)
        self.fault: Fault | None = None
        #: Set by the runner (operator's Ctrl-C / SIGTERM); checked every tick after arming.
        self.stop_request: str | None = None
        self._prev_gamma = math.nan
        self._prev_theta = math.nan
        self._rotor = RotorWatch(rig.esc)
        self._overruns = OverrunWindow(self.limits.window_ticks, dt)
        self._late_failure_noted = False
        self._brake_noted = False

    # ------------------------------------------------------------------ what the run reports

    @property
    def phase(self) -> Phase:
        """The current phase."""
        return self.ctx.phase

    @property
    def progress(self) -> list[tuple[Phase, float]]:
        """Every phase change, ``(phase, t)``."""
        return self.ctx.progress

    @property
    def notes(self) -> list[tuple[float, str]]:
        """What the run said besides its phases, ``(t, text)``."""
        return self.ctx.notes

    @property
    def profile_ticks(self) -> int:
        """Ticks of the PROFILE phase."""
        return self.ctx.profile_ticks

    @property
    def limit_ticks(self) -> int:
        """PROFILE ticks in which a hard limit bound the law."""
        return self.ctx.limit_ticks

    @property
    def guard_clips(self) -> int:
        """Setpoints the last guard clipped to u_max / p_max (or replaced: not finite)."""
        return self.ctx.guard.guard_clips

    @property
    def rate_clips(self) -> int:
        """Velocity setpoints clipped to the gimbal's rate limit."""
        return self.ctx.guard.rate_clips

    # ------------------------------------------------------------------ one tick

    def tick(self, k: int, t_deadline: float, t_start: float) -> bool:
        """One loop tick: read, check, decide, write, log. Returns False when done."""
        ctx = self.ctx
        backend = self.backend
        # One time base for everything: the run clock (0 when the run began), as in the CAN and
        # serial logs and the mock's fault times.
        t = t_deadline
        if not ctx.progress:
            ctx.enter(Phase.ARM, t)  # the arming timeout counts from the first tick
        m = ctx.meas
        phase = ctx.phase  # the phase whose logic runs this tick is the one logged
        ctx.law_ran = False
        ctx.estimate = None
        cmd = ctx.cmd
        try:
            backend.read(m)
            if phase != _SAFE_STOP:
                self._checks()
                self._check(m, phase, k, t_start - t_deadline)
                self._handlers[phase].step(ctx, t)
                reason = self._rotor.step(t, cmd.rotor_mode, m.Omega, cmd.rotor_speed_rad_s)
                if reason is not None:
                    raise Fail(reason)
            else:
                self._safe_stop_tick(t)
            backend.write(cmd)
            backend.service()
        except FaultDetectedError as err:
            if ctx.phase != _SAFE_STOP:
                self._fault(str(err), k, t)
                # The safe command goes out in the same tick the fault was seen.
                backend.write(ctx.cmd)
                backend.service()
        row = self.row
        fill_row(row, t=t, tick=k, phase=phase, t_profile0=ctx.t_profile0, m=m, cmd=ctx.cmd,
                 omega_ref=ctx.omega_ref, late_s=t_start - t_deadline,
                 law=ctx.law if ctx.law_ran else None, est=ctx.estimate)
        row[COMPUTE] = self._now() - t_start
        self._push(row)
        return ctx.phase != _DONE

    def _safe_stop_tick(self, t: float) -> None:
        """One tick of the safe stop: it runs to its end whatever else keeps failing.

        The fault that started it is latched; a later failure (the disk, a thread) is said once
        and changes nothing, and so is a brake that has no effect.
        """
        ctx = self.ctx
        try:
            self._checks()
        except FaultDetectedError as err:
            if not self._late_failure_noted:
                self._late_failure_noted = True
                ctx.note(t, f"during the safe stop: {err} (the stop goes on)")
        self._handlers[Phase.SAFE_STOP].step(ctx, t)
        m, cmd = ctx.meas, ctx.cmd
        reason = self._rotor.step(t, cmd.rotor_mode, m.Omega, cmd.rotor_speed_rad_s)
        if reason is not None and not self._brake_noted:
            self._brake_noted = True
            ctx.note(t, f"{reason}; the rotor may be left coasting")

    def _check(self, m: Measurements, phase: Phase, k: int, late_s: float) -> None:
        window = self._overruns.update(k, self._stats.overruns, late_s)
        reason = check(m, self.limits, phase, prev_gamma=self._prev_gamma, late_s=late_s,
                       window_overruns=window, prev_theta=self._prev_theta)
        if reason is None and m.encoder_ok:
            self._prev_gamma = m.gamma
        if reason is None and m.theta_ok:
            self._prev_theta = m.theta
        if reason is None and phase != _ARM and self.stop_request is not None:
            reason = self.stop_request
        if reason is not None:
            raise Fail(reason)

    def _fault(self, reason: str, k: int, t: float) -> None:
        self.fault = Fault(reason=reason, tick=k, t=t)
        self.ctx.enter(Phase.SAFE_STOP, t)
        handler = self._handlers[Phase.SAFE_STOP]
        if isinstance(handler, SafeStop):
            handler.begin(self.ctx)
