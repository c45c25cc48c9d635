"""ProcessTelemetryWriter: the same files as the writer thread, written by a child process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pyarrow.parquet as pq
import pytest

from rig.clock import LockstepClock
from rig.telemetry.errors import TelemetryWriterError
from rig.telemetry.ipc import read_arrow_stream
from rig.telemetry.process_writer import LOG_NAME, WRITER_NICE, ProcessTelemetryWriter
from rig.telemetry.ring import TelemetryRing
from rig.telemetry.run_folder import load_run
from rig.telemetry.traffic import TrafficLog

from ._support import COLUMNS_N1, META_N1, synthetic_rows

REPO = Path(__file__).resolve().parents[2]
#: A child process, killed or signalled at a moment, within wall-clock limits: tests/conftest.py.
pytestmark = pytest.mark.xdist_group("wall-clock")


def _wait(cond: Callable[[], object], timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.01)


def _reports(w: ProcessTelemetryWriter, ring: TelemetryRing, row: np.ndarray,
             text: str) -> Callable[[], bool]:
    """A condition for :func:`_wait`: push ``row`` (as the loop would), True once ``check()``
    raises, with ``text`` in its message."""

    def reported() -> bool:
        ring.push(row)
        try:
            w.check()
        except TelemetryWriterError as err:
            assert text in str(err)
            return True
        return False

    return reported


def test_rows_and_events_reach_every_file(tmp_path: Path) -> None:
    n = 1500
    rows = synthetic_rows(n)
    ring = TelemetryRing(COLUMNS_N1, 2 * n)
    run = tmp_path / "run"
    w = ProcessTelemetryWriter(ring, run, meta=META_N1, flush_period_s=0.01)
    with w:
        pid = w.pid
        assert pid is not None and pid != os.getpid()
        own = os.getpriority(os.PRIO_PROCESS, 0)
        _wait(lambda: os.getpriority(os.PRIO_PROCESS, pid) == min(19, own + WRITER_NICE))
        for k, r in enumerate(rows):
            assert ring.push(r)
            w.check()
            if k % 300 == 0:
                w.event(r[0], f"phase {k}")
            if k % 100 == 99:
                time.sleep(0.005)  # several batches
    stats = w.stats
    assert stats.rows_written == n and stats.batches_written > 1 and stats.events == 5
    table = pq.read_table(run / "telemetry.parquet")
    np.testing.assert_array_equal(np.column_stack([table.column(c).to_numpy()
                                                   for c in COLUMNS_N1]), rows)
    events = [json.loads(s) for s in (run / "events.jsonl").read_text().splitlines()]
    assert [e["text"] for e in events] == [f"phase {k}" for k in range(0, n, 300)]
    assert (run / "recording.rrd").stat().st_size > 0
    assert load_run(run).meta["recording_id"] == w.recording_id
    assert not (run / LOG_NAME).exists()  # the child said nothing on stderr
    w.close()  # idempotent


def test_the_child_cannot_open_the_files(tmp_path: Path) -> None:
    run = tmp_path / "run"
    (run / "telemetry.arrows").mkdir(parents=True)  # a folder where the stream should go
    w = ProcessTelemetryWriter(TelemetryRing(COLUMNS_N1, 10), run, meta=META_N1)
    with pytest.raises(TelemetryWriterError, match="cannot open the telemetry files") as err:
        w.start()
    assert "\n" not in str(err.value)
    w.close()


def test_a_dead_child_is_reported_by_check_and_the_table_is_kept(tmp_path: Path) -> None:
    ring = TelemetryRing(COLUMNS_N1, 10_000)
    run = tmp_path / "run"
    w = ProcessTelemetryWriter(ring, run, meta=META_N1, flush_period_s=0.01)
    w.start()
    rows = synthetic_rows(400)
    for r in rows[:200]:
        ring.push(r)
    _wait(lambda: w.rows_forwarded == 200)
    # A batch is on disk (the schema alone, with each field's unit and description, is ~5 kB).
    _wait(lambda: read_arrow_stream(run / "telemetry.arrows").table.num_rows > 0)
    assert w.pid is not None
    os.kill(w.pid, signal.SIGKILL)

    _wait(_reports(w, ring, rows[200], "writer process"))
    with pytest.raises(TelemetryWriterError, match="may be incomplete"):
        w.close()
    table = pq.read_table(run / "telemetry.parquet")  # written here, from the stream
    assert 0 < table.num_rows <= 200


def test_the_child_finishes_the_files_when_the_parent_is_killed(tmp_path: Path) -> None:
    run = tmp_path / "run"
    script = textwrap.dedent(f"""
        import os, signal, sys, time
        sys.path.insert(0, {str(REPO)!r})
        sys.path.insert(0, {str(REPO / "tests")!r})
        from telemetry._support import COLUMNS_N1, META_N1, synthetic_rows
        from rig.telemetry.process_writer import ProcessTelemetryWriter
        from rig.telemetry.ring import TelemetryRing
        ring = TelemetryRing(COLUMNS_N1, 5000)
        w = ProcessTelemetryWriter(ring, {str(run)!r}, meta=META_N1, flush_period_s=0.01)
        w.start()
        print(w.pid, flush=True)
        for r in synthetic_rows(1000):
            ring.push(r)
        while w.rows_forwarded < 1000:
            time.sleep(0.01)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    child = int(proc.stdout.split()[0])
    _wait(lambda: (run / "telemetry.parquet").exists(), 30.0)
    _wait(lambda: not _alive(child), 30.0)
    table = pq.read_table(run / "telemetry.parquet")
    np.testing.assert_array_equal(table.column("seq").to_numpy(),
                                  synthetic_rows(1000)[:, 1])
    assert (run / "recording.rrd").stat().st_size > 0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (its parent is gone: reaped by init soon) counts as ended
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1][0] != "Z"
    except OSError:
        return False


