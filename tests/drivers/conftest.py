"""Fixtures for the driver tests: virtual CAN buses and raw pty pairs, each checked for closure."""

from __future__ import annotations

import itertools
import os
import tty
from collections.abc import Callable, Iterator

import can
import pytest
import serial

_counter = itertools.count()


class Resources:
    """Every bus, port and fd a test opened, so the autouse check can find leaks."""

    def __init__(self) -> None:
        self.buses: list[can.BusABC] = []  # handed to drivers: must be closed by them
        self.peer_buses: list[can.BusABC] = []  # the tests' own side: closed here
        self.ports: list[serial.Serial] = []
        self.fds: list[int] = []

    def channel(self) -> str:
        return f"drivers-test-{os.getpid()}-{next(_counter)}"

    def bus(self, channel: str, *, peer: bool = False) -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=channel)
        (self.peer_buses if peer else self.buses).append(bus)
        return bus

    def pty(self) -> tuple[int, str]:
        """Return (master fd, slave path); both ends raw. The peer owns the master fd."""
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        path = os.ttyname(slave)
        self.fds.append(master)
        self.fds.append(slave)  # held open until teardown so the pty stays alive
        return master, path

    def close_fd(self, fd: int) -> None:
        """Close one fd now (e.g. the peer's master, to make the peer vanish)."""
        self.fds.remove(fd)
        os.close(fd)

    def serial(self, path: str, **kwargs: object) -> serial.Serial:
        port = serial.Serial(path, **kwargs)  # type: ignore[arg-type]
        self.ports.append(port)
        return port


@pytest.fixture(autouse=True)
def resources() -> Iterator[Resources]:
    """Hand out buses and ports; afterwards fail the test if a driver left one open.

    Buses and ports handed to a driver must have been closed (by the driver's ``close()``);
    the peers' ends are closed here.
    """
    res = Resources()
    yield res
    leaked = [repr(b.channel_info) for b in res.buses if not b._is_shutdown]
    leaked += [p.port for p in res.ports if p.is_open]
    for b in res.buses + res.peer_buses:
        b.shutdown()
    for p in res.ports:
        p.close()
    for fd in res.fds:
        os.close(fd)
    assert not leaked, f"test left buses/ports open: {leaked}"


@pytest.fixture
def can_pair(resources: Resources) -> tuple[can.BusABC, can.BusABC]:
    """(driver bus, peer bus) on a fresh virtual channel."""
    ch = resources.channel()
    return resources.bus(ch), resources.bus(ch, peer=True)


@pytest.fixture
def pty_port(resources: Resources) -> Callable[..., tuple[int, serial.Serial]]:
    """Factory: open a raw pty pair; returns (master fd for the peer, driver's Serial)."""

    def make(**kwargs: object) -> tuple[int, serial.Serial]:
        master, path = resources.pty()
        return master, resources.serial(path, **kwargs)

    return make
