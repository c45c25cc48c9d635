"""One run of a sweep, in a worker process: build it, run it, return its row.

:func:`run_job` is what the executor calls (a local process pool's worker, reused for many
runs, or a Dask worker). It never raises: whatever fails (a profile value, the run, the
metrics) becomes the row's ``outcome = "failed"`` with the reason, so one bad point never
stops a sweep. A run that aborts (its safe stop) is ``aborted``, as in ``rig logs``.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import json
import math
import os
import shutil
import signal
import sys
import time
import traceback
from pathlib import Path
from typing import Any

from rig.sweep.spec import BackpackTarget, ExperimentTarget, Job

#: Linux's prctl option that sends a signal to a process when its parent ends.
_PR_SET_PDEATHSIG = 1
#: Marks an earlier attempt's folder on its way out (``runs/000003.stale-4711``).
STALE = ".stale-"
#: What a run folder keeps with ``--keep metrics``.
KEPT_WITH_METRICS = ("manifest.json", "events.jsonl")


def init_worker() -> None:
    """A local pool's worker: Ctrl-C, SIGTERM, SIGHUP are the parent's (they stop the sweep).

    The sweep waits for the runs under way when it stops, so a signal to the whole process group
    must not end them (the parent SIGKILLs its workers on a second signal). Then the warm-up: a
    worker forked from the sweep's forkserver has the run path imported already
    (:mod:`rig.sweep.warm`); one started otherwise imports it here, before its first run.
    """
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_IGN)
    _die_with_parent()
    from rig.sweep.warm import warm_up

    warm_up()


def _die_with_parent() -> None:
    """SIGKILL this worker when its parent ends (Linux; elsewhere nothing).

    The parent is the forkserver, which ends when the sweep's command does, also when that is
    killed outright (SIGKILL): a worker ignores SIGTERM and would otherwise wait for work on
    its queue for ever.
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent ended before the request took effect
        os._exit(1)


def job_dir(sweep_dir: Path, index: int) -> Path:
    """The folder of run ``index``'s run folder (emptied when the run starts again)."""
    return sweep_dir / "runs" / f"{index:06d}"


#: In a run's :func:`job_dir` while it runs: the pid of the worker process running it, so that
#: when a worker dies the sweep can tell whose run took it down (removed when the run ends).
WORKER_PID = "worker.pid"


def worker_of(sweep_dir: Path, index: int, forget: bool = False) -> int | None:
    """The pid of the worker process running run ``index`` (None: not started, or ended).

    ``forget``: remove the note too (the run's worker will not).
    """
    path = job_dir(sweep_dir, index) / WORKER_PID
    try:
        pid = int(path.read_text(encoding="ascii"))
    except (OSError, ValueError):
        return None
    if forget:
        with contextlib.suppress(OSError):
            path.unlink()
    return pid


def run_job(job: Job, sweep_dir: Path, *, steady_start: bool, duration_s: float | None,
            keep: str) -> dict[str, Any]:
    """Run ``job``; its row for sweep.parquet (never raises).

    Args:
        job: The run.
        sweep_dir: The sweep folder (the run folder goes under ``runs/<index>/``).
        steady_start: The mock's steady start.
        duration_s: The profile's duration (None: the profile's).
        keep: ``all`` (the whole run folder) or ``metrics`` (:data:`KEPT_WITH_METRICS`).
    """
    t0 = time.perf_counter()
    c0 = time.process_time()
    row: dict[str, Any] = {"index": job.index, "experiment": job.target.name,
                           "controller": job.controller, "seed": job.seed, **job.values,
                           "outcome": "failed", "reason": None, "run_dir": None}
    metrics: dict[str, Any] = {}
    try:
        parent = job_dir(sweep_dir, job.index)
        if parent.exists():  # an interrupted earlier attempt: its folder is not a result
            _discard(parent)
        parent.mkdir(parents=True)
        (parent / WORKER_PID).write_text(str(os.getpid()), encoding="ascii")
        target = job.target
        if isinstance(target, ExperimentTarget):
            outcome, reason, run_dir, metrics = _run_experiment(
                target, job, parent, steady_start, duration_s, keep)
        elif isinstance(target, BackpackTarget):
            outcome, reason, run_dir, metrics = _run_backpack(target, job, parent, duration_s,
                                                              keep)
        else:  # pragma: no cover - the plan holds only these
            raise TypeError(f"unknown target {target!r}")
        row.update(outcome=outcome, reason=reason, run_dir=str(run_dir.relative_to(sweep_dir)))
        if keep == "metrics":
            for p in run_dir.iterdir():
                if p.name not in KEPT_WITH_METRICS:
                    shutil.rmtree(p) if p.is_dir() else p.unlink()
    except Exception as err:  # noqa: BLE001 - recorded as the run's failure
        row["reason"] = f"{type(err).__name__}: {err}"
        row["traceback"] = traceback.format_exc(limit=6)
    with contextlib.suppress(OSError):
        (job_dir(sweep_dir, job.index) / WORKER_PID).unlink()
    row["wall_s"] = time.perf_counter() - t0
    row["cpu_s"] = time.process_time() - c0  # the worker's threads: steadier than wall_s
    for k, v in metrics.items():
        if isinstance(v, bool) or not isinstance(v, int | float):
            continue
        row[k] = float(v) if math.isfinite(v) else None
    return row


