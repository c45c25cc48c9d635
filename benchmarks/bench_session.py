"""The run's own per-tick cost: ``rig run experiment pi --controller dsr --lockstep`` on the mock.

Each run is ``run_request`` of the request the command line makes (experiment ``pi``, controller
``dsr``, rig ``mock``, lockstep, seed 0, the run folder in a temporary directory, deleted after).
It times every call of ``Session.tick`` with ``time.perf_counter``: the session's own work — the
backend's read (the drivers polling the mock's buses), the background-thread and safety checks,
the phase's handler (the estimator and the DSR step in PROFILE), the write of the command and the
telemetry row with its push to the ring. The mock's plant advance is not in it: in lockstep the
loop's wait (``LockstepClock.sleep_until``) advances the plant, before the tick starts. Each tick
is put in the phase the run logged for it, read back from ``telemetry.parquet`` with pyarrow (the
same code on either tree; the count and order of the rows must match the timed calls).

Why not the column ``tick_compute_s``: the session fills it from the run's clock, which in
lockstep is virtual and stands still during a tick, so it is 0 on every row (its largest value is
printed to show it). With a real-time clock it is this same time.

Per phase it prints the median and p99 of the tick time, in wall time and in the loop thread's
CPU time (``time.thread_time``: time spent waiting for a core is not in it, so on a loaded
machine it is the steadier figure), and the whole run's wall and CPU time (``run_request`` from
the request to the written run folder: backend set-up, the ticks, the mock's advance, the files;
the CPU time is this process's, not the telemetry writer process's).

``--baseline PATH`` does the same runs with another checkout of the project (PATH is its root) in
a worker process with ``PYTHONPATH=PATH`` (it checks that its ``rig`` and ``drivers`` came from
PATH), in turn with this process's runs (A B B A …), after one warm-up run per side that is not
counted (the first run of a process imports and warms much). It prints new, old and new/old of
the medians, the median, lowest and highest new/old of the pairs of runs done next to each other
(the figure to trust on a loaded machine), and whether both logged the same phases.

Run: ``python benchmarks/bench_session.py [--runs 3] [--baseline PATH]``. The figures depend on
the machine and its load; nothing here is asserted by the tests.
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

import rig as rig_package
from rig.experiments.runner import RunRequest, run_request
from rig.experiments.session import Phase, Session

sys.path.insert(0, str(Path(__file__).resolve().parent))
from baseline import Baseline, order, ratios, serve  # noqa: E402

#: Filled by the timed ``Session.tick``: (phase before the tick, wall s, thread CPU s) of every
#: call.
_TICKS: list[tuple[int, float, float]] = []


def _instrument() -> None:
    """Wrap ``Session.tick`` (once per process) to time every call."""
    tick: Callable[..., bool] = Session.tick
    if getattr(tick, "_timed", False):
        return
    pc, cpu = time.perf_counter, time.thread_time

    @functools.wraps(tick)
    def timed(self: Session, k: int, t_deadline: float, t_start: float) -> bool:
        phase = int(self.phase)
        c0 = cpu()
        w0 = pc()
        keep_going = tick(self, k, t_deadline, t_start)
        w1 = pc()
        _TICKS.append((phase, w1 - w0, cpu() - c0))
        return keep_going

    timed._timed = True  # type: ignore[attr-defined]
    setattr(Session, "tick", timed)  # noqa: B010 - mypy forbids assigning to a method


def one_run() -> dict[str, Any]:
    """One run of ``pi`` with ``dsr`` in lockstep: its tick times, phases and wall time."""
    _instrument()
    _TICKS.clear()
    with tempfile.TemporaryDirectory(prefix="bench_session_") as out:
        req = RunRequest.from_cli(
            experiment="pi", controller="dsr", rig="mock", backend=None, lockstep=True,
            duration=None, seed=0, out=Path(out), view=False, serve=False, bind="127.0.0.1",
            faults=[])  # fmt: skip
        c0 = time.process_time()
        w0 = time.perf_counter()
        results = run_request(req, echo=lambda s: None)
        wall = time.perf_counter() - w0
        cpu = time.process_time() - c0
        table = pq.read_table(results[0].run_dir / "telemetry.parquet",
                              columns=["phase", "tick_compute_s"])  # fmt: skip
        logged = [int(p) for p in table.column("phase").to_pylist()]
        compute = np.asarray(table.column("tick_compute_s").to_numpy(), dtype=np.float64)
    timed = [p for p, _, _ in _TICKS]
    if timed != logged:
        raise SystemExit(f"bench_session: {len(timed)} timed ticks, {len(logged)} rows, or "
                         "their phases differ")  # fmt: skip
    return {
        "outcome": results[0].outcome,
        "wall_s": wall,
        "cpu_s": cpu,
        "phase": logged,
        "tick_s": [s for _, s, _ in _TICKS],
        "tick_cpu_s": [c for _, _, c in _TICKS],
        "compute_max_s": float(np.nanmax(compute)) if compute.size else float("nan"),
    }


def worker_request(cmd: dict[str, Any]) -> dict[str, Any]:
    """The worker's answer to one ``run`` request."""
    return one_run()


