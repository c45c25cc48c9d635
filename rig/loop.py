"""The fixed-rate control loop: clock injected, deadline statistics, overrun accounting.

The loop itself knows nothing about CMGs: each tick it waits for the deadline on its
:class:`~rig.clock.Clock`, calls the tick function and records how late the tick started and how
long it took. Deadlines are ``t0 + k·period`` with integer ``k``, so time never drifts; a tick
that starts more than one period late is an overrun, and the missed deadlines are skipped rather
than run back to back.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.clock import Clock
from rig.memory import resident_zeros

#: ``tick(k, t_deadline, t_start) -> keep_going``.
TickFn = Callable[[int, float, float], bool]


class LoopStats:
    """Lateness and compute time of every tick, in preallocated arrays.

    Args:
        capacity: Ticks to keep; later ticks overwrite the oldest (the statistics then cover
            the most recent ``capacity`` ticks; the telemetry files keep every tick).
        resident: Map the arrays' pages now (:func:`rig.memory.resident_zeros`), not in a
            tick: for a real-time loop.
    """

    def __init__(self, capacity: int, *, resident: bool = True) -> None:
        zeros = resident_zeros if resident else np.zeros
        self.late_s = zeros(capacity)
        self.compute_s = zeros(capacity)
        self._capacity = capacity
        self.n = 0
        self.overruns = 0
        self.skipped = 0

    def record(self, late_s: float, compute_s: float) -> None:
        """Store one tick's figures."""
        i = self.n % self._capacity
        self.late_s[i] = late_s
        self.compute_s[i] = compute_s
        self.n += 1

    def summary(self) -> dict[str, float]:
        """p50/p99/max of lateness and compute time, overruns and skipped deadlines."""
        k = min(self.n, self.late_s.shape[0])
        if k == 0:
            return {"ticks": 0.0, "overruns": float(self.overruns)}
        late = self.late_s[:k]
        comp = self.compute_s[:k]
        return {
            "ticks": float(self.n),
            "late_p50_s": float(np.percentile(late, 50)),
            "late_p99_s": float(np.percentile(late, 99)),
            "late_max_s": float(late.max()),
            "compute_p50_s": float(np.percentile(comp, 50)),
            "compute_p99_s": float(np.percentile(comp, 99)),
            "compute_max_s": float(comp.max()),
            "overruns": float(self.overruns),
            "skipped": float(self.skipped),
        }


class FixedRateLoop:
    """Run a tick function at a fixed rate on an injected clock.

    Args:
        clock: Where time comes from and how to wait.
        rate_hz: Tick rate.
        stats_capacity: Ticks of lateness statistics to keep.
    """

    def __init__(self, clock: Clock, rate_hz: float, stats_capacity: int = 600_000) -> None:
        self.clock = clock
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        # Virtual time has no tick to spare from a page fault; real time maps them now.
        self.stats = LoopStats(stats_capacity, resident=not clock.virtual)
        self.k = 0
        self._t0: float | None = None

    @property
    def t0(self) -> float:
        """Time of tick 0 (set by the first :meth:`run`)."""
        if self._t0 is None:
            self._t0 = self.clock.now()
        return self._t0

    def deadline(self, k: int) -> float:
        """Deadline of tick ``k``."""
        return self.t0 + k * self.period_s

    def run(self, tick: TickFn, max_ticks: int | None = None) -> int:
        """Tick until ``tick`` returns False (or ``max_ticks`` ticks ran).

        Consecutive calls continue the same tick numbering and time base, so an experiment's
        phases form one continuous time line.

        Returns:
            The number of ticks run by this call.
        """
        clock = self.clock
        period = self.period_s
        t0 = self.t0
        ran = 0
        while max_ticks is None or ran < max_ticks:
            k = self.k
            deadline = t0 + k * period  # self.deadline(k), inline
            clock.sleep_until(deadline)
            t_start = clock.now()
            late = t_start - deadline
            keep_going = tick(k, deadline, t_start)
            compute = clock.now() - t_start
            self.stats.record(late, compute)
            ran += 1
            self.k = k + 1
            if late > period:
                # Missed at least one deadline: count it and resume at the next future one.
                self.stats.overruns += 1
                behind = int((clock.now() - self.t0) / period) + 1
                if behind > self.k:
                    self.stats.skipped += behind - self.k
                    self.k = behind
            if not keep_going:
                break
        return ran


