from __future__ import annotations

import errno
import json
import math
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.errors import ConfigError
from rig.telemetry.errors import RunFolderError
from rig.telemetry.run_folder import (
    METRIC_KEYS,
    load_manifest,
    load_run,
    make_run_dir,
    write_final_manifest,
    write_manifest,
    write_start_manifest,
)
from rig.telemetry.run_list import LogRow, list_runs, manifest_problems, run_row
from tests.telemetry._support import FailingWrites


def test_load_run_reads_parquet_and_manifest(runs_pi):
    sw, dsr = runs_pi
    r = load_run(dsr)
    assert r.source == "parquet" and r.complete
    assert (r.experiment, r.controller, r.outcome) == ("start_3.1416", "dsr", "completed")
    assert r.start_angle_rad == pytest.approx(np.pi)
    assert r.metrics["escape_time_10_s"] == pytest.approx(0.1234567)
    assert r.metrics["overruns"] == 3.0
    assert r.n_rows == 1500 and "gamma" in r and r.get("nope") is None
    np.testing.assert_array_equal(r["seq"], np.arange(1500))
    assert r["t"].dtype == np.float64
    assert load_run(dsr / "recording.rrd").path == dsr  # a file inside the folder works too
    assert r.rrd_path.exists()


def test_falls_back_to_the_arrow_stream_without_parquet(runs_pi):
    sw, _ = runs_pi
    want = load_run(sw)
    (sw / "telemetry.parquet").unlink()
    got = load_run(sw)
    assert got.source == "arrows" and got.complete  # the writer closed the stream cleanly
    assert got.meta == want.meta
    for name in want:
        np.testing.assert_array_equal(got[name], want[name])


def test_unreadable_parquet_falls_back_too(runs_pi):
    sw, _ = runs_pi
    (sw / "telemetry.parquet").write_bytes(b"garbage")
    assert load_run(sw).source == "arrows"


def test_no_manifest_after_a_kill(runs_pi):
    sw, _ = runs_pi
    (sw / "manifest.json").unlink()
    r = load_run(sw)
    assert r.manifest == {} and r.outcome == "unknown" and r.start_angle_rad is None
    assert r.controller == "?" and r.metrics == {}


def test_errors(tmp_path):
    with pytest.raises(RunFolderError, match="no such run folder"):
        load_run(tmp_path / "missing")
    with pytest.raises(RunFolderError, match="not a run folder"):
        load_run(tmp_path)
    (tmp_path / "manifest.json").write_text("[1, 2]")
    with pytest.raises(RunFolderError, match="not a JSON object"):
        load_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text("{")
    with pytest.raises(RunFolderError, match="not JSON"):
        load_manifest(tmp_path)


def test_metrics_null_and_non_numbers_become_none(tmp_path, runs_pi):
    sw, _ = runs_pi
    m = json.loads((sw / "manifest.json").read_text())
    m["metrics"] = {"a": None, "b": "n/a", "c": 2}
    (sw / "manifest.json").write_text(json.dumps(m))
    assert load_run(sw).metrics == {"a": None, "b": None, "c": 2.0}


# --- damaged run folders: rig logs lists them, with the reason -------------------------------


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (b"\xff\xfe garbage", "manifest.json is not UTF-8: byte 0xff at offset 0"),
        (b"{", "manifest.json is not JSON: Expecting property name"),
        (b"", "manifest.json is empty"),
        (b"[]", "manifest.json is not a JSON object: it is a list"),
        (b"null", "manifest.json is not a JSON object: it is null"),
        (b'"completed"', "manifest.json is not a JSON object: it is a string"),
        (b"3", "manifest.json is not a JSON object: it is a number"),
        (b"[" * 100_000, "manifest.json is not JSON"),
    ],
)
def test_logs_lists_an_unreadable_manifest_as_damaged_and_goes_on(runs_pi, content, reason):
    sw, dsr = runs_pi
    (sw / "manifest.json").write_bytes(content)
    bad, good = list_runs(sw.parent, 20)  # newest first: sw_pi sorts after dsr_pi
    assert (bad.name, bad.outcome, bad.metrics) == (sw.name, "damaged", ("-",) * 5)
    assert bad.notes.startswith(reason), bad
    assert good == LogRow(dsr.name, "completed", ("0.35", "3.14", "9.88", "42", "-"), "")
    with pytest.raises(RunFolderError, match="manifest.json is "):
        load_manifest(sw)


