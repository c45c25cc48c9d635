"""The live rerun viewer of a session: the ``rerun`` viewer process and the stream feeding it.

Files never lose data; the live viewer may. :class:`LiveSink` owns a second recording stream with
the *same* recording id as the run's ``recording.rrd`` (:mod:`rig.telemetry.rerun_file`), fed by
its own thread through a bounded queue: when the viewer falls behind (the queue is full, or a
flush of the gRPC sink takes longer than ``LiveOptions.flush_timeout_s``), batches are dropped
and counted (:class:`LiveStats`), and the writer thread never waits for it.

The live plots follow the time cursor (the last
:data:`~rig.telemetry.rerun_blueprint.LIVE_SPAN_S`) until the moment profile begins, then show
its planned window; at the end of the run, its actual window (the blueprint is sent again). A
served viewer can outlive the runs: :func:`rig.telemetry.linger.linger` keeps it serving.
"""

from __future__ import annotations

import contextlib
import math
import queue
import shutil
import tempfile
import threading
import time
import urllib.parse
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from rig.telemetry._process import (
    RerunProcess,
    connect_host,
    display_problem,
    free_port,
    url_host,
)
from rig.telemetry.errors import ViewerUnavailableError
from rig.telemetry.live_types import LiveOptions as LiveOptions  # re-exported
from rig.telemetry.live_types import LiveStats as LiveStats  # re-exported
from rig.telemetry.pacer import TickPacer
from rig.telemetry.rerun_blueprint import (
    APPLICATION_ID,
    WindowTracker,
    live_time_axis,
    make_blueprint,
)
from rig.telemetry.rerun_logger import RerunLogger
from rig.telemetry.ring import FloatArray, TelemetryRing

_Batch = tuple[FloatArray, int]  # (rows, sequence number of the first row)
_Queue = queue.Queue[_Batch | None]  # None: the end of the run


def _consecutive(items: list[_Batch]) -> list[tuple[FloatArray, int, int]]:
    """Join queued ``(rows, first_seq)`` batches that follow each other without a gap."""
    groups: list[tuple[list[FloatArray], int, int]] = []  # (parts, first_seq, next_seq)
    for rows, first_seq in items:
        if groups and groups[-1][2] == first_seq:
            parts, start, _ = groups[-1]
            parts.append(rows)
            groups[-1] = (parts, start, first_seq + rows.shape[0])
        else:
            groups.append(([rows], first_seq, first_seq + rows.shape[0]))
    return [
        (parts[0] if len(parts) == 1 else np.concatenate(parts), start, len(parts))
        for parts, start, _ in groups
    ]


