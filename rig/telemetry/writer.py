"""The telemetry writer thread: ring -> Arrow IPC stream, rerun recording, live viewer, Parquet.

Files of a run folder written here:

- ``telemetry.arrows``: the Arrow IPC stream, one record batch per flush (every
  ``flush_period_s``), handed to the OS at once: a SIGKILL loses at most what was still in the
  ring. Readable even if never closed (:func:`rig.telemetry.ipc.read_arrow_stream`).
- ``recording.rrd``: the rerun recording, every row (batched every ``rrd_period_s`` so that its
  chunks stay compact), with the blueprint (not with ``recording=False``).
- ``telemetry.parquet``: the whole table, written on :meth:`TelemetryWriter.close` from the IPC
  stream (missing after a kill; :func:`rig.telemetry.run_folder.load_run` then reads the stream).
- ``events.jsonl``: the events passed to :meth:`TelemetryWriter.event` (one JSON object a line),
  also logged to rerun as ``/events`` text.

The control thread only calls :meth:`TelemetryRing.push` and :meth:`TelemetryWriter.check`.
"""

from __future__ import annotations

import collections
import json
import os
import threading
import time
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any, Self

import numpy as np
import pyarrow.parquet as pq

from rig.telemetry.errors import TelemetryOverflowError, TelemetryWriterError
from rig.telemetry.files import ARROWS_NAME, EVENTS_NAME, PARQUET_NAME, RRD_NAME
from rig.telemetry.ipc import ArrowStreamWriter, make_schema, read_arrow_stream
from rig.telemetry.live_types import LiveStats
from rig.telemetry.pacer import TickPacer
from rig.telemetry.ring import FloatArray, TelemetryRing
from rig.telemetry.run_folder import load_run

if TYPE_CHECKING:
    # rerun (half a second to import) only where a recording is written or a viewer fed.
    from rig.telemetry.rerun_file import RerunFileSink
    from rig.telemetry.rerun_live import LiveSink

#: rerun's names of the :mod:`logging` levels that differ (``rr.TextLogLevel``).
RERUN_LEVELS = {"WARNING": "WARN"}


@dataclass
class WriterStats:
    """What a :class:`TelemetryWriter` did.

    Attributes:
        rows_written: Rows in ``telemetry.arrows`` (and in the other files).
        batches_written: Record batches in ``telemetry.arrows``.
        ring_overflow_rows: Rows the ring refused (not in any file; 0 in a healthy run).
        first_overflow_row: Row number at which the first refusal happened, if any.
        max_flush_s: Longest single flush on the writer thread.
        events: Events logged.
        live: The live sink's counters, if there is one.
        live_error: Why the live sink failed to start for this run, if it did.
    """

    rows_written: int = 0
    batches_written: int = 0
    ring_overflow_rows: int = 0
    first_overflow_row: int | None = None
    max_flush_s: float = 0.0
    events: int = 0
    live: LiveStats | None = None
    live_error: str | None = None
    files: dict[str, Path] = field(default_factory=dict)


class WriterFrontEnd:
    """What the control loop and the runner call on a writer, whichever does the writing.

    Shared by :class:`TelemetryWriter` (a thread) and
    :class:`~rig.telemetry.process_writer.ProcessTelemetryWriter` (a child process). A subclass
    sets ``ring``, ``run_dir``, ``_events``, ``_error`` (a background failure, stored by its
    thread), ``_error_reported`` and ``_overflow_reported``, and implements ``start`` and
    ``close``.
    """

    ring: TelemetryRing
    run_dir: Path
    _events: collections.deque[tuple[float, str, str]]
    _error: BaseException | None
    _error_reported: bool
    _overflow_reported: bool

    def start(self) -> None:
        """Open the files and start the background work."""
        raise NotImplementedError

    def close(self, timeout_s: float = 30.0) -> WriterStats:
        """Finish every file and return the statistics (idempotent)."""
        raise NotImplementedError

    def check(self) -> None:
        """Raise, once, what went wrong since the last call (cheap; call it every tick).

        Raises:
            TelemetryWriterError: The writer failed (``__cause__`` is its exception).
            TelemetryOverflowError: The ring was full and refused rows.
        """
        # two attribute reads and no call on the fast path (the loop calls this every tick)
        if self._error is not None or self.ring._overflow_rows:
            self._raise_pending()

    def _raise_pending(self) -> None:
        err = self._error
        if err is not None and not self._error_reported:
            self._error_reported = True
            what = str(err) if isinstance(err, TelemetryWriterError) else (
                f"{type(err).__name__}: {err}")
            raise TelemetryWriterError(
                f"telemetry writer failed ({self.run_dir}): {what}") from err
        if self.ring.overflow_rows and not self._overflow_reported:
            self._overflow_reported = True
            raise TelemetryOverflowError(
                f"telemetry ring full ({self.ring.capacity_rows} rows): the writer fell behind "
                f"and row {self.ring.first_overflow_at} was refused; stop the run"
            )

    def event(self, t_s: float, text: str, level: str = "INFO") -> None:
        """Record an event (phase change, warning, abort reason) at run time ``t_s``.

        ``level`` is a :mod:`logging` level name: ``INFO`` (phases), ``WARNING`` (the safe
        stop, notes, warnings), ``ERROR``. ``events.jsonl`` keeps it as it is; rerun's
        ``/events`` gets rerun's name for it (``WARN`` for ``WARNING``), so its viewer
        colours it. Any thread may call it, but not every tick: it allocates.
        """
        self._events.append((float(t_s), str(level), str(text)))

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None:
            self.close()
            return
        try:
            self.close()
        except TelemetryWriterError as close_err:
            exc.add_note(f"also: {close_err}")


