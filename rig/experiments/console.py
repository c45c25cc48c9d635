"""What a run shows on the console while it runs and after: phases, notes, bars, the summary.

The control thread only appends to lists (``session.progress``, ``session.notes``); a console
thread (:class:`RunProgress`) polls them every 0.1 s, prints them, writes them to
``events.jsonl`` and, on a terminal, moves the progress bars. The time left comes from the
phases' expected lengths (:func:`phase_lengths_s`) and the run clock: rich's bars turn the rate
at which run time passes into wall time left, so a lockstep run (fast) and a real-time run
(its real time) both get an honest figure.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Protocol

from rig.config import ExperimentProfile, RigProfile
from rig.experiments.session import Session
from rig.experiments.states import PHASE_TEXT, Phase
from rig.telemetry.metric_defs import LOCKSTEP_NA, metric_info
from rig.terminal import Cell, Column, Level, Terminal

if TYPE_CHECKING:
    from rig.bringup.procedure import Procedure

__all__ = ["SUMMARY_ROWS", "RequestBars", "RunProgress", "format_metric", "phase_lengths_s",
           "summary_rows", "time_left_s"]

#: The phases of a run that goes to its end, in their order.
SEQUENCE = (Phase.ARM, Phase.MOVE, Phase.SPINUP, Phase.STEADY, Phase.PROFILE, Phase.ARREST,
            Phase.SPINDOWN)


class Event(Protocol):
    """The writer's ``event(t_s, text, level)``."""

    def __call__(self, t_s: float, text: str, level: str = ...) -> None: ...  # noqa: D102


def phase_lengths_s(rig: RigProfile, exp: ExperimentProfile,
                    duration_s: float) -> dict[Phase, float]:
    """How long each phase is expected to take on the run clock, s (an estimate for the bar).

    MOVE: the longest move, π at ``move_rate_rad_s`` (at least 0.2 s), then the settle time;
    SPINUP: Ω at the ramp rate; STEADY: ``steady_time_s``; PROFILE: its duration; ARREST: the
    rest time; SPINDOWN and SAFE_STOP: Ω at the ramp rate (the brake is about as quick), the
    safe stop capped by its timeout.
    """
    spin_s = rig.cmg.Omega_rad_s / rig.esc.spin_up_rate_rad_s2
    seq = rig.sequence
    return {
        Phase.ARM: 0.1,
        Phase.MOVE: max(math.pi / exp.move_rate_rad_s, 0.2) + exp.settle_time_s,
        Phase.SPINUP: spin_s,
        Phase.STEADY: rig.esc.steady_time_s,
        Phase.PROFILE: duration_s,
        Phase.ARREST: seq.rest_time_s,
        Phase.SPINDOWN: spin_s,
        Phase.SAFE_STOP: min(spin_s, seq.safe_stop_timeout_s),
        Phase.DONE: 0.0,
    }


def time_left_s(lengths: dict[Phase, float], phase: Phase | None, in_phase_s: float) -> float:
    """Run time left, s: what is left of this phase (at least 0) and the later phases.

    ``phase`` is ``None`` before the first tick. A safe stop is the last phase before DONE.
    """
    if phase is None:
        return sum(lengths[p] for p in SEQUENCE)
    if phase == Phase.DONE:
        return 0.0
    left = max(0.0, lengths[phase] - in_phase_s)
    if phase in SEQUENCE:
        left += sum(lengths[p] for p in SEQUENCE[SEQUENCE.index(phase) + 1:])
    return left


#: Wall time, s, after which a bar's rate (run time per wall time) is trusted.
RATE_AFTER_S = 0.5


