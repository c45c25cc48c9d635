"""Logging of the raw CAN and serial traffic, off the control thread.

The drivers call a *tap* for every frame or serial chunk they move. The tap only appends a
tuple to a deque (thread-safe in CPython, no lock, no I/O). :class:`TrafficFiles` writes the
records into ``can.asc`` (python-can's ASC format, read back by ``can.LogReader``) and
``serial.log`` (one line per chunk: time, port, direction, hex). Time stamps come from the run's
clock, so lockstep logs are deterministic.

Who writes them depends on the run:

- lockstep runs: a thread of :class:`TrafficLog` drains the deques every ``flush_period_s``;
- real-time runs (``files=False``): the telemetry writer's child process writes them
  (:class:`~rig.telemetry.process_writer.ProcessTelemetryWriter` forwards
  :meth:`TrafficLog.take` with the telemetry rows), so that no thread of the loop's process
  formats ASC lines and competes with the loop for the interpreter.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import can

from rig.clock import Clock

Tap = Callable[[str, Any], None]
#: One CAN frame as forwarded: (t, direction, arbitration_id, is_extended_id, is_remote_frame,
#: is_error_frame, dlc, data, channel).
CanRecord = tuple[float, str, int, bool, bool, bool, int, bytes, Any]
#: One serial chunk: (t, port, direction, data).
SerialRecord = tuple[float, str, str, bytes]

CAN_NAME = "can.asc"
SERIAL_NAME = "serial.log"


class TrafficFiles:
    """``can.asc`` and ``serial.log`` of one run, written from records.

    Args:
        run_dir: The run folder.
        can_name: File name of the CAN log.
        serial_name: File name of the serial log.

    Raises:
        OSError: A file cannot be created.
    """

    def __init__(self, run_dir: Path, can_name: str = CAN_NAME,
                 serial_name: str = SERIAL_NAME) -> None:
        self.can_path = Path(run_dir) / can_name
        self.serial_path = Path(run_dir) / serial_name
        self._asc = can.ASCWriter(str(self.can_path))
        self._serial_file = self.serial_path.open("w", encoding="ascii")
        self._serial_file.write("# time_s port direction bytes(hex)\n")
        self._serial_file.flush()
        self._closed = False

    def write(self, can_records: Iterable[CanRecord],
              serial_records: Iterable[SerialRecord]) -> None:
        """Append the records to the files and flush them."""
        on_message = self._asc.on_message_received
        for t, direction, aid, ext, rtr, err, dlc, data, channel in can_records:
            on_message(can.Message(
                timestamp=t, arbitration_id=aid, is_extended_id=ext, is_remote_frame=rtr,
                is_error_frame=err, dlc=dlc, data=data, is_rx=direction == "rx",
                channel=channel,
            ))
        lines = [f"{t:.6f} {port} {direction} {data.hex(' ')}\n"
                 for t, port, direction, data in serial_records]
        if lines:
            self._serial_file.writelines(lines)
            self._serial_file.flush()
        self._asc.file.flush()

    def close(self) -> None:
        """Finish both files (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._asc.stop()
        finally:
            self._serial_file.close()


class TrafficLog:
    """Collects taps from the drivers; writes them in a background thread, or hands them over.

    Args:
        run_dir: The run folder.
        clock: The run's clock (time stamps).
        flush_period_s: How often the writer thread writes.
        files: True: open the files here and write them from a thread of this process. False:
            only collect; whoever writes the files takes the records (:meth:`take`).
    """

    def __init__(self, run_dir: Path, clock: Clock, flush_period_s: float = 0.05, *,
                 files: bool = True) -> None:
        self._clock = clock
        self._can: collections.deque[CanRecord] = collections.deque()
        self._serial: collections.deque[SerialRecord] = collections.deque()
        self._stop = threading.Event()
        self._period = flush_period_s
        self.error: BaseException | None = None
        self._error_raised = False
        self.can_path = Path(run_dir) / CAN_NAME
        self.serial_path = Path(run_dir) / SERIAL_NAME
        self._files: TrafficFiles | None = None
        self._thread: threading.Thread | None = None
        if files:
            self._files = TrafficFiles(run_dir)
            self._thread = threading.Thread(target=self._run, name="traffic-log", daemon=True)
            self._thread.start()

    def can_tap(self) -> Tap:
        """A tap for a CAN driver: ``tap("tx"|"rx", can.Message)``."""
        now = self._clock.now
        append = self._can.append

        def tap(direction: str, m: Any) -> None:
            # Flattened here (about a microsecond) so that take() is a plain copy.
            append((now(), direction, m.arbitration_id, m.is_extended_id, m.is_remote_frame,
                    m.is_error_frame, m.dlc, bytes(m.data), m.channel))

        return tap

    def serial_tap(self, port_name: str) -> Tap:
        """A tap for a serial driver: ``tap("tx"|"rx", bytes)``."""
        now = self._clock.now
        append = self._serial.append

        def tap(direction: str, data: Any) -> None:
            append((now(), port_name, direction, bytes(data)))

        return tap

    @property
    def pending(self) -> bool:
        """True while records wait to be written or taken."""
        return bool(self._can or self._serial)

    def take(self) -> tuple[list[CanRecord], list[SerialRecord]]:
        """Remove and return the records collected so far, as plain tuples (picklable)."""
        pop, pop_s = self._can.popleft, self._serial.popleft
        # The taps may append meanwhile (another thread): take what is there now, no more.
        frames = [pop() for _ in range(len(self._can))]
        chunks = [pop_s() for _ in range(len(self._serial))]
        return frames, chunks

    def _drain(self) -> None:
        if self._files is not None:
            self._files.write(*self.take())

    def _run(self) -> None:
        try:
            while not self._stop.wait(self._period):
                self._drain()
        except BaseException as err:  # stored; the loop checks it every tick
            self.error = err

    def check(self) -> None:
        """Raise a writer-thread failure in the caller, once (later calls return).

        A run that has seen the failure goes on with its safe stop; raising it again every tick
        would keep the stop from running (the stored error stays in :attr:`error`).
        """
        if self.error is not None and not self._error_raised:
            self._error_raised = True
            raise self.error

    def close(self) -> None:
        """Stop the thread, write what is left and close the files. Idempotent.

        With ``files=False`` the records left are the taker's (it takes them before this).
        """
        if self._stop.is_set():
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._files is not None:
            try:
                if self.error is None:
                    self._drain()
            finally:
                self._files.close()
