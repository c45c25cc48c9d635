from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from rerun.chunk import RrdReader
from rerun.error_utils import RerunWarning

from rig.telemetry.errors import TelemetryOverflowError, TelemetryWriterError
from rig.telemetry.rerun_blueprint import entity_path
from rig.telemetry.ring import TelemetryRing
from rig.telemetry.run_folder import load_run
from rig.telemetry.writer import TelemetryWriter, rebuild_recording

from ._support import COLUMNS_N1, META_N1, synthetic_rows


def rrd_columns(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """entity -> {"tick": ..., "time_s": ..., "<component>": values} of the temporal chunks."""
    out: dict[str, dict[str, list[object]]] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if "tick" not in batch.schema.names and "time" not in batch.schema.names:
            continue  # static data (styles, geometry)
        assert chunk.num_rows == batch.num_rows
        cols = out.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            if name == "rerun.controls.RowId":
                continue
            col = batch.column(name)
            if name == "time":
                values = col.cast("int64").to_numpy() / 1e9
            elif name == "tick":
                values = col.to_numpy()
            else:
                values = col.to_pylist()
            cols.setdefault(name, []).extend(values)
    return {e: {k: np.asarray(v) for k, v in c.items()} for e, c in out.items()}


def _write(tmp_path: Path, n: int = 1200, **kw) -> tuple[Path, np.ndarray, TelemetryWriter]:
    ring = TelemetryRing(COLUMNS_N1, 2 * n)
    rows = synthetic_rows(n)
    run = tmp_path / "run"
    w = TelemetryWriter(ring, run, meta=META_N1, flush_period_s=0.01, **kw)
    with w:
        for k, r in enumerate(rows):
            assert ring.push(r)
            w.check()
            if k % 100 == 99:
                time.sleep(0.005)  # let the writer flush several batches
            if k in (0, 700):
                w.event(r[0], f"phase at row {k}")
    return run, rows, w


def test_every_file_holds_every_row(tmp_path):
    run, rows, w = _write(tmp_path)
    stats = w.stats
    assert stats.rows_written == len(rows) and stats.ring_overflow_rows == 0
    assert stats.batches_written > 1
    # Arrow stream (closed) and Parquet hold the same table, bit for bit
    table = pq.read_table(run / "telemetry.parquet")
    assert table.column_names == list(COLUMNS_N1)
    np.testing.assert_array_equal(np.column_stack([c.to_numpy() for c in table.columns]), rows)
    assert table.schema.field("gamma").metadata[b"unit"] == b"rad"
    r = load_run(run)
    assert r.source == "parquet" and r.meta["rate_hz"] == 500.0
    assert r.meta["recording_id"] == w.recording_id
    events = [json.loads(x) for x in (run / "events.jsonl").read_text().splitlines()]
    assert [e["text"] for e in events] == ["phase at row 0", "phase at row 700"]


def test_rrd_holds_every_channel_with_one_sample_per_row(tmp_path):
    run, rows, _ = _write(tmp_path)
    series = rrd_columns(run / "recording.rrd")
    n = len(rows)
    for j, col in enumerate(COLUMNS_N1):
        if col == "t":
            continue
        s = series[entity_path(col)]
        order = np.argsort(s["tick"])
        np.testing.assert_array_equal(s["tick"][order], np.arange(n), err_msg=col)
        np.testing.assert_allclose(s["time"][order], rows[:, 0], atol=1e-9, err_msg=col)
        values = np.array([v[0] for v in s["Scalars:scalars"][order]])
        np.testing.assert_array_equal(values, rows[:, j], err_msg=col)
    # the 3D scene, decimated to 50 Hz (every 10th row at 500 Hz)
    gimbal = series["/cmg/1/gimbal"]
    np.testing.assert_array_equal(np.sort(gimbal["tick"]), np.arange(0, n, 10))
    assert "/cmg/1/gimbal/h" in series and "/cmg/M" in series and "/cmg/tau_ref" in series
    assert len(series["/events"]["tick" if "tick" in series["/events"] else "time"]) == 2
    # the blueprint travels with the recording
    assert RrdReader(run / "recording.rrd").recordings()[0].application_id == "cmg-rig"


def test_check_raises_a_writer_failure_once_and_close_still_finishes(tmp_path, monkeypatch):
    ring = TelemetryRing(COLUMNS_N1, 100)
    w = TelemetryWriter(ring, tmp_path / "run", meta=META_N1, flush_period_s=0.01)
    w.start()
    rows = synthetic_rows(50)
    for r in rows[:20]:
        ring.push(r)
    deadline = time.monotonic() + 5
    while w.stats.rows_written < 20 and time.monotonic() < deadline:
        time.sleep(0.005)

    def disk_full(_rows):
        raise OSError(28, "No space left on device")

    assert w._ipc is not None
    monkeypatch.setattr(w._ipc, "write", disk_full)
    for r in rows[20:]:
        ring.push(r)
    with pytest.raises(TelemetryWriterError, match="No space left") as info:
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            w.check()
            time.sleep(0.005)
    assert isinstance(info.value.__cause__, OSError)
    w.check()  # reported once; the runner is already stopping
    w.close()  # not raised again; the files hold what was written before the failure
    got = load_run(tmp_path / "run")
    np.testing.assert_array_equal(got["t"], rows[:20, 0])


def test_close_raises_an_unreported_failure(tmp_path, monkeypatch):
    ring = TelemetryRing(COLUMNS_N1, 100)
    w = TelemetryWriter(ring, tmp_path / "run", meta=META_N1, flush_period_s=0.01)
    w.start()
    assert w._rrd is not None

    def broken(*_a):
        raise RuntimeError("rerun broke")

    monkeypatch.setattr(w._rrd, "log_batch", broken)
    ring.push(synthetic_rows(1)[0])
    with pytest.raises(TelemetryWriterError, match="rerun broke"):
        w.close()
    assert (tmp_path / "run" / "telemetry.parquet").exists()


def test_overflow_is_reported_once_by_check(tmp_path):
    ring = TelemetryRing(COLUMNS_N1, 8)
    w = TelemetryWriter(ring, tmp_path / "run", meta=META_N1, flush_period_s=1.0)
    w.start()
    w._stop.set()  # a writer that has stopped draining
    time.sleep(0.05)
    rows = synthetic_rows(12)
    accepted = [ring.push(r) for r in rows]
    assert accepted == [True] * 8 + [False] * 4
    with pytest.raises(TelemetryOverflowError, match="row 8 was refused"):
        w.check()
    w.check()
    stats = w.close()
    assert stats.ring_overflow_rows == 4 and stats.first_overflow_row == 8
    np.testing.assert_array_equal(load_run(tmp_path / "run")["seq"], np.arange(8))


@pytest.mark.parametrize("period", [0.0, 0.001, 2.0])
def test_flush_period_is_validated(tmp_path, period):
    with pytest.raises(ValueError, match="flush_period_s"):
        TelemetryWriter(TelemetryRing(["t"], 4), tmp_path, meta={}, flush_period_s=period)


CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from rig.telemetry.ring import TelemetryRing
    from rig.telemetry.writer import TelemetryWriter, rebuild_recording
    ring = TelemetryRing(["t", "seq", "gamma"], 5000)
    w = TelemetryWriter(ring, sys.argv[1], meta={"rate_hz": 500.0}, flush_period_s=0.02)
    w.start()
    row = ring.new_row()
    k = 0
    while True:
        row[0] = k * 0.002; row[1] = k; row[2] = np.pi + 1e-3 * k
        assert ring.push(row)
        w.check()
        if k % 100 == 0:
            print(k, flush=True)
        k += 1
        time.sleep(0.001)
    """
)


def _both_files_written(run: Path, reported: int) -> bool:
    """The stream holds row ``reported`` and the recording some rows (read while written)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return (len(load_run(run)["seq"]) > reported
                    and len(rrd_columns(run / "recording.rrd")["/gimbal_angle/gamma"]["tick"]) > 0)
    except Exception:  # noqa: BLE001 - a file not started, or its first part not there yet
        return False


def test_sigkill_loses_at_most_the_last_flush_period(tmp_path):
    """A real process, killed with SIGKILL mid-run: the stream it leaves is readable, gap-free,
    and holds every row pushed more than a few flush periods before the kill."""
    run = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(run)], stdout=subprocess.PIPE, text=True,
        env={**os.environ, "RERUN": "on"},
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        reported = -1
        while reported < 400:
            line = proc.stdout.readline()
            assert line, "child died"
            reported = int(line)
        time.sleep(0.3)  # 15 flush periods after row `reported` was pushed
        # ... and, on a machine too busy for that, until both files hold something (the test
        # must not depend on the machine's pace).
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not _both_files_written(run, reported):
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        if proc.stdout is not None:
            proc.stdout.close()
    assert not (run / "telemetry.parquet").exists()
    r = load_run(run)
    assert r.source == "arrows" and not r.complete
    seq = r["seq"]
    np.testing.assert_array_equal(seq, np.arange(len(seq)))  # a prefix, no gap, no duplicate
    assert len(seq) > reported
    np.testing.assert_allclose(r["gamma"], np.pi + 1e-3 * seq)
    # the .rrd (no footer) is readable too, a prefix that lags by up to rrd_period_s
    with pytest.warns(RerunWarning, match="no footer"):
        ticks = np.sort(rrd_columns(run / "recording.rrd")["/gimbal_angle/gamma"]["tick"])
    np.testing.assert_array_equal(ticks, np.arange(len(ticks)))
    assert 0 < len(ticks) <= len(seq)
    # and it can be rebuilt, complete, from the stream
    rebuild_recording(run)
    ticks = np.sort(rrd_columns(run / "recording.rrd")["/gimbal_angle/gamma"]["tick"])
    np.testing.assert_array_equal(ticks, np.arange(len(seq)))
