"""Benchmark: a whole lockstep ``rig run experiment pi`` beside the mock alone, and ``rig sweep``.

Three parts (``--part``, default all):

* ``run``: one whole lockstep run of ``pi`` per law (preflight, arming, move, spin-up, profile,
  arrest, spin-down, the run folder and its metrics), in this process, on the serial link the
  mock backend uses in lockstep (``memory``) and on ``pty`` pairs; beside it
  ``benchmarks/bench_mock.py``'s run of the mock alone (its ``pump`` mode, a do-nothing
  controller, ptys), so that the share of the mock's protocol path shows. Prints simulated
  seconds per wall second (the goal: 12×) and µs per tick.
* ``sweep``: a sweep of ``pi`` from the steady start, ``--points`` values of the gimbal's
  Coulomb friction × SW and DSR (100 runs by default), with ``-j 2``; the goal: ≤ 60 s.
* ``speedup``: the same sweep of ``--speedup-points`` points with ``-j 1`` and ``-j 2`` (the
  goal: ≥ 1.7×), and the sweep's overhead per run: the sweep's wall time × workers / runs
  against the same runs (the same jobs: values, seeds, ``--keep metrics``, steady start) run
  one by one in this process after a warm-up run (goal: ≤ 10 %).

    python benchmarks/bench_sweep.py [--part run|sweep|speedup] [--points 50] [--repeat 1]

Wall-clock figures depend on the machine's load (the vCPU time the host took away is printed
as ``steal``); the load average is printed at the start and the end. The CPU time of the sweep's
worker processes (``getrusage`` of the finished children) and of the warm runs is printed too:
on a machine shared with other jobs it is the steadier figure.
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import os
import resource
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Literal

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_mock  # noqa: E402
from machine import steal_s  # noqa: E402

from rig.experiments.runner import RunRequest, run_one  # noqa: E402
from rig.sweep.cli import build_spec  # noqa: E402
from rig.sweep.execute import run_sweep  # noqa: E402
from rig.sweep.spec import make_plan  # noqa: E402
from rig.terminal import Terminal  # noqa: E402


def _drop(_line: str) -> None:
    """A console that prints nothing."""



def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def whole_run(out: Path, controller: str, link: str | None, steady: bool = False,
              keep: Literal["all", "metrics"] = "all") -> dict[str, float]:
    """One whole lockstep run of ``pi``; simulated s per wall s and µs per tick.

    ``keep = "metrics"``: the files of a sweep's ``--keep metrics`` run only (where the
    checkout knows it; else a whole run folder).
    """
    req = RunRequest.from_cli(experiment="pi", controller=controller, rig="mock", out=out)
    rig = req.rig
    if link is not None:
        b = rig.backend
        rig = rig.model_copy(update={"backend": b.model_copy(update={"serial_link": link})})
    if steady:
        rig = rig.with_steady_start(req.experiment.start_angle_rad)
    req = dataclasses.replace(req, rig=rig)
    if keep != "all" and "keep" in {f.name for f in dataclasses.fields(req)}:
        req = dataclasses.replace(req, keep=keep)
    stolen = steal_s()
    c0 = time.process_time()
    t0 = time.perf_counter()
    res = run_one(req, controller, _drop)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    import json

    m = json.loads((res.run_dir / "manifest.json").read_text())
    sim_s = m["phases"][-1]["t"]
    ticks = m["telemetry"]["rows"]
    return {"sim_s": sim_s, "wall_s": wall, "factor": sim_s / wall, "cpu_factor": sim_s / cpu,
            "us_per_tick": wall / ticks * 1e6, "steal_s": steal_s() - stolen,
            "outcome": 1.0 if res.outcome == "completed" else 0.0}


def part_run(repeat: int, controllers: tuple[str, ...] = ("dsr", "sw")) -> None:
    print("== a whole lockstep run of pi (run_one in this process), beside bench_mock.py ==")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        whole_run(out, "dsr", None, steady=True)  # warm-up: imports, first allocations
        rows: list[tuple[str, dict[str, float]]] = []
        for _ in range(repeat):
            for link in ("memory", "pty"):
                for c in controllers:
                    rows.append((f"rig run pi --controller {c} [{link}]",
                                 whole_run(out, c, link)))
            mock = bench_mock.run(10.0, None, False, threads=False)
            rows.append(("bench_mock.py pump mode, 10 s [pty]",
                         {"sim_s": mock["sim_s"], "wall_s": mock["wall_s"],
                          "factor": mock["realtime_factor"], "cpu_factor": mock["cpu_factor"],
                          "us_per_tick": mock["tick_us_mean"],
                          "steal_s": mock["steal_ms"] / 1e3, "outcome": 1.0}))
    print(f"{'':44} {'sim s':>7} {'wall s':>7} {'x real':>7} {'x CPU':>7} {'us/tick':>8} "
          f"{'steal s':>8}")
    for name, r in rows:
        print(f"{name:44} {r['sim_s']:7.2f} {r['wall_s']:7.2f} {r['factor']:7.2f} "
              f"{r['cpu_factor']:7.2f} {r['us_per_tick']:8.1f} {r['steal_s']:8.2f}")
    print("x CPU: simulated s per s of this process's CPU time (less sensitive to the host's "
          "load than x real)")


def _forkserver_cpu_s() -> float:
    """CPU time of the forkserver and of the workers it forked and reaped (0 without one).

    A sweep's workers are the forkserver's children, not this process's (rig.sweep.warm), so
    ``getrusage(RUSAGE_CHILDREN)`` here does not see them; ``/proc/<pid>/stat`` gives the
    forkserver's own and its reaped children's CPU time (utime, stime, cutime, cstime).
    """
    from multiprocessing import forkserver

    pid = getattr(forkserver._forkserver, "_forkserver_pid", None)
    if pid is None:
        return 0.0
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return 0.0
    fields = stat.rsplit(")", 1)[1].split()
    return sum(int(f) for f in fields[11:15]) / os.sysconf("SC_CLK_TCK")


def _children_cpu_s() -> float:
    """CPU time of this process's reaped children and of the forkserver's (the workers)."""
    # The pool's workers count once they are reaped (run_sweep does not wait for them).
    t_end = time.monotonic() + 60.0
    while multiprocessing.active_children() and time.monotonic() < t_end:
        time.sleep(0.05)
    time.sleep(0.2)  # the forkserver reaps its children on SIGCHLD
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime + _forkserver_cpu_s()


def _sweep_spec(points: int) -> Any:
    spec, _, _ = build_spec("pi", controller="dsr,sw",
                            sets=[f"mock.plant.gimbal.coulomb_nm=0:0.3:{points}"], seeds=None,
                            random_n=None, random_seed=None, steady_start=True, duration=None,
                            rig=None, max_runs=None, keep="metrics")
    return spec


def _sweep(points: int, workers: int, out: Path) -> tuple[float, list[dict[str, Any]], float]:
    """The sweep's wall time, its rows, and its workers' CPU time (the pool has ended)."""
    plan = make_plan(_sweep_spec(points))
    c0 = _children_cpu_s()
    t0 = time.perf_counter()
    res = run_sweep(plan, out, Terminal(_drop), workers=workers, keep="metrics")
    wall = time.perf_counter() - t0
    return wall, res.rows, _children_cpu_s() - c0


def part_sweep(points: int) -> None:
    print(f"== rig sweep pi: {points} points x 2 laws, steady start, -j 2 ==")
    with tempfile.TemporaryDirectory() as tmp:
        stolen = steal_s()
        wall, rows, cpu = _sweep(points, 2, Path(tmp))
        ok = sum(r["outcome"] == "completed" for r in rows)
        print(f"{len(rows)} runs ({ok} completed) in {wall:.1f} s (goal <= 60 s for 100); "
              f"median run {statistics.median(r['wall_s'] for r in rows):.2f} s; steal "
              f"{steal_s() - stolen:.1f} s; workers' CPU {cpu:.1f} s "
              f"({cpu / len(rows):.2f} s a run: the wall time two free vCPUs would give is "
              f"{cpu / 2:.1f} s)")


def _warm_runs(points: int, out: Path) -> list[dict[str, Any]]:
    """The sweep's own jobs (same values, seeds, keep, steady start) run here, one by one.

    After one run not counted (this process's first run pays its lazy imports, as a worker's
    first run did before the forkserver). Each row has the run's ``wall_s`` and ``cpu_s``.
    """
    from rig.sweep.worker import run_job

    plan = make_plan(_sweep_spec(points))
    kw: dict[str, Any] = {"steady_start": True, "duration_s": None, "keep": "metrics"}
    run_job(plan.jobs[0], out / "warm-up", **kw)
    rows = []
    for job in plan.jobs:
        c0 = time.process_time()
        row = run_job(job, out, **kw)
        row.setdefault("cpu_s", time.process_time() - c0)  # a checkout without cpu_s
        rows.append(row)
    return rows


def _start_forkserver() -> tuple[float, float]:
    """Start the sweeps' forkserver (where the checkout has one); its wall and CPU time.

    It is started once per process and kept, so the first sweep here would pay its start (the
    run path's imports, once) and the second not: it is started before both, and its cost is
    added to each sweep's figures (a ``rig sweep`` command pays it once).
    """
    try:
        from rig.sweep.warm import pool_context
    except ImportError:  # the spawn pool of before: each worker pays its own start
        return 0.0, 0.0
    c0 = _children_cpu_s()
    t0 = time.perf_counter()
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=pool_context()) as ex:
        ex.submit(os.getpid).result()
    return time.perf_counter() - t0, _children_cpu_s() - c0


def part_speedup(points: int) -> None:
    print(f"== -j 1 against -j 2: {points} points x 2 laws, steady start ==")
    walls: dict[int, float] = {}
    cpus: dict[int, float] = {}
    in_run: dict[int, tuple[float, float | None]] = {}
    fs_wall, fs_cpu = _start_forkserver()
    if fs_wall:
        print(f"the forkserver's start (once per sweep command; added to both sweeps below): "
              f"{fs_wall:.2f} s, CPU {fs_cpu:.2f} s")
    with tempfile.TemporaryDirectory() as tmp:
        for j in (1, 2):
            out = Path(tmp) / f"j{j}"
            wall, rows, cpu = _sweep(points, j, out)
            walls[j] = wall + fs_wall
            cpus[j] = cpu + fs_cpu
            cpu_in = [r["cpu_s"] for r in rows if r.get("cpu_s") is not None]
            in_run[j] = (statistics.mean(r["wall_s"] for r in rows),
                         statistics.mean(cpu_in) if cpu_in else None)
            shutil.rmtree(out)
        warm = _warm_runs(points, Path(tmp) / "here")
    bare = statistics.mean(r["wall_s"] for r in warm)
    bare_cpu = statistics.mean(r["cpu_s"] for r in warm)
    n = 2 * points
    print(f"-j 1: {walls[1]:.1f} s; -j 2: {walls[2]:.1f} s; speed-up {walls[1] / walls[2]:.2f}x "
          "(goal >= 1.7x)")
    print(f"the same {n} runs here, one by one after a warm-up run: {bare:.2f} s a run, "
          f"CPU {bare_cpu:.2f} s")
    for j in (1, 2):
        share = walls[j] * j / n / bare - 1.0
        w_in, c_in = in_run[j]
        inside = (f"{w_in:.2f} s" if c_in is None else f"{w_in:.2f} s, CPU {c_in:.2f} s")
        print(f"-j {j}: {walls[j] * j / n:.2f} s of a worker per run against {bare:.2f} s "
              f"here: overhead {share:+.0%} (goal <= 10 %); CPU {cpus[j] / n:.2f} s a run "
              f"(workers and forkserver) against {bare_cpu:.2f} s here: "
              f"{cpus[j] / n / bare_cpu - 1.0:+.0%}; the run inside the worker {inside}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("run", "sweep", "speedup", "all"), default="all")
    ap.add_argument("--points", type=int, default=50, help="sweep points (x 2 laws)")
    ap.add_argument("--speedup-points", type=int, default=10, help="points of the -j 1/-j 2 test")
    ap.add_argument("--repeat", type=int, default=1, help="repeats of the run part")
    ap.add_argument("--controller", default="dsr,sw", help="laws of the run part")
    args = ap.parse_args()
    print(f"load average at start: {_load()} ({os.cpu_count()} CPUs)")
    if args.part in ("run", "all"):
        part_run(args.repeat, tuple(args.controller.split(",")))
    if args.part in ("sweep", "all"):
        part_sweep(args.points)
    if args.part in ("speedup", "all"):
        part_speedup(args.speedup_points)
    print(f"load average at the end: {_load()}")


if __name__ == "__main__":
    main()
