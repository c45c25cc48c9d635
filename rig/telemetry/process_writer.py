"""The telemetry writer in a child process, so that the control loop's process stays quiet.

Under CPython's GIL, a writer *thread* competes with the control thread for the interpreter:
pyarrow and rerun hold it in long C calls, and a tick that wakes up meanwhile starts late (on the
mock, the writer thread was the main cause of late ticks). :class:`ProcessTelemetryWriter` has
the interface of :class:`~rig.telemetry.writer.TelemetryWriter` (``start``, ``check``, ``event``,
``close``, ``stats``, ``paths``), but the files are written by a child process
(``python -m rig.telemetry.process_writer``) that runs an ordinary ``TelemetryWriter``:

- in this process a small *forwarding thread* drains the ring right after the loop's ticks
  (:class:`~rig.telemetry.pacer.TickPacer`) every ``flush_period_s`` and writes the rows, raw
  float64, to a pipe (the GIL is released while the bytes are written);
- the child pushes them into its own ring; its writer thread does the rest (Arrow IPC stream,
  ``recording.rrd``, the live viewer, ``events.jsonl``; ``telemetry.parquet`` on close);
- given the run's :class:`~rig.telemetry.traffic.TrafficLog` (``traffic=``), the forwarding thread
  also takes its records and the child writes ``can.asc`` and ``serial.log``: formatting ASC
  lines is the heaviest Python work of a run after the telemetry, and in a thread of this
  process it held the interpreter when the loop's clock wanted it (ticks 1-2 ms late).

What happens when something goes wrong:

- the child cannot open the files: :meth:`~ProcessTelemetryWriter.start` raises
  :class:`~rig.telemetry.errors.TelemetryWriterError` with the child's message;
- the child's writer fails, or the child dies: the next :meth:`~ProcessTelemetryWriter.check`
  raises ``TelemetryWriterError`` (the runner stops the rig safely); :meth:`close` then writes
  ``telemetry.parquet`` from the Arrow stream if the child could not;
- this process is killed (even by SIGKILL): the child reads the end of the pipe, finishes every
  file (Parquet and the rerun footer included) and exits. Rows still in this process's ring
  (at most one flush period) are lost, as with the thread;
- Ctrl-C: the terminal sends SIGINT to its foreground process group; the child runs in a
  session of its own (and ignores SIGINT too), so even a Ctrl-C during its imports leaves it
  running; the runner stops the rig and then closes the writer, which ends the child.

One child writes one run after another: :meth:`ProcessTelemetryWriter.close` hands a child that
finished its run cleanly back to this process's spare slot, and the next writer takes it instead of
starting a new one (the child's imports, rerun's and pyarrow's, take about a second here).
:func:`prestart` starts a spare ahead of a run. With ``start(wait=False)`` (lockstep runs) the
forwarding starts at once and the child catches up on another core; a child that cannot open the
files is then reported by :meth:`~ProcessTelemetryWriter.check`, like one that dies. A child
ends when the pipe closes (this process exits), after a failure, or after
:data:`RUNS_PER_CHILD` runs.

Frames on the pipe (parent to child): a ``<BxxxI`` header (kind, payload length) and the
payload; ``CONFIG`` (JSON, first), ``ROWS`` (float64, row-major), ``EVENT`` (JSON),
``TRAFFIC`` (pickled CAN and serial records), ``CLOSE`` (the run's end: the child finishes its
files and waits for the next ``CONFIG``).
The child answers with JSON lines: ``ready``, ``error`` (at most once for the telemetry and
once for the traffic logs: a failure of one does not stop the other), ``closed`` (with the
writer's statistics).
"""

from __future__ import annotations

import collections
import contextlib
import fcntl
import json
import os
import pickle
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Mapping
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np

from rig.telemetry.errors import TelemetryError, TelemetryWriterError
from rig.telemetry.files import ARROWS_NAME, EVENTS_NAME, PARQUET_NAME, RRD_NAME
from rig.telemetry.ipc import _json_default
from rig.telemetry.pacer import TickPacer
from rig.telemetry.ring import TelemetryRing
from rig.telemetry.traffic import CanRecord, SerialRecord, TrafficFiles, TrafficLog
from rig.telemetry.writer import WriterFrontEnd, WriterStats, write_parquet

