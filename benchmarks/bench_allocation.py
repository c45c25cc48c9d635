"""Time one allocation step: the fast laws against the numpy formulation and, if asked, old code.

For SW and DSR, N = 1 (the rig: Table I 'exp', ω = 0) and N = 2 (the backpack: Table I 'sim', a
falling body with ω ≠ 0), limits on, this times ``law.step`` (``rig.control.allocation``) and
``reference_step`` (``rig.control.reference_impl``: np.linalg.inv of the stacked E, W as the paper
writes them and eq. (19) over the 3^N active sets) on the same random states, checks that both
give the same result, and prints both medians and their ratio.

``--baseline PATH`` also times the step of another checkout of the project (PATH is its root, e.g.
made with ``git worktree add /tmp/old <rev>``) side by side: a worker process runs this same script
with ``PYTHONPATH=PATH`` and times the same states, in rounds interleaved with this process's
(A B B A …, so that the host's load drifts equally on both). It prints the old median, the ratio
new/old of the medians, the median, lowest and highest new/old of the per-round medians (that
median is the figure to trust on a loaded machine), and counts the states on which old and new
results differ in any bit.

Run: ``python benchmarks/bench_allocation.py [--states 200] [--repeat 5] [--baseline PATH]``. The
figures depend on the machine and its load; nothing here is asserted by the tests.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

import rig
from rig.control import (
    TABLE_I_EXP,
    TABLE_I_SIM,
    AllocationLaw,
    CmgState,
    backpack_geometry,
    make_law,
    rig_geometry,
)
from rig.control.reference_impl import reference_step

sys.path.insert(0, str(Path(__file__).resolve().parent))
from baseline import Baseline, serve  # noqa: E402

#: (law, N, params, geometry, peak |M_ref| in N·m, body rate ω ≠ 0) of every case.
CASES = [
    ("sw", 1, TABLE_I_EXP, rig_geometry(), 10.0, False),
    ("dsr", 1, TABLE_I_EXP, rig_geometry(), 10.0, False),
    ("sw", 2, TABLE_I_SIM, backpack_geometry(), 100.0, True),
    ("dsr", 2, TABLE_I_SIM, backpack_geometry(), 100.0, True),
]
#: Calls per state and timing sample.
CALLS = 50


def random_states(
    law: AllocationLaw, count: int, peak_nm: float, body_rate: bool, seed: int
) -> list[tuple[CmgState, np.ndarray]]:
    rng = np.random.default_rng(seed)
    n = law.N
    out = []
    for _ in range(count):
        st = law.new_state()
        st.t = float(rng.uniform(0.0, 2.0))
        st.gamma = rng.uniform(-np.pi, np.pi, n)
        st.gamma_dot = rng.normal(0.0, 3.0, n)
        st.Omega = law.params.Omega_rad_s * rng.uniform(0.95, 1.05, n)
        if body_rate:
            st.omega = rng.normal(0.0, 0.5, 3)
            st.omega_dot = rng.normal(0.0, 2.0, 3)
        M = rng.normal(0.0, 1.0, 3)
        M *= rng.uniform(0.0, peak_nm) / np.linalg.norm(M)
        out.append((st, M))
    return out


def time_per_call(fn: Callable[[], object], calls: int) -> float:
    t0 = time.perf_counter_ns()
    for _ in range(calls):
        fn()
    return (time.perf_counter_ns() - t0) / calls / 1000.0


class Case:
    """One law and N: its states, and a timing round of its step over them [µs per call]."""

    def __init__(self, index: int, n_states: int) -> None:
        name, _, params, geometry, peak, body_rate = CASES[index]
        self.law = make_law(name, params, geometry)
        self.states = random_states(self.law, n_states, peak, body_rate, seed=7)

    def results(self) -> list[list[float]]:
        return [self.law.step(st, M).values.tolist() for st, M in self.states]

    def round(self) -> list[float]:
        step = self.law.step
        return [time_per_call(partial(step, st, M), CALLS) for st, M in self.states]


def handle(cases: dict[int, Case], cmd: dict[str, Any]) -> Any:
    """The worker's answer to one request: a case's results or one timing round."""
    case = cases.setdefault(cmd["case"], Case(cmd["case"], cmd["states"]))
    return case.results() if cmd["cmd"] == "results" else case.round()


def bench(index: int, n_states: int, repeat: int, old: Baseline | None) -> dict[str, float]:
    name, _, params, geometry, _, _ = CASES[index]
    case = Case(index, n_states)
    law = case.law
    ref_out = law.new_result()
    # Agreement on every state, every field.
    worst = 0.0
    clipped = 0
    for st, M in case.states:
        fast = law.step(st, M).values.copy()
        reference_step(name, params, geometry, st, M, ref_out)
        finite = np.isfinite(ref_out.values)
        err = np.abs(fast[finite] - ref_out.values[finite]) / (
            1e-6 + np.abs(ref_out.values[finite])
        )
        worst = max(worst, float(err.max()))
        clipped += law.result.clipped
    out = {"worst": worst, "clipped": clipped / n_states}
    if old is not None:
        old_values = old.ask({"cmd": "results", "case": index, "states": n_states})
        new_values = case.results()
        out["differ"] = sum(
            np.array(a).tobytes() != np.array(b).tobytes()
            for a, b in zip(new_values, old_values, strict=True)
        )
    new_rounds: list[list[float]] = []
    old_rounds: list[list[float]] = []
    ref_samples: list[float] = []
    for r in range(repeat):
        # A B B A ...: either side goes first equally often.
        sides = ("new", "old") if r % 2 == 0 else ("old", "new")
        for side in sides:
            if side == "new":
                new_rounds.append(case.round())
            elif old is not None:
                old_rounds.append(old.ask({"cmd": "round", "case": index, "states": n_states}))
        for st, M in case.states[: max(1, n_states // 10)]:
            ref_samples.append(
                time_per_call(partial(reference_step, name, params, geometry, st, M, ref_out), 2)
            )
    out["new"] = statistics.median(s for rnd in new_rounds for s in rnd)
    out["ref"] = statistics.median(ref_samples)
    if old_rounds:
        out["old"] = statistics.median(s for rnd in old_rounds for s in rnd)
        per_round = [
            statistics.median(a) / statistics.median(b)
            for a, b in zip(new_rounds, old_rounds, strict=True)
        ]
        out["ratio_lo"], out["ratio_hi"] = min(per_round), max(per_round)
        out["ratio_med"] = statistics.median(per_round)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=200, help="random states per case")
    ap.add_argument("--repeat", type=int, default=5, help="passes over the states")
    ap.add_argument("--baseline", type=Path, metavar="PATH",
                    help="root of another checkout whose step to time side by side")  # fmt: skip
    ap.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        cases: dict[int, Case] = {}
        serve(args.worker, partial(handle, cases))
        return
    old = Baseline(__file__, args.baseline) if args.baseline is not None else None
    print(f"new: {rig.__file__}")
    if old is not None:
        print(f"old: {old.rig_file}")
        print(f"{'law':<5} {'N':>2} {'new µs':>8} {'old µs':>8} {'new/old':>8} "
              f"{'per round: median [min-max]':>28} {'differ':>6} {'reference µs':>13} "
              f"{'ref/new':>8} "
              f"{'clipped':>8} {'max rel diff':>13}")  # fmt: skip
    else:
        print(f"{'law':<5} {'N':>2} {'fast µs':>9} {'reference µs':>13} {'ratio':>7} "
              f"{'clipped':>8} {'max rel diff':>13}")  # fmt: skip
    try:
        for index, (name, n, *_) in enumerate(CASES):
            r = bench(index, args.states, args.repeat, old)
            if old is not None:
                print(f"{name:<5} {n:>2} {r['new']:>8.2f} {r['old']:>8.2f} "
                      f"{r['new'] / r['old']:>8.3f} {r['ratio_med']:>9.3f} "
                      f"[{r['ratio_lo']:.3f}-{r['ratio_hi']:.3f}] "
                      f"{r['differ']:>6.0f} {r['ref']:>13.1f} {r['ref'] / r['new']:>7.0f}x "
                      f"{r['clipped']:>7.0%} {r['worst']:>13.1e}")  # fmt: skip
            else:
                print(f"{name:<5} {n:>2} {r['new']:>9.2f} {r['ref']:>13.1f} "
                      f"{r['ref'] / r['new']:>6.0f}x {r['clipped']:>7.0%} "
                      f"{r['worst']:>13.1e}")  # fmt: skip
    finally:
        if old is not None:
            old.close()
    print("(median per step over all states and rounds; limits on; 'clipped': share of states "
          "with an active limit)")  # fmt: skip
    if old is not None:
        print("('per round': new/old of each round's medians, robust to a burst of host load "
              "in one round; 'differ': states whose results differ from the old code's in any "
              "bit)")  # fmt: skip


if __name__ == "__main__":
    main()
