"""Opening recorded runs in rerun (``rig view RUN [RUN...]``).

One run: its ``recording.rrd`` opens in the native viewer with the run's blueprint, its plots on
the moment profile's window (found in the run's table). Several runs: the viewer also gets a
*comparison recording* built from the runs' tables, where every run's channels sit under
``/runs/<label>/...`` (one colour per run) and each plot of the paper's Fig. 6/7 overlays the
runs on one time axis, ``profile_time``: time since each run's profile began, so that the
profiles start together (rerun shows one recording per view, so this is how SW and DSR meet on
one plot); the individual recordings (with their 3D scene) are loaded beside it.

Served (``rig view --serve``), the ``rerun --serve-web`` server is started empty and the
recordings are pushed to it over gRPC from this process. Given the files on its command line
instead, rerun 0.41's server kept one thread polling its finished file source at ~100 % of a core
for as long as it ran (``LogReceiverSet::recv`` in a profile; the server memory limit changes
nothing); fed over gRPC it idles at ~0 % (``benchmarks/bench_viewer.py``). The comparison
recording and the ``rerun`` process's log go to a private temporary folder (``tempfile.mkdtemp``,
mode 0700), never to a shared path another user could plant a link at.

Without a display, :func:`open_runs` raises :class:`ViewerUnavailableError` at once; use
:func:`serve_runs` (the web viewer, loopback by default) instead.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import urllib.parse
import uuid
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rig.telemetry._process import (
    RerunProcess,
    connect_host,
    display_problem,
    free_port,
    url_host,
)
from rig.telemetry.channels import channel
from rig.telemetry.errors import RunFolderError, ViewerUnavailableError
from rig.telemetry.files import RRD_NAME
from rig.telemetry.rerun_blueprint import (
    APPLICATION_ID,
    NOT_PLOTTED,
    PAPER_GROUPS,
    SIDE_GROUPS,
    TICK_TIMELINE,
    TIMELINE,
    TITLES,
    ProfileWindow,
    make_blueprint,
    profile_window,
    view_group,
)
from rig.telemetry.rerun_scene import CmgScene
from rig.telemetry.run_folder import Run, load_run
from rig.telemetry.style import lighter, run_colors, run_labels

_REFERENCE_BASES = {"M_ref", "M_ref_u", "M_ref_v", "M_ref_w", "gamma_dot_ref", "u_cmd"}
#: The comparison recording's application id and its aligned timeline.
COMPARE_APPLICATION_ID = f"{APPLICATION_ID}-compare"
PROFILE_TIMELINE = "profile_time"


@dataclass
class ViewerHandle:
    """A viewer we started.

    Attributes:
        process: The ``rerun`` process.
        files: The recordings it was given.
        url: The web viewer's URL (served viewer), else None.
        comparison: The comparison recording, when several runs were opened.
        scratch: Our private temporary folder (the comparison, the log), removed by
            :meth:`stop`.
    """

    process: RerunProcess
    files: list[Path] = field(default_factory=list)
    url: str | None = None
    comparison: Path | None = None
    scratch: Path | None = None

    @property
    def pid(self) -> int:
        """Process id of the viewer/server."""
        return self.process.pid

    def wait(self) -> int:
        """Block until the process exits; return its exit code."""
        return self.process.proc.wait()

    def stop(self) -> None:
        """Stop the process and remove our temporary folder (idempotent)."""
        self.process.stop()
        _remove(self.scratch)
        self.scratch = None


def find_run(path: Path, logs: Path | None = None) -> Path:
    """A run argument as given, or else a run folder of that name in ``logs`` (``$RIG_LOGS``).

    ``rig view 20261217T093410Z_pi_sw`` finds the run in ``logs/`` (or ``$RIG_LOGS``), as
    ``rig logs`` lists it.
    """
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    folder = logs if logs is not None else Path(os.environ.get("RIG_LOGS") or "logs")
    inside = folder / p
    return inside if inside.exists() else p


def recording_path(path: Path) -> Path:
    """``recording.rrd`` of a run folder, or ``path`` itself when it is an ``.rrd`` file.

    Raises:
        RunFolderError: There is no such recording.
    """
    p = Path(path)
    rrd = p / RRD_NAME if p.is_dir() else p
    if not rrd.is_file():
        raise RunFolderError(f"{path}: no rerun recording ({RRD_NAME}) there")
    return rrd


def _entity_name(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in label).strip("_") or "run"


def run_window(run: Run) -> ProfileWindow | None:
    """The moment profile's window of a recorded run (None: no profile ran)."""
    return profile_window(run.get("t"), run.get("phase"), run.meta)