#: The kernel's preemption models, by what its build configuration says (the first that is set).
_PREEMPT_CONFIG = (("CONFIG_PREEMPT_RT", "rt"), ("CONFIG_PREEMPT_LAZY", "lazy"),
                   ("CONFIG_PREEMPT", "full"), ("CONFIG_PREEMPT_VOLUNTARY", "voluntary"),
                   ("CONFIG_PREEMPT_NONE", "none"))


def kernel_preemption(debugfs: str | None, cmdline: str | None, config: str | None) -> str | None:
    """The running kernel's preemption model: ``none``, ``voluntary``, ``full``, ``lazy``, ``rt``.

    From what Linux tells, in the order of the arguments (PREEMPT_RT first); None if nothing does.

    Args:
        debugfs: ``/sys/kernel/debug/sched/preempt`` (``none voluntary (full) lazy``: the
            current one in brackets), when debugfs is mounted and readable.
        cmdline: ``/proc/cmdline`` (``preempt=full`` chooses the model of a
            ``PREEMPT_DYNAMIC`` kernel at boot).
        config: The kernel's build configuration (``/proc/config.gz``, or
            ``/boot/config-RELEASE``): its default model.
    """
    settings = {}
    for line in (config or "").splitlines():
        key, _, value = line.partition("=")
        settings[key.strip()] = value.strip()
    if settings.get("CONFIG_PREEMPT_RT") == "y":
        return "rt"
    if debugfs:
        for word in debugfs.split():
            if word.startswith("(") and word.endswith(")"):
                return word[1:-1]
    # preempt= counts on a PREEMPT_DYNAMIC kernel (taken as one when the configuration is unknown).
    dynamic = settings.get("CONFIG_PREEMPT_DYNAMIC") == "y" or config is None
    for word in (cmdline or "").split():
        if word.startswith("preempt=") and dynamic:
            model = word.partition("=")[2]
            if model in ("none", "voluntary", "full", "lazy"):
                return model
    for key, model in _PREEMPT_CONFIG:
        if settings.get(key) == "y":
            return model
    return None


def _read_kernel_preemption() -> str | None:
    """:func:`kernel_preemption` from this machine's files (None where they cannot be read)."""
    def text(path: str, gz: bool = False) -> str | None:
        try:
            if gz:
                import gzip
                with gzip.open(path, "rt", encoding="ascii", errors="replace") as f:
                    return f.read()
            return Path(path).read_text(encoding="ascii", errors="replace")
        except Exception:  # noqa: BLE001 - a note only: unreadable, corrupt or odd is unknown
            return None

    config = text("/proc/config.gz", gz=True) or text(f"/boot/config-{os.uname().release}")
    return kernel_preemption(text("/sys/kernel/debug/sched/preempt"), text("/proc/cmdline"),
                             config)


def preemption_note(model: str | None) -> str | None:
    """The run log's note about the kernel's preemption model (None: nothing to say)."""
    if model is None:
        return None
    if model == "none":
        return ("kernel preemption: none (the loop waits, SCHED_FIFO or not, while another task "
                "is inside a long system call: 0.6-6.9 ms on the development VM; boot with "
                "preempt=full or use a low-latency kernel: docs/hardware.md)")
    if model == "voluntary":
        return ("kernel preemption: voluntary (preempt=full or a low-latency kernel keeps the "
                "loop's waits shorter: docs/hardware.md)")
    return f"kernel preemption: {model}"