#: The child's standard error (tracebacks of a crash), removed when it stayed empty.
LOG_NAME = "telemetry-writer.log"
#: Where the traffic not forwarded to a child that stopped is written, beside its own files.
TRAFFIC_LEFT_CAN = "can-after-writer-stopped.asc"
TRAFFIC_LEFT_SERIAL = "serial-after-writer-stopped.log"
#: The child's niceness: it yields the CPU to the loop's process.
WRITER_NICE = 10

#: Runs one child writes before it is let go (rerun keeps a few idle threads per recording).
RUNS_PER_CHILD = 32

_HEADER = struct.Struct("<BxxxI")
CONFIG, ROWS, EVENT, CLOSE, TRAFFIC = 1, 2, 3, 4, 5
_F_SETPIPE_SZ = 1031  # Linux: fcntl.F_SETPIPE_SZ (named only from Python 3.10 on some builds)
_PIPE_BYTES = 1 << 20


class _Child:
    """One writer child and the two pipes to it; it writes one run after another.

    Its standard output and error go to a scratch file until its first run's ``CONFIG``
    (then to that run's ``telemetry-writer.log``); :meth:`last_words` finds a crash's message in
    either.
    """

    def __init__(self, proc: subprocess.Popen[bytes], data_w: int, results: _Results,
                 boot_log: Path, nice: int) -> None:
        self.proc = proc
        self.nice = nice
        self.data_w = data_w
        self.results = results
        self.boot_log = boot_log
        self.runs = 0

    @classmethod
    def spawn(cls, nice: int) -> _Child:
        """Start ``python -m rig.telemetry.process_writer`` with niceness ``nice`` added.

        Raises:
            OSError: The process or its pipes could not be made.
        """
        fd, name = tempfile.mkstemp(prefix="rig-telemetry-writer-", suffix=".log")
        boot_log = Path(name)
        data_r, data_w = os.pipe()
        res_r, res_w = os.pipe()
        with contextlib.suppress(OSError):
            fcntl.fcntl(data_w, _F_SETPIPE_SZ, _PIPE_BYTES)
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "rig.telemetry.process_writer", str(data_r), str(res_w),
                 str(boot_log), str(nice)],
                pass_fds=(data_r, res_w), stdin=subprocess.DEVNULL, stdout=fd, stderr=fd,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
                # Its own session: the terminal's Ctrl-C (sent to the foreground group) must
                # not reach it, not even during its imports, before it ignores SIGINT itself.
                start_new_session=True,
            )
        except OSError:
            for f in (data_r, data_w, res_r, res_w):
                os.close(f)
            with contextlib.suppress(OSError):
                boot_log.unlink()
            raise
        finally:
            os.close(fd)
        os.close(data_r)
        os.close(res_w)
        return cls(proc, data_w, _Results(res_r), boot_log, nice)

    def usable(self) -> bool:
        """True while the child runs and its pipes are open."""
        return self.proc.poll() is None and self.data_w >= 0 and not self.results.eof

    def last_words(self, run_dir: Path) -> str:
        """The last line the child printed (its run's log, else its scratch log), or ''."""
        for path in (run_dir / LOG_NAME, self.boot_log):
            with contextlib.suppress(OSError):
                lines = path.read_text(errors="replace").strip().splitlines()
                if lines:
                    return f"{lines[-1]} (see {path})"
        return ""

    def end(self, *, kill: bool, wait_s: float = 5.0) -> None:
        """Close the pipes (the child then finishes and exits) and reap it; ``kill`` first."""
        if kill and self.proc.poll() is None:
            self.proc.kill()
        with contextlib.suppress(OSError):
            if self.data_w >= 0:
                os.close(self.data_w)
        self.data_w = -1
        try:
            self.proc.wait(timeout=wait_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.results.close()
        if self.proc.returncode == 0:  # a crash's words stay for the error message
            with contextlib.suppress(OSError):
                self.boot_log.unlink()


_spare: _Child | None = None
_spare_lock = threading.Lock()


def _forget_spare_after_fork() -> None:
    # A forked copy of this process must not write into (or hold open) this process's spare.
    global _spare
    child, _spare = _spare, None
    if child is not None:
        for fd in (child.data_w, child.results.fd):
            with contextlib.suppress(OSError):
                os.close(fd)


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_spare_after_fork)