def test_ctrl_c_does_not_stop_the_child(tmp_path: Path) -> None:
    """The terminal sends SIGINT to the whole process group; the runner stops the rig, then
    closes the writer, so the child must outlive the signal."""
    ring = TelemetryRing(COLUMNS_N1, 1000)
    run = tmp_path / "run"
    rows = synthetic_rows(300)
    with ProcessTelemetryWriter(ring, run, meta=META_N1, flush_period_s=0.01) as w:
        for r in rows[:100]:
            ring.push(r)
        assert w.pid is not None
        os.kill(w.pid, signal.SIGINT)
        time.sleep(0.2)
        for r in rows[100:]:
            ring.push(r)
            w.check()
    assert w.stats.rows_written == 300
    assert pq.read_table(run / "telemetry.parquet").num_rows == 300


def test_flush_period_is_checked(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="flush_period_s"):
        ProcessTelemetryWriter(TelemetryRing(COLUMNS_N1, 10), tmp_path, meta=META_N1,
                               flush_period_s=2.0)


def _traffic(run: Path, n: int) -> TrafficLog:
    clock = LockstepClock()
    log = TrafficLog(run, clock, files=False)
    can_tap, ser_tap = log.can_tap(), log.serial_tap("esc")
    for k in range(n):
        clock.sleep_until((k + 1) * 0.002)
        can_tap("rx", can.Message(arbitration_id=0x009, data=bytes([k % 256] * 8),
                                  is_extended_id=False))
        ser_tap("tx", bytes([2, 1, k % 256]))
    return log


