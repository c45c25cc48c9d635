from __future__ import annotations

import json

import numpy as np
import pytest

from rig.telemetry.errors import RunFolderError
from rig.telemetry.run_folder import load_manifest, load_run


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
    with pytest.raises(RunFolderError, match="unreadable"):
        load_manifest(tmp_path)


def test_metrics_null_and_non_numbers_become_none(tmp_path, runs_pi):
    sw, _ = runs_pi
    m = json.loads((sw / "manifest.json").read_text())
    m["metrics"] = {"a": None, "b": "n/a", "c": 2}
    (sw / "manifest.json").write_text(json.dumps(m))
    assert load_run(sw).metrics == {"a": None, "b": None, "c": 2.0}