class TelemetryWriter(WriterFrontEnd):
    """Drain a :class:`TelemetryRing` on a background thread into the run folder's files.

    Use as a context manager, or call :meth:`start` and :meth:`close`. The control loop calls
    :meth:`check` every tick.

    Args:
        ring: The ring the control thread pushes into.
        run_dir: The run folder (created if missing).
        meta: Facts of the run stored with the data (JSON-serialisable; numpy arrays allowed):
            ``rate_hz``, the geometry (``gimbal_axes``, ``spin_axes0``, ``J_Ws``, see
            :class:`~rig.telemetry.rerun_scene.SceneGeometry`), and anything else.
        flush_period_s: How often the ring is drained (0.005 to 1 s).
        live: A live viewer to feed (it may drop batches; the files never do).
        rrd_period_s: How often the accumulated rows go to ``recording.rrd``.
        recording_id: The rerun recording id (default: a new UUID).
        fsync_period_s: ``fsync`` the IPC stream at most this often (None: never).
        geometry_rate_hz: Rate of the 3D scene in rerun.
        pace: Do the background work in slices right after the control loop's ticks
            (:class:`~rig.telemetry.pacer.TickPacer`), so that it rarely holds the GIL when
            the control thread wakes up. Off for offline use (no loop pushing).
        recording: Write ``recording.rrd`` (and send the events to it). False for runs whose
            folder keeps only the table's metrics (``rig sweep --keep metrics``): the rerun
            conversion is most of the writer's work, and the sweep would delete the file.
        parquet: Write ``telemetry.parquet`` on :meth:`close`. False for the same runs: their
            metrics are read from ``telemetry.arrows`` (:func:`~rig.telemetry.run_folder.load_run`
            reads it when the table is missing), which saves the compression and the ``fsync``.

    Raises:
        ValueError: ``flush_period_s`` is out of range.
    """

    def __init__(
        self,
        ring: TelemetryRing,
        run_dir: Path,
        *,
        meta: Mapping[str, Any],
        flush_period_s: float = 0.05,
        live: LiveSink | None = None,
        rrd_period_s: float = 0.5,
        recording_id: str | None = None,
        fsync_period_s: float | None = 1.0,
        geometry_rate_hz: float = 50.0,
        pace: bool = True,
        recording: bool = True,
        parquet: bool = True,
    ) -> None:
        if not 0.005 <= flush_period_s <= 1.0:
            raise ValueError(f"flush_period_s={flush_period_s} outside [0.005, 1] s")
        self.ring = ring
        self.run_dir = Path(run_dir)
        self.flush_period_s = float(flush_period_s)
        self.rrd_period_s = float(rrd_period_s)
        self.live = live
        self.recording_id = recording_id or uuid.uuid4().hex
        self.meta: dict[str, Any] = {**dict(meta), "recording_id": self.recording_id}
        self._fsync_period_s = fsync_period_s
        self._geometry_rate_hz = geometry_rate_hz
        self._pacer = TickPacer(ring if pace else None)
        self._recording = recording
        self.paths = {
            "arrows": self.run_dir / ARROWS_NAME,
            "parquet": self.run_dir / PARQUET_NAME,
            "rrd": self.run_dir / RRD_NAME,
            "events": self.run_dir / EVENTS_NAME,
        }
        if not recording:
            del self.paths["rrd"]
        if not parquet:
            del self.paths["parquet"]
        self._stats = WriterStats(files=dict(self.paths))
        self._ipc: ArrowStreamWriter | None = None
        self._rrd: RerunFileSink | None = None
        self._events_file: IO[str] | None = None
        self._events: collections.deque[tuple[float, str, str]] = collections.deque()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: BaseException | None = None  # set by the writer thread
        self._error_reported = False
        self._overflow_reported = False
        self._rows_seen = 0
        self._rrd_pending: list[FloatArray] = []
        self._rrd_pending_seq = 0
        self._last_rrd = 0.0
        self._started = False
        self._closed = False

    # --- lifecycle ------------------------------------------------------------------------

    def start(self) -> None:
        """Open the files (and the live run) and start the thread.

        Raises:
            TelemetryWriterError: A file cannot be created.
        """
        if self._started:
            return
        self._started = True
        self.run_dir.mkdir(parents=True, exist_ok=True)
        columns = self.ring.columns
        try:
            self._ipc = ArrowStreamWriter(
                self.paths["arrows"],
                make_schema(columns, self.meta),
                fsync_period_s=self._fsync_period_s,
            )
            if self._recording:
                from rig.telemetry.rerun_file import RerunFileSink

                self._rrd = RerunFileSink(
                    self.paths["rrd"],
                    columns,
                    self.meta,
                    recording_id=self.recording_id,
                    geometry_rate_hz=self._geometry_rate_hz,
                    pacer=self._pacer,
                )
            self._events_file = self.paths["events"].open("w", encoding="utf-8")
        except (OSError, TypeError, ValueError) as err:
            raise TelemetryWriterError(
                f"{self.run_dir}: cannot open the telemetry files: {err}"
            ) from err
        if self.live is not None:
            try:
                paced = self.ring if self._pacer.active else None
                self.live.begin_run(self.recording_id, columns, self.meta, ring=paced)
            except Exception as err:  # noqa: BLE001 - the live view must never stop a run
                self._stats.live_error = f"{type(err).__name__}: {err}"
                self.live = None
        self._last_rrd = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="telemetry-writer", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 30.0) -> WriterStats:
        """Stop the thread after a last drain, finish every file, and return the statistics.

        Idempotent. Writes ``telemetry.parquet`` from the IPC stream and finishes
        ``recording.rrd``, even after a writer failure (with what was written).

        Raises:
            TelemetryWriterError: The thread failed (and :meth:`check` has not reported it),
                did not stop within ``timeout_s``, or a file could not be finished.
        """
        if self._closed:
            return self.stats
        self._closed = True
        problems: list[BaseException] = []
        if self._thread is not None:
            self._pacer.stop()
            self._stop.set()
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                # never close files under a thread that is still writing them: the stream stays
                # readable as it is (load_run reads it), and rebuild_recording() can redo the .rrd
                raise TelemetryWriterError(
                    f"telemetry writer of {self.run_dir} still busy after {timeout_s} s; "
                    f"{ARROWS_NAME} is left as it is"
                )
        if self._error is not None and not self._error_reported:
            self._error_reported = True
            problems.append(self._error)
        if self._error is None and self._ipc is not None and not problems:
            try:  # rows pushed after the thread's last drain (the producer has stopped by now)
                self._flush_once(final=True)
            except Exception as err:  # noqa: BLE001 - finish the files first
                problems.append(err)
        for step in (self._close_ipc, self._write_parquet, self._close_events, self._close_rrd):
            try:
                step()
            except Exception as err:  # noqa: BLE001 - finish the other files first
                problems.append(err)
        if self.live is not None:
            try:
                self.live.end_run()
            except Exception as err:  # noqa: BLE001 - never fail a run over the live view
                self._stats.live_error = f"{type(err).__name__}: {err}"
        if problems:
            first = problems[0]
            raise TelemetryWriterError(
                f"telemetry of {self.run_dir} may be incomplete: {type(first).__name__}: {first}"
                + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else "")
            ) from first
        return self.stats

    @property
    def stats(self) -> WriterStats:
        """A snapshot of the counters."""
        s = self._stats
        s.ring_overflow_rows = self.ring.overflow_rows
        s.first_overflow_row = self.ring.first_overflow_at
        s.live = self.live.stats if self.live is not None else None
        return s

    # --- writer thread --------------------------------------------------------------------

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._pacer.wait_for_tick()
                t0 = time.monotonic()
                self._flush_once(final=False)
                self._stats.max_flush_s = max(self._stats.max_flush_s, time.monotonic() - t0)
                self._stop.wait(self.flush_period_s)
            self._flush_once(final=True)
        except BaseException as err:  # noqa: BLE001 - stored; check() raises it in the loop
            self._error = err

    def _flush_once(self, *, final: bool) -> None:
        if self._ipc is None:
            return  # never started
        while True:
            rows = self.ring.drain()
            n = rows.shape[0]
            if n:
                seq0 = self._rows_seen
                self._rows_seen += n
                self._pacer.checkpoint()
                self._ipc.write(rows)
                self._pacer.checkpoint()
                self._stats.rows_written = self._ipc.rows_written
                self._stats.batches_written = self._ipc.batches_written
                if self._rrd is not None:
                    if not self._rrd_pending:
                        self._rrd_pending_seq = seq0
                    self._rrd_pending.append(rows)
                if self.live is not None:
                    self.live.offer(rows, seq0)
            # at the end, drain until the producer has nothing left
            if not final or self.ring.pending_rows == 0:
                break
        now = time.monotonic()
        if self._rrd is not None and self._rrd_pending and (
            final or now - self._last_rrd >= self.rrd_period_s
        ):
            batch = self._rrd_pending[0] if len(self._rrd_pending) == 1 else np.concatenate(
                self._rrd_pending
            )
            self._rrd_pending = []
            self._rrd.log_batch(batch, self._rrd_pending_seq)
            self._last_rrd = now
        if self._events:
            self._write_events()

    def _write_events(self) -> None:
        if self._events_file is None:
            return
        if self._rrd is not None:  # rerun is imported with the recording's sink
            import rerun as rr

            from rig.telemetry.rerun_blueprint import TIMELINE
        while self._events:
            t_s, level, text = self._events.popleft()
            self._events_file.write(json.dumps({"t": t_s, "level": level, "text": text}) + "\n")
            self._stats.events += 1
            if self._rrd is None:
                continue
            self._rrd.rec.send_columns(
                "/events",
                indexes=[rr.TimeColumn(TIMELINE, duration=np.array([t_s]))],
                columns=rr.TextLog.columns(text=[text], level=[RERUN_LEVELS.get(level, level)]),
                strict=True,
            )
        self._events_file.flush()

    # --- finishing (caller thread, after the writer thread stopped) -----------------------

    def _close_ipc(self) -> None:
        if self._ipc is not None:
            self._ipc.close()

    def _write_parquet(self) -> None:
        if "parquet" in self.paths:
            write_parquet(self.paths["arrows"], self.paths["parquet"])

    def _close_rrd(self) -> None:
        if self._rrd is not None:
            if self._rrd_pending:  # left over when the thread died
                rows = np.concatenate(self._rrd_pending)
                self._rrd_pending = []
                self._rrd.log_batch(rows, self._rrd_pending_seq)
            self._rrd.close()

    def _close_events(self) -> None:
        if self._events_file is None:
            return
        try:
            if self._events:
                self._write_events()
        finally:
            self._events_file.close()


