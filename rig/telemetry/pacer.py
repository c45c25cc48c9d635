"""Background work in small slices between the control loop's ticks (CPython's GIL).

The writer and live threads run Python code (pyarrow, rerun) that holds the GIL. A control thread
that wakes while another thread holds it waits until that thread blocks or until the switch
interval (5 ms) forces a hand-over: most ticks are unaffected, but the unlucky ones are late by
up to milliseconds. A :class:`TickPacer` aligns the background work to the loop instead: it waits
until the producer has just pushed a row (the control thread has finished its tick and is about to
sleep for most of the period), then lets the thread work for at most ``slice_s`` before it waits
for the next tick. The pacer only reads the ring's write counter; the control thread does nothing.

Without a running loop (before the first tick, after the last, or in a lockstep run that pushes
rows faster than real time) :meth:`TickPacer.wait_for_tick` returns after at most ``max_wait_s``
or as soon as a row arrives, so the background work always progresses. :meth:`TickPacer.stop`
turns the pacing off (for the final flush, once the producer has stopped).
"""

from __future__ import annotations

import time

from rig.telemetry.ring import TelemetryRing


class TickPacer:
    """Slices one background thread's work between ticks (one pacer per thread).

    Args:
        ring: The ring the control thread pushes into (only its write counter is read);
            None: never wait.
        slice_s: Work at most this long after a tick before waiting for the next one.
        max_wait_s: Wait at most this long for a tick.
        poll_s: How often the write counter is polled while waiting (the GIL is free then).
    """

    def __init__(
        self,
        ring: TelemetryRing | None,
        *,
        slice_s: float = 0.4e-3,
        max_wait_s: float = 0.01,
        poll_s: float = 0.1e-3,
    ) -> None:
        self._ring = ring
        self.active = ring is not None
        self.slice_s = slice_s
        self.max_wait_s = max_wait_s
        self.poll_s = poll_s
        self._slice_start = time.perf_counter()
        self.waits = 0

    def wait_for_tick(self) -> None:
        """Return just after the producer's next push (or after ``max_wait_s``); start a slice."""
        ring = self._ring
        if not self.active or ring is None:
            return
        seen = ring.rows_pushed
        deadline = time.perf_counter() + self.max_wait_s
        while ring.rows_pushed == seen and time.perf_counter() < deadline and self.active:
            time.sleep(self.poll_s)
        self.waits += 1
        self._slice_start = time.perf_counter()

    def checkpoint(self) -> None:
        """Call between small steps: when the slice is used up, wait for the next tick."""
        if self.active and time.perf_counter() - self._slice_start > self.slice_s:
            self.wait_for_tick()

    def stop(self) -> None:
        """Never wait again (the producer has stopped)."""
        self.active = False