def test_logs_shows_what_it_can_of_a_manifest_with_wrong_types(runs_pi):
    sw, _ = runs_pi
    m = json.loads((sw / "manifest.json").read_text())
    m["metrics"]["rms_error_nm"] = "abc"
    m["metrics"]["peak_u_nm"] = True
    m["outcome"] = ["completed"]
    (sw / "manifest.json").write_text(json.dumps(m))
    m["metrics"]["overshoot_rad"] = float("nan")  # json.dumps writes NaN
    (sw / "manifest.json").write_text(json.dumps(m))
    row = run_row(sw)
    assert (row.name, row.outcome, row.metrics) == (sw.name, "?", ("-", "?", "?", "0.01", "-"))
    assert row.notes == ('damaged (manifest.json: outcome is ["completed"], not a string; '
                         'metrics.rms_error_nm is "abc", not a number; metrics.peak_u_nm is '
                         "true, not a number)")


@pytest.mark.parametrize(
    ("manifest", "problem"),
    [
        ({"metrics": [1, 2]}, "metrics is [1, 2], not an object"),
        ({"start_angle_rad": "pi"}, 'start_angle_rad is "pi", not a number'),
        ({"fault_tick": 1.5}, "fault_tick is 1.5, not an integer"),
        ({"reason": {"a": 1}}, 'reason is {"a": 1}, not a string'),
        ({"warnings": "one"}, 'warnings is "one", not a list of strings'),
        ({"rotor_at_end": "coasting"}, 'rotor_at_end is "coasting", not an object'),
        ({"rotor_at_end": {"state": "spinning"}},
         'rotor_at_end.state is "spinning", not one of stopped, coasting, unknown'),
        ({"rotor_at_end": {"state": "coasting", "speed_rad_s": "fast"}},
         'rotor_at_end.speed_rad_s is "fast", not a number'),
        ({"experiment": "x" * 100}, None),
        ({"metrics": {"metrics_error": "RunFolderError: ...", "a": None}}, None),
        ({"seed": None, "fault_tick": 12, "duration_s": 3, "warnings": []}, None),
    ],
)
def test_manifest_problems(manifest, problem):
    assert manifest_problems(manifest) == ([] if problem is None else [problem])


def test_logs_lists_folders_with_telemetry_but_no_manifest(runs_pi, tmp_path):
    sw, dsr = runs_pi
    (sw / "manifest.json").unlink()
    (dsr / "manifest.json").rename(dsr / "manifest.json.tmp")
    (tmp_path / "report").mkdir()  # what rig report writes beside the runs: not a run
    (tmp_path / "report" / "report.md").write_text("# Run report\n")
    (tmp_path / "notes.txt").write_text("a file, not a folder")
    (tmp_path / "empty").mkdir()
    assert [(r.name, r.outcome, r.notes) for r in list_runs(tmp_path, 20)] == [
        (sw.name, "damaged", "no manifest.json beside the telemetry: a partial copy, or not "
         "written by rig run"),
        (dsr.name, "damaged", "no manifest.json, only manifest.json.tmp: its first manifest "
         "write did not finish"),
    ]


@pytest.mark.parametrize(
    ("rotor", "shown"),
    [
        ({"state": "coasting", "speed_rad_s": 348.4, "coast_time_s": None},
         "ROTOR COASTING ~348 rad/s"),
        ({"state": "coasting", "speed_rad_s": 348.4, "coast_time_s": 41.2},
         "ROTOR COASTING ~348 rad/s (coast ~41 s)"),
        ({"state": "unknown", "speed_rad_s": None, "coast_time_s": None}, "ROTOR UNKNOWN"),
        ({"state": "stopped", "speed_rad_s": 0.0, "coast_time_s": None}, None),
        (None, None),  # manifests written before the key existed
    ],
)
def test_logs_shows_a_rotor_left_spinning(runs_pi, rotor, shown):
    _, dsr = runs_pi
    m = json.loads((dsr / "manifest.json").read_text())
    m["outcome"], m["reason"] = "aborted", "ESC: serial link lost"
    if rotor is not None:
        m["rotor_at_end"] = rotor
        m["warnings"] = ["the rotor was still spinning at the end"]
    (dsr / "manifest.json").write_text(json.dumps(m))
    row = run_row(dsr)
    assert (row.outcome, row.metrics[0]) == ("aborted", "0.35")
    assert row.notes == ("ESC: serial link lost" if shown is None
                         else f"ESC: serial link lost; {shown}")


