"""Fixtures for the driver tests: virtual CAN buses and raw pty pairs, each checked for closure."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

# Other test folders are packages (they have __init__.py) while tests/ is not, so pytest puts
# tests/ itself on sys.path; this folder, tests/drivers/, would then shadow the real `drivers`
# package as a namespace package (the editable install's finder comes after the path finder).
# Put the project root first and drop a namespace `drivers` imported by mistake. A project-level
# `pythonpath = ["."]` in [tool.pytest.ini_options] would make this unnecessary.
_ROOT = str(Path(__file__).resolve().parents[2])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)
if getattr(sys.modules.get("drivers"), "__file__", "") is None:
    for _name in [m for m in sys.modules if m == "drivers" or m.startswith("drivers.")]:
        del sys.modules[_name]

import can  # noqa: E402
import pytest  # noqa: E402
import serial  # noqa: E402
from _drivers_support import Resources  # noqa: E402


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