@dataclass
class RealtimeGrant:
    """What the operating system granted the control thread (written to the run log)."""

    notes: list[str] = field(default_factory=list)
    #: The notes the operator should see at once (also in :attr:`notes`): what was asked for
    #: and not granted, and a kernel that does not preempt.
    warnings: list[str] = field(default_factory=list)
    #: SCHED_FIFO was asked for and granted.
    fifo: bool = False

    def warn(self, note: str) -> None:
        """Add ``note`` to the notes and to the warnings."""
        self.notes.append(note)
        self.warnings.append(note)

    def spin_s(self, spin_s: float, fallback_s: float | None) -> float:
        """The loop's busy-wait: ``spin_s`` under SCHED_FIFO, else ``fallback_s`` if set.

        ``loop.spin_fallback_s``: a thread of the normal scheduler that sleeps through most of
        the period is woken late on a busy kernel (the development VM's p99 lateness: 19-28 µs
        spinning the whole period, 0.7 ms spinning 0.3 ms); a real-time one is not.
        """
        return spin_s if self.fifo or fallback_s is None else fallback_s


def _keep_others_off(cpu: int) -> list[tuple[int, set[int]]]:
    """Keep this process's other threads and its children's off ``cpu``; what to restore.

    Pinned alone, the loop still shares its CPU with whatever the scheduler puts there: the
    writer's child, the telemetry threads, the mock devices' other threads. A thread of the fair
    scheduler queued on a CPU where the loop spins runs only at the scheduler's next tick, and
    then for a whole slice (on this VM's kernel, HZ 250 without preemption: milliseconds, the
    loop's compute p99 4.2 ms and a drive watchdog stop in a 60 s run with the mock's devices in
    their own process). So the rest of the run keeps to the other CPUs (``allowed`` without
    ``cpu``), as a real-time setup's isolated CPU would; a task allowed only ``cpu`` is left.
    Children: the processes whose parent is this one, found in ``/proc``; a thread started later
    inherits the mask of the thread that starts it. Linux only (``/proc``); elsewhere, nothing.
    """
    me = threading.get_native_id()
    tasks: list[int] = []
    with contextlib.suppress(OSError):
        tasks += [int(t) for t in os.listdir("/proc/self/task") if int(t) != me]
        pid = str(os.getpid())
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            with contextlib.suppress(OSError, IndexError):
                stat = Path(f"/proc/{entry}/stat").read_text()
                if stat.rsplit(")", 1)[1].split()[1] == pid:
                    tasks += [int(t) for t in os.listdir(f"/proc/{entry}/task")]
    moved: list[tuple[int, set[int]]] = []
    for task in tasks:
        with contextlib.suppress(OSError):
            mask = os.sched_getaffinity(task)
            if cpu in mask and mask - {cpu}:
                os.sched_setaffinity(task, mask - {cpu})
                moved.append((task, mask))
    return moved


#: SCHED_FIFO priority of the process's other Python threads while the loop has real time.
HELPER_PRIORITY = 1


def _raise_helpers(priority: int) -> list[tuple[int, int, os.sched_param]]:
    """Give this process's other Python threads SCHED_FIFO ``priority``; what to restore.

    They share the loop's interpreter lock. A thread of the fair scheduler that holds it when the
    real-time loop wakes on its CPU is preempted there holding it; the loop then waits for the
    lock until that thread runs again, and on a CPU where another process computes that took
    20-36 ms (``perf sched`` on the 2-vCPU VM with one busy process, 2026-12-17: the loop woke
    every 100 µs, the switch interval, to find the lock still taken). At real-time priority 1 the
    thread preempts any ordinary process wherever it is queued, so it gives the lock back within
    a switch interval; the loop's higher priority still preempts it. Threads of the process that
    Python did not start (rerun's, jemalloc's) do not take the lock and are left alone.
    """
    me = threading.get_native_id()
    raised: list[tuple[int, int, os.sched_param]] = []
    for t in threading.enumerate():
        tid = t.native_id
        if tid is None or tid == me or not t.is_alive():
            continue
        with contextlib.suppress(OSError):
            old = (os.sched_getscheduler(tid), os.sched_getparam(tid))
            if old[0] == os.SCHED_FIFO or old[0] == os.SCHED_RR:
                continue  # already real time: its own choice
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            raised.append((tid, *old))
    return raised