def test_the_child_writes_the_traffic_logs(tmp_path: Path) -> None:
    run = tmp_path / "run"
    ring = TelemetryRing(COLUMNS_N1, 100)
    traffic = _traffic(run, 300)
    with ProcessTelemetryWriter(ring, run, meta=META_N1, flush_period_s=0.01,
                                traffic=traffic) as w:
        _wait(lambda: not traffic.pending)  # forwarded during the run
        for k in range(300, 310):  # and the last records at close
            traffic.serial_tap("encoder")("rx", bytes([k % 256]))
    assert w.stats.rows_written == 0
    frames = list(can.ASCReader(str(run / "can.asc")))
    assert [f.data[0] for f in frames] == [k % 256 for k in range(300)]
    assert all(f.is_rx for f in frames)
    lines = (run / "serial.log").read_text().splitlines()
    assert len(lines) == 1 + 310 and lines[1] == "0.002000 esc tx 02 01 00"
    assert lines[-1].endswith("encoder rx 35")


def test_traffic_not_forwarded_to_a_dead_child_is_written_beside(tmp_path: Path) -> None:
    from rig.telemetry.process_writer import TRAFFIC_LEFT_CAN, TRAFFIC_LEFT_SERIAL

    run = tmp_path / "run"
    ring = TelemetryRing(COLUMNS_N1, 100)
    traffic = _traffic(run, 10)
    w = ProcessTelemetryWriter(ring, run, meta=META_N1, flush_period_s=0.01, traffic=traffic)
    w.start()
    _wait(lambda: (run / "serial.log").read_text().count("\n") == 1 + 10)
    assert w.pid is not None
    os.kill(w.pid, signal.SIGKILL)
    time.sleep(0.2)
    traffic.serial_tap("esc")("tx", b"\x02\x01\x04")  # the safe stop's traffic, say
    with pytest.raises(TelemetryWriterError, match=TRAFFIC_LEFT_SERIAL):
        w.close()
    assert (run / TRAFFIC_LEFT_SERIAL).read_text().splitlines()[1].endswith("esc tx 02 01 04")
    assert (run / TRAFFIC_LEFT_CAN).exists()
    assert len((run / "serial.log").read_text().splitlines()) == 1 + 10  # the child's part


def test_a_traffic_log_failure_is_reported_and_the_telemetry_goes_on(tmp_path: Path) -> None:
    """A record the child cannot write stops the traffic logs, not the telemetry: every row,
    the safe stop's included, still reaches the table."""
    run = tmp_path / "run"
    n = 400
    rows = synthetic_rows(n)
    ring = TelemetryRing(COLUMNS_N1, 2 * n)
    traffic = _traffic(run, 5)
    w = ProcessTelemetryWriter(ring, run, meta=META_N1, flush_period_s=0.01, traffic=traffic)
    w.start()
    for r in rows[:100]:
        ring.push(r)
    traffic._serial.append((1.0, "esc", "tx", None))  # type: ignore[arg-type]  # not bytes

    def reported() -> bool:
        try:
            w.check()
        except TelemetryWriterError as err:
            assert "traffic logs" in str(err) and "AttributeError" in str(err)
            return True
        return False

    _wait(reported)
    for r in rows[100:]:  # the rows after the failure (a safe stop's, say)
        ring.push(r)
    w.close()  # the failure was reported by check(): close() does not raise it again
    table = pq.read_table(run / "telemetry.parquet")
    np.testing.assert_array_equal(np.column_stack([table.column(c).to_numpy()
                                                   for c in COLUMNS_N1]), rows)
    assert list(can.ASCReader(str(run / "can.asc")))  # the traffic logs are closed, readable


def _one_run(run: Path, n: int, *, wait: bool = True) -> ProcessTelemetryWriter:
    ring = TelemetryRing(COLUMNS_N1, 2 * n)
    w = ProcessTelemetryWriter(ring, run, meta=META_N1, flush_period_s=0.01)
    w.start(wait=wait)
    for r in synthetic_rows(n):
        assert ring.push(r)
        w.check()
    w.close()
    return w


