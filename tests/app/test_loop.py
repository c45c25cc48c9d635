"""The real-time section says in its notes what it asked for and what it got."""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import threading

import pytest

from rig.loop import realtime_section


def test_priority_zero_is_noted_and_everything_is_restored():
    switch = sys.getswitchinterval()
    with realtime_section(0, None, enabled=True) as grant:
        assert not gc.isenabled()
        assert abs(sys.getswitchinterval() - 1e-4) < 1e-9
    assert "SCHED_FIFO not requested (loop.realtime_priority = 0)" in grant.notes
    assert sys.getswitchinterval() == switch and gc.isenabled()


def test_lockstep_section_asks_for_nothing():
    with realtime_section(50, 0, enabled=False) as grant:
        pass
    assert not any("SCHED_FIFO" in n or "pinned" in n for n in grant.notes)


def test_hooks_run_at_most_half_a_period_ahead():
    """0.8 ms ahead at 500 Hz; at 2 kHz in the middle of the period (after the previous tick's
    requests have had time to cross the ptys), not right after the previous tick."""
    from rig.clock import RealtimeClock, hook_lead_for

    assert hook_lead_for(500.0) == 8e-4
    assert hook_lead_for(2000.0) == 2.5e-4
    clock = RealtimeClock.for_loop(4000.0, spin_s=1e-4)
    assert clock.hook_lead_s == 1.25e-4 and clock.spin_s == 1e-4


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to choose from")
def test_a_pinned_loop_keeps_the_runs_other_threads_and_children_off_its_cpu() -> None:
    cpu = max(os.sched_getaffinity(0))
    before = os.sched_getaffinity(0)
    seen: dict[str, set[int]] = {}
    ready, go = threading.Event(), threading.Event()

    def other() -> None:
        ready.set()
        go.wait(10.0)
        seen["thread"] = os.sched_getaffinity(0)

    t = threading.Thread(target=other)
    t.start()
    ready.wait(10.0)
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        with realtime_section(0, cpu, enabled=True) as grant:
            assert os.sched_getaffinity(0) == {cpu}
            go.set()
            t.join(10.0)
            assert seen["thread"] == before - {cpu}
            assert os.sched_getaffinity(child.pid) == before - {cpu}
        assert f"pinned to CPU {cpu}" in grant.notes
        assert any(n.startswith("the run's other threads and processes (")
                   and n.endswith(f"kept off CPU {cpu}") for n in grant.notes)
        # All as it was after the section.
        assert os.sched_getaffinity(0) == before
        assert os.sched_getaffinity(child.pid) == before
    finally:
        go.set()
        child.kill()
        child.wait()