def prestart(nice: int = WRITER_NICE) -> None:
    """Start a writer child for the next run now, unless a usable one is waiting.

    Its imports (about a second) then overlap whatever comes before the run's writer starts.
    A child that cannot be started is not an error here: the writer's ``start`` says so.

    Args:
        nice: The niceness the child adds to its own (a process cannot lower it again, so
            a spare serves only writers that ask for the same).
    """
    global _spare
    with _spare_lock:
        if _spare is not None and _spare.usable() and _spare.nice == nice:
            return
        old, _spare = _spare, None
    if old is not None:
        old.end(kill=True)
    try:
        child = _Child.spawn(nice)
    except OSError:
        return
    with _spare_lock:
        if _spare is None:
            _spare = child
            return
    child.end(kill=True)


def release_spare() -> None:
    """End the spare writer child, if one waits (its pipes closed, the process reaped).

    For a caller that must leave no descriptor or process behind (a test's leak check, an
    application embedding runs); the next writer starts a new child.
    """
    global _spare
    with _spare_lock:
        child, _spare = _spare, None
    if child is not None:
        child.end(kill=False)


def _take_child(nice: int) -> _Child:
    global _spare
    with _spare_lock:
        child, _spare = _spare, None
    if child is not None:
        if child.usable() and child.nice == nice:
            return child
        child.end(kill=True)
    return _Child.spawn(nice)


def _give_back(child: _Child) -> None:
    """Keep a child that finished its run cleanly for the next run (else let it go)."""
    global _spare
    if child.runs < RUNS_PER_CHILD and child.usable():
        with _spare_lock:
            if _spare is None:
                _spare = child
                return
    child.end(kill=False)