def test_a_child_that_finished_cleanly_writes_the_next_run(tmp_path: Path) -> None:
    first = _one_run(tmp_path / "a", 300)
    second = _one_run(tmp_path / "b", 500, wait=False)
    assert first.pid == second.pid  # the spare: no second start
    assert first.recording_id != second.recording_id
    for run, n, w in ((tmp_path / "a", 300, first), (tmp_path / "b", 500, second)):
        table = pq.read_table(run / "telemetry.parquet")
        np.testing.assert_array_equal(table.column("seq").to_numpy(), synthetic_rows(n)[:, 1])
        assert load_run(run).meta["recording_id"] == w.recording_id
        assert (run / "recording.rrd").stat().st_size > 0
        assert not (run / LOG_NAME).exists()
    assert second.pid is not None and _alive(second.pid)  # waiting for the next run


def test_a_child_that_failed_is_not_reused(tmp_path: Path) -> None:
    _one_run(tmp_path / "a", 100)  # a spare is waiting
    run = tmp_path / "b"
    (run / "telemetry.arrows").mkdir(parents=True)  # the stream cannot be opened
    w = ProcessTelemetryWriter(TelemetryRing(COLUMNS_N1, 10), run, meta=META_N1)
    with pytest.raises(TelemetryWriterError, match="cannot open the telemetry files"):
        w.start()
    w.close()
    pid = w.pid
    assert pid is not None
    _wait(lambda: not _alive(pid))
    after = _one_run(tmp_path / "c", 100)
    assert after.pid != w.pid
    assert pq.read_table(tmp_path / "c" / "telemetry.parquet").num_rows == 100


def test_without_waiting_a_child_that_cannot_open_the_files_is_reported_by_check(
        tmp_path: Path) -> None:
    run = tmp_path / "run"
    (run / "telemetry.arrows").mkdir(parents=True)
    ring = TelemetryRing(COLUMNS_N1, 10_000)
    w = ProcessTelemetryWriter(ring, run, meta=META_N1, flush_period_s=0.01)
    w.start(wait=False)  # returns at once: a lockstep run goes on meanwhile
    rows = synthetic_rows(2000)

    _wait(_reports(w, ring, rows[0], "cannot open the telemetry files"))
    with pytest.raises(TelemetryWriterError):
        w.close()


def test_a_spare_child_writes_a_relative_run_folder_where_this_process_means_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The child keeps the working folder it started in; the run folder it is given is made
    absolute here (a caller that changed folders between runs, as the tests do)."""
    first = _one_run(tmp_path / "a", 50)
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    second = _one_run(Path("logs") / "run", 80)
    assert second.pid == first.pid
    assert pq.read_table(tmp_path / "elsewhere" / "logs" / "run" / "telemetry.parquet"
                         ).num_rows == 80


def test_release_spare_ends_the_waiting_child(tmp_path: Path) -> None:
    from rig.telemetry.process_writer import release_spare

    w = _one_run(tmp_path / "a", 20)
    pid = w.pid
    assert pid is not None and _alive(pid)
    release_spare()
    _wait(lambda: not _alive(pid))
    release_spare()  # nothing waits: nothing to do


def test_the_child_is_out_of_reach_of_the_terminals_ctrl_c_from_its_start(
        tmp_path: Path) -> None:
    """Ctrl-C goes to the terminal's foreground process group: the child is in a session of its
    own from its start (a spare started ahead of a run is still importing when a user may
    press it)."""
    w = _one_run(tmp_path / "a", 10)
    pid = w.pid
    assert pid is not None
    assert os.getpgid(pid) != os.getpgid(0) and os.getsid(pid) == pid


def test_a_spare_that_never_got_a_run_leaves_no_scratch_file(tmp_path: Path) -> None:
    from rig.telemetry import process_writer as pw

    pw.release_spare()
    pw.prestart(0)
    spare = pw._spare
    assert spare is not None
    assert spare.boot_log.exists()
    pw._spare = None
    os.close(spare.data_w)  # as when this process ends: the child reads the pipe's end
    spare.data_w = -1
    assert spare.proc.wait(timeout=30) == 0
    spare.results.close()
    assert not spare.boot_log.exists()