def by_phase(r: dict[str, Any], key: str) -> dict[int, list[float]]:
    """Tick times ``key`` (``tick_s`` or ``tick_cpu_s``) of one run, by phase."""
    out: dict[int, list[float]] = {}
    for p, s in zip(r["phase"], r[key], strict=True):
        out.setdefault(p, []).append(s)
    return out


def p99(xs: list[float]) -> float:
    return float(np.percentile(xs, 99))


def print_table(title: str, key: str, new: list[dict[str, Any]],
                olds: list[dict[str, Any]]) -> None:
    """Per phase (and all ticks): p50 and p99 over every run's ticks; with old runs the ratios."""
    new_ph = [by_phase(r, key) for r in new]
    old_ph = [by_phase(r, key) for r in olds]

    def pick(d: dict[int, list[float]], p: int | None) -> list[float]:
        return d.get(p, []) if p is not None else [x for xs in d.values() for x in xs]

    def pool(per_run: list[dict[int, list[float]]], p: int | None) -> list[float]:
        return [x for d in per_run for x in pick(d, p)]

    if olds:
        print(f"  {title:<18}{'ticks':>6}{'new p50':>9}{'old p50':>9}{'new/old':>8}"
              f"{'per round: median [min-max]':>29}{'new p99':>9}{'old p99':>9}"
              f"{'new/old':>8}")  # fmt: skip
    else:
        print(f"  {title:<18}{'ticks':>6}{'p50':>9}{'p99':>9}")
    rows = [(Phase(p).name, p) for p in sorted(new_ph[0])] + [("all", None)]
    for name, p in rows:
        a = pool(new_ph, p)
        count = len(a) // len(new)
        ma, qa = statistics.median(a), p99(a)
        if not olds:
            print(f"  {name:<18}{count:>6}{ma * 1e6:>9.1f}{qa * 1e6:>9.1f}")
            continue
        b = pool(old_ph, p)
        mb, qb = statistics.median(b), p99(b)
        ra = [statistics.median(pick(d, p)) for d in new_ph]
        rb = [statistics.median(pick(d, p)) for d in old_ph]
        print(f"  {name:<18}{count:>6}{ma * 1e6:>9.1f}{mb * 1e6:>9.1f}{ma / mb:>8.3f}"
              f"{ratios(ra, rb):>29}{qa * 1e6:>9.1f}{qb * 1e6:>9.1f}{qa / qb:>8.3f}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="counted runs per side")
    ap.add_argument("--baseline", type=Path, metavar="PATH",
                    help="root of another checkout whose run to time side by side")  # fmt: skip
    ap.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        serve(args.worker, worker_request)
        return
    old = Baseline(__file__, args.baseline) if args.baseline is not None else None
    print(f"new: {rig_package.__file__}")
    runs: dict[str, list[dict[str, Any]]] = {"new": [], "old": []}
    try:
        if old is not None:
            print(f"old: {old.rig_file}")
            old.ask({"cmd": "run"})  # warm-up
        one_run()  # warm-up
        for _, sides in order(max(1, args.runs)):
            for side in sides:
                if side == "new":
                    runs["new"].append(one_run())
                elif old is not None:
                    runs["old"].append(old.ask({"cmd": "run"}))
    finally:
        if old is not None:
            old.close()
    new, olds = runs["new"], runs["old"]
    per = " per side" if old is not None else ""
    print(f"experiment pi, controller dsr, mock rig, lockstep, seed 0: {len(new)} run(s){per} "
          f"({new[0]['outcome']}, {len(new[0]['phase'])} ticks; {os.cpu_count()} CPUs, load "
          f"average {os.getloadavg()[0]:.1f} at the end)")  # fmt: skip
    if old is not None:
        same = all(r["phase"] == new[0]["phase"] for r in new + olds)
        print(f"  same phases on every tick of every run, new and old: {'yes' if same else 'NO'}")
    print_table("tick wall (us)", "tick_s", new, olds)
    print_table("tick CPU (us)", "tick_cpu_s", new, olds)
    totals = (("whole run wall (s)", "wall_s"), ("whole run CPU (s)", "cpu_s"),
              ("sum of tick walls (s)", "tick_s"), ("sum of tick CPU (s)", "tick_cpu_s"))
    for label, key in totals:
        xa = [float(np.sum(r[key])) for r in new]
        xb = [float(np.sum(r[key])) for r in olds]
        ma = statistics.median(xa)
        if not olds:
            print(f"  {label:<24}{ma:>9.3f}   runs: " + ", ".join(f"{x:.3f}" for x in xa))
            continue
        mb = statistics.median(xb)
        print(f"  {label:<24}{ma:>9.3f}{mb:>9.3f}{ma / mb:>8.3f}{ratios(xa, xb):>29}")
        print("    runs, new: " + ", ".join(f"{x:.3f}" for x in xa)
              + "; old: " + ", ".join(f"{x:.3f}" for x in xb))
    print(f"  largest tick_compute_s in the logs: "
          f"{max(r['compute_max_s'] for r in new + olds):g} s (lockstep: the virtual clock)")
    print("(p50/p99 over the ticks of all runs; 'per round': new/old of the medians of the runs "
          "next to each other; new/old > 1 is slower. CPU: the loop thread's time.thread_time, "
          "which time spent waiting for a core does not count: the figure to trust on a loaded "
          "machine; whole run CPU: this process's, not the telemetry writer's)")


if __name__ == "__main__":
    main()