class ProcessTelemetryWriter(WriterFrontEnd):
    """Write a run's telemetry in a child process (see the module docstring).

    Same arguments as :class:`~rig.telemetry.writer.TelemetryWriter`, except that the live
    viewer is given by its gRPC URL: the child connects its own
    :class:`~rig.telemetry.rerun_live.LiveSink` to it (the caller's sink keeps the server).

    Args:
        ring: The ring the control thread pushes into.
        run_dir: The run folder (created if missing).
        meta: Facts of the run stored with the data (JSON-serialisable; numpy arrays allowed).
        flush_period_s: How often the ring is drained (0.005 to 1 s).
        live: A :class:`~rig.telemetry.rerun_live.LiveSink` whose viewer the child feeds, or
            None.
        rrd_period_s: How often the rows go to ``recording.rrd``.
        recording_id: The rerun recording id (default: a new UUID).
        fsync_period_s: ``fsync`` the IPC stream at most this often (None: never).
        geometry_rate_hz: Rate of the 3D scene in rerun.
        start_timeout_s: Longest wait for the child to open the files.
        traffic: The run's traffic log, made with ``files=False``: the child writes its files
            (``can.asc``, ``serial.log``) from the records forwarded with the rows.
        nice: The child's niceness (added to this process's): :data:`WRITER_NICE` yields the
            CPU to a real-time loop; 0 for lockstep runs, which wait for nothing but the child.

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
        live: Any = None,
        rrd_period_s: float = 0.5,
        recording_id: str | None = None,
        fsync_period_s: float | None = 1.0,
        geometry_rate_hz: float = 50.0,
        start_timeout_s: float = 60.0,
        traffic: TrafficLog | None = None,
        nice: int = WRITER_NICE,
    ) -> None:
        if not 0.005 <= flush_period_s <= 1.0:
            raise ValueError(f"flush_period_s={flush_period_s} outside [0.005, 1] s")
        self.ring = ring
        self.run_dir = Path(run_dir)
        self.flush_period_s = float(flush_period_s)
        self.live = live
        self.recording_id = recording_id or uuid.uuid4().hex
        self.meta: dict[str, Any] = {**dict(meta), "recording_id": self.recording_id}
        self.paths = {
            "arrows": self.run_dir / ARROWS_NAME,
            "parquet": self.run_dir / PARQUET_NAME,
            "rrd": self.run_dir / RRD_NAME,
            "events": self.run_dir / EVENTS_NAME,
        }
        self._config = {
            "columns": list(ring.columns),
            # Absolute: a spare child's working folder is the one it was started in.
            "run_dir": os.path.abspath(self.run_dir),
            "meta": self.meta,
            "flush_period_s": self.flush_period_s,
            "rrd_period_s": float(rrd_period_s),
            "recording_id": self.recording_id,
            "fsync_period_s": fsync_period_s,
            "geometry_rate_hz": geometry_rate_hz,
            "live_url": None if live is None else live.url,
            "live_options": None if live is None else asdict(live.options),
            "traffic": traffic is not None,
        }
        self.traffic = traffic
        self.nice = int(nice)
        self._traffic_unsent: list[tuple[list[CanRecord], list[SerialRecord]]] = []
        self._start_timeout_s = start_timeout_s
        self._stats = WriterStats(files=dict(self.paths))
        self._pacer = TickPacer(ring)
        self._events: collections.deque[tuple[float, str, str]] = collections.deque()
        self._child: _Child | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._data_w = -1
        self._results: _Results | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._error_reported = False
        self._overflow_reported = False
        self.rows_forwarded = 0
        self._started = False
        self._closed = False

    # --- lifecycle ------------------------------------------------------------------------

    @property
    def pid(self) -> int | None:
        """The child's process id (None before :meth:`start`)."""
        return None if self._proc is None else self._proc.pid

    def start(self, *, wait: bool = True) -> None:
        """Take a writer child (a spare, else a new one), hand it the run, start forwarding.

        Args:
            wait: Wait until the child has opened the files (real-time runs: nothing moves
                before the files are open). False (lockstep runs): forward at once; a child
                that cannot open them is reported by :meth:`check`.

        Raises:
            TelemetryWriterError: The child could not start or (``wait``) open the files.
        """
        if self._started:
            return
        self._started = True
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise TelemetryWriterError(
                f"{self.run_dir}: cannot open the telemetry files: {err}") from err
        try:
            child = _take_child(self.nice)
        except OSError as err:
            raise TelemetryWriterError(f"cannot start the telemetry writer process: {err}") \
                from err
        self._child = child
        child.runs += 1
        self._proc = child.proc
        self._data_w = child.data_w
        self._results = child.results
        try:
            self._send(CONFIG, json.dumps(self._config, default=_json_default).encode())
            first = (self._results.wait_for(("ready", "error"), self._start_timeout_s) if wait
                     else {"kind": "ready"})
        except OSError as err:
            first = {"kind": "error", "text": f"the process ended at once ({err})"}
        if first is None or first["kind"] != "ready":
            text = (first or {}).get("text") or self._child_gone("did not start")
            self._abandon()
            raise TelemetryWriterError(f"{self.run_dir}: telemetry writer process: {text}")
        self._thread = threading.Thread(target=self._run, name="telemetry-forward", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 30.0) -> WriterStats:
        """Forward what is left, let the child finish every file, return its statistics.

        Idempotent. If the child failed or died, ``telemetry.parquet`` is written here from the
        Arrow stream (with what reached it).

        Raises:
            TelemetryWriterError: The child failed (and :meth:`check` has not reported it), did
                not finish within ``timeout_s``, or a file could not be finished.
        """
        if self._closed:
            return self.stats
        self._closed = True
        if self._proc is None or self._results is None:
            return self.stats
        self._pacer.stop()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():  # blocked on a pipe the child no longer reads
                self._proc.kill()
                self._thread.join(5.0)
        with contextlib.suppress(OSError):
            self._send(CLOSE, b"")
        done = self._results.wait_for(("closed",), timeout_s)
        child = self._child
        clean = (done is not None and not done.get("error") and self._error is None
                 and not self._results.errors)
        if child is not None and not clean:  # gone, late or failed: not for another run
            child.end(kill=done is None, wait_s=5.0 if done is not None else 1.0)
        problem: str | None = None
        if done is None:
            problem = self._child_gone(f"did not finish within {timeout_s} s")
            try:
                write_parquet(self.paths["arrows"], self.paths["parquet"])
            except Exception as err:  # noqa: BLE001 - report the first problem
                problem += f"; {PARQUET_NAME} not written either ({type(err).__name__}: {err})"
        else:
            self._take_stats(done.get("stats") or {})
            problem = done.get("error")
        if self._traffic_unsent or (self.traffic is not None and self.traffic.pending):
            problem = self._write_traffic_left(problem)
        self._remove_empty_log()
        self._child = None
        self._data_w = -1
        if child is not None and clean:
            _give_back(child)  # finished cleanly: the next run's writer
        if self._error is not None and not self._error_reported:
            self._error_reported = True
            problem = problem or str(self._error)
        if problem:
            raise TelemetryWriterError(f"telemetry of {self.run_dir} may be incomplete: {problem}")
        return self.stats

    @property
    def stats(self) -> WriterStats:
        """A snapshot of the counters (the child's arrive with :meth:`close`)."""
        s = self._stats
        s.ring_overflow_rows = self.ring.overflow_rows
        s.first_overflow_row = self.ring.first_overflow_at
        return s

    # --- forwarding thread ----------------------------------------------------------------

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._pacer.wait_for_tick()
                self._forward()
                self._poll_child()
                self._stop.wait(self.flush_period_s)
            # The producer has stopped by now.
            while self.ring.pending_rows or self._events or (
                    self.traffic is not None and self.traffic.pending):
                self._forward()
        except OSError as err:  # the pipe broke: the child is gone
            self._error = TelemetryWriterError(self._child_gone(f"pipe closed ({err})"))
        except BaseException as err:  # noqa: BLE001 - stored; check() raises it in the loop
            self._error = err

    def _forward(self) -> None:
        rows = self.ring.drain()
        if rows.shape[0]:
            self._send(ROWS, rows.tobytes())
            self.rows_forwarded += rows.shape[0]
        while self._events:
            t_s, level, text = self._events.popleft()
            self._send(EVENT, json.dumps([t_s, level, text]).encode())
        traffic = self.traffic
        if traffic is not None and traffic.pending:
            records = traffic.take()
            try:
                self._send(TRAFFIC, pickle.dumps(records, protocol=pickle.HIGHEST_PROTOCOL))
            except OSError:
                self._traffic_unsent.append(records)  # written beside by close()
                raise

    def _poll_child(self) -> None:
        results = self._results
        if results is None or self._error is not None:
            return
        for msg in results.poll():
            if msg.get("kind") == "error" and self._error is None:  # the first one counts
                self._error = TelemetryWriterError(str(msg.get("text")))
        if self._error is None and self._proc is not None and self._proc.poll() is not None:
            self._error = TelemetryWriterError(self._child_gone("ended during the run"))

    def _send(self, kind: int, payload: bytes) -> None:
        view = memoryview(_HEADER.pack(kind, len(payload)) + payload)
        while view:
            n = os.write(self._data_w, view)
            view = view[n:]

    # --- helpers --------------------------------------------------------------------------

    def _write_traffic_left(self, problem: str | None) -> str:
        """The child is gone with traffic records not forwarded: write them here, beside."""
        names = (TRAFFIC_LEFT_CAN, TRAFFIC_LEFT_SERIAL)
        batches = self._traffic_unsent
        if self.traffic is not None:
            batches.append(self.traffic.take())
        try:
            files = TrafficFiles(self.run_dir, *names)
            try:
                for can_records, serial_records in batches:
                    files.write(can_records, serial_records)
            finally:
                files.close()
            batches.clear()
            note = f"the traffic after the writer process stopped is in {' and '.join(names)}"
        except (OSError, ValueError) as err:
            note = f"the traffic after the writer process stopped is lost ({err})"
        return note if problem is None else f"{problem}; {note}"

    def _child_gone(self, what: str) -> str:
        code = None if self._proc is None else self._proc.poll()
        words = "" if self._child is None else self._child.last_words(self.run_dir)
        tail = f"; last words: {words}" if words else ""
        status = "" if code is None else f" (exit code {code})"
        return f"the writer process {what}{status}{tail}"

    def _abandon(self) -> None:
        if self._child is not None:
            self._child.end(kill=True)
            self._child = None
        self._data_w = -1
        self._closed = True

    def _take_stats(self, d: Mapping[str, Any]) -> None:
        from rig.telemetry.live_types import LiveStats

        s = self._stats
        for name in ("rows_written", "batches_written", "max_flush_s", "events", "live_error"):
            if name in d:
                setattr(s, name, d[name])
        live = d.get("live")
        if live is not None:
            known = {f.name for f in fields(LiveStats)}
            s.live = LiveStats(**{k: v for k, v in live.items() if k in known})

    def _remove_empty_log(self) -> None:
        path = self.run_dir / LOG_NAME
        with contextlib.suppress(OSError):
            if path.stat().st_size == 0:
                path.unlink()


