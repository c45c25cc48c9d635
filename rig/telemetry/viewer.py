"""Opening recorded runs in rerun (``rig view RUN [RUN...]``).

One run: its ``recording.rrd`` opens in the native viewer with the run's blueprint. Several runs:
the viewer also gets a *comparison recording* built from the runs' tables, where every run's
channels sit under ``/runs/<label>/...`` and each plot of the paper's Fig. 6/7 overlays the runs
on one time axis (rerun shows one recording per view, so this is how SW and DSR meet on one
plot); the individual recordings (with their 3D scene) are loaded beside it.

Without a display, :func:`open_runs` raises :class:`ViewerUnavailableError` at once; use
:func:`serve_runs` (the web viewer, loopback by default) instead.
"""

from __future__ import annotations

import hashlib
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
    """

    process: RerunProcess
    files: list[Path] = field(default_factory=list)
    url: str | None = None
    comparison: Path | None = None

    @property
    def pid(self) -> int:
        """Process id of the viewer/server."""
        return self.process.pid

    def wait(self) -> int:
        """Block until the process exits; return its exit code."""
        return self.process.proc.wait()

    def stop(self) -> None:
        """Stop the process (idempotent)."""
        self.process.stop()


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
    series share its colour (SW blue, DSR red, ...), references in a lighter shade.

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
    return path


def _comparison_file(rrds: Sequence[Path]) -> Path:
    key = hashlib.sha1("\n".join(str(p.resolve()) for p in rrds).encode()).hexdigest()[:12]
    return Path(tempfile.gettempdir()) / "cmg-rig-compare" / f"compare-{key}.rrd"


def _files_for(paths: Sequence[Path], compare: bool) -> tuple[list[Path], Path | None]:
    if not paths:
        raise RunFolderError("no run given")
    rrds = [recording_path(Path(p)) for p in paths]
    comparison = None
    if compare and len(rrds) > 1:
        comparison = write_comparison_rrd([r.parent for r in rrds], _comparison_file(rrds))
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
    files, comparison = _files_for(paths, compare)
    proc = RerunProcess(
        ["--bind", bind, "--port", "auto", *(str(f) for f in files)], detach=True
    )
    proc.wait_alive(startup_check_s)
    return ViewerHandle(process=proc, files=files, comparison=comparison)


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
    ends the server.

    Raises:
        RunFolderError: A run has no recording.
        ViewerUnavailableError: The server did not start.
    """
    files, comparison = _files_for(paths, compare)
    grpc_port = grpc_port or free_port(bind)
    web_port = web_port or free_port(bind)
    proc = RerunProcess(
        ["--serve-web", "--bind", bind, "--port", str(grpc_port),
         "--web-viewer-port", str(web_port), *(str(f) for f in files)]
    )  # fmt: skip
    host = connect_host(bind)
    proc.wait_listening(host, [grpc_port, web_port], timeout_s=timeout_s)
    grpc = f"rerun+http://{url_host(host)}:{grpc_port}/proxy"
    url = f"http://{url_host(host)}:{web_port}/?url={urllib.parse.quote(grpc, safe='')}"
    return ViewerHandle(process=proc, files=files, url=url, comparison=comparison)
