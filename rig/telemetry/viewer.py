"""Opening recorded runs in rerun (``rig view RUN [RUN...]``).

One run: its ``recording.rrd`` opens in the native viewer with the run's blueprint. Several runs:
the viewer also gets a *comparison recording* built from the runs' tables, where every run's
channels sit under ``/runs/<label>/...`` and each plot of the paper's Fig. 6/7 overlays the runs
on one time axis (rerun shows one recording per view, so this is how SW and DSR meet on one
plot); the individual recordings (with their 3D scene) are loaded beside it. The comparison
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
from rig.telemetry.channels import GROUPS, channel
from rig.telemetry.errors import RunFolderError, ViewerUnavailableError
from rig.telemetry.files import RRD_NAME
from rig.telemetry.rerun_blueprint import (
    APPLICATION_ID,
    PAPER_GROUPS,
    SIDE_GROUPS,
    TICK_TIMELINE,
    TIMELINE,
)
from rig.telemetry.run_folder import Run, load_run
from rig.telemetry.style import lighter, run_colors, run_labels

_REFERENCE_BASES = {"M_ref", "M_ref_u", "M_ref_v", "M_ref_w", "gamma_dot_ref", "u_cmd"}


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


def write_comparison_rrd(run_dirs: Sequence[Path], path: Path) -> Path:
    """Write one recording with every run's channels overlaid on one time axis.

    Entities ``/runs/<label>/<group>/<column>``; one view per group, holding every run. A run's
    series share its colour (SW blue, DSR red, ...), references in a lighter shade. The file is
    written beside ``path`` and renamed onto it, so a link at ``path`` is replaced, never
    followed.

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
    rec = rr.RecordingStream(application_id=f"{APPLICATION_ID}-compare")
    entities: list[tuple[str, str, Run, tuple[int, int, int]]] = []
    for run, label, rgb in zip(runs, labels, colors, strict=True):
        for col in run.columns:
            if col == "t":
                continue
            ch = channel(col)
            ent = f"/runs/{label}/{ch.group}/{col}"
            views[ch.group].append(ent)
            entities.append((ent, col, run, rgb))
    left = [rrb.TimeSeriesView(name=GROUPS[g], origin="/", contents=views[g])
            for g in PAPER_GROUPS if views.get(g)]  # fmt: skip
    right = [rrb.TimeSeriesView(name=GROUPS[g], origin="/", contents=views[g])
             for g in SIDE_GROUPS if views.get(g)]  # fmt: skip
    root: rrb.Container = (
        rrb.Horizontal(rrb.Vertical(*left), rrb.Vertical(*right), column_shares=[3, 2])
        if left and right
        else rrb.Vertical(*(left or right))
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".compare-", dir=path.parent))
    try:
        _log_comparison(rec, root, entities, scratch / "compare.rrd")
        os.replace(scratch / "compare.rrd", path)  # a rename replaces a link, never follows it
    finally:
        _remove(scratch)
    return path


def _log_comparison(
    rec: rr.RecordingStream,
    root: rrb.Container,
    entities: list[tuple[str, str, Run, tuple[int, int, int]]],
    path: Path,
) -> None:
    rec.set_sinks(
        rr.FileSink(path),
        default_blueprint=rrb.Blueprint(root, rrb.TimePanel(timeline=TIMELINE)),
    )
    for ent, col, run, rgb in entities:
        ch = channel(col)
        color = lighter(rgb, 0.45) if ch.base in _REFERENCE_BASES else rgb
        label = ent.split("/")[2]
        rec.log(ent, rr.SeriesLines(names=[f"{label} {ch.label}"], colors=[color]), static=True)
        n = run.n_rows
        t = run.get("t")
        seq = np.arange(n, dtype=np.int64)
        times = t if t is not None else seq / float(run.meta.get("rate_hz", 500.0))
        rec.send_columns(
            ent,
            indexes=[
                rr.TimeColumn(TIMELINE, duration=times),
                rr.TimeColumn(TICK_TIMELINE, sequence=seq),
            ],
            columns=rr.Scalars.columns(scalars=run[col]),
            strict=True,
        )
    rec.flush()
    rec.disconnect()


def _private_folder() -> Path:
    """A new temporary folder only we can enter (mode 0700): nobody can plant a link in it."""
    return Path(tempfile.mkdtemp(prefix="cmg-rig-view-"))


def _remove(folder: Path | None) -> None:
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


def _files_for(
    paths: Sequence[Path], compare: bool, scratch: Path
) -> tuple[list[Path], Path | None]:
    """The recordings to open, the comparison (written into ``scratch``) first."""
    if not paths:
        raise RunFolderError("no run given")
    rrds = [recording_path(Path(p)) for p in paths]
    comparison = None
    if compare and len(rrds) > 1:
        comparison = write_comparison_rrd([r.parent for r in rrds], scratch / "compare.rrd")
        return [comparison, *rrds], comparison
    return rrds, comparison


def open_runs(
    paths: Sequence[Path],
    *,
    compare: bool = True,
    bind: str = "127.0.0.1",
    startup_check_s: float = 1.5,
) -> ViewerHandle:
    """Open runs (folders or ``.rrd`` files) in one native viewer (detached from this process).

    The viewer reads the comparison recording after this returns, so its private temporary
    folder stays (the handle's ``scratch``; :meth:`ViewerHandle.stop` removes it); the
    viewer's log is removed once the viewer has started (it writes on to the unlinked file).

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
        files, comparison = _files_for(paths, compare, scratch)
        proc = RerunProcess(
            ["--bind", bind, "--port", "auto", *(str(f) for f in files)],
            detach=True, log_path=log,
        )  # fmt: skip
        proc.wait_alive(startup_check_s)
    except BaseException:
        _remove(scratch)
        raise
    log.unlink(missing_ok=True)
    if comparison is None:
        _remove(scratch)
    return ViewerHandle(process=proc, files=files, comparison=comparison,
                        scratch=None if comparison is None else scratch)  # fmt: skip


def serve_runs(
    paths: Sequence[Path],
    *,
    compare: bool = True,
    bind: str = "127.0.0.1",
    grpc_port: int | None = None,
    web_port: int | None = None,
    timeout_s: float = 15.0,
) -> ViewerHandle:
    """Serve runs to a browser: ``rerun --serve-web --bind BIND`` with the recordings.

    Works without a display. The handle's ``url`` opens the web viewer; :meth:`ViewerHandle.stop`
    ends the server and removes the private temporary folder of the comparison and the log.

    Raises:
        RunFolderError: A run has no recording.
        ViewerUnavailableError: The server did not start.
    """
    scratch = _private_folder()
    proc: RerunProcess | None = None
    try:
        files, comparison = _files_for(paths, compare, scratch)
        grpc_port = grpc_port or free_port(bind)
        web_port = web_port or free_port(bind)
        proc = RerunProcess(
            ["--serve-web", "--bind", bind, "--port", str(grpc_port),
             "--web-viewer-port", str(web_port), *(str(f) for f in files)],
            log_path=scratch / "rerun.log",
        )  # fmt: skip
        host = connect_host(bind)
        proc.wait_listening(host, [grpc_port, web_port], timeout_s=timeout_s)
    except BaseException:
        if proc is not None:
            proc.stop()
        _remove(scratch)
        raise
    grpc = f"rerun+http://{url_host(host)}:{grpc_port}/proxy"
    url = f"http://{url_host(host)}:{web_port}/?url={urllib.parse.quote(grpc, safe='')}"
    return ViewerHandle(
        process=proc, files=files, url=url, comparison=comparison, scratch=scratch
    )
