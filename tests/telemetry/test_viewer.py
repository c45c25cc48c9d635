from __future__ import annotations

import time

import numpy as np
import pytest

from rig.telemetry.errors import RunFolderError, ViewerUnavailableError
from rig.telemetry.viewer import open_runs, recording_path, serve_runs, write_comparison_rrd

from ._support import listening_sockets
from .test_writer import rrd_columns


def test_no_display_is_a_clear_error_at_once(runs_pi, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    t0 = time.monotonic()
    with pytest.raises(ViewerUnavailableError, match=r"no display.*--serve"):
        open_runs(list(runs_pi))
    assert time.monotonic() - t0 < 1.0


def test_a_viewer_that_cannot_start_is_an_error_not_a_hang(runs_pi, monkeypatch):
    monkeypatch.setenv("DISPLAY", ":987")  # no X server there
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ViewerUnavailableError, match="exited"):
        open_runs([runs_pi[0]], startup_check_s=20.0)  # returns as soon as rerun exits


def test_missing_recording(tmp_path):
    with pytest.raises(RunFolderError, match="recording.rrd"):
        recording_path(tmp_path)
    with pytest.raises(RunFolderError, match="no run"):
        serve_runs([])


def test_comparison_recording_overlays_every_run(runs_pi, tmp_path):
    path = write_comparison_rrd(list(runs_pi), tmp_path / "cmp.rrd")
    series = rrd_columns(path)
    for label in ("SW", "DSR"):
        s = series[f"/runs/{label}/moment/M_est"]
        np.testing.assert_array_equal(np.sort(s["tick"]), np.arange(1500))
        assert f"/runs/{label}/singularity/delta_O" in series


def test_serve_runs_on_loopback_with_the_comparison(runs_pi):
    handle = serve_runs(list(runs_pi), bind="127.0.0.1")
    try:
        assert handle.comparison is not None and handle.files[0] == handle.comparison
        assert len(handle.files) == 3
        assert handle.url is not None and handle.url.startswith("http://127.0.0.1:")
        web_port = int(handle.url.split(":")[2].split("/")[0])
        assert {a for a, _, _ in listening_sockets(web_port)} == {"127.0.0.1"}
    finally:
        handle.stop()
    assert not handle.process.alive()