def _discard(folder: Path) -> None:
    """Remove an earlier attempt's folder, though something may still write into it.

    A worker killed in the middle of a run leaves its telemetry writer (a process of its own)
    finishing the files for a moment: the folder is renamed out of the way first (the writer's
    open files go with it), then removed; what the writer adds meanwhile :func:`sweep_leftovers`
    removes at the sweep's end.
    """
    stale = folder.with_name(f"{folder.name}{STALE}{os.getpid()}")
    try:
        folder.rename(stale)
    except OSError:
        stale = folder
    shutil.rmtree(stale, ignore_errors=True)


def sweep_leftovers(sweep_dir: Path) -> None:
    """Remove what :func:`_discard` could not (the sweep's end; never raises)."""
    with contextlib.suppress(OSError):
        for p in (sweep_dir / "runs").glob(f"*{STALE}*"):
            shutil.rmtree(p, ignore_errors=True)


def _run_experiment(target: ExperimentTarget, job: Job, parent: Path, steady_start: bool,
                    duration_s: float | None, keep: str
                    ) -> tuple[str, str | None, Path, dict[str, Any]]:
    from rig.experiments.runner import run_one

    req = target.build(job.values, job.controller, job.seed, steady_start=steady_start,
                       duration_s=duration_s, out=parent, label=job.label())
    if keep == "metrics":  # the files the sweep would delete are not written at all
        req = dataclasses.replace(req, keep="metrics")
    res = run_one(req, job.controller, lambda _line: None)
    return res.outcome, res.reason, res.run_dir, dict(res.metrics)


def _run_backpack(target: BackpackTarget, job: Job, parent: Path, duration_s: float | None,
                  keep: str) -> tuple[str, str | None, Path, dict[str, Any]]:
    from rig.sim.backpack import result_metrics, run_backpack
    from rig.sim.simulate import simulate
    from rig.telemetry.run_folder import make_run_dir

    cfg = target.build(job.values, job.controller, job.seed, steady_start=False,
                       duration_s=duration_s, out=parent, label=job.label())
    if keep == "all":
        report = run_backpack([cfg.controller], seed=cfg.seed, out=parent, base=cfg)
        run = report.runs[0]
        if run.run_dir is None:  # pragma: no cover - run_backpack with out writes one
            raise RuntimeError("the simulation wrote no run folder")
        return "completed", None, run.run_dir, dict(run.metrics)
    result = simulate(cfg)
    metrics = result_metrics(result)
    run_dir = make_run_dir(parent, target.name, job.controller)
    manifest = {"experiment": target.name, "controller": job.controller,
                "outcome": "completed", "reason": None, "seed": cfg.seed, "backend": "sim",
                "config": cfg.model_dump(mode="json"), "metrics": metrics,
                "sweep": {"index": job.index, "values": job.values}}
    (run_dir / "manifest.json").write_text(json.dumps(manifest, indent=1, default=str),
                                           encoding="utf-8")
    return "completed", None, run_dir, dict(metrics)
