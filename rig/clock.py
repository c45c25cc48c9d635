"""Clocks for the control loop: real time and lockstep (virtual) time.

The loop never calls :func:`time.sleep` or :func:`time.perf_counter` itself; it asks a
:class:`Clock`. Tests and batch runs use :class:`LockstepClock`, where every tick advances virtual
time by exactly one period and runs the registered advance hooks (the mock plant and device
simulators), so two runs with the same seed are identical bit for bit.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable


class Clock(ABC):
    """Time source and sleeper for the loop (seconds, monotonic)."""

    #: True when time is virtual and advances only through :meth:`sleep_until`.
    virtual: bool = False

    @abstractmethod
    def now(self) -> float:
        """Return the current time in seconds."""

    @abstractmethod
    def sleep_until(self, deadline_s: float) -> None:
        """Return at (or as soon as possible after) ``deadline_s``."""


class RealtimeClock(Clock):
    """Wall-clock time with a hybrid sleep-then-spin wait.

    ``time.sleep`` alone wakes 50-250 µs late on a stock kernel; sleeping until ``spin_s`` before
    the deadline and busy-waiting the rest brings the lateness down to a few microseconds.

    Args:
        spin_s: How long before the deadline to stop sleeping and start spinning.
    """

    def __init__(self, spin_s: float = 3e-4) -> None:
        self.spin_s = spin_s
        self._t0 = time.perf_counter()

    def now(self) -> float:
        """Return seconds since the clock was made."""
        return time.perf_counter() - self._t0

    def sleep_until(self, deadline_s: float) -> None:
        """Sleep, then spin, until ``deadline_s``."""
        remaining = deadline_s - self.now()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while self.now() < deadline_s:
            pass


AdvanceHook = Callable[[float], None]


class LockstepClock(Clock):
    """Virtual time: :meth:`sleep_until` jumps to the deadline and runs the advance hooks.

    Each hook is called with the new time, in registration order (the mock rig advances its
    plant and device simulators there). Nothing ever sleeps.

    Args:
        start_s: The initial time.
    """

    virtual = True

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = start_s
        self._hooks: list[AdvanceHook] = []

    def add_hook(self, hook: AdvanceHook) -> None:
        """Run ``hook(t)`` every time virtual time advances."""
        self._hooks.append(hook)

    def now(self) -> float:
        """Return the virtual time."""
        return self._t

    def sleep_until(self, deadline_s: float) -> None:
        """Advance virtual time to ``deadline_s`` (if it is later) and run the hooks."""
        if deadline_s > self._t:
            self._t = deadline_s
            for hook in self._hooks:
                hook(deadline_s)
