"""Fixtures for the driver tests: virtual CAN buses and raw pty pairs, each checked for closure."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator

import can
import pytest
import serial

from ._drivers_support import Resources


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
