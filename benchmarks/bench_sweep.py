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
  goal: ≥ 1.7×), and the sweep's own overhead per run (goal: ≤ 10 %), like with like: the
  workers' time outside their runs (from the same sweep), a run in a forked worker against the
  same run in this process (the two alternating run by run, so the host's drift falls on both
  alike), and the forkserver's start, as a share of the lone run; the CPU time of every
  process the same way; and the whole ``rig sweep`` command's (a new process: its start-up
  before the first run, its end). The definition in :func:`part_speedup`.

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
import subprocess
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


def _timed_job(job: Any, sweep_dir: Path, **kw: Any) -> dict[str, Any]:
    """:func:`rig.sweep.worker.run_job` with the worker's pid and the run's start and end.

    The benchmark's sweeps call this instead (``time.monotonic`` is the machine's clock, the
    same in every process), so that the time a worker spends outside its runs can be split
    into the wait for its first run, the gaps between runs and the wait after its last one.
    The extra keys (``bench_*``) go to the benchmark's scratch sweep folder only.
    """
    from rig.sweep.worker import run_job

    t0 = time.monotonic()
    row = run_job(job, sweep_dir, **kw)
    row.update(bench_pid=float(os.getpid()), bench_t0=t0, bench_t1=time.monotonic())
    return row


@dataclasses.dataclass
class SweepCost:
    """One sweep's time, and where its workers' time went outside the runs (per run, s)."""

    workers: int
    runs: int
    wall_s: float
    cpu_s: float  # every process of the sweep: this one, the forkserver, the workers
    in_run_s: float  # the runs' own wall time (run_job in the worker), mean
    in_run_cpu_s: float
    first_s: float  # worker-s from the sweep's start to each worker's first run, per run
    gaps_s: float  # worker-s between one run's end and the next run's start, per run
    tail_s: float  # worker-s from each worker's last run to the sweep's end, per run

    @property
    def outside_s(self) -> float:
        """Worker-s per run not spent inside a run (the wall time x workers, less the runs)."""
        return self.wall_s * self.workers / self.runs - self.in_run_s

    @property
    def outside_cpu_s(self) -> float:
        """CPU s per run of all the sweep's processes outside the runs."""
        return self.cpu_s / self.runs - self.in_run_cpu_s


def _timed_sweep(points: int, workers: int, out: Path) -> SweepCost:
    """A sweep of the benchmark's jobs, its workers' timeline taken apart."""
    from unittest import mock

    import rig.sweep.execute as execute

    plan = make_plan(_sweep_spec(points))
    c0 = _children_cpu_s()
    p0 = time.process_time()
    m0 = time.monotonic()
    with mock.patch.object(execute, "run_job", _timed_job):
        res = run_sweep(plan, out, Terminal(_drop), workers=workers, keep="metrics")
    m1 = time.monotonic()
    parent_cpu = time.process_time() - p0
    rows = res.rows
    n = len(rows)
    by_pid: dict[float, list[tuple[float, float]]] = {}
    for r in rows:
        by_pid.setdefault(r["bench_pid"], []).append((r["bench_t0"], r["bench_t1"]))
    first = gaps = tail = 0.0
    for spans in by_pid.values():
        spans.sort()
        first += spans[0][0] - m0
        gaps += sum(b[0] - a[1] for a, b in zip(spans, spans[1:], strict=False))
        tail += m1 - spans[-1][1]
    # Workers that ran nothing (a sweep of fewer runs than workers) idled the whole sweep.
    idle = (workers - len(by_pid)) * (m1 - m0)
    return SweepCost(workers, n, m1 - m0, _children_cpu_s() - c0 + parent_cpu,
                     statistics.mean(r["wall_s"] for r in rows),
                     statistics.mean(r["cpu_s"] for r in rows),
                     first / n, gaps / n, (tail + idle) / n)


@dataclasses.dataclass
class CommandCost:
    """One whole ``rig sweep`` command (a new process) on the benchmark's sweep."""

    wall_s: float  # the interpreter's start, rig.cli, the plan, the pool, the runs, the table
    in_run_s: float  # the mean of its runs' own wall time (wall_s of rows.jsonl)
    runs: int
    to_first_s: float  # from the command's start to its first run's (the manifest's start)
    after_last_s: float  # from its last run's end to the command's end