def comparison_blueprint(
    views: dict[str, list[str]], windows: Sequence[ProfileWindow | None]
) -> rrb.Blueprint:
    """The comparison's layout: one view per group, every run in it, on ``profile_time``.

    The plots open on the longest profile (from 0, where every run's profile begins), padded.
    """
    spans = [w.end_s - w.start_s for w in windows if w is not None]
    axis = ProfileWindow(0.0, max(spans)).time_axis() if spans else None
    timeline = PROFILE_TIMELINE if spans else TIMELINE
    left = [rrb.TimeSeriesView(name=TITLES[g], origin="/", contents=views[g], axis_x=axis)
            for g in PAPER_GROUPS if views.get(g)]  # fmt: skip
    right = [rrb.TimeSeriesView(name=TITLES[g], origin="/", contents=views[g], axis_x=axis)
             for g in SIDE_GROUPS if views.get(g)]  # fmt: skip
    root: rrb.Container = (
        rrb.Horizontal(rrb.Vertical(*left), rrb.Vertical(*right), column_shares=[3, 2])
        if left and right
        else rrb.Vertical(*(left or right))
    )
    return rrb.Blueprint(root, rrb.TimePanel(timeline=timeline))


def write_comparison_rrd(
    run_dirs: Sequence[Path], path: Path, *, recording_id: str | None = None
) -> Path:
    """Write one recording with every run's channels overlaid on one time axis.

    Entities ``/runs/<label>/<group>/<column>``; one view per group, holding every run. A run's
    series share its colour (SW blue, DSR red, ...), references in a lighter shade. Three
    timelines: ``time`` and ``tick`` as in the runs, and ``profile_time`` (time since the run's
    profile began; the default, when every run has a profile). The file is written beside
    ``path`` and renamed onto it, so a link at ``path`` is replaced, never followed.

    Raises:
        RunFolderError: A run folder cannot be read.
    """
    runs: list[Run] = [load_run(Path(p)) for p in run_dirs]
    labels: list[str] = []
    for lbl in run_labels(runs):
        name = _entity_name(lbl)
        labels.append(name if name not in labels else f"{name}_{len(labels) + 1}")
    colors = run_colors(runs)
    views: dict[str, list[str]] = defaultdict(list)
    rec = rr.RecordingStream(application_id=COMPARE_APPLICATION_ID, recording_id=recording_id)
    windows = [run_window(run) for run in runs]
    every_window = all(w is not None for w in windows)
    entities: list[_Series] = []
    for run, label, rgb, window in zip(runs, labels, colors, windows, strict=True):
        for col in run.columns:
            if col in NOT_PLOTTED:
                continue
            ch = channel(col)
            ent = f"/runs/{label}/{ch.group}/{col}"
            views[view_group(col)].append(ent)
            entities.append(_Series(ent, col, run, rgb,
                                    window.start_s if window is not None else None))
    blueprint = comparison_blueprint(views, windows if every_window else [])
    path.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".compare-", dir=path.parent))
    try:
        _log_comparison(rec, blueprint, entities, scratch / "compare.rrd")
        os.replace(scratch / "compare.rrd", path)  # a rename replaces a link, never follows it
    finally:
        _remove(scratch)
    return path


@dataclass(frozen=True)
class _Series:
    """One series of the comparison: entity, column, its run, colour, profile start (s)."""

    entity: str
    column: str
    run: Run
    rgb: tuple[int, int, int]
    profile_start_s: float | None


def _log_comparison(
    rec: rr.RecordingStream, blueprint: rrb.Blueprint, entities: list[_Series], path: Path
) -> None:
    rec.set_sinks(rr.FileSink(path), default_blueprint=blueprint)
    for s in entities:
        ch = channel(s.column)
        color = lighter(s.rgb, 0.45) if ch.base in _REFERENCE_BASES else s.rgb
        label = s.entity.split("/")[2]
        rec.log(s.entity, rr.SeriesLines(names=[f"{label} {ch.label}"], colors=[color]),
                static=True)  # fmt: skip
        n = s.run.n_rows
        t = s.run.get("t")
        seq = np.arange(n, dtype=np.int64)
        times = t if t is not None else seq / float(s.run.meta.get("rate_hz", 500.0))
        indexes = [
            rr.TimeColumn(TIMELINE, duration=times),
            rr.TimeColumn(TICK_TIMELINE, sequence=seq),
        ]
        if s.profile_start_s is not None:
            indexes.append(rr.TimeColumn(PROFILE_TIMELINE, duration=times - s.profile_start_s))
        rec.send_columns(
            s.entity, indexes=indexes, columns=rr.Scalars.columns(scalars=s.run[s.column]),
            strict=True,
        )  # fmt: skip
    rec.flush()
    rec.disconnect()


