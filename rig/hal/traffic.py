"""Logging of the raw CAN and serial traffic, off the control thread.

The drivers call a *tap* for every frame or serial chunk they move. The tap only appends a
tuple to a deque (thread-safe in CPython, no lock, no I/O); a writer thread drains it every
``flush_period_s`` into ``can.asc`` (python-can's ASC format, read back by ``can.LogReader``) and
``serial.log`` (one line per chunk: time, port, direction, hex). Time stamps come from the run's
clock, so lockstep logs are deterministic.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from rig.clock import Clock
from rig.telemetry.pacer import TickPacer
from rig.telemetry.ring import TelemetryRing

Tap = Callable[[str, Any], None]


class TrafficLog:
    """Collects taps from the drivers and writes them in a background thread.

    Args:
        run_dir: The run folder.
        clock: The run's clock (time stamps).
        flush_period_s: How often the writer thread writes.
        pace_ring: The run's telemetry ring: the thread then formats in short slices right
            after the control loop's ticks (:class:`~rig.telemetry.pacer.TickPacer`), so that
            it rarely holds the interpreter when the loop wakes up. None: no pacing.
    """

    #: Records formatted between two pacer checkpoints.
    SLICE_RECORDS = 16

    def __init__(self, run_dir: Path, clock: Clock, flush_period_s: float = 0.05,
                 pace_ring: TelemetryRing | None = None) -> None:
        self._clock = clock
        self._can: collections.deque[tuple[float, str, can.Message]] = collections.deque()
        self._serial: collections.deque[tuple[float, str, str, bytes]] = collections.deque()
        self._stop = threading.Event()
        self._period = flush_period_s
        self.error: BaseException | None = None
        self._pacer = TickPacer(pace_ring)
        self.can_path = run_dir / "can.asc"
        self.serial_path = run_dir / "serial.log"
        self._asc = can.ASCWriter(str(self.can_path))
        self._serial_file = self.serial_path.open("w", encoding="ascii")
        self._serial_file.write("# time_s port direction bytes(hex)\n")
        self._thread = threading.Thread(target=self._run, name="traffic-log", daemon=True)
        self._thread.start()

    def can_tap(self) -> Tap:
        """A tap for a CAN driver: ``tap("tx"|"rx", can.Message)``."""
        now = self._clock.now
        append = self._can.append

        def tap(direction: str, msg: Any) -> None:
            append((now(), direction, msg))

        return tap

    def serial_tap(self, port_name: str) -> Tap:
        """A tap for a serial driver: ``tap("tx"|"rx", bytes)``."""
        now = self._clock.now
        append = self._serial.append

        def tap(direction: str, data: Any) -> None:
            append((now(), port_name, direction, bytes(data)))

        return tap

    def _drain(self) -> None:
        checkpoint = self._pacer.checkpoint
        every = self.SLICE_RECORDS
        n = 0
        while self._can:
            n += 1
            if n % every == 0:
                checkpoint()
            t, direction, msg = self._can.popleft()
            out = can.Message(
                timestamp=t,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame,
                dlc=msg.dlc,
                data=msg.data,
                is_rx=direction == "rx",
                channel=msg.channel,
            )
            self._asc.on_message_received(out)
        lines = []
        while self._serial:
            n += 1
            if n % every == 0:
                checkpoint()
            t, port, direction, data = self._serial.popleft()
            lines.append(f"{t:.6f} {port} {direction} {data.hex(' ')}\n")
        if lines:
            self._serial_file.writelines(lines)
            self._serial_file.flush()
        self._asc.file.flush()

    def _run(self) -> None:
        try:
            while not self._stop.wait(self._period):
                self._pacer.wait_for_tick()
                self._drain()
        except BaseException as err:  # stored; the loop checks it every tick
            self.error = err

    def check(self) -> None:
        """Re-raise a writer-thread failure in the caller."""
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Stop the thread, write what is left and close the files. Idempotent."""
        if self._stop.is_set():
            return
        self._pacer.stop()
        self._stop.set()
        self._thread.join(timeout=5.0)
        if self.error is None:
            self._drain()
        self._asc.stop()
        self._serial_file.close()