def command_sweep(points: int, workers: int, out: Path,
                  env: dict[str, str] | None = None) -> CommandCost:
    """The whole ``rig sweep`` command on the benchmark's sweep, in a new process."""
    import datetime as dt
    import json

    rig_cmd = Path(sys.executable).parent / "rig"
    cmd = [str(rig_cmd) if rig_cmd.is_file() else "rig", "sweep", "pi", "--controller", "dsr,sw",
           "--set", f"mock.plant.gimbal.coulomb_nm=0:0.3:{points}", "--steady-start",
           "--keep", "metrics", "-j", str(workers), "--out", str(out)]
    u0 = time.time()
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - t0
    u1 = time.time()
    (log,) = out.glob("sweep_*/rows.jsonl")
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    spans = []
    for r in rows:
        m = json.loads((log.parent / r["run_dir"] / "manifest.json").read_text())
        t = dt.datetime.fromisoformat(m["started_utc"]).timestamp()
        spans.append((t, t + r["wall_s"]))
    return CommandCost(wall, statistics.mean(r["wall_s"] for r in rows), len(rows),
                       min(a for a, _ in spans) - u0, u1 - max(b for _, b in spans))


def _paired_runs(points: int, out: Path) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """Each of the benchmark's jobs in a forked worker and here, in turn: (worker, here) rows.

    The worker is a one-process pool of the sweep's own kind (forked from the forkserver,
    :func:`rig.sweep.warm.pool_context`, after :func:`~rig.sweep.worker.init_worker`); the
    runs alternate one by one, so that the host's drift (10-20 % between batches of a few
    seconds here) falls on both alike. One run each side first, not counted (this process's
    first run pays its lazy imports; the worker's, its copy-on-write pages). ``cpu_s`` here
    adds this process's reaped children (none with ``--keep metrics``).
    """
    from concurrent.futures import ProcessPoolExecutor

    from rig.sweep.warm import pool_context
    from rig.sweep.worker import init_worker, run_job

    plan = make_plan(_sweep_spec(points))
    kw: dict[str, Any] = {"steady_start": True, "duration_s": None, "keep": "metrics"}
    pairs = []
    with ProcessPoolExecutor(1, mp_context=pool_context(), initializer=init_worker) as ex:
        ex.submit(run_job, plan.jobs[0], out / "warm-up-worker", **kw).result()
        run_job(plan.jobs[0], out / "warm-up-here", **kw)
        for job in plan.jobs:
            w = ex.submit(run_job, job, out / "worker", **kw).result()
            ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            h = run_job(job, out / "here", **kw)
            ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            h["cpu_s"] += (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
            pairs.append((w, h))
    return pairs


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
    """``-j 1`` against ``-j 2``, and the sweep's own overhead per run, like with like.

    The overhead of a sweep with ``-j J`` (J workers, n runs), as a share of a lone run (the
    same job run here, in this process, alternating with the paired runs in a worker):

    * outside the runs: the sweep's wall time x J / n, less a run's own wall time in that
      sweep (``run_job`` in the worker) — the wait for each worker's first run, the gaps
      between runs (a job's and a row's trip through the pool) and the wait after each
      worker's last run (the other worker's last run, the result, ``sweep.parquet``); taken
      from the same sweep, so the host's drift does not enter;
    * inside the runs: a run in a forked worker against the same run here (the paired runs;
      copy-on-write after the fork and whatever else a worker does differently);
    * the forkserver's start (once per ``rig sweep`` command) x J / n.

    With the CPU time the same, of every process (this one, the forkserver, the workers and
    any child of theirs: a ``--keep metrics`` run has no writer child) against a lone run's
    CPU time (this process's and its children's). Both sides have one run in flight per
    worker; with ``-j 2`` the two runs also share the machine's two vCPUs (and a lone run's
    helper threads no longer have a free core): a run's own time in the ``-j 2`` sweep against
    the ``-j 1`` one is printed beside it, the machine's cost, not the sweep's.
    """
    print(f"== -j 1 against -j 2: {points} points x 2 laws, steady start ==")
    fs_wall, fs_cpu = _start_forkserver()
    if fs_wall:
        print(f"the forkserver's start (once per sweep command; added to both sweeps below): "
              f"{fs_wall:.2f} s, CPU {fs_cpu:.2f} s")
    costs: dict[int, SweepCost] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for j in (1, 2):
            out = Path(tmp) / f"j{j}"
            costs[j] = _timed_sweep(points, j, out)
            shutil.rmtree(out)
        commands = {j: command_sweep(points, j, Path(tmp) / f"cmd{j}") for j in (1, 2)}
        pairs = _paired_runs(points, Path(tmp) / "pairs")
    walls = {j: c.wall_s + fs_wall for j, c in costs.items()}
    print(f"-j 1: {walls[1]:.1f} s; -j 2: {walls[2]:.1f} s; speed-up {walls[1] / walls[2]:.2f}x "
          "(goal >= 1.7x)")
    lone = statistics.mean(h["wall_s"] for _, h in pairs)
    lone_cpu = statistics.mean(h["cpu_s"] for _, h in pairs)
    d_wall = [w["wall_s"] - h["wall_s"] for w, h in pairs]
    d_cpu = [w["cpu_s"] - h["cpu_s"] for w, h in pairs]
    inside, inside_cpu = statistics.mean(d_wall), statistics.mean(d_cpu)
    q = statistics.quantiles(d_wall, n=4) if len(d_wall) > 1 else [inside] * 3
    print(f"{len(pairs)} runs alternating between a forked worker and here: here {lone:.3f} s, "
          f"CPU {lone_cpu:.3f} s a run; in the worker {inside * 1e3:+.0f} ms "
          f"(quartiles {q[0] * 1e3:+.0f} / {q[1] * 1e3:+.0f} / {q[2] * 1e3:+.0f} ms), "
          f"CPU {inside_cpu * 1e3:+.0f} ms")
    print("the sweep's own overhead per run, like with like (the definition: "
          "bench_sweep.part_speedup's docstring):")
    for j, c in costs.items():
        start = fs_wall * j / c.runs
        total = c.outside_s + inside + start
        total_cpu = c.outside_cpu_s + inside_cpu + fs_cpu / c.runs
        print(f"  -j {j}: {total * 1e3:+.0f} ms = {total / lone:+.1%} of a lone run "
              f"(goal <= 10 %): outside the runs {c.outside_s * 1e3:.0f} ms (first run "
              f"{c.first_s * 1e3:.0f}, gaps {c.gaps_s * 1e3:.0f}, after the last "
              f"{c.tail_s * 1e3:.0f}), in the worker {inside * 1e3:+.0f}, the forkserver's "
              f"start {start * 1e3:.0f}; CPU {total_cpu * 1e3:+.0f} ms = "
              f"{total_cpu / lone_cpu:+.1%} (outside the runs {c.outside_cpu_s * 1e3:.0f} ms)")
    for j, cmd in commands.items():
        outside = cmd.wall_s * j / cmd.runs - cmd.in_run_s
        total = outside + inside
        print(f"  the whole `rig sweep -j {j}` command, {cmd.wall_s:.1f} s for {cmd.runs} runs: "
              f"{total * 1e3:+.0f} ms = {total / lone:+.1%} of a lone run: outside the runs "
              f"{outside * 1e3:.0f} ms, in the worker {inside * 1e3:+.0f}; its first run "
              f"started {cmd.to_first_s:.2f} s after the command (the interpreter, rig.cli, the "
              f"plan, the forkserver), it ended {cmd.after_last_s:.2f} s after its last run")
    c1, c2 = costs[1], costs[2]
    print(f"  a run's own time in the -j 2 sweep against the -j 1 sweep (two runs on two vCPUs; "
          f"not interleaved): {c2.in_run_s / c1.in_run_s - 1.0:+.0%} wall, "
          f"{c2.in_run_cpu_s / c1.in_run_cpu_s - 1.0:+.0%} CPU "
          f"({c1.in_run_s:.2f} / {c2.in_run_s:.2f} s)")
    for j, c in costs.items():
        naive = walls[j] * j / c.runs / lone - 1.0
        print(f"  -j {j} as measured before (the sweep's wall time x workers / runs against "
              f"the lone runs, another moment of the host's): {naive:+.0%}")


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
