"""Helpers shared by the mock-backend tests."""

from __future__ import annotations

from collections.abc import Callable

from rig.clock import LockstepClock
from rig.mock import MockRig


def step(rig: MockRig, ticks: int = 1, before: Callable[[], object] | None = None) -> None:
    """Advance a lockstep rig by ``ticks`` ticks, calling ``before()`` at the start of each."""
    clock = rig.clock
    assert isinstance(clock, LockstepClock)
    for _ in range(ticks):
        if before is not None:
            before()
        clock.sleep_until(round((clock.now() + rig.params.tick_s) * 1e6) / 1e6)