class _Results:
    """The child's JSON lines, read without blocking."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        os.set_blocking(fd, False)
        self._buf = b""
        self._eof = False
        #: The ``error`` messages :meth:`wait_for` passed over (a child that said one is not
        #: reused).
        self.errors: list[str] = []

    @property
    def eof(self) -> bool:
        """True once the child closed its end (it ended)."""
        return self._eof

    def poll(self) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        while not self._eof and self.fd >= 0:
            try:
                chunk = os.read(self.fd, 65536)
            except BlockingIOError:
                break
            if not chunk:
                self._eof = True
                break
            self._buf += chunk
        while b"\n" in self._buf:
            line, self._buf = self._buf.split(b"\n", 1)
            with contextlib.suppress(ValueError):
                out.append(json.loads(line))
        return out

    def wait_for(self, kinds: tuple[str, ...], timeout_s: float) -> dict[str, Any] | None:
        """The first message of one of ``kinds`` (None: EOF or timeout)."""
        deadline = time.monotonic() + timeout_s
        while True:
            for msg in self.poll():
                if msg.get("kind") in kinds:
                    return msg
                if msg.get("kind") == "error":
                    self.errors.append(str(msg.get("text")))
            if self._eof or time.monotonic() >= deadline:
                return None
            import select

            with contextlib.suppress(OSError, ValueError):
                select.select([self.fd], [], [], min(0.1, max(0.0, deadline - time.monotonic())))

    def close(self) -> None:
        if self.fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = -1


# --- the child ------------------------------------------------------------------------------


def _read_exact(fd: int, n: int) -> bytes | None:
    parts: list[bytes] = []
    while n:
        chunk = os.read(fd, n)
        if not chunk:
            return None
        parts.append(chunk)
        n -= len(chunk)
    return b"".join(parts)


def _child(data_fd: int, res_fd: int, boot_log: str | None = None,
           nice: int = WRITER_NICE) -> int:
    # Ctrl-C reaches the whole process group; the parent stops the run and then closes us.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(os, "nice") and nice:
        # Background work: on a machine with few cores, let the scheduler prefer the loop
        # (and the kernel workers it depends on) over this process and rerun's threads.
        with contextlib.suppress(OSError):
            os.nice(nice)
    res = os.fdopen(res_fd, "w", buffering=1, encoding="utf-8")

    def say(**msg: Any) -> None:
        with contextlib.suppress(OSError, ValueError):
            res.write(json.dumps(msg, default=_json_default) + "\n")

    # What every run needs, imported before the first CONFIG arrives (a spare child).
    from rig.telemetry.live_types import LiveOptions  # noqa: F401
    from rig.telemetry.rerun_live import LiveSink  # noqa: F401
    from rig.telemetry.writer import TelemetryWriter  # noqa: F401

    code = 0
    while code == 0:
        head = _read_exact(data_fd, _HEADER.size)
        if head is None:
            break  # the parent closed the pipe or died between runs
        kind, n = _HEADER.unpack(head)
        body = _read_exact(data_fd, n)
        if kind != CONFIG or body is None:
            say(kind="error", text="no configuration")
            return 1
        cfg = json.loads(body)
        _output_to(Path(cfg["run_dir"]) / LOG_NAME)
        if boot_log is not None:
            with contextlib.suppress(OSError):
                os.unlink(boot_log)
            boot_log = None
        code = _write_run(cfg, data_fd, say)
        _output_to(None)
    if boot_log is not None:  # a spare that never got a run: it ends cleanly, without a trace
        with contextlib.suppress(OSError):
            os.unlink(boot_log)
    with contextlib.suppress(OSError, ValueError):
        res.close()
    return 0 if code in (0, _EOF) else code


#: :func:`_write_run`'s answer when the pipe ended (the parent closed it or died).
_EOF = -1


def _output_to(path: Path | None) -> None:
    """Point this process's stdout and stderr at ``path`` (None: /dev/null)."""
    with contextlib.suppress(OSError):
        sys.stdout.flush()
        sys.stderr.flush()
    try:
        fd = (os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644) if path is not None
              else os.open(os.devnull, os.O_WRONLY))
    except OSError:
        return  # e.g. the run folder cannot take it: the old target stays
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)