class RequestBars:
    """The bars of a request on a terminal: the current run's, and the whole request's.

    The request's bar is shown only for several runs (``--controller all``). Both count run
    time, s; their totals grow or shrink as the phases take more or less than expected. The
    wall time left is the run time left over the rate at which run time passes (about 1 in real
    time, more in lockstep): the current run's, measured from its first tick once it has run
    :data:`RATE_AFTER_S` of wall time; before that the request's so far.

    Args:
        term: Where the bars are drawn.
        labels: The laws, in their order.
        run_s: The expected run time of one run (:func:`time_left_s` at the start), s.
        wall: The wall clock, s.
    """

    def __init__(self, term: Terminal, labels: Sequence[str], run_s: float,
                 wall: Callable[[], float] = time.monotonic) -> None:
        self.term = term
        self.run_s = run_s
        self.n = len(labels)
        self.wall = wall
        self.started = 0
        self.done_s = 0.0
        self.t0_request = wall()
        self._first: tuple[float, float] | None = None  # (wall, run time) of the run's start
        self.overall = (term.add_bar(f"all {self.n} runs", self.n * run_s) if self.n > 1
                        else None)
        self.bar: Any = None

    def start(self, label: str) -> None:
        """A run begins."""
        self.started += 1
        self._first = None
        self.bar = self.term.add_bar(f"[{label}]", self.run_s)

    def _rate(self, t_s: float) -> float | None:
        """Run time per wall time: the current run's since its first tick, else the request's.

        The request's includes its runs' set-up (opening the backend, writing the files).
        """
        now = self.wall()
        if self._first is None and t_s > 0:
            self._first = (now, t_s)
        spans = [(now - self.t0_request, self.done_s + t_s)]
        if self._first is not None:
            spans.insert(0, (now - self._first[0], t_s - self._first[1]))
        for spent, done in spans:
            if spent >= RATE_AFTER_S and done > 0:
                return done / spent
        return None

    def update(self, t_s: float, left_s: float, phase: str) -> None:
        """The current run is at ``t_s`` in ``phase``, with about ``left_s`` to go."""
        rate = self._rate(t_s)
        self.term.update_bar(self.bar, t_s, t_s + left_s,
                             left_s=None if rate is None else left_s / rate, phase=phase)
        done = self.done_s + t_s
        left = left_s + (self.n - self.started) * self.run_s
        self.term.update_bar(self.overall, done, done + left,
                             left_s=None if rate is None else left / rate,
                             phase=f"run {self.started} of {self.n}")

    def finish(self, t_s: float) -> None:
        """The current run ended at ``t_s`` on its clock."""
        self.done_s += t_s
        self.term.remove_bar(self.bar)
        self.bar = None


class RunProgress(threading.Thread):
    """Prints phase changes and notes off the control thread; moves the bars.

    Args:
        session: The run's session (read only: its lists and current phase).
        term: Where lines go.
        label: The law, as in ``[dsr]``.
        event: The writer's ``event``: phases at INFO, the safe stop and notes at WARNING.
        t_now: The run clock now, s (the loop's tick over its rate).
        lengths: :func:`phase_lengths_s`.
        bars: The request's bars, if any.
        procedure: A procedure's run: its readings are printed too (not logged as events).
    """

    def __init__(self, session: Session, term: Terminal, label: str, event: Event | None,
                 t_now: Callable[[], float], lengths: dict[Phase, float],
                 bars: RequestBars | None = None, procedure: Procedure | None = None) -> None:
        super().__init__(name="progress", daemon=True)
        self.session = session
        self.term = term
        self.event = event
        self.label = label
        self.t_now = t_now
        self.lengths = lengths
        self.bars = bars
        self.stop_event = threading.Event()
        self._shown = 0
        self._notes_shown = 0
        self.procedure = procedure
        self._readings_shown = 0

    def flush(self) -> None:
        """Print what the run said since the last call, in the order of its times."""
        # (t, order, console line, its level, event text, event level); a phase first at
        # equal times.
        items: list[tuple[float, int, str, Level, str, str]] = []
        prog = self.session.progress
        while self._shown < len(prog):
            phase, t = prog[self._shown]
            self._shown += 1
            proc_text = self.procedure.phase_text if self.procedure is not None else {}
            text = proc_text.get(phase, PHASE_TEXT[phase])
            fault = self.session.fault
            if phase == Phase.SAFE_STOP:
                event = f"{text}: {fault.reason}" if fault is not None else text
                items.append((t, 0, text, "error", event, "WARNING"))
            else:
                items.append((t, 0, text, "dim", text, "INFO"))
        notes = self.session.notes
        while self._notes_shown < len(notes):
            t, text = notes[self._notes_shown]
            self._notes_shown += 1
            items.append((t, 1, f"note: {text}", "warning", text, "WARNING"))
        proc = self.procedure
        if proc is not None:
            readings = proc.readings
            while self._readings_shown < len(readings):
                t, values = readings[self._readings_shown]
                self._readings_shown += 1
                items.append((t, 2, proc.format_reading(values), "info", "", ""))
        for t, _, line, level, event, event_level in sorted(items, key=lambda i: (i[0], i[1])):
            self.term.line(f"  [{self.label}] t={t:7.3f} s  {line}", level)
            if self.event is not None and event:
                self.event(t, event, event_level)
        self._move_bars()

    def _move_bars(self) -> None:
        if self.bars is None:
            return
        prog = self.session.progress
        t = self.t_now()
        if not prog:
            self.bars.update(t, time_left_s(self.lengths, None, 0.0), "starting")
            return
        phase, t0 = prog[-1]
        self.bars.update(t, time_left_s(self.lengths, phase, t - t0), PHASE_TEXT[phase])

    def run(self) -> None:
        """Poll every 0.1 s until :meth:`finish`."""
        while not self.stop_event.wait(0.1):
            self.flush()

    def finish(self) -> None:
        """Stop the thread and print what is left."""
        self.stop_event.set()
        self.join(timeout=1.0)
        self.flush()
        if self.bars is not None:
            self.bars.finish(self.t_now())