class LiveSink:
    """A live rerun viewer fed from the writer thread, never slowing it and never blocking it.

    Build one with :meth:`serve_web` (``--serve``), :meth:`spawn_viewer` (``--view``) or
    :meth:`connect` (an existing viewer or server); hand it to
    :class:`~rig.telemetry.writer.TelemetryWriter` (which calls :meth:`begin_run`, :meth:`offer`
    and :meth:`end_run`); :meth:`close` it when the session ends. One LiveSink can serve several
    runs in a row: each run is one recording in the viewer.

    Args:
        url: gRPC URL of the server (``rerun+http://HOST:PORT/proxy``).
        process: The ``rerun`` process we started for it, if any.
        web_url: Web viewer URL to show the user (``--serve``).
        own_process: Stop ``process`` on :meth:`close` (served viewer: yes; native viewer: no,
            the window stays open for the user).
        options: Queue length, timeouts and rates (:class:`LiveOptions`).
        scratch: A private folder of ours (the server's log) to remove on :meth:`close`.
    """

    def __init__(
        self,
        url: str,
        *,
        process: RerunProcess | None = None,
        web_url: str | None = None,
        own_process: bool = True,
        options: LiveOptions | None = None,
        scratch: Path | None = None,
    ) -> None:
        self.url = url
        self._scratch = scratch
        self.web_url = web_url
        self.process = process
        self._own_process = own_process
        self.options = opts = options or LiveOptions()
        self._backlog = max(1, opts.backlog_batches)
        self._flush_timeout_s = opts.flush_timeout_s
        self._end_timeout_s = opts.end_timeout_s
        self._min_period_s = opts.min_period_s
        self._geometry_rate_hz = opts.geometry_rate_hz
        self.stats = LiveStats()
        self._queue: _Queue | None = None
        self._thread: threading.Thread | None = None
        self._pacer = TickPacer(None)
        self._stalled = False
        self._window: WindowTracker | None = None
        self._window_news = threading.Event()  # the writer saw the profile begin

    # --- constructors ---------------------------------------------------------------------

    @classmethod
    def serve_web(
        cls,
        *,
        bind: str = "127.0.0.1",
        grpc_port: int | None = None,
        web_port: int | None = None,
        server_memory_limit: str = "1GiB",
        log_path: Path | None = None,
        timeout_s: float = 15.0,
        options: LiveOptions | None = None,
    ) -> LiveSink:
        """Start ``rerun --serve-web --bind BIND`` (gRPC proxy + web viewer) and connect to it.

        ``rr.serve_grpc``/``rr.serve_web_viewer`` of rerun-sdk 0.41 listen on every interface
        and take no address; the CLI does, so the server is the ``rerun`` binary as a child
        process. Ports default to free ones. Its output goes to ``log_path``, else to a private
        temporary folder that :meth:`close` removes (its gist is in any error message).

        Raises:
            ViewerUnavailableError: The server did not start or listen.
        """
        grpc_port = grpc_port or free_port(bind)
        web_port = web_port or free_port(bind)
        scratch = None if log_path is not None else _private_folder()
        proc: RerunProcess | None = None
        try:
            proc = RerunProcess(
                [
                    "--serve-web",
                    "--bind", bind,
                    "--port", str(grpc_port),
                    "--web-viewer-port", str(web_port),
                    "--server-memory-limit", server_memory_limit,
                ],
                log_path=log_path or _log_in(scratch),
            )  # fmt: skip
            host = connect_host(bind)
            proc.wait_listening(host, [grpc_port, web_port], timeout_s=timeout_s)
        except BaseException:
            if proc is not None:
                proc.stop()  # e.g. Ctrl-C while waiting: leave no server behind
            _remove(scratch)
            raise
        url = f"rerun+http://{url_host(host)}:{grpc_port}/proxy"
        web_url = f"http://{url_host(host)}:{web_port}/?url={urllib.parse.quote(url, safe='')}"
        return cls(url, process=proc, web_url=web_url, own_process=True, options=options,
                   scratch=scratch)  # fmt: skip

    @classmethod
    def spawn_viewer(
        cls,
        *,
        bind: str = "127.0.0.1",
        port: int | None = None,
        memory_limit: str = "75%",
        timeout_s: float = 15.0,
        options: LiveOptions | None = None,
    ) -> LiveSink:
        """Open the native viewer (its gRPC server on ``bind``) and connect to it.

        The viewer is detached: it stays open after the run for the user to explore. Its output
        is kept only until it listens (for the error message): the log's private folder is
        removed then, and the viewer writes on to the unlinked file.

        Raises:
            ViewerUnavailableError: No display, or the viewer did not start.
        """
        problem = display_problem()
        if problem is not None:
            raise ViewerUnavailableError(
                f"cannot open the native viewer: {problem}; use --serve (web viewer) instead"
            )
        port = port or free_port(bind)
        scratch = _private_folder()
        try:
            proc = RerunProcess(
                ["--bind", bind, "--port", str(port), "--memory-limit", memory_limit,
                 "--expect-data-soon"],
                detach=True, log_path=_log_in(scratch),
            )  # fmt: skip
            host = connect_host(bind)
            proc.wait_listening(host, [port], timeout_s=timeout_s)
        finally:
            _remove(scratch)
        url = f"rerun+http://{url_host(host)}:{port}/proxy"
        return cls(url, process=proc, own_process=False, options=options)

    @classmethod
    def connect(cls, url: str, *, options: LiveOptions | None = None) -> LiveSink:
        """Stream to an existing viewer or server at gRPC ``url``."""
        return cls(url, process=None, own_process=False, options=options)

    # --- per run (writer thread) ----------------------------------------------------------

    def begin_run(
        self,
        recording_id: str,
        columns: Sequence[str],
        meta: Mapping[str, Any],
        *,
        ring: TelemetryRing | None = None,
    ) -> None:
        """Start the live thread for one run (returns at once).

        The recording stream is opened on the live thread: connecting a gRPC sink to a server
        that does not answer blocks for about 5 s in rerun 0.41, which must not delay the run.

        Args:
            recording_id: The run's recording id (the same as its ``.rrd`` file's).
            columns: The run's columns.
            meta: The run's meta.
            ring: The run's ring: the live thread then works between the loop's ticks
                (:class:`~rig.telemetry.pacer.TickPacer`).
        """
        self.end_run()
        self._stalled = False
        self._window = WindowTracker(columns, meta)
        self._window_news.clear()
        self._queue = queue.Queue(maxsize=self._backlog)
        self._pacer = TickPacer(ring)
        self._thread = threading.Thread(
            target=self._run,
            args=(recording_id, tuple(columns), dict(meta), self._queue, self._pacer),
            name="telemetry-live",
            daemon=True,
        )
        self._thread.start()

    def offer(self, rows: FloatArray, first_seq: int) -> bool:
        """Queue a batch for the viewer without waiting; False (and counted) when dropped."""
        q = self._queue
        self.stats.offered_batches += 1
        if q is None:
            return False
        if self._window is not None and self._window.update(rows):
            self._window_news.set()  # seen here, not on the live thread: a batch may be dropped
        try:
            q.put_nowait((rows, first_seq))
        except queue.Full:
            self.stats.queue_full_batches += 1
            self.stats.queue_full_rows += rows.shape[0]
            return False
        return True

    def end_run(self, timeout_s: float | None = None) -> None:
        """Send what is queued (within ``timeout_s``, default ``end_timeout_s``), close the run."""
        timeout_s = self._end_timeout_s if timeout_s is None else timeout_s
        q, th = self._queue, self._thread
        self._queue = None
        self._thread = None
        if q is None or th is None:
            return
        self._pacer.stop()  # the run's loop has ended: send what is left without waiting
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                q.put(None, timeout=0.05)
                break
            except queue.Full:
                if time.monotonic() > deadline:
                    self._drop_queued(q)
        th.join(max(0.0, deadline - time.monotonic()))
        # a thread still stuck in a gRPC disconnect is a daemon; it cannot hold up the run

    def _drop_queued(self, q: _Queue) -> None:
        with contextlib.suppress(queue.Empty):
            while True:
                item = q.get_nowait()
                if item is not None:
                    self.stats.queue_full_batches += 1
                    self.stats.queue_full_rows += item[0].shape[0]

    def _run(
        self,
        recording_id: str,
        columns: tuple[str, ...],
        meta: dict[str, Any],
        q: _Queue,
        pacer: TickPacer,
    ) -> None:
        try:
            rec = rr.RecordingStream(application_id=APPLICATION_ID, recording_id=recording_id)
            logger = RerunLogger(
                rec, columns, meta, geometry_rate_hz=self._geometry_rate_hz, pacer=pacer
            )
            geometry = logger.has_geometry
            rec.set_sinks(
                rr.GrpcSink(self.url),
                default_blueprint=make_blueprint(
                    columns, with_geometry=geometry, time_axis=live_time_axis()),
            )
            logger.log_static()
        except Exception as err:  # noqa: BLE001 - no live view for this run, the run goes on
            self.stats.last_error = f"cannot open the live stream: {type(err).__name__}: {err}"
            self._dead_run(q)
            return
        stop = False
        last_send = -math.inf
        while not stop:
            item = q.get()
            if item is None:
                break
            # at most one send per min_period_s: fewer, bigger send_columns calls, less GIL time
            wait = last_send + self._min_period_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            items = [item]
            with contextlib.suppress(queue.Empty):
                while True:
                    more = q.get_nowait()
                    if more is None:
                        stop = True
                        break
                    items.append(more)
            for rows, first_seq, n_batches in _consecutive(items):
                pacer.wait_for_tick()
                self._send(rec, logger, rows, first_seq, n_batches)
            if self._window_news.is_set():
                self._window_news.clear()
                self._send_window(rec, columns, geometry, planned=True)
            last_send = time.monotonic()
        self._send_window(rec, columns, geometry, planned=False)
        with contextlib.suppress(Exception):
            rec.flush(timeout_sec=1.0)
        with contextlib.suppress(Exception):
            rec.disconnect()

    def _send(
        self,
        rec: rr.RecordingStream,
        logger: RerunLogger,
        rows: FloatArray,
        first_seq: int,
        n_batches: int,
    ) -> None:
        if self._stalled:
            try:
                rec.flush(timeout_sec=0.02)
                self._stalled = False
            except Exception:  # noqa: BLE001 - rerun raises RuntimeError on timeout
                self.stats.stalled_batches += n_batches
                self.stats.stalled_rows += rows.shape[0]
                return
        try:
            logger.log_batch(rows, first_seq)
            self.stats.sent_batches += n_batches
        except Exception as err:  # noqa: BLE001 - the live view must never stop a run
            self.stats.errors += n_batches
            self.stats.last_error = f"{type(err).__name__}: {err}"
            return
        try:
            rec.flush(timeout_sec=self._flush_timeout_s)
        except Exception as err:  # noqa: BLE001
            self._stalled = True
            self.stats.stalls += 1
            self.stats.last_error = f"{type(err).__name__}: {err}"

    def _send_window(
        self, rec: rr.RecordingStream, columns: Sequence[str], geometry: bool, *, planned: bool
    ) -> None:
        """Send the blueprint of the profile's window (planned, or as it ran), if one began."""
        window = None if self._window is None else self._window.window(planned=planned)
        if window is None:
            return
        try:
            rec.send_blueprint(make_blueprint(columns, with_geometry=geometry, window=window))
        except Exception as err:  # noqa: BLE001 - the live view must never stop a run
            self.stats.last_error = f"blueprint: {type(err).__name__}: {err}"

    def _dead_run(self, q: _Queue) -> None:
        """Swallow (and count) the batches of a run whose live stream could not be opened."""
        while True:
            item = q.get()
            if item is None:
                return
            self.stats.stalled_batches += 1
            self.stats.stalled_rows += item[0].shape[0]

    # --- session --------------------------------------------------------------------------

    @property
    def viewer_pid(self) -> int | None:
        """Pid of the ``rerun`` process we started, if any."""
        return None if self.process is None else self.process.pid

    def wait_server(self) -> int | None:
        """Block until the server we started exits; its exit code (None: we started none).

        Ctrl-C (``KeyboardInterrupt``) interrupts the wait.
        """
        if self.process is None or not self._own_process:
            return None
        return self.process.proc.wait()

    def describe(self) -> str:
        """One line for the user: where to look."""
        if self.web_url is not None:
            return f"rerun web viewer: {self.web_url}"
        return f"rerun viewer at {self.url}"

    def close(self) -> None:
        """End the current run, stop the server we own, remove its log (idempotent)."""
        self.end_run()
        if self.process is not None and self._own_process:
            self.process.stop()
        _remove(self._scratch)
        self._scratch = None

    def __enter__(self) -> LiveSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _private_folder() -> Path:
    """A new temporary folder only we can enter (mode 0700), for a ``rerun`` process's log."""
    return Path(tempfile.mkdtemp(prefix="cmg-rig-rerun-"))


def _log_in(folder: Path | None) -> Path | None:
    return None if folder is None else folder / "rerun.log"


def _remove(folder: Path | None) -> None:
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)