def _private_folder() -> Path:
    """A new temporary folder only we can enter (mode 0700): nobody can plant a link in it."""
    return Path(tempfile.mkdtemp(prefix="cmg-rig-view-"))


def _remove(folder: Path | None) -> None:
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


@dataclass(frozen=True)
class Recording:
    """One recording to show.

    Attributes:
        path: The ``.rrd`` file.
        application_id: Its rerun application id.
        recording_id: Its rerun recording id (from the run's meta), None when unknown.
    """

    path: Path
    application_id: str
    recording_id: str | None


@dataclass
class Opened:
    """What ``rig view`` shows: the recordings (the comparison first) and the runs' blueprint.

    Attributes:
        recordings: The recordings, the comparison (if any) first.
        comparison: The comparison recording, when several runs were given.
        blueprint: The runs' layout opened on their profile's window (None: no run folder
            could be read, e.g. a bare ``.rrd`` file; the file's own blueprint then shows).
        window: That window (the span of every run's profile).
    """

    recordings: list[Recording]
    comparison: Path | None = None
    blueprint: rrb.Blueprint | None = None
    window: ProfileWindow | None = None


def _load_beside(rrd: Path) -> Run | None:
    """The run folder holding ``rrd``, or None when it is not one (a bare ``.rrd``)."""
    try:
        return load_run(rrd.parent, strict_manifest=False)
    except RunFolderError:
        return None


def _has_geometry(run: Run) -> bool:
    try:
        return CmgScene.for_run(tuple(run.columns), run.meta, every=1) is not None
    except ValueError:
        return False


def prepare(paths: Sequence[Path], *, compare: bool, scratch: Path) -> Opened:
    """The recordings to open and the runs' blueprint, on their profile's window.

    The comparison recording (several runs) is written into ``scratch`` and comes first.

    Raises:
        RunFolderError: No run given, or a run has no recording.
    """
    if not paths:
        raise RunFolderError("no run given")
    rrds = [recording_path(Path(p)) for p in paths]
    runs = [_load_beside(r) for r in rrds]
    recordings = [
        Recording(rrd, APPLICATION_ID, None if run is None else _text(run.meta.get("recording_id")))
        for rrd, run in zip(rrds, runs, strict=True)
    ]
    known = [run for run in runs if run is not None]
    window: ProfileWindow | None = None
    for run in known:
        w = run_window(run)
        window = w if window is None else window.union(w)
    blueprint = None
    if known:
        columns = list(dict.fromkeys(c for run in known for c in run.columns))
        blueprint = make_blueprint(columns, with_geometry=any(map(_has_geometry, known)),
                                   window=window)  # fmt: skip
    comparison = None
    if compare and len(rrds) > 1:
        rid = uuid.uuid4().hex
        comparison = write_comparison_rrd([r.parent for r in rrds], scratch / "compare.rrd",
                                          recording_id=rid)  # fmt: skip
        recordings.insert(0, Recording(comparison, COMPARE_APPLICATION_ID, rid))
    return Opened(recordings, comparison, blueprint, window)


def _text(value: object) -> str | None:
    return value if isinstance(value, str) and value else None