def test_logs_n_is_at_most_n_newest_first(runs_pi, tmp_path):
    sw, dsr = runs_pi  # dsr_pi sorts before sw_pi: sw_pi is the newest
    assert [r.name for r in list_runs(tmp_path, 1)] == [sw.name]
    assert [r.name for r in list_runs(tmp_path, 2)] == [sw.name, dsr.name]
    assert len(list_runs(tmp_path, 50)) == 2
    for n in (0, -1):
        with pytest.raises(ConfigError, match=f"^-n {n}: must be at least 1"):
            list_runs(tmp_path, n)
    assert list_runs(tmp_path / "missing", 5) == []
    with pytest.raises(ConfigError, match="not a folder"):
        list_runs(sw / "manifest.json", 5)


@given(st.binary(max_size=64))
def test_run_row_never_raises_on_any_bytes(data):
    with tempfile.TemporaryDirectory() as d:
        run = Path(d) / "20261213T195500Z_pi_dsr"
        run.mkdir()
        (run / "manifest.json").write_bytes(data)
        row = run_row(run)
    assert row.name == "20261213T195500Z_pi_dsr" and len(row.cells()) == 8


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner,
                                                                max_size=3),
    max_leaves=10,
)


@given(st.dictionaries(
    st.sampled_from(["outcome", "reason", "metrics", "rotor_at_end", "warnings", "seed",
                     "start_angle_rad", "experiment"]),
    _JSON | st.dictionaries(st.sampled_from(["rms_error_nm", "peak_u_nm", "state",
                                             "speed_rad_s"]), _JSON),
))
def test_run_row_never_raises_on_any_json_object(manifest):
    with tempfile.TemporaryDirectory() as d:
        run = Path(d) / "r"
        run.mkdir()
        (run / "manifest.json").write_text(json.dumps(manifest))
        row = run_row(run)
    assert row.name == "r" and len(row.cells()) == 8
    assert ("damaged (" in row.notes) == bool(manifest_problems(manifest))


# --- damaged telemetry ------------------------------------------------------------------------


def test_a_column_of_strings_is_a_damaged_run_not_an_internal_error(runs_pi):
    sw, _ = runs_pi
    want = load_run(sw)
    table = pq.read_table(sw / "telemetry.parquet")
    t_strings = pa.array([f"{x:.3f}s" for x in want["t"]])
    pq.write_table(table.set_column(0, "t", t_strings), sw / "telemetry.parquet")
    got = load_run(sw)  # the stream, the primary record, is still good
    assert got.source == "arrows"
    np.testing.assert_array_equal(got["t"], want["t"])
    (sw / "telemetry.arrows").unlink()
    with pytest.raises(RunFolderError, match=r"telemetry.parquet: column 't' holds string, "
                                             r"not numbers: a damaged run"):
        load_run(sw)


def test_integer_boolean_and_null_columns_read_as_float(tmp_path):
    pq.write_table(pa.table({"t": pa.array([0, 1, None], pa.int64()),
                             "ok": pa.array([True, None, False]),
                             "none": pa.nulls(3)}), tmp_path / "telemetry.parquet")
    r = load_run(tmp_path)
    np.testing.assert_array_equal(r["t"], [0.0, 1.0, np.nan])
    np.testing.assert_array_equal(r["ok"], [1.0, np.nan, 0.0])
    assert np.isnan(r["none"]).all()


def test_load_run_can_keep_a_run_with_an_unreadable_manifest(runs_pi):
    sw, _ = runs_pi
    (sw / "manifest.json").write_bytes(b"\x00\xff")
    with pytest.raises(RunFolderError, match="not UTF-8"):
        load_run(sw)
    r = load_run(sw, strict_manifest=False)
    assert r.manifest == {} and r.n_rows == 1500
    assert r.manifest_error is not None and "manifest.json is not UTF-8" in r.manifest_error
    assert load_run(runs_pi[1], strict_manifest=False).manifest_error is None


# --- the manifest on a full disk --------------------------------------------------------------


