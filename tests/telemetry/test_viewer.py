from __future__ import annotations

import hashlib
import io
import os
import stat
import tempfile
import time
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from rig.telemetry.errors import RunFolderError, ViewerUnavailableError
from rig.telemetry.viewer import open_runs, recording_path, serve_runs, write_comparison_rrd

from ._support import CHROMIUM, HeadlessChromium, listening_sockets
from .test_writer import rrd_columns


def test_no_display_is_a_clear_error_at_once(runs_pi, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    t0 = time.monotonic()
    with pytest.raises(ViewerUnavailableError, match=r"no display.*--serve"):
        open_runs(list(runs_pi))
    assert time.monotonic() - t0 < 1.0


def test_a_viewer_that_cannot_start_is_an_error_not_a_hang(runs_pi, monkeypatch, tmp_path):
    tmp = _private_tmp(tmp_path, monkeypatch)
    monkeypatch.setenv("DISPLAY", ":987")  # no X server there
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ViewerUnavailableError, match="exited"):
        open_runs(list(runs_pi), startup_check_s=20.0)  # returns as soon as rerun exits
    assert list(tmp.iterdir()) == []  # neither the comparison nor the viewer's log is left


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


def _private_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Point the temporary folder (``$TMPDIR``, ``tempfile.gettempdir()``) at a fresh folder."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setattr(tempfile, "tempdir", None)  # gettempdir() caches; read $TMPDIR again
    assert tempfile.gettempdir() == str(tmp)
    return tmp


def test_a_link_planted_at_the_old_shared_path_is_not_followed(runs_pi, tmp_path, monkeypatch):
    """The comparison went to ``$TMPDIR/cmg-rig-compare/compare-<hash>.rrd`` (a name anyone can
    compute), through any link planted there; now it goes into a private folder of ours."""
    tmp = _private_tmp(tmp_path, monkeypatch)
    rrds = [recording_path(p) for p in runs_pi]
    key = hashlib.sha1("\n".join(str(p.resolve()) for p in rrds).encode()).hexdigest()[:12]
    (tmp / "cmg-rig-compare").mkdir()
    planted = tmp / "cmg-rig-compare" / f"compare-{key}.rrd"
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    planted.symlink_to(victim)
    handle = serve_runs(list(runs_pi), bind="127.0.0.1")
    try:
        comparison = handle.comparison
        assert comparison is not None and handle.scratch is not None
        assert comparison.parent == handle.scratch and handle.scratch.parent == tmp
        assert stat.S_IMODE(handle.scratch.stat().st_mode) == 0o700
        assert comparison.is_file() and not comparison.is_symlink()
        assert comparison.stat().st_size > 100_000
        assert "/runs/DSR/moment/M_est" in rrd_columns(comparison)
        assert handle.process.log_path.parent == handle.scratch  # no rerun-*.log beside it
        assert sorted(p.name for p in tmp.iterdir()) == sorted(
            ["cmg-rig-compare", handle.scratch.name])
    finally:
        handle.stop()
    assert victim.read_text() == "precious" and planted.is_symlink()
    assert sorted(p.name for p in tmp.iterdir()) == ["cmg-rig-compare"]  # ours removed
    assert list(tmp.glob("**/rerun-*.log")) == []


def test_writing_the_comparison_onto_a_link_replaces_the_link(runs_pi, tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    dest = tmp_path / "cmp.rrd"
    dest.symlink_to(victim)
    write_comparison_rrd(list(runs_pi), dest)
    assert victim.read_text() == "precious"
    assert dest.is_file() and not dest.is_symlink()
    assert "/runs/SW/moment/M_est" in rrd_columns(dest)
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".compare-")]


def test_the_served_recordings_are_pushed_not_given_to_the_server(runs_pi):
    """rerun 0.41's server polls a file source from its command line at ~a core while idle
    (benchmarks/bench_viewer.py): the recordings go over gRPC from us instead."""
    handle = serve_runs(list(runs_pi), bind="127.0.0.1")
    try:
        args = handle.process.args
        assert "--serve-web" in args and not [a for a in args if a.endswith(".rrd")]
        assert handle.process.alive()
    finally:
        handle.stop()


@pytest.mark.xdist_group("wall-clock")  # paced by the wall clock: tests/conftest.py
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (/usr/bin/chromium)")
def test_served_recorded_runs_render_in_headless_chromium(runs_pi, tmp_path):
    handle = serve_runs(list(runs_pi), bind="127.0.0.1")
    browser = HeadlessChromium(CHROMIUM or "")
    try:
        assert handle.url is not None
        session = browser.open(handle.url)
        # the loading screen is a flat dark page (std ≈ 0.01-0.03); the viewer with plots ≈ 0.1+
        deadline = time.monotonic() + 90
        spread = 0.0
        while time.monotonic() < deadline:
            time.sleep(1.0)
            try:
                png = browser.screenshot(session)
            except TimeoutError:  # a loaded machine: chromium busy compiling the viewer
                continue
            spread = float(np.std(mpimg.imread(io.BytesIO(png), format="png")[..., :3]))
            if spread > 0.06:
                (tmp_path / "viewer.png").write_bytes(png)
                break
    finally:
        browser.close()
        handle.stop()
    assert spread > 0.06, f"the web viewer did not render (pixel std {spread:.3f})"
