"""The loop benchmark's attribution of overruns (synthetic marks; no timing is measured)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_loop.py"


def _bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_loop", BENCH)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_an_overrun_is_the_hosts_only_when_its_stolen_time_explains_it() -> None:
    bl = _bench()
    period = 0.5e-3
    marks = bl.RunClock(8)
    # Tick starts (wall, ms) and the thread's CPU clock: tick 2 starts 1.2 ms late after a gap
    # in which the CPU clock stood still (the host); tick 4 is as late with the clock running
    # (the tick's own); tick 6 is as late with the clock still, but the guest switched tasks
    # meanwhile. After each overrun the loop resumes at the next deadline.
    wall = [0.0, 0.5, 2.2, 2.5, 4.2, 4.5, 6.2, 6.5]
    cpu = [0.0, 0.5, 1.0, 1.3, 3.0, 3.3, 3.8, 4.1]
    switches = [0, 0, 0, 0, 0, 0, 1, 1]
    late = np.array([0.0, 0.0, 1.2, 0.0, 1.2, 0.0, 1.2, 0.0]) * 1e-3
    for i in range(8):
        marks.wall[i], marks.cpu[i], marks.switches[i] = wall[i] * 1e-3, cpu[i] * 1e-3, switches[i]
    marks.n = 8
    assert marks.host_overruns(late, period) == 1  # tick 2 only
    marks.cpu[2:] += 1.2e-3  # the clock ran through tick 2's gap too: none is the host's
    assert marks.host_overruns(late, period) == 0