def _write_run(cfg: dict[str, Any], data_fd: int, say: Any) -> int:
    """One run's files, from its CONFIG to its CLOSE: 0, 1 (could not open them) or _EOF."""
    from rig.telemetry.live_types import LiveOptions
    from rig.telemetry.rerun_live import LiveSink
    from rig.telemetry.writer import TelemetryWriter

    columns = cfg["columns"]
    ncols = len(columns)
    rate = float(cfg["meta"].get("rate_hz") or 500.0)
    ring = TelemetryRing.for_duration(columns, rate_hz=rate, seconds=10.0)
    live = None
    if cfg.get("live_url"):
        live = LiveSink.connect(cfg["live_url"], options=LiveOptions(**cfg["live_options"]))
    writer = TelemetryWriter(
        ring, Path(cfg["run_dir"]), meta=cfg["meta"], flush_period_s=cfg["flush_period_s"],
        live=live, rrd_period_s=cfg["rrd_period_s"], recording_id=cfg["recording_id"],
        fsync_period_s=cfg["fsync_period_s"], geometry_rate_hz=cfg["geometry_rate_hz"],
        pace=False,
    )
    traffic: TrafficFiles | None = None
    try:
        writer.start()
        if cfg.get("traffic"):
            try:
                traffic = TrafficFiles(Path(cfg["run_dir"]))
            except OSError as err:
                raise TelemetryWriterError(
                    f"{cfg['run_dir']}: cannot open the traffic logs: {err}") from err
    except TelemetryWriterError as err:
        with contextlib.suppress(Exception):
            writer.close()
        say(kind="error", text=str(err))
        return 1
    say(kind="ready")
    failed = traffic_failed = False
    ended = _EOF
    while True:
        head = _read_exact(data_fd, _HEADER.size)
        if head is None:
            break  # the parent closed the pipe or died: finish the files, then exit
        kind, n = _HEADER.unpack(head)
        body = _read_exact(data_fd, n) if n else b""
        if body is None:
            break
        if kind == CLOSE:
            ended = 0  # the run's end: the next CONFIG may follow
            break
        if kind == ROWS and not failed:
            rows = np.frombuffer(body, dtype=np.float64).reshape(-1, ncols)
            for row in rows:
                while ring.pending_rows >= ring.capacity_rows and writer._error is None:
                    time.sleep(0.001)  # back-pressure: the parent's ring takes the wait
                if writer._error is not None:
                    break
                ring.push(row)
        elif kind == EVENT:
            t_s, level, text = json.loads(body)
            writer.event(t_s, text, level)
        elif kind == TRAFFIC and traffic is not None and not traffic_failed:
            try:
                traffic.write(*pickle.loads(body))  # noqa: S301 - our own parent's records
            except Exception as err:  # noqa: BLE001 - reported; the telemetry goes on
                # The traffic logs stop here, the telemetry does not: the run's safe stop is
                # still recorded. (The parent's check() raises this and the runner stops.)
                traffic_failed = True
                say(kind="error", text=f"traffic logs: {type(err).__name__}: {err}")
        if not failed:
            try:
                writer.check()
            except TelemetryError as err:
                failed = True
                cause = err.__cause__
                say(kind="error", text=str(err) if cause is None else
                    f"{type(cause).__name__}: {cause}")
    error: str | None = None
    if traffic is not None:
        try:
            traffic.close()
        except Exception as err:  # noqa: BLE001 - reported with the statistics
            error = f"traffic logs not finished: {type(err).__name__}: {err}"
    try:
        stats = writer.close()
    except TelemetryWriterError as err:
        stats = writer.stats
        error = str(err) if error is None else f"{error}; {err}"
    if live is not None:
        with contextlib.suppress(Exception):
            live.close()
    d = asdict(stats)
    d.pop("files", None)
    _output_to(None)  # the parent may remove the empty log once it reads "closed"
    say(kind="closed", stats=d, error=error)
    return ended if error is None and not failed and not traffic_failed else 1


if __name__ == "__main__":
    sys.exit(_child(int(sys.argv[1]), int(sys.argv[2]),
                    sys.argv[3] if len(sys.argv) > 3 else None,
                    int(sys.argv[4]) if len(sys.argv) > 4 else WRITER_NICE))
