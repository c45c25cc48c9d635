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

AdvanceHook = Callable[[float], None]


class Clock(ABC):
    """Time source and sleeper for the loop (seconds, monotonic).

    Advance hooks (:meth:`add_hook`) let a simulated world keep pace with the loop: each is called
    with the upcoming deadline before :meth:`sleep_until` returns, on the loop's thread, so the
    world is at the deadline when the loop wakes. A clock without simulated world has no hooks.
    """

    #: True when time is virtual and advances only through :meth:`sleep_until`.
    virtual: bool = False

    def __init__(self) -> None:
        self._hooks: list[AdvanceHook] = []

    def add_hook(self, hook: AdvanceHook) -> None:
        """Run ``hook(deadline)`` in every :meth:`sleep_until`, in registration order."""
        self._hooks.append(hook)

    @abstractmethod
    def now(self) -> float:
        """Return the current time in seconds."""

    @abstractmethod
    def sleep_until(self, deadline_s: float) -> None:
        """Return at (or as soon as possible after) ``deadline_s``."""


def hook_lead_for(rate_hz: float) -> float:
    """How long before each deadline the advance hooks run at ``rate_hz``.

    0.8 ms, but at most half the period: the hooks handle the serial requests the previous tick
    wrote (they need time to cross the kernel's pty worker) and the replies must be readable by
    the deadline, so at high rates the hook sits in the middle of the period. With 0.8 ms at
    2 kHz it ran right after the previous tick, before its requests had arrived.
    """
    return min(8e-4, 0.5 / rate_hz)


class RealtimeClock(Clock):
    """Wall-clock time with a hybrid sleep-then-spin wait.

    ``time.sleep`` alone wakes 50-250 µs late on a stock kernel; sleeping until ``spin_s`` before
    the deadline and busy-waiting the rest brings the lateness down to a few microseconds.
    Advance hooks run ``hook_lead_s`` before the deadline (the mock's plant is computed up to the
    deadline ahead of it, so the loop neither waits for it nor shares the interpreter with a
    thread that would).

    Args:
        spin_s: How long before the deadline to stop sleeping and start spinning.
        hook_lead_s: How long before the deadline the advance hooks run.
    """

    def __init__(self, spin_s: float = 3e-4, hook_lead_s: float = 8e-4) -> None:
        super().__init__()
        self.spin_s = spin_s
        self.hook_lead_s = hook_lead_s
        self._t0 = time.perf_counter()

    @classmethod
    def for_loop(cls, rate_hz: float, spin_s: float = 3e-4) -> RealtimeClock:
        """A clock for a loop at ``rate_hz``: the hooks run ``hook_lead_for(rate_hz)`` ahead."""
        return cls(spin_s=spin_s, hook_lead_s=hook_lead_for(rate_hz))

    def now(self) -> float:
        """Return seconds since the clock was made."""
        return time.perf_counter() - self._t0

    def sleep_until(self, deadline_s: float) -> None:
        """Wait (sleep, then spin) until the hooks are due, run them, wait until ``deadline_s``."""
        if self._hooks:
            self._wait(deadline_s - self.hook_lead_s)
            for hook in self._hooks:
                hook(deadline_s)
        self._wait(deadline_s)

    def _wait(self, until_s: float) -> None:
        remaining = until_s - self.now()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while self.now() < until_s:
            pass


class LockstepClock(Clock):
    """Virtual time: :meth:`sleep_until` jumps to the deadline and runs the advance hooks.

    Each hook is called with the new time, in registration order (the mock rig advances its
    plant and device simulators there). Nothing ever sleeps.

    Args:
        start_s: The initial time.
    """

    virtual = True

    def __init__(self, start_s: float = 0.0) -> None:
        super().__init__()
        self._t = start_s

    def now(self) -> float:
        """Return the virtual time."""
        return self._t

    def sleep_until(self, deadline_s: float) -> None:
        """Advance virtual time to ``deadline_s`` (if it is later) and run the hooks."""
        if deadline_s > self._t:
            self._t = deadline_s
            for hook in self._hooks:
                hook(deadline_s)