@contextlib.contextmanager
def realtime_section(priority: int, cpu: int | None, enabled: bool) -> Iterator[RealtimeGrant]:
    """Make the calling thread as real-time as the process is allowed, then undo it.

    Freezes the objects allocated so far out of the collector's reach and turns the collector
    off; asks for SCHED_FIFO at ``priority`` and pins to ``cpu`` where allowed. Everything not
    granted is noted, never fatal.

    Args:
        priority: SCHED_FIFO priority (0 skips the request).
        cpu: CPU to pin to, or None.
        enabled: False (lockstep runs) only manages the garbage collector.
    """
    grant = RealtimeGrant()
    raised: list[tuple[int, int, os.sched_param]] = []
    # Real time: a full collection before the loop starts. Lockstep (a sweep's worker runs one
    # run after another): the young generations only, where the last run's garbage is (the
    # collector was off during it); the full one walked the imported modules' 100,000 objects,
    # 60-95 ms of a one-second run, to find a few hundred more.
    gc.collect() if enabled else gc.collect(1)
    gc.freeze()
    was_enabled = gc.isenabled()
    gc.disable()
    grant.notes.append("garbage collector frozen and disabled during the run")
    old_switch = sys.getswitchinterval()
    if enabled:
        # Other Python threads (telemetry writer, the mock's simulators) must get the GIL often
        # enough to keep up, and give it back quickly: 5 ms is the default, 2.5 ticks at 500 Hz.
        sys.setswitchinterval(1e-4)
        grant.notes.append("interpreter switch interval 100 µs")
    old_policy: tuple[int, os.sched_param] | None = None
    old_affinity: set[int] | None = None
    if enabled and sys.platform.startswith("linux"):
        model = _read_kernel_preemption()
        note = preemption_note(model)
        if note is not None:
            (grant.warn if model == "none" else grant.notes.append)(note)
    if enabled and priority <= 0:
        grant.notes.append("SCHED_FIFO not requested (loop.realtime_priority = 0)")
    if enabled and priority > 0:
        if hasattr(os, "sched_setscheduler"):
            try:
                old_policy = (os.sched_getscheduler(0), os.sched_getparam(0))
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
                grant.fifo = True
                grant.notes.append(f"SCHED_FIFO priority {priority} granted")
                if priority > HELPER_PRIORITY:
                    raised = _raise_helpers(HELPER_PRIORITY)
                    grant.notes.append(f"the process's other Python threads ({len(raised)}) at "
                                       f"SCHED_FIFO {HELPER_PRIORITY}: they share the "
                                       "interpreter lock")
            except (PermissionError, OSError) as err:
                old_policy = None
                grant.warn(f"SCHED_FIFO not granted ({err.strerror or err}); "
                           "running with normal scheduling (root or an rtprio limit "
                           "grants it: docs/hardware.md)")
        else:
            grant.warn("SCHED_FIFO not available on this platform")
    moved: list[tuple[int, set[int]]] = []
    if enabled and cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            old_affinity = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {cpu})
            grant.notes.append(f"pinned to CPU {cpu}")
        except (PermissionError, OSError, ValueError) as err:
            old_affinity = None
            grant.warn(f"CPU affinity {cpu} not granted ({err})")
        if old_affinity is not None and len(old_affinity - {cpu}) > 0:
            moved = _keep_others_off(cpu)
            grant.notes.append(f"the run's other threads and processes ({len(moved)}) kept off "
                               f"CPU {cpu}")
    try:
        yield grant
    finally:
        for tid, policy, param in raised:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(tid, policy, param)
        for task, mask in moved:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(task, mask)
        if old_policy is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, old_policy[0], old_policy[1])
        if old_affinity is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, old_affinity)
        sys.setswitchinterval(old_switch)
        gc.unfreeze()
        if was_enabled:
            gc.enable()
