"""Time one allocation step: the fast laws against the straightforward numpy formulation.

For SW and DSR, N = 1 (the rig: Table I 'exp', ω = 0) and N = 2 (the backpack: Table I 'sim', a
falling body with ω ≠ 0), limits on, this times ``law.step`` (``rig.control.laws``) and
``reference_step`` (``rig.control.reference_impl``: np.linalg.inv of the stacked E, W as the paper
writes them and eq. (19) over the 3^N active sets) on the same random states, checks that both
give the same result, and prints both medians and their ratio.

Run: ``python benchmarks/bench_allocation.py [--states 200] [--repeat 7]``. The figures depend on
the machine and its load; nothing here is asserted by the tests.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from functools import partial

import numpy as np

from rig.control import (
    TABLE_I_EXP,
    TABLE_I_SIM,
    AllocationLaw,
    CmgState,
    ControlParams,
    backpack_geometry,
    make_law,
    rig_geometry,
)
from rig.control.geometry import CmgGeometry
from rig.control.reference_impl import reference_step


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


def bench(
    name: str,
    params: ControlParams,
    geometry: CmgGeometry,
    peak_nm: float,
    body_rate: bool,
    n_states: int,
    repeat: int,
) -> tuple[float, float, float, float]:
    law = make_law(name, params, geometry)
    states = random_states(law, n_states, peak_nm, body_rate, seed=7)
    ref_out = law.new_result()
    # Agreement on every state, every field.
    worst = 0.0
    clipped = 0
    for st, M in states:
        fast = law.step(st, M).values.copy()
        reference_step(name, params, geometry, st, M, ref_out)
        finite = np.isfinite(ref_out.values)
        err = np.abs(fast[finite] - ref_out.values[finite]) / (
            1e-6 + np.abs(ref_out.values[finite])
        )
        worst = max(worst, float(err.max()))
        clipped += law.result.clipped
    fast_samples: list[float] = []
    ref_samples: list[float] = []
    for _ in range(repeat):
        for st, M in states:
            fast_samples.append(time_per_call(partial(law.step, st, M), 50))
        for st, M in states[: max(1, n_states // 10)]:
            ref_samples.append(
                time_per_call(partial(reference_step, name, params, geometry, st, M, ref_out), 2)
            )
    return (
        statistics.median(fast_samples),
        statistics.median(ref_samples),
        worst,
        clipped / n_states,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=200, help="random states per case")
    ap.add_argument("--repeat", type=int, default=5, help="passes over the states")
    args = ap.parse_args()
    cases = [
        ("sw", 1, TABLE_I_EXP, rig_geometry(), 10.0, False),
        ("dsr", 1, TABLE_I_EXP, rig_geometry(), 10.0, False),
        ("sw", 2, TABLE_I_SIM, backpack_geometry(), 100.0, True),
        ("dsr", 2, TABLE_I_SIM, backpack_geometry(), 100.0, True),
    ]
    print(f"{'law':<5} {'N':>2} {'fast µs':>9} {'reference µs':>13} {'ratio':>7} "
          f"{'clipped':>8} {'max rel diff':>13}")  # fmt: skip
    for name, n, params, geometry, peak, body_rate in cases:
        fast, ref, worst, clipped = bench(
            name, params, geometry, peak, body_rate, args.states, args.repeat
        )
        print(f"{name:<5} {n:>2} {fast:>9.2f} {ref:>13.1f} {ref / fast:>6.0f}x "
              f"{clipped:>7.0%} {worst:>13.1e}")  # fmt: skip
    print("(median per step over all states; limits on; 'clipped': share of states with an "
          "active limit)")  # fmt: skip


if __name__ == "__main__":
    main()
