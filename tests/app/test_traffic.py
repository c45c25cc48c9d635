"""TrafficLog: the raw CAN and serial traffic, written off the control thread (paced or not)."""

from __future__ import annotations

import time
from pathlib import Path

import can
import pytest

from rig.clock import LockstepClock
from rig.hal.traffic import TrafficLog
from rig.telemetry.ring import TelemetryRing


@pytest.mark.parametrize("paced", [False, True])
def test_every_frame_and_chunk_reaches_the_files(tmp_path: Path, paced: bool) -> None:
    """With a pacing ring the thread formats in slices after the loop's ticks; nothing is lost,
    and it still progresses when no tick comes (the pacer's wait is bounded)."""
    clock = LockstepClock()
    ring = TelemetryRing(("t",), 100) if paced else None
    log = TrafficLog(tmp_path, clock, flush_period_s=0.01, pace_ring=ring)
    can_tap, ser_tap = log.can_tap(), log.serial_tap("encoder")
    n = 3 * TrafficLog.SLICE_RECORDS + 5  # several slices
    for k in range(n):
        clock.sleep_until((k + 1) * 0.002)
        can_tap("tx", can.Message(arbitration_id=0x00E, data=bytes([k % 256, 0, 0, 0]),
                                  is_extended_id=False))
        ser_tap("tx", b"\x54")
        ser_tap("rx", bytes([k % 256, 0x92]))
    deadline = time.monotonic() + 10.0
    while log.serial_path.read_text().count("\n") < 1 + 2 * n and time.monotonic() < deadline:
        time.sleep(0.01)  # written during the run, before close()
    assert log.serial_path.read_text().count("\n") == 1 + 2 * n
    log.close()
    log.check()
    frames = list(can.ASCReader(str(log.can_path)))
    assert [f.data[0] for f in frames] == [k % 256 for k in range(n)]
    lines = log.serial_path.read_text().splitlines()[1:]
    assert lines[0] == "0.002000 encoder tx 54" and lines[-1].endswith(f"rx {(n - 1):02x} 92")
