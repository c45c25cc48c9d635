"""The real-time section says in its notes what it asked for and what it got."""

from __future__ import annotations

import gc
import sys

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