class _FullDisk:
    """The disk of ``folder`` holds ``free`` more bytes: writes beyond raise ENOSPC.

    Patches ``Path.open`` (the manifest's temporary file) and ``os.pwrite`` (the in-place
    rewrite) for files in ``folder`` only; ``free=None`` means no limit.
    """

    def __init__(self, monkeypatch: pytest.MonkeyPatch, folder: Path,
                 free: int | None = 0, pwrite_ok: bool = False) -> None:
        self.folder, self.free, self.pwrite_ok = folder, free, pwrite_ok
        self.attempts: list[int] = []
        real_open, real_pwrite = Path.open, os.pwrite
        disk = self

        def full(n: int) -> bool:
            return disk.free is not None and n > disk.free

        def fake_open(path: Path, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
            f = real_open(path, mode, *args, **kwargs)
            if "w" in mode and path.parent == disk.folder:
                return FailingWrites(f, full, disk.attempts)
            return f

        def fake_pwrite(fd: int, data: bytes, offset: int) -> int:
            if not disk.pwrite_ok:
                raise OSError(errno.ENOSPC, "No space left on device")
            return real_pwrite(fd, data, offset)

        monkeypatch.setattr(Path, "open", fake_open)
        monkeypatch.setattr(os, "pwrite", fake_pwrite)


def _running(run_dir: Path) -> dict[str, Any]:
    """A manifest as the runner writes it before the loop: a few kB (profiles, packages)."""
    m: dict[str, Any] = {
        "experiment": "pi", "controller": "dsr", "start_angle_rad": math.pi, "duration_s": 3.0,
        "backend": "mock", "clock": "lockstep", "seed": 0, "outcome": "running",
        "reason": None, "fault_tick": None, "started_utc": "2026-12-13T20:00:00+00:00",
        "ended_utc": None, "profiles": {"rig": {"values": {f"k{i}": i for i in range(300)}}},
        "metrics": {},
    }  # fmt: skip
    write_start_manifest(run_dir, m)
    return m


def _final(m: dict[str, Any]) -> dict[str, Any]:
    return {**m, "outcome": "aborted", "reason": "logging failed: OSError: [Errno 28] No space "
            "left on device", "fault_tick": 8123, "ended_utc": "2026-12-13T20:00:09+00:00",
            "metrics": {k: 1.0 for k in METRIC_KEYS},
            "rotor_at_end": {"state": "coasting", "speed_rad_s": 348.0, "coast_time_s": None},
            "warnings": ["rotor left coasting"]}  # fmt: skip


def test_write_manifest_leaves_no_tmp_and_the_old_manifest_whole(tmp_path, monkeypatch):
    m = _running(tmp_path)
    before = (tmp_path / "manifest.json").read_bytes()
    _FullDisk(monkeypatch, tmp_path, free=0)
    with pytest.raises(OSError, match="No space left"):
        write_manifest(tmp_path, _final(m))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["manifest.json"]
    assert (tmp_path / "manifest.json").read_bytes() == before


def test_write_manifest_stores_numpy_values_and_paths(tmp_path):
    write_manifest(tmp_path, {"a": np.float32(1.5), "b": np.int64(3), "c": np.array([1.0, np.nan]),
                              "d": tmp_path, "e": np.bool_(True), "f": float("inf")})
    assert json.loads((tmp_path / "manifest.json").read_text()) == {
        "a": 1.5, "b": 3, "c": [1.0, None], "d": str(tmp_path), "e": True, "f": None}


def test_a_full_disk_at_the_start_is_one_config_error_and_leaves_nothing(tmp_path, monkeypatch):
    run_dir = tmp_path / "20261213T195500Z_pi_dsr"
    run_dir.mkdir()
    _FullDisk(monkeypatch, run_dir, free=0)
    with pytest.raises(ConfigError) as info:
        write_start_manifest(run_dir, {"outcome": "running"})
    assert str(info.value) == (
        f"--out {tmp_path}: cannot write {run_dir}/manifest.json (No space left on device); no "
        "run was started: free some space there or choose another --out")
    assert list(tmp_path.iterdir()) == []  # neither a 0-byte manifest.json.tmp nor the folder


@pytest.mark.parametrize(
    ("free", "pwrite_ok", "written"),
    [(None, False, "full"), (2000, False, "minimal"), (0, True, "minimal"),
     (0, False, "none")],
    ids=["room", "small-file-fits", "no-block-left-rewrite-in-place", "nothing-fits"],
)
def test_the_final_manifest_reaches_the_disk_whenever_it_can(tmp_path, monkeypatch, free,
                                                             pwrite_ok, written):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # same device: not saved elsewhere
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    m = _running(run_dir)
    _FullDisk(monkeypatch, run_dir, free=free, pwrite_ok=pwrite_ok)
    final = write_final_manifest(run_dir, _final(m))
    assert final.written == written
    assert sorted(p.name for p in run_dir.iterdir()) == ["manifest.json"]
    on_disk = json.loads((run_dir / "manifest.json").read_text())
    if written == "full":
        assert on_disk == json.loads(json.dumps(_final(m))) and final.message() is None
        return
    msg = final.message()
    path = run_dir / "manifest.json"
    if written == "none":
        assert on_disk["outcome"] == "running"
        assert msg == (f"could not write {path} (No space left on device): it still says "
                       "'running'; the outcome, the metrics and the rest are only in this output")
        return
    assert msg == (f"could not write the full {path} (No space left on device); wrote a "
                   "minimal one (outcome, reason, fault tick, end time); the metrics and the "
                   "rest are only in this output")
    assert on_disk == {
        "experiment": "pi", "controller": "dsr", "start_angle_rad": math.pi, "duration_s": 3.0,
        "backend": "mock", "clock": "lockstep", "seed": 0,
        "started_utc": "2026-12-13T20:00:00+00:00", "outcome": "aborted",
        "reason": "logging failed: OSError: [Errno 28] No space left on device",
        "fault_tick": 8123, "ended_utc": "2026-12-13T20:00:09+00:00",
        "rotor_at_end": {"state": "coasting", "speed_rad_s": 348.0, "coast_time_s": None},
        "warnings": ["rotor left coasting"],
        "minimal_manifest": "the full manifest could not be written (No space left on device)",
    }  # fmt: skip
    row = run_row(run_dir)
    assert row.outcome == "aborted"
    assert row.notes.startswith("logging failed: OSError: [Errno 28] No space left")
    assert "ROTOR COASTING ~348 rad/s" in row.notes and "minimal manifest" in row.notes


@pytest.fixture
def tiny_tmpfs(tmp_path):
    """A 256 kB tmpfs (skipped where mounting is not allowed)."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    try:
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)],
                              capture_output=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError) as err:
        pytest.skip(f"cannot mount a tmpfs: {err}")
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {done.stderr.decode(errors='replace').strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True, timeout=10, check=False)


def _fill(folder: Path) -> None:
    """Write ``folder/filler`` until the file system is full, to the last byte."""
    with (folder / "filler").open("wb", buffering=0) as f:
        for size in (65536, 4096, 1):
            try:
                while True:
                    f.write(b"x" * size)
            except OSError as err:
                assert err.errno == errno.ENOSPC


def test_a_really_full_disk_start_and_end(tiny_tmpfs, tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "elsewhere"))
    (tmp_path / "elsewhere").mkdir()
    run_dir = make_run_dir(tiny_tmpfs, "pi", "dsr", "20261213T195500Z")
    m = _running(run_dir)
    _fill(tiny_tmpfs)
    final = write_final_manifest(run_dir, _final(m))
    assert final.written == "minimal"  # over the running manifest's own blocks
    saved = tmp_path / "elsewhere" / f"{run_dir.name}.manifest.json"
    assert final.saved_to == saved
    assert json.loads(saved.read_text()) == json.loads(json.dumps(_final(m)))
    assert final.message() == (
        f"could not write the full {run_dir}/manifest.json (No space left on device); wrote a "
        f"minimal one (outcome, reason, fault tick, end time); the full manifest is in "
        f"{final.saved_to}")
    on_disk = json.loads((run_dir / "manifest.json").read_text())
    assert on_disk["outcome"] == "aborted" and on_disk["fault_tick"] == 8123
    assert not (run_dir / "manifest.json.tmp").exists()
    # ... and a new run on the full disk fails at once, leaving nothing behind.
    second = tiny_tmpfs / "second"
    second.mkdir()
    with pytest.raises(ConfigError, match="No space left on device"):
        write_start_manifest(second, m)
    assert sorted(p.name for p in tiny_tmpfs.iterdir()) == [run_dir.name, "filler"]
