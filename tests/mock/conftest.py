"""Fixtures for the mock-backend tests: rigs and driver ports that are always closed.

The autouse fixture fails a test that leaves a pty, socket, pipe, virtual CAN channel or
simulator thread behind (after the other fixtures have closed what they made). ``make_rig`` runs
each test that uses it on both serial links (``pty`` and ``socket``, see
:mod:`rig.mock.serial_sim`).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterator
from typing import Any, Literal

import can
import pytest
from can.interfaces import virtual

from rig.clock import LockstepClock
from rig.mock import MockRig, MockRigParams


def _open_fds() -> dict[int, str]:
    out: dict[int, str] = {}
    for name in os.listdir("/proc/self/fd"):
        try:
            out[int(name)] = os.readlink(f"/proc/self/fd/{name}")
        except OSError:
            pass
    return out


@pytest.fixture(autouse=True)
def no_leaks() -> Iterator[None]:
    """Fail the test if it leaked a pty, a socket, a pipe, a virtual channel or a thread."""
    fds = _open_fds()
    yield
    # A run's writer child waits for the next run on two pipes (by design): end it here.
    from rig.telemetry.process_writer import release_spare

    release_spare()
    new = {fd: target for fd, target in _open_fds().items()
           if fd not in fds and ("pts" in target or "ptmx" in target or "pipe:" in target
                                      or "socket:" in target)}
    channels = [c for c in virtual.channels if str(c).startswith(("cmg-mock-", "mock-test-"))]
    threads = [t.name for t in threading.enumerate() if t.name.startswith("mock-")
               and t.is_alive()]
    assert not new, f"test left descriptors open: {new}"
    assert not channels, f"test left virtual CAN channels open: {channels}"
    assert not threads, f"test left simulator threads running: {threads}"


class RigFactory:
    """Makes mock rigs (and driver-side buses) and closes them all at teardown."""

    def __init__(self, serial_link: Literal["pty", "socket"] = "pty") -> None:
        self.serial_link = serial_link
        self.rigs: list[MockRig] = []
        self.buses: list[can.BusABC] = []
        self.closers: list[Callable[[], None]] = []

    def __call__(self, params: MockRigParams | None = None, *, seed: int | None = 1,
                 clock: Any = "lockstep", faults: Any = ()) -> MockRig:
        clk = LockstepClock() if clock == "lockstep" else clock
        link = None if params is not None and params.serial_link != "auto" else self.serial_link
        rig = MockRig(params, seed=seed, clock=clk, faults=faults, serial_link=link)
        self.rigs.append(rig)
        return rig.start()

    def bus(self, rig: MockRig) -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=rig.can_channel)
        self.buses.append(bus)
        return bus

    def close_later(self, fn: Callable[[], None]) -> None:
        self.closers.append(fn)

    def close(self) -> None:
        for fn in reversed(self.closers):
            fn()
        for bus in self.buses:
            bus.shutdown()
        for rig in self.rigs:
            rig.close()


@pytest.fixture(params=["pty", "socket"])
def make_rig(request: pytest.FixtureRequest) -> Iterator[RigFactory]:
    """``make_rig(params, seed=..., clock=..., faults=...)`` → a started MockRig, on each link."""
    factory = RigFactory(request.param)
    yield factory
    factory.close()
