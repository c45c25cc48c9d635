"""The loop's preallocated arrays are resident before the loop runs (rig.memory).

Each is checked in ``/proc/self/smaps``: the mapping that holds the array must have as many
kilobytes resident as the array is long. ``np.zeros`` alone leaves them unmapped (the control
case below), so a tick would map each page, and with transparent huge pages zero 2 MiB, on its
first write.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from rig.loop import LoopStats
from rig.memory import resident_zeros
from rig.telemetry.ring import TelemetryRing

pytestmark = pytest.mark.skipif(not Path("/proc/self/smaps").exists() or sys.platform != "linux",
                                reason="reads /proc/self/smaps (Linux)")

MB = 1 << 20


def _resident_bytes(a: np.ndarray) -> int:
    """Bytes resident (``Rss``) of the mappings that hold ``a``'s data.

    NumPy's ``madvise(MADV_HUGEPAGE)`` splits an array's mapping in two or three, so every
    mapping that overlaps the array counts (the parts outside it are a page or two).
    """
    lo_a = a.__array_interface__["data"][0]
    hi_a = lo_a + a.nbytes
    total, inside, covered = 0, False, 0
    for line in Path("/proc/self/smaps").read_text().splitlines():
        head = line.split()
        if "-" in head[0] and not head[0].endswith(":"):
            lo, hi = (int(x, 16) for x in head[0].split("-"))
            inside = lo < hi_a and lo_a < hi
            if inside:
                covered += min(hi, hi_a) - max(lo, lo_a)
        elif inside and head[0] == "Rss:":
            total += int(head[1]) * 1024
    assert covered == a.nbytes, f"mappings cover {covered} of the array's {a.nbytes} bytes"
    return total


def test_np_zeros_alone_is_not_resident() -> None:
    # The control: the kernel maps a large np.zeros array only as it is written. Larger than
    # glibc's largest mmap threshold (32 MB), so it is a fresh mapping, not reused heap.
    a = np.zeros(64 * MB // 8)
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