def open_runs(
    paths: Sequence[Path],
    *,
    compare: bool = True,
    bind: str = "127.0.0.1",
    startup_check_s: float = 1.5,
) -> ViewerHandle:
    """Open runs (folders or ``.rrd`` files) in one native viewer (detached from this process).

    The viewer reads the comparison recording and the blueprint (``.rbl``) after this returns,
    so their private temporary folder stays (the handle's ``scratch``;
    :meth:`ViewerHandle.stop` removes it); the viewer's log is removed once the viewer has
    started (it writes on to the unlinked file).

    Args:
        paths: Run folders or ``recording.rrd`` files.
        compare: With several runs, add the comparison recording (one time axis).
        bind: Address of the viewer's own gRPC server (loopback by default).
        startup_check_s: How long to watch the viewer for an immediate failure.

    Raises:
        RunFolderError: A run has no recording.
        ViewerUnavailableError: No display here, or the viewer failed to start.
    """
    problem = display_problem()
    if problem is not None:
        raise ViewerUnavailableError(
            f"cannot open the rerun viewer: {problem}. Use `rig view --serve RUN...` (web "
            "viewer) or copy the recording.rrd files to a machine with a display"
        )
    scratch = _private_folder()
    log = scratch / "rerun.log"
    try:
        opened = prepare(paths, compare=compare, scratch=scratch)
        files = [r.path for r in opened.recordings]
        args = [str(f) for f in files]
        if opened.blueprint is not None:
            rbl = scratch / f"{APPLICATION_ID}.rbl"
            opened.blueprint.save(APPLICATION_ID, rbl)
            args.append(str(rbl))  # after the recordings: it replaces their own blueprint
        proc = RerunProcess(["--bind", bind, "--port", "auto", *args], detach=True, log_path=log)
        proc.wait_alive(startup_check_s)
    except BaseException:
        _remove(scratch)
        raise
    log.unlink(missing_ok=True)
    return ViewerHandle(process=proc, files=files, comparison=opened.comparison, scratch=scratch)


def push_recordings(url: str, opened: Opened, *, timeout_s: float = 30.0) -> None:
    """Send the recordings (and the runs' blueprint) to a rerun server at gRPC ``url``.

    Each file goes through a :class:`rerun.RecordingStream` of its own application and recording
    id (rerun's ``.rrd`` importer keeps the file's ids; a stream of other ids would show as an
    empty recording beside it); the runs' blueprint follows the first run's file, so that it is
    the one the viewer makes active.

    Raises:
        ViewerUnavailableError: A recording could not be sent within ``timeout_s``.
    """
    blueprint_sent = opened.blueprint is None
    for r in opened.recordings:
        stream = rr.RecordingStream(
            application_id=r.application_id, recording_id=r.recording_id, send_properties=False
        )
        try:
            stream.set_sinks(rr.GrpcSink(url))
            stream.log_file_from_path(r.path)
            if not blueprint_sent and r.application_id == APPLICATION_ID:
                assert opened.blueprint is not None
                stream.send_blueprint(opened.blueprint, make_active=True, make_default=True)
                blueprint_sent = True
            stream.flush(timeout_sec=timeout_s)
        except Exception as err:  # rerun raises RuntimeError on a flush timeout
            raise ViewerUnavailableError(f"cannot send {r.path} to the viewer server at {url}: "
                                         f"{type(err).__name__}: {err}") from err  # fmt: skip
        finally:
            stream.disconnect()


def serve_runs(
    paths: Sequence[Path],
    *,
    compare: bool = True,
    bind: str = "127.0.0.1",
    grpc_port: int | None = None,
    web_port: int | None = None,
    server_memory_limit: str = "1GiB",
    timeout_s: float = 15.0,
) -> ViewerHandle:
    """Serve runs to a browser: ``rerun --serve-web --bind BIND``, the recordings pushed to it.

    Works without a display. The server starts empty and :func:`push_recordings` sends it the
    recordings over gRPC (files named on its command line kept it at ~100 % of a core while idle,
    see the module's docstring). The handle's ``url`` opens the web viewer;
    :meth:`ViewerHandle.stop` ends the server and removes the private temporary folder of the
    comparison and the log.

    Raises:
        RunFolderError: A run has no recording.
        ViewerUnavailableError: The server did not start, or did not take the recordings.
    """
    scratch = _private_folder()
    proc: RerunProcess | None = None
    try:
        opened = prepare(paths, compare=compare, scratch=scratch)
        grpc_port = grpc_port or free_port(bind)
        web_port = web_port or free_port(bind)
        proc = RerunProcess(
            ["--serve-web", "--bind", bind, "--port", str(grpc_port),
             "--web-viewer-port", str(web_port), "--server-memory-limit", server_memory_limit],
            log_path=scratch / "rerun.log",
        )  # fmt: skip
        host = connect_host(bind)
        proc.wait_listening(host, [grpc_port, web_port], timeout_s=timeout_s)
        grpc = f"rerun+http://{url_host(host)}:{grpc_port}/proxy"
        push_recordings(grpc, opened)
    except BaseException:
        if proc is not None:
            proc.stop()
        _remove(scratch)
        raise
    url = f"http://{url_host(host)}:{web_port}/?url={urllib.parse.quote(grpc, safe='')}"
    return ViewerHandle(
        process=proc, files=[r.path for r in opened.recordings], url=url,
        comparison=opened.comparison, scratch=scratch,
    )  # fmt: skip