def write_parquet(src: Path, dst: Path) -> None:
    """Write ``dst`` (Parquet, zstd) from the Arrow stream ``src`` (nothing if it is missing).

    The table is written to a temporary file, synced, then renamed: ``dst`` is either complete
    or absent.
    """
    if not src.exists():
        return
    contents = read_arrow_stream(src)
    tmp = dst.with_suffix(".parquet.tmp")
    pq.write_table(contents.table, tmp, compression="zstd")
    with tmp.open("rb") as f:
        os.fsync(f.fileno())
    tmp.replace(dst)


def rebuild_recording(run_dir: Path, path: Path | None = None, *, chunk_rows: int = 5000) -> Path:
    """Write a run's rerun recording again, from its table.

    For a killed run: its ``recording.rrd`` lacks the last half second and its footer, while the
    Arrow stream holds everything that was flushed.

    Args:
        run_dir: The run folder.
        path: Where to write (default: ``<run_dir>/recording.rrd``, replaced).
        chunk_rows: Rows per ``send_columns`` batch.

    Raises:
        RunFolderError: The run folder cannot be read.
    """
    run = load_run(Path(run_dir))
    target = Path(path) if path is not None else run.path / RRD_NAME
    tmp = target.with_suffix(".rrd.tmp")
    columns = list(run.columns)
    rows = np.column_stack([run[c] for c in columns]) if columns else np.empty((0, 0))
    recording_id = str(run.meta.get("recording_id") or uuid.uuid4().hex)
    from rig.telemetry.rerun_file import RerunFileSink

    sink = RerunFileSink(tmp, columns, run.meta, recording_id=recording_id)
    try:
        for start in range(0, rows.shape[0], chunk_rows):
            sink.log_batch(rows[start : start + chunk_rows], start)
    finally:
        sink.close()
    tmp.replace(target)
    return target