# ---------------------------------------------------------------------------------- summary

#: The summary's rows: metric key and label; the unit is the metric's
#: (:func:`rig.telemetry.metric_defs.metric_info`), none for counts.
SUMMARY_ROWS: tuple[tuple[str, str], ...] = (
    ("escape_time_10_s", "escape time 10 %"),
    ("escape_time_50_s", "escape time 50 %"),
    ("rms_error_nm", "RMS tracking error"),
    ("peak_u_nm", "peak |u_est|"),
    ("peak_p_w", "peak |p_est|"),
    ("energy_j", "energy ∫|p|dt"),
    ("t_saturation_s", "arrival at saturation"),
    ("overshoot_rad", "overshoot past saturation"),
    ("gamma_dot_sign_changes_last_s", "γ̇ sign changes, last 1 s"),
    ("m_est_p2p_last_s", "M_est peak-to-peak, last 1 s"),
    ("late_p50_s", "tick lateness p50"),
    ("late_p99_s", "tick lateness p99"),
    ("late_max_s", "tick lateness max"),
    ("overruns", "overruns"),
)


#: The free pendulum's rows (``fall``, ``balance``): shown first, in place of the escape times.
PENDULUM_SUMMARY_ROWS: tuple[tuple[str, str], ...] = (
    ("tilt_start_rad", "tilt at release"),
    ("peak_tilt_rad", "peak tilt"),
    ("arrest_time_s", "time to arrest"),
    ("tilt_end_rad", "tilt at the end"),
    ("tilt_rms_rad", "tilt RMS"),
    ("escape_time_s", "escape: M_est ≥ M_ref/2"),
    ("unmet_time_s", "moment asked, not deliverable"),
    ("saturation_encounters", "saturation encounters"),
    ("swings_at_saturation", "γ̇ sign changes at saturation"),
    ("pushes_survived", "pushes survived"),
    ("largest_push_survived_nms", "largest push survived"),
)


def format_metric(v: object) -> str:
    """A metric for a table: four significant digits, ``-`` when missing or not finite."""
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return "-"
    return f"{v:.4g}"


def summary_rows(experiment: str, lockstep: bool,
                 results: Sequence[tuple[str, str, dict[str, Any]]],
                 pendulum: bool = False) -> tuple[list[Column], list[list[str | Cell]]]:
    """The summary printed after the runs: one column per law, units in the metric's name.

    Args:
        experiment: Its name (the first header).
        lockstep: Lateness is ``n/a (lockstep)``: virtual time is never late.
        results: ``(law, outcome, metrics)`` per run.
        pendulum: The runs balance the free pendulum (its rows first, no escape times).
    """
    columns = [Column(f"{experiment}: metric [unit]", justify="left")]
    columns += [Column(law) for law, _, _ in results]
    rows: list[list[str | Cell]] = [
        ["outcome", *(Cell(o, "ok" if o == "completed" else "error") for _, o, _ in results)]]
    for key, label in (PENDULUM_SUMMARY_ROWS + SUMMARY_ROWS[2:]) if pendulum else SUMMARY_ROWS:
        unit = metric_info(key)[0]
        name = f"{label} [{unit}]" if unit != "1" else label
        if lockstep and key.startswith("late_"):
            rows.append([name, *(Cell(LOCKSTEP_NA, "dim") for _ in results)])
        else:
            rows.append([name, *(format_metric(m.get(key)) for _, _, m in results)])
    return columns, rows
