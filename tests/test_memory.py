"""The loop's preallocated arrays are resident before the loop runs (rig.memory).

Each array's pages are asked with ``mincore(2)``: all of them must be resident. ``np.zeros``
alone leaves them unmapped (the control case below), so a tick would map each page, and with
transparent huge pages zero 2 MiB, on its first write.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import mmap
import sys

import numpy as np
import pytest

from rig.clock import LockstepClock, RealtimeClock
from rig.loop import FixedRateLoop, LoopStats
from rig.memory import resident_zeros
from rig.telemetry.ring import TelemetryRing

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="mincore(2) as Linux has it")

MB = 1 << 20
BIG = 512 * MB  # reserved only, never written: costs no memory


def _resident_bytes(a: np.ndarray) -> int:
    """Bytes of ``a``'s pages that are resident (``mincore``; whole pages, the ends included)."""
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    page = mmap.PAGESIZE
    lo = a.__array_interface__["data"][0]
    start = lo - lo % page
    n = (lo + a.nbytes - start + page - 1) // page
    vec = (ctypes.c_ubyte * n)()
    if libc.mincore(ctypes.c_void_p(start), ctypes.c_size_t(n * page), vec) != 0:
        raise OSError(ctypes.get_errno(), "mincore")
    return int(sum(v & 1 for v in vec)) * page


def test_np_zeros_alone_is_not_resident() -> None:
    # The control: the kernel maps a large np.zeros array only as it is written. Far larger than
    # what glibc keeps of freed heap memory (its trim threshold grows to 64 MB; a smaller array
    # can come out of that, resident, in a process that ran other tests), so a fresh mapping.
    a = np.zeros(BIG // 8)
    assert _resident_bytes(a) < a.nbytes // 2


def test_resident_zeros_is_resident_and_zero() -> None:
    a = resident_zeros((16 * MB // 8 // 46, 46))
    assert _resident_bytes(a) >= a.nbytes
    assert a.shape == (16 * MB // 8 // 46, 46) and a.dtype == np.float64 and not a.any()


def test_the_telemetry_ring_and_the_loop_statistics_are_resident() -> None:
    ring = TelemetryRing([f"c{i}" for i in range(46)], 100_000)  # 37 MB: a fresh mapping
    buf = ring._buf  # the ring's storage, the producer's slots
    assert _resident_bytes(buf) >= buf.nbytes
    stats = LoopStats(600_000)  # the loop's default capacity: 4.8 MB per array
    for a in (stats.late_s, stats.compute_s):
        assert _resident_bytes(a) >= a.nbytes


def test_lockstep_leaves_them_to_the_first_write() -> None:
    # Virtual time has no deadline to miss: no 37 MB mapped ahead in each of a sweep's runs.
    ring = TelemetryRing([f"c{i}" for i in range(46)], BIG // 8 // 46, resident=False)
    assert _resident_bytes(ring._buf) < ring._buf.nbytes // 2
    loop = FixedRateLoop(LockstepClock(), 500.0, stats_capacity=BIG // 8)
    assert _resident_bytes(loop.stats.late_s) < loop.stats.late_s.nbytes // 2
    loop = FixedRateLoop(RealtimeClock(), 500.0)
    assert _resident_bytes(loop.stats.late_s) >= loop.stats.late_s.nbytes
