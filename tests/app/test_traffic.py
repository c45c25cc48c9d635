"""TrafficLog: the raw CAN and serial traffic, written off the control thread, or handed over."""

from __future__ import annotations

import pickle
import time
from pathlib import Path

import can

from rig.clock import LockstepClock
from rig.telemetry.traffic import TrafficFiles, TrafficLog


def _feed(log: TrafficLog, clock: LockstepClock, n: int) -> None:
    can_tap, ser_tap = log.can_tap(), log.serial_tap("encoder")
    for k in range(n):
        clock.sleep_until((k + 1) * 0.002)
        can_tap("tx", can.Message(arbitration_id=0x00E, data=bytes([k % 256, 0, 0, 0]),
                                  is_extended_id=False))
        ser_tap("tx", b"\x54")
        ser_tap("rx", bytes([k % 256, 0x92]))


def _check_files(can_path: Path, serial_path: Path, n: int) -> None:
    frames = list(can.ASCReader(str(can_path)))
    assert [f.data[0] for f in frames] == [k % 256 for k in range(n)]
    assert [f.timestamp for f in frames[:2]] == [0.0, 0.002]  # ASC: relative to the first
    lines = serial_path.read_text().splitlines()[1:]
    assert len(lines) == 2 * n
    assert lines[0] == "0.002000 encoder tx 54" and lines[-1].endswith(f"rx {(n - 1):02x} 92")


def test_every_frame_and_chunk_reaches_the_files(tmp_path: Path) -> None:
    """The thread writes during the run, before close(); nothing is lost."""
    clock = LockstepClock()
    log = TrafficLog(tmp_path, clock, flush_period_s=0.01)
    n = 53
    _feed(log, clock, n)
    deadline = time.monotonic() + 10.0
    while log.serial_path.read_text().count("\n") < 1 + 2 * n and time.monotonic() < deadline:
        time.sleep(0.01)  # written during the run, before close()
    assert log.serial_path.read_text().count("\n") == 1 + 2 * n
    log.close()
    log.check()
    _check_files(log.can_path, log.serial_path, n)


def test_without_files_the_records_are_taken_and_written_elsewhere(tmp_path: Path) -> None:
    """files=False: no thread, no file; take() hands over picklable records that TrafficFiles
    (in the writer's child process) turns into the same files."""
    clock = LockstepClock()
    log = TrafficLog(tmp_path / "here", clock, files=False)
    assert not (tmp_path / "here").exists() and not log.pending
    _feed(log, clock, 20)
    assert log.pending
    first = pickle.loads(pickle.dumps(log.take()))
    _feed(log, clock, 0)
    assert not log.pending and log.take() == ([], [])
    files = TrafficFiles(tmp_path)
    files.write(*first)
    files.close()
    files.close()  # idempotent
    log.close()
    _check_files(tmp_path / "can.asc", tmp_path / "serial.log", 20)
