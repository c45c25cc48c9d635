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

Per phase it prints the median and p99 of the tick time, and the whole run's wall time
(``run_request`` from the request to the written run folder: backend set-up, the ticks, the mock's
advance, the telemetry writer's process, the files).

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

#: Filled by the timed ``Session.tick``: (phase before the tick, seconds) of every call.
_TICKS: list[tuple[int, float]] = []


def _instrument() -> None:
    """Wrap ``Session.tick`` (once per process) to time every call."""
    tick: Callable[..., bool] = Session.tick
    if getattr(tick, "_timed", False):
        return
    pc = time.perf_counter

    @functools.wraps(tick)
    def timed(self: Session, k: int, t_deadline: float, t_start: float) -> bool:
        phase = int(self.phase)
        w0 = pc()
        keep_going = tick(self, k, t_deadline, t_start)
        _TICKS.append((phase, pc() - w0))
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
        w0 = time.perf_counter()
        results = run_request(req, echo=lambda s: None)
        wall = time.perf_counter() - w0
        table = pq.read_table(results[0].run_dir / "telemetry.parquet",
                              columns=["phase", "tick_compute_s"])  # fmt: skip
        logged = [int(p) for p in table.column("phase").to_pylist()]
        compute = np.asarray(table.column("tick_compute_s").to_numpy(), dtype=np.float64)
    timed = [p for p, _ in _TICKS]
    if timed != logged:
        raise SystemExit(f"bench_session: {len(timed)} timed ticks, {len(logged)} rows, or "
                         "their phases differ")  # fmt: skip
    return {
        "outcome": results[0].outcome,
        "wall_s": wall,
        "phase": logged,
        "tick_s": [s for _, s in _TICKS],
        "compute_max_s": float(np.nanmax(compute)) if compute.size else float("nan"),
    }


def worker_request(cmd: dict[str, Any]) -> dict[str, Any]:
    """The worker's answer to one ``run`` request."""
    return one_run()


def by_phase(r: dict[str, Any]) -> dict[int, list[float]]:
    """Tick times of one run by phase."""
    out: dict[int, list[float]] = {}
    for p, s in zip(r["phase"], r["tick_s"], strict=True):
        out.setdefault(p, []).append(s)
    return out


def p99(xs: list[float]) -> float:
    return float(np.percentile(xs, 99))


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
    new_ph = [by_phase(r) for r in new]
    old_ph = [by_phase(r) for r in olds]
    phases = sorted(new_ph[0])
    if old is not None:
        same = all(r["phase"] == new[0]["phase"] for r in new + olds)
        print(f"  same phases on every tick of every run, new and old: {'yes' if same else 'NO'}")
        print(f"  {'Session.tick (us)':<18}{'ticks':>6}{'new p50':>9}{'old p50':>9}"
              f"{'new/old':>8}{'per round: median [min-max]':>29}"
              f"{'new p99':>9}{'old p99':>9}{'new/old':>8}")  # fmt: skip
    else:
        print(f"  {'Session.tick (us)':<18}{'ticks':>6}{'p50':>9}{'p99':>9}")
    pooled: dict[str, dict[int, list[float]]] = {"new": {}, "old": {}}
    for side, per_run in (("new", new_ph), ("old", old_ph)):
        for d in per_run:
            for ph, xs in d.items():
                pooled[side].setdefault(ph, []).extend(xs)
    rows: list[tuple[str, int | None]] = [(Phase(p).name, p) for p in phases] + [("all", None)]
    for name, p in rows:
        def get(side: str, d: dict[int, list[float]], p: int | None = p) -> list[float]:
            return d.get(p, []) if p is not None else [x for xs in d.values() for x in xs]

        a = get("new", pooled["new"])
        count = len(a) // len(new)
        if old is None:
            print(f"  {name:<18}{count:>6}{statistics.median(a) * 1e6:>9.1f}"
                  f"{p99(a) * 1e6:>9.1f}")  # fmt: skip
            continue
        b = get("old", pooled["old"])
        ra = [statistics.median(get("new", d)) for d in new_ph]
        rb = [statistics.median(get("old", d)) for d in old_ph]
        ma, mb = statistics.median(a), statistics.median(b)
        qa, qb = p99(a), p99(b)
        print(f"  {name:<18}{count:>6}{ma * 1e6:>9.1f}{mb * 1e6:>9.1f}{ma / mb:>8.3f}"
              f"{ratios(ra, rb):>29}{qa * 1e6:>9.1f}{qb * 1e6:>9.1f}{qa / qb:>8.3f}")  # fmt: skip
    wa = [r["wall_s"] for r in new]
    ta = [sum(r["tick_s"]) for r in new]
    if old is None:
        print(f"  whole run wall time (s): median {statistics.median(wa):.3f} "
              f"(runs: {', '.join(f'{x:.3f}' for x in wa)}); ticks alone "
              f"{statistics.median(ta):.3f}")  # fmt: skip
    else:
        wb = [r["wall_s"] for r in olds]
        tb = [sum(r["tick_s"]) for r in olds]
        for label, xa, xb in (("whole run wall (s)", wa, wb), ("sum of ticks (s)", ta, tb)):
            ma, mb = statistics.median(xa), statistics.median(xb)
            print(f"  {label:<24}{ma:>9.3f}{mb:>9.3f}{ma / mb:>8.3f}{ratios(xa, xb):>29}")
        print("    runs, new: " + ", ".join(f"{x:.3f}" for x in wa)
              + "; old: " + ", ".join(f"{x:.3f}" for x in wb))
    print(f"  largest tick_compute_s in the logs: "
          f"{max(r['compute_max_s'] for r in new + olds):g} s (lockstep: the virtual clock)")
    print("(p50/p99 over the ticks of all runs; 'per round': new/old of the medians of the runs "
          "next to each other; new/old > 1 is slower)")


if __name__ == "__main__":
    main()
