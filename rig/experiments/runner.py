"""``rig run experiment``: one run per allocation law, in order, each in its own run folder.

One run: preflight → configure → arm → (the loop: ARM, MOVE, SPINUP, STEADY, PROFILE, ARREST,
SPINDOWN; see :mod:`rig.experiments.session`) → disarm → close → write the logs → summary.
Every failure ends in the session's safe stop, or, if the loop itself failed, in the backend's
emergency stop; the manifest then says ``aborted`` with the reason and the tick. A manifest
marked ``running`` is written before the loop starts, so even a SIGKILL leaves a run folder
that says what it was.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import math
import signal
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Literal

from rig.clock import Clock, LockstepClock, RealtimeClock
from rig.config import ExperimentProfile, RigProfile
from rig.errors import HardwareError, RigError
from rig.experiments.console import (
    RequestBars,
    RunProgress,
    phase_lengths_s,
    summary_rows,
    time_left_s,
)
from rig.experiments.law_adapter import LawAdapter
from rig.experiments.metrics import pendulum_metrics, run_metrics
from rig.experiments.request import CheckOptions, RunOptions, RunRequest, bind_warning
from rig.experiments.rotor import coast_time_s, describe_duration
from rig.experiments.session import Fail, Phase, Session
from rig.experiments.states import phase_names
from rig.experiments.steal import StealWatch
from rig.hal import make_backend
from rig.hal.base import CheckResult
from rig.loop import FixedRateLoop, realtime_section
from rig.telemetry.errors import TelemetryWriterError
from rig.telemetry.process_writer import WRITER_NICE, ProcessTelemetryWriter
from rig.telemetry.process_writer import prestart as prestart_writer
from rig.telemetry.ring import TelemetryRing
from rig.telemetry.run_folder import (
    git_revision,
    make_run_dir,
    package_versions,
    utc_stamp,
    write_final_manifest,
    write_start_manifest,
)
from rig.telemetry.schema import NAMES
from rig.telemetry.traffic import TrafficLog
from rig.telemetry.writer import TelemetryWriter, WriterStats
from rig.terminal import Echo, Terminal

if TYPE_CHECKING:
    from rig.bringup.procedure import Procedure

__all__ = ["CheckOptions", "RunOptions", "RunRequest", "RunResult", "run_check", "run_one",
           "run_request"]



def as_terminal(echo: Echo | Terminal) -> Terminal:
    """``echo`` itself, or plain lines through it (tests pass ``list.append``)."""
    return echo if isinstance(echo, Terminal) else Terminal(echo)


@dataclass
class RunResult:
    """What one run produced."""

    controller: str
    run_dir: Path
    outcome: Literal["completed", "aborted"]
    reason: str | None
    metrics: dict[str, Any]
    #: False when the run ended before its loop began (the rig did not answer or arm).
    reached_loop: bool = True


# ---------------------------------------------------------------------------------- signals


#: The signals that stop a run safely: Ctrl-C, SIGTERM, and SIGHUP (the terminal closed: an SSH
#: session that dropped; by default it would end the process with no safe stop and no log).
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP")
                     if hasattr(signal, n))


class _StopFlag:
    """Operator stop requests (:data:`STOP_SIGNALS`) as a flag the loop reads every tick.

    The handler only records the request; the safe stop runs in the loop, and a second Ctrl-C
    during it changes nothing (it cannot skip the stop). On SIGHUP the terminal is gone: output
    that went to it goes to ``/dev/null`` from then on (:func:`rig.terminal.detach_from_terminal`),
    so that the stop and the logs are not cut short by a write that fails.
    """

    def __init__(self) -> None:
        from rig.terminal import terminal_fds

        self.reason: str | None = None
        self.count = 0
        self._ttys = terminal_fds()  # asked now: after a hang-up isatty says no

    def handler(self, signum: int, frame: FrameType | None) -> None:
        self.count += 1
        hangup = signum == getattr(signal, "SIGHUP", None)
        if hangup:
            from rig.terminal import detach_from_terminal

            detach_from_terminal(self._ttys)
        if self.reason is None:
            self.reason = f"operator: {signal.Signals(signum).name}" + \
                (" (the terminal hung up)" if hangup else "")


@contextlib.contextmanager
def _signals(flag: _StopFlag) -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, flag.handler) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


# ---------------------------------------------------------------------------------- one run


@dataclass
class _Teardown:
    """What the end of a run learns while it tears down (filled by the exit stack's steps)."""

    completed: bool = False
    stats: WriterStats | None = None
    telemetry_error: str | None = None
    errors: list[str] = field(default_factory=list)

    def quietly(self, what: str, fn: Callable[[], object]) -> Callable[[], None]:
        """``fn`` as a teardown step that records its failure instead of raising it.

        A full disk must not turn the end of a run into a traceback: the other steps still run
        and the manifest says what failed.
        """

        def step() -> None:
            try:
                fn()
            except Exception as err:  # noqa: BLE001 - recorded in the manifest's warnings
                self.errors.append(f"{what} failed: {type(err).__name__}: {err}")

        return step


def _writer_kind(req: RunRequest) -> Literal["thread", "process"]:
    """Who writes a run's files: a child process, or a thread for the Arrow stream alone.

    The thread serves a sweep's ``keep = "metrics"`` lockstep runs.
    """
    return "process" if req.keep == "all" or not req.lockstep else "thread"


def run_one(req: RunRequest, controller: str, echo: Echo | Terminal,
            stop: _StopFlag | None = None, live: Any = None,
            bars: RequestBars | None = None, procedure: Procedure | None = None) -> RunResult:
    """Run the experiment once with one law; always leaves a complete run folder.

    ``echo`` takes the console's lines (a :class:`~rig.terminal.Terminal`, or any callable for
    plain lines); ``bars``, the request's progress bars on a terminal. With ``procedure`` (a
    jog, a calibration …: :mod:`rig.bringup.procedure`) the run is that procedure's: its
    handlers replace the experiment's after ARM, the run folder is ``<stamp>_<name>_procedure``
    and the manifest records it under ``procedure``.

    The run's resources are entered into one :class:`contextlib.ExitStack` in the order they
    are made, so they are released in the reverse order whatever fails: the emergency stop
    (when the run did not complete), the drive disarmed, the backend closed, the console thread
    stopped, the telemetry writer closed, the traffic logs closed. The manifest is written
    after all of them.
    """
    exp, rig = req.experiment, req.rig
    # A whole run's files are written by a child process (below); start it now, so that its
    # imports overlap the run's start (a spare from an earlier run is used as it is).
    full = req.keep == "all" or not req.lockstep
    writer_kind = _writer_kind(req)
    # Lockstep: at the loop's priority (nothing has a deadline, and the run's end waits for it).
    writer_nice = 0 if req.lockstep else WRITER_NICE
    if writer_kind == "process":
        prestart_writer(writer_nice)
    law = LawAdapter(controller, rig, exp)  # a law that cannot be built: before any run folder
    label = controller if procedure is None else procedure.name
    run_dir = make_run_dir(req.out, exp.name, controller if procedure is None else "procedure",
                           utc_stamp())
    started = dt.datetime.now(dt.UTC)
    clock: Clock = (LockstepClock() if req.lockstep
                    else RealtimeClock.for_loop(rig.loop.rate_hz, spin_s=rig.loop.spin_s))
    stop = stop or _StopFlag()
    manifest = _manifest(req, controller, law, started)
    if procedure is not None:
        manifest["procedure"] = procedure.describe()
    write_start_manifest(run_dir, manifest)  # ConfigError (full disk ...): nothing started yet
    rate = rig.loop.rate_hz
    # In real time every page of the ring is mapped before the loop starts (rig.memory): a
    # tick's first row in a fresh 2 MiB huge page took the kernel up to 2.8 ms here.
    ring = TelemetryRing(NAMES, int((req.duration_s + 180.0) * rate), resident=not clock.virtual)
    # The writer's child process writes the traffic logs with the telemetry (a thread here
    # formatting ASC lines competed with the loop for the interpreter: late ticks in real time,
    # a fifth of a lockstep run's wall time). ``keep = "metrics"`` (a sweep's lockstep runs): no
    # traffic logs, no rerun recording and no telemetry.parquet (the metrics are read from the
    # Arrow stream), which the sweep would delete, so a writer thread here does the rest.
    traffic = TrafficLog(run_dir, clock, files=writer_kind == "thread") if full else None
    meta = {
        "experiment": exp.name, "controller": controller, "rate_hz": rate,
        "gimbal_axes": [[0.0, 0.0, 1.0]], "spin_axes0": [[1.0, 0.0, 0.0]],
        "command_axis": list(exp.moment.direction), "J_Ws": rig.cmg.J_Ws,
        "phases": phase_names(), "profile_duration_s": req.duration_s,
    }
    if exp.balance is not None:  # the 3-D scene draws the free pendulum, tilted by θ
        meta["pendulum_length"] = 1.6

    # A whole run's files are written by a child process: a writer thread here would compete
    # with the loop for the interpreter (late ticks in real time; in lockstep the rerun
    # conversion and the ASC lines held it for a quarter of the run). A real-time run waits
    # until the child has opened them; a lockstep run starts at once (the child catches up on
    # another core; a failure to open them stops the run at its next tick). ``keep = "metrics"``
    # writes only the Arrow stream, from a thread.
    writer: TelemetryWriter | ProcessTelemetryWriter = (
        ProcessTelemetryWriter(ring, run_dir, meta=meta, live=live, traffic=traffic,
                               nice=writer_nice)
        if writer_kind == "process"
        else TelemetryWriter(ring, run_dir, meta=meta, live=live, recording=full,
                             parquet=full))
    reason: str | None = None
    fault_tick: int | None = None
    session: Session | None = None
    loop = FixedRateLoop(clock, rate)
    grant_notes: list[str] = []
    end = _Teardown()
    progress: RunProgress | None = None
    term = as_terminal(echo)
    lengths = (phase_lengths_s(rig, exp, req.duration_s) if procedure is None
               else procedure.lengths(rig))

    def t_now() -> float:
        # The run clock, read off the control thread. Only once a tick has run: before, the
        # loop's t0 is not set, and reading it here would set it.
        return loop.deadline(loop.k) if loop.stats.n else 0.0

    def finish_progress() -> None:
        if progress is not None:
            progress.finish()
        elif bars is not None:
            bars.finish(0.0)
        # The end of the run in events.jsonl (and rerun's /events), while the writer is open.
        t = t_now()
        for w in _warnings(session, rig) + _rotor_warning(rotor_at_end(session, rig)):
            writer.event(t, f"warning: {w}", "WARNING")
        if end.completed:
            writer.event(t, "completed", "INFO")
        else:
            writer.event(t, f"aborted: {reason}", "WARNING")

    def close_writer() -> None:
        try:
            end.stats = writer.close()
        except TelemetryWriterError as err:  # e.g. its process died: say so, keep the manifest
            end.telemetry_error = str(err)
            end.stats = writer.stats

    def checks() -> None:
        try:
            writer.check()
            if traffic is not None:
                traffic.check()
        except Exception as err:  # disk full, a dead writer thread, a full ring
            cause = err.__cause__ or err
            raise Fail(f"logging failed: {type(cause).__name__}: {cause}") from err
        if stop.reason is not None and session is not None and session.stop_request is None:
            session.stop_request = stop.reason

    with contextlib.ExitStack() as stack:
        if traffic is not None:
            stack.callback(end.quietly("closing the traffic logs", traffic.close))
        stack.callback(end.quietly("closing the telemetry", close_writer))
        stack.callback(end.quietly("stopping the console thread", finish_progress))
        if bars is not None:
            bars.start(controller)
        try:
            # A disk without room for the telemetry files: a reason, not a crash.
            if isinstance(writer, ProcessTelemetryWriter):
                writer.start(wait=not req.lockstep)
            else:
                writer.start()
            backend = make_backend(rig, clock, traffic)
            if procedure is not None:
                procedure.prepare(backend)
            manifest["backend_details"] = dict(backend.info.details)
            term.line(f"run {run_dir}")
            term.line(f"  [{label}] backend: {backend.info.kind}; clock: "
                      f"{manifest['clock']}", "dim")
            term.line(f"  [{label}]   {backend.info.description}", "dim", shorten=True)
            stack.callback(end.quietly("closing the backend", backend.close))
            stack.callback(end.quietly("disarming the drive", backend.disarm))
            stack.callback(end.quietly("the emergency stop", lambda: None if end.completed
                                       else backend.emergency_stop()))
            backend.open()
            # What the backend learnt when it opened (the devices' process: its scheduling).
            opened = backend.info
            manifest["backend_details"] = dict(opened.details)
            for text in opened.warnings:
                term.line(f"  [{label}] note: {text}", "warning")
            _preflight(backend.preflight(), manifest)
            backend.configure()
            backend.arm()
            session = Session(rig, exp, law, backend, ring.push, checks, loop.stats, clock.now,
                              req.duration_s,
                              handlers=None if procedure is None else procedure.handlers())
            if not req.lockstep:
                # A stall on a virtual machine: how much of it the host took (a note).
                watch = StealWatch(session, clock.now, loop.deadline)
                if watch.available:
                    watch.start()
                    stack.callback(end.quietly("stopping the steal watch", watch.stop))
            progress = RunProgress(session, term, label, writer.event, t_now, lengths, bars,
                                   procedure=procedure)
            progress.start()
            with realtime_section(rig.loop.realtime_priority, rig.loop.cpu,
                                  enabled=not req.lockstep) as grant:
                grant_notes = grant.notes
                if isinstance(clock, RealtimeClock):
                    spin = grant.spin_s(rig.loop.spin_s, rig.loop.spin_fallback_s)
                    if spin != clock.spin_s:
                        clock.spin_s = spin
                        grant.notes.append(f"busy-waiting {spin * 1e3:g} ms of each period "
                                           "without real time (loop.spin_fallback_s)")
                for note in grant.warnings:
                    term.line(f"  [{label}] note: {note}", "warning")
                loop.run(session.tick)
            if procedure is not None:
                procedure.finish(session.ctx)
            if session.fault is None:
                end.completed = True
            else:
                reason = session.fault.reason
                fault_tick = session.fault.tick
        except RigError as err:
            reason = str(err)
        except Exception as err:  # a bug or a library failure outside the drivers: still stop
            reason = f"internal error: {type(err).__name__}: {err}"
            if session is not None:
                fault_tick = loop.k
    outcome: Literal["completed", "aborted"] = "completed" if end.completed else "aborted"
    stats = end.stats if end.stats is not None else writer.stats
    metrics = _metrics(run_dir, exp, loop, session, req.duration_s)
    manifest.update(
        outcome=outcome, reason=reason, fault_tick=fault_tick,
        ended_utc=dt.datetime.now(dt.UTC).isoformat(), metrics=metrics,
        realtime=grant_notes, telemetry={
            "writer": writer_kind, "error": end.telemetry_error,
            "rows": stats.rows_written, "ring_overflow_rows": stats.ring_overflow_rows,
            "live": None if stats.live is None else vars(stats.live),
        },
        phases=[{"phase": p.name, "t": t} for p, t in (session.progress if session else [])],
        notes=[{"t": t, "text": text} for t, text in (session.notes if session else [])],
        clock_t0_s=loop.t0 if loop.stats.n else None,
        rotor_at_end=rotor_at_end(session, rig),
        law_step=None if session is None else session.ctx.law.step_timing(),
    )
    manifest["warnings"] = (manifest["warnings"] + _warnings(session, rig)
                            + ([end.telemetry_error] if end.telemetry_error else [])
                            + end.errors + _rotor_warning(manifest["rotor_at_end"]))
    # The full manifest, else (a full disk) a minimal one with the outcome; never raises.
    final = write_final_manifest(run_dir, manifest)
    if (final_note := final.message()) is not None:
        term.line(f"  [{label}] {final_note}", "warning")
    for w in manifest["warnings"]:
        term.line(f"  [{label}] warning: {w}", "warning")
    spinning = ("; ROTOR STILL SPINNING" if manifest["rotor_at_end"]["state"] == "coasting"
                else "")
    if outcome == "completed":
        term.line(f"  [{label}] completed{spinning}; logs in {run_dir}",
                  "error" if spinning else "ok")
    else:
        term.line(f"  [{label}] ABORTED: {reason}{spinning}; logs kept in {run_dir}",
                  "error")
    return RunResult(controller, run_dir, outcome, reason, metrics,
                     reached_loop=loop.stats.n > 0)


def rotor_at_end(session: Session | None, rig: RigProfile) -> dict[str, Any]:
    """The rotor when the run ended: ``stopped``, ``coasting`` or ``unknown``, with its speed.

    From the last measurement: below the rotor's stopped speed it is ``stopped``; above it
    ``coasting`` (nobody brakes it any more; ``coast_time_s`` estimates how long it spins, from
    J_Ws and the rotor's friction in the rig profile), or ``simulated`` on the mock's steady
    start (no spin-down: the simulated rotor is left at speed); with no reading at all
    ``unknown``.
    ``age_s`` is how old that reading was at the end (a lost ESC link leaves it old).
    """
    out: dict[str, Any] = {"state": "unknown", "speed_rad_s": None, "age_s": None,
                           "coast_time_s": None}
    if session is None:
        return out
    m = session.ctx.meas
    if not math.isfinite(m.Omega):
        return out
    out["speed_rad_s"] = m.Omega
    out["age_s"] = m.age_esc_s if math.isfinite(m.age_esc_s) else None
    if m.Omega < session.ctx.rotor_stopped_rad_s():
        out["state"] = "stopped"
    elif getattr(rig.backend, "steady_start", False):
        out["state"] = "simulated"  # the mock's steady start: left at speed on purpose
    else:
        out["state"] = "coasting"
        out["coast_time_s"] = coast_time_s(rig.cmg, m.Omega)
    return out


def _rotor_warning(rotor: dict[str, Any]) -> list[str]:
    if rotor["state"] != "coasting":
        return []
    age = rotor["age_s"]
    seen = f" (last reading {age:.1f} s before the end)" if age is not None and age > 0.5 else ""
    left = rotor["coast_time_s"]
    how_long = (f"it coasts to rest in about {describe_duration(left)}" if left is not None
                else "the rig profile gives no rotor friction to say how long it coasts")
    return [f"the rotor was still spinning at {rotor['speed_rad_s']:.0f} rad/s when the run "
            f"ended{seen}: {how_long} (from J_Ws and the rotor's friction in the rig profile); "
            "keep clear until it has stopped"]


def _manifest(req: RunRequest, controller: str, law: LawAdapter,
              started: dt.datetime) -> dict[str, Any]:
    """The manifest as written before the loop starts (``outcome = running``)."""
    exp, rig = req.experiment, req.rig
    return {
        "experiment": exp.name,
        "controller": controller,
        "start_angle_rad": exp.start_angle_rad,
        "duration_s": req.duration_s,
        "backend": req.backend,
        "clock": "lockstep" if req.lockstep else "realtime",
        "seed": req.seed,
        "faults": list(req.faults),
        "keep": req.keep,
        "outcome": "running",
        "reason": None,
        "fault_tick": None,
        "started_utc": started.isoformat(),
        "ended_utc": None,
        "git_revision": git_revision(),
        "packages": package_versions(),
        "profiles": {
            "rig": {"path": str(req.rig_path), "values": rig.model_dump(mode="json")},
            "experiment": {"path": str(req.experiment_path),
                           "values": exp.model_dump(mode="json")},
        },
        "control_params": law.params_dump(),
        "law": law.law_dump(),
        "moment_source": law.source_dump(),
        "columns": list(NAMES),
        "metrics": {},
        "warnings": _live_warnings(req),
    }


def _live_warnings(req: RunRequest) -> list[str]:
    """A live viewer that listens beyond loopback (``--bind``) is said in the manifest."""
    warning = bind_warning(req.bind) if req.view or req.serve else None
    return [] if warning is None else [warning]


def _preflight(rows: list[CheckResult], manifest: dict[str, Any]) -> None:
    """Record the preflight in the manifest.

    Raises:
        HardwareError: A check failed (every failed row in one line).
    """
    manifest["preflight"] = [
        {"device": r.device, "check": r.check, "ok": r.ok, "detail": r.detail} for r in rows
    ]
    failed = [r for r in rows if not r.ok]
    if failed:
        raise HardwareError("preflight failed: " + "; ".join(
            f"{r.device} {r.check}: {r.detail}" for r in failed))


#: Share of the profile's ticks with a hard limit active above which the run says so.
LIMIT_SATURATION_WARN = 0.5

#: Share of the loop's period above which a law's median step time gets a warning (the rest
#: of a tick on the rig: the drivers, the estimator, the session, about 0.1-0.3 ms at 500 Hz).
#: The median, not the p99: on a busy machine a lockstep run's p99 is the host's (a DSR step of
#: tens of µs showed 3.85 ms at a load average of 9), and a law too slow for the rig is slow in
#: most of its steps; its occasional long step is the real-time overrun policy's to judge.
LAW_STEP_WARN = 0.5


def _warnings(session: Session | None, rig: RigProfile) -> list[str]:
    out: list[str] = []
    if session is None or session.profile_ticks == 0:
        return out
    share = session.limit_ticks / session.profile_ticks
    if share > LIMIT_SATURATION_WARN:
        out.append(f"a hard limit (u_max {rig.limits.u_max_nm:g} N m / p_max "
                   f"{rig.limits.p_max_w:g} W) was active in {share:.0%} of the profile's ticks")
    if session.guard_clips:
        out.append(f"the last guard clipped {session.guard_clips} setpoints to the limits")
    if session.rate_clips:
        out.append(f"{session.rate_clips} gimbal rate setpoints clipped to "
                   f"{rig.limits.gimbal_rate_max_rad_s:g} rad/s")
    law = session.ctx.law
    timing = law.step_timing()
    period = 1.0 / rig.loop.rate_hz
    if timing is not None and timing["p50_s"] > LAW_STEP_WARN * period:
        out.append(f"law {law.name}: its step took {timing['p50_s'] * 1e3:.2f} ms (median) on "
                   f"this machine, {timing['p50_s'] / period:.0%} of the {period * 1e3:g} ms "
                   "period: in real time on the rig the tick would overrun (lockstep waits for "
                   "it)")
    return out


def _live_sink(req: RunRequest, term: Terminal) -> Any:
    """The live viewer for ``--view`` / ``--serve`` (one for all the runs of a request)."""
    if not (req.view or req.serve):
        return None
    from rig.telemetry.rerun_live import LiveSink

    warning = bind_warning(req.bind)
    if warning is not None:
        term.line(f"warning: {warning}", "warning")
    try:
        if req.serve:
            sink = LiveSink.serve_web(bind=req.bind)
            only = "" if warning is not None else " only"
            term.line(f"live web viewer: {sink.web_url} (listening on {req.bind}{only})")
        else:
            sink = LiveSink.spawn_viewer(bind=req.bind)
            term.line("live viewer: native rerun viewer started")
    except Exception as err:  # noqa: BLE001 - no viewer is no reason to refuse the run
        raise HardwareError(f"live viewer: cannot start ({err}); run without --view/--serve "
                            "or see docs/telemetry.md") from err
    return sink


def _metrics(run_dir: Path, exp: ExperimentProfile, loop: FixedRateLoop,
             session: Session | None, duration_s: float = math.inf) -> dict[str, Any]:
    from rig.telemetry.run_folder import load_run

    out: dict[str, Any] = {}
    try:
        run = load_run(run_dir)
    except Exception as err:  # noqa: BLE001 - metrics must not hide the outcome
        out["metrics_error"] = f"{type(err).__name__}: {err}"
        return out
    cols = run.columns
    if "phase" in cols and cols["phase"].size:
        sel = cols["phase"] == float(Phase.PROFILE)
        prof = {k: v[sel] for k, v in cols.items()}
        if prof["t"].size:
            prof["t"] = prof["t_profile"]
            b = exp.balance
            if b is None:
                out.update(run_metrics(prof, exp.moment.peak_nm))
            else:  # the balance loop's M_ref has no preset peak: its largest is the scale
                out.update(run_metrics(prof, 0.0))
                out.update(pendulum_metrics(
                    prof, arrest_rate_rad_s=b.arrest_rate_rad_s,
                    pushes=tuple((p.at_s, p.impulse_nms) for p in b.pushes
                                 if p.at_s < duration_s)))
    ls = loop.stats.summary()
    for key in ("late_p50_s", "late_p99_s", "late_max_s", "compute_p50_s", "compute_p99_s",
                "compute_max_s", "overruns"):
        out[key] = ls.get(key)
    if session is not None:
        out["limit_active_ticks"] = float(session.limit_ticks)
        out["rate_clipped_ticks"] = float(session.rate_clips)
        out["guard_clipped_ticks"] = float(session.guard_clips)
    return out


# ---------------------------------------------------------------------------------- commands


def run_request(req: RunRequest, echo: Echo | Terminal) -> list[RunResult]:
    """Run every requested law in turn and print the side-by-side summary.

    On a terminal (``echo`` a rich :class:`~rig.terminal.Terminal`) a bar shows each run's
    phase and time left, and with several laws one more the whole request's.
    """
    term = as_terminal(echo)
    if req.backend == "mock":
        term.line(f"backend: mock (no hardware: rig profile '{req.rig.name}' uses the mock; "
                  "device simulators + physics model, "
                  f"{'lockstep' if req.lockstep else 'real-time'} clock)")
    else:
        term.line(f"backend: hardware (rig profile '{req.rig.name}' from {req.rig_path})")
    require_rig_answers(req.rig, req.rig_path)  # hardware: before any run folder
    stop = _StopFlag()
    results = []
    # The handlers stay installed until every run folder is written: a Ctrl-C (or a second
    # one) during a safe stop or while the logs are written only records the request.
    live = _live_sink(req, term)
    run_s = time_left_s(phase_lengths_s(req.rig, req.experiment, req.duration_s), None, 0.0)
    try:
        # Real time: the bars redrawn once a second (a redraw takes the interpreter ~3 ms).
        with _signals(stop), term.progress(refresh_hz=5.0 if req.lockstep else 1.0):
            bars = RequestBars(term, req.controllers, run_s) if not term.plain else None
            for c in req.controllers:
                results.append(run_one(req, c, term, stop, live, bars))
                r = results[-1]
                if r.outcome == "aborted" and not r.reached_loop:
                    left = req.controllers[len(results):]
                    if left:
                        term.line(f"the rig stopped answering before the run began; remaining "
                                  f"runs skipped ({', '.join(left)})", "warning")
                    break
                if stop.reason is not None:
                    term.line(f"stopped by the operator ({stop.reason}); remaining runs "
                              "skipped", "warning")
                    break
    except BaseException:
        if live is not None:
            live.close()
        raise
    try:
        term.line("")
        if results:
            term.table(*summary_rows(req.experiment.name, req.lockstep,
                                     [(r.controller, r.outcome, r.metrics) for r in results],
                                     pendulum=req.experiment.balance is not None))
        # the browser keeps the runs until Ctrl-C, unless a Ctrl-C already stopped them
        if live is not None and req.linger and stop.reason is None:
            from rig.telemetry.linger import linger

            term.line(f"viewer: {linger(live, term.line)}")
    finally:
        if live is not None:
            live.close()
    return results


def run_check(rig: str, backend: str | None) -> list[CheckResult]:
    """``rig check``: open the backend, run the preflight, close.

    Raises:
        ConfigError: A bad profile or option.
    """
    return check_rig(CheckOptions.parse(rig=rig, backend=backend).load_rig())


def require_rig_answers(rig: RigProfile, rig_path: Path | str) -> None:
    """On hardware, the first step of every run and procedure: every device must answer.

    ``rig check`` itself, before any run folder is made; on the mock the run's own preflight
    is enough (its simulators start with the run).

    Raises:
        HardwareError: One line: what did not answer, and that nothing was run.
    """
    if rig.backend_kind != "hardware":
        return
    hint = f"nothing was run and no run folder made (see: rig check --rig {rig_path})"
    try:
        rows = check_rig(rig)
    except HardwareError as err:
        raise HardwareError(f"the rig does not answer: {err}; {hint}") from err
    failed = [r for r in rows if not r.ok]
    if failed:
        raise HardwareError("the rig does not answer: " + "; ".join(
            f"{r.device} {r.check}: {r.detail}" for r in failed) + f"; {hint}")


def check_rig(prof: RigProfile, firmware: bool = False) -> list[CheckResult]:
    """Open the profile's backend, run its preflight, close; the rows.

    ``firmware``: then each device's firmware and serial too (``rig check``; the backend's
    ``device_info``).

    Raises:
        HardwareError: A bus or port cannot be opened.
    """
    # The mock's devices in a process of their own answer in real time only.
    lockstep = (prof.backend_kind == "mock"
                and getattr(prof.backend, "devices", "inprocess") != "process")
    clock: Clock = LockstepClock() if lockstep else RealtimeClock()
    with contextlib.ExitStack() as stack:
        b = make_backend(prof, clock, None)
        stack.callback(b.close)
        b.open()
        rows = b.preflight()
        info = getattr(b, "device_info", None)
        if firmware and callable(info):
            rows += info()
        return rows
