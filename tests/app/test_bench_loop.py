"""The loop benchmark: its attribution of overruns (synthetic marks; no timing is measured) and
its replay of a tick's system calls (what the devices make of the bytes, not how long it took)."""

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
    # meanwhile: the thread waited 1.2 ms for its CPU behind another (the run-queue wait). After
    # each overrun the loop resumes at the next deadline.
    wall = [0.0, 0.5, 2.2, 2.5, 4.2, 4.5, 6.2, 6.5]
    cpu = [0.0, 0.5, 1.0, 1.3, 3.0, 3.3, 3.8, 4.1]
    switches = [0, 0, 0, 0, 0, 0, 1, 1]
    late = np.array([0.0, 0.0, 1.2, 0.0, 1.2, 0.0, 1.2, 0.0]) * 1e-3
    delay = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.2, 1.2]
    for i in range(8):
        marks.wall[i], marks.cpu[i], marks.switches[i] = wall[i] * 1e-3, cpu[i] * 1e-3, switches[i]
        marks.delay[i] = delay[i] * 1e-3
    marks.n = 8
    compute = np.full(8, 0.3e-3)
    for one_wait in (False, True):  # the thread never slept, so the sleep rule plays no part
        assert marks.host_overruns(late, compute, period, 0.0, one_wait) == 1  # tick 2 only
    marks.cpu[2:] += 1.2e-3  # the clock ran through tick 2's gap too: none is the host's
    assert marks.host_overruns(late, compute, period, 0.0, one_wait=False) == 0


def test_a_late_wake_up_is_the_hosts_a_wait_for_the_cpu_or_a_long_run_is_the_ticks() -> None:
    bl = _bench()
    period, spin = 0.5e-3, 0.075e-3
    marks = bl.RunClock(6)
    # Every tick computes 0.2 ms and then sleeps until its spin before the next deadline
    # (0.225 ms asked). Ticks 1, 3 and 5 start 1.1 ms late: tick 1 because the sleep's wake-up
    # came late (the thread neither ran nor waited for the CPU meanwhile: the host's), tick 3
    # because it waited 1.1 ms behind another of the guest's tasks, tick 5 because the thread
    # ran 1.3 ms (both the tick's own).
    wall = [0.0, 1.6, 2.0, 3.6, 4.0, 5.6]
    late = np.array([0.0, 1.1, 0.0, 1.1, 0.0, 1.1]) * 1e-3
    cpu = [0.0, 0.2, 0.4, 0.6, 0.8, 2.1]
    delay = [0.0, 0.0, 0.0, 1.1, 1.1, 1.1]
    for i in range(6):
        marks.wall[i], marks.cpu[i] = wall[i] * 1e-3, cpu[i] * 1e-3
        marks.delay[i], marks.switches[i] = delay[i] * 1e-3, i  # one sleep a tick
    marks.n = 6
    compute = np.full(6, 0.2e-3)
    assert marks.host_overruns(late, compute, period, spin, one_wait=True) == 1  # tick 1
    # With two waits a tick (the in-process mock's advance between them) the sleep asked for
    # is not known: none is provably the host's.
    assert marks.host_overruns(late, compute, period, spin, one_wait=False) == 0
    # Had the loop asked to sleep until the deadline itself (no spin), tick 1 is still the
    # host's: the lateness less the host's time is then exactly zero.
    assert marks.host_overruns(late, compute, period, 0.0, one_wait=True) == 1


def test_the_kernel_part_replays_calls_the_devices_answer() -> None:
    # Part 3's tick is worth its figures only if its system calls are the drivers' own: the
    # requests it writes must be ones the devices answer, on the descriptors they answer on.
    # The encoder's reply to the replayed request must pass its check bits, the ESC must answer
    # its poll, and the drive's cyclic frames must come in on the CAN socket drained. Counts,
    # not times: a loaded machine makes replies late, not absent, over a second.
    bl = _bench()
    out = bl._kernel_rate(500.0, 0.5)
    assert out["encoder_replies"] > 0 and out["encoder_reply_valid"] == 1.0
    assert out["esc_replies"] > 0
    assert out["recv (a frame) per tick"] > 0
    assert out["sendto per tick"] == 1.0  # one set point a tick
    assert out["recv (none left) per tick"] == 1.0  # the drain ends once a tick
