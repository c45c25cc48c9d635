"""The host's share of a loop stall: the vCPU time a virtual machine's host took (``steal``).

A virtual machine's host can stop its vCPUs: the guest then runs nothing, and a loop on it stalls
for as long, whatever the program does (traced on the 2-vCPU development VM: 17-18 ms with both
vCPUs silent; docs/performance-notes.md). Linux counts that time in the ``steal`` column of
``/proc/stat``. :class:`StealWatch` samples it off the control thread during a real-time run;
when the loop's rules stop the run, it adds a note saying how much vCPU time the host took
around the stall, so that a run on a VM says whose stall it was.
"""

from __future__ import annotations

import math
import os
import threading
from collections import deque
from collections.abc import Callable
from typing import Protocol


def read_steal_s() -> float:
    """The vCPU time the host has taken from this machine since boot, summed over its CPUs [s].

    The ``steal`` column of ``/proc/stat``'s first line, in the kernel's clock ticks
    (``SC_CLK_TCK``, 10 ms on Linux); NaN where there is none (not Linux).
    """
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return math.nan


class _Fault(Protocol):
    reason: str
    tick: int
    t: float


class _Session(Protocol):
    @property
    def fault(self) -> _Fault | None: ...

    @property
    def notes(self) -> list[tuple[float, str]]: ...


#: The loop's own rules (a stall, too many overruns in a window): their reasons start so.
LOOP_REASON = "loop:"


class StealWatch:
    """Samples the machine's steal every ``period_s``; notes the host's share of a loop stop.

    Args:
        session: The run's session (its ``fault`` is read, its ``notes`` appended to).
        now: The run's clock (``Clock.now``), thread-safe.
        deadline: The loop's deadline of tick k on that clock.
        period_s: Sampling period.
        read: The steal counter (tests pass their own).
    """

    def __init__(self, session: _Session, now: Callable[[], float],
                 deadline: Callable[[int], float], period_s: float = 0.1,
                 read: Callable[[], float] = read_steal_s) -> None:
        self._session = session
        self._now = now
        self._deadline = deadline
        self._period_s = period_s
        self._read = read
        self._samples: deque[tuple[float, float]] = deque(maxlen=int(10.0 / period_s) + 2)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seen_s: float | None = None
        self.note: str | None = None

    @property
    def available(self) -> bool:
        """The machine counts steal, and has had some since boot (a virtual machine)."""
        s = self._read()
        return math.isfinite(s) and s > 0

    def start(self) -> None:
        """Start sampling on a thread of its own (returns at once)."""
        self._sample()
        self._thread = threading.Thread(target=self._run, name="steal-watch", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop sampling; a stop seen meanwhile is still noted (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        self._check()
        self._sample()
        self._check()

    def _sample(self) -> None:
        self._samples.append((self._now(), self._read()))

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            self._sample()
            self._check()

    def _check(self) -> None:
        if self.note is not None:
            return
        fault = self._session.fault
        if fault is None or not fault.reason.startswith(LOOP_REASON):
            return
        if self._seen_s is None:
            # Set during the late tick, so after the stall: a sample from now on is after it.
            self._seen_s = self._now()
            return
        # The stall lies between the deadline before the stopped tick and that tick's late start.
        t_stall = self._deadline(fault.tick)
        before = [x for x in self._samples if x[0] <= t_stall - 0.05]
        after = [x for x in self._samples if x[0] >= self._seen_s]
        if not before or not after:
            return
        (t0, s0), (t1, s1) = before[-1], after[0]
        taken_ms = (s1 - s0) * 1e3
        self.note = (f"the host took {taken_ms:.0f} ms of this virtual machine's vCPU time "
                     f"(summed over its {os.cpu_count() or 1} vCPUs, in 10 ms steps) in the "
                     f"{t1 - t0:.2f} s around the stall: "
                     + ("the machine was paused, not only this program"
                        if taken_ms > 0 else "not the host's doing"))
        self._session.notes.append((fault.t, self.note))
