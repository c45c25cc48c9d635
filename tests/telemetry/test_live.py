from __future__ import annotations

import io
import json
import stat
import tempfile
import time
from pathlib import Path
from typing import Any

import matplotlib.image as mpimg
import numpy as np
import pytest
from typer.testing import CliRunner

from rig.cli import app
from rig.experiments.request import bind_warning
from rig.telemetry._process import free_port
from rig.telemetry.rerun_live import LiveOptions, LiveSink
from rig.telemetry.ring import TelemetryRing
from rig.telemetry.run_folder import load_run
from rig.telemetry.writer import TelemetryWriter

from ._support import (
    CHROMIUM,
    COLUMNS_N1,
    META_N1,
    HeadlessChromium,
    listening_sockets,
    socket_inodes_of,
    synthetic_rows,
)


def _run_with_live(run_dir, live: LiveSink, n: int = 1000, at_row=None) -> np.ndarray:
    ring = TelemetryRing(COLUMNS_N1, 2 * n)
    rows = synthetic_rows(n)
    with TelemetryWriter(ring, run_dir, meta=META_N1, flush_period_s=0.01, live=live) as w:
        for k, r in enumerate(rows):
            assert ring.push(r)
            w.check()
            if k % 50 == 49:
                time.sleep(0.01)
            if at_row is not None and k == at_row[0]:
                at_row[1]()
    return rows


@pytest.fixture
def served():
    live = LiveSink.serve_web(bind="127.0.0.1")
    yield live
    live.close()


def test_served_web_viewer_listens_on_loopback_only(served):
    """`--bind 127.0.0.1`: both the gRPC proxy and the web viewer, and nothing on 0.0.0.0."""
    assert served.process is not None and served.process.alive()
    assert served.web_url is not None and served.web_url.startswith("http://127.0.0.1:")
    grpc_port = int(served.url.rsplit(":", 1)[1].split("/")[0])
    web_port = int(served.web_url.split(":")[2].split("/")[0])
    ours = socket_inodes_of(served.process.pid)
    for port in (grpc_port, web_port):
        socks = listening_sockets(port)
        assert socks, f"nothing listens on {port}"
        assert {addr for addr, _, _ in socks} == {"127.0.0.1"}, socks
        assert all(inode in ours for _, _, inode in socks)  # and it is the rerun process


def test_live_run_reaches_the_server_and_the_files_are_complete(tmp_path, served):
    rows = _run_with_live(tmp_path / "run", served)
    stats = served.stats
    assert stats.offered_batches > 5
    assert stats.sent_batches == stats.offered_batches and stats.dropped_batches == 0
    assert stats.errors == 0 and stats.stalls == 0
    np.testing.assert_array_equal(load_run(tmp_path / "run")["seq"], rows[:, 1])


def test_unreachable_viewer_drops_live_batches_never_file_rows(tmp_path):
    """Nobody listens (connecting blocks for seconds in rerun): the live queue fills, batches
    are dropped and counted, the writer thread never waits, and the files are complete."""
    live = LiveSink.connect(
        f"rerun+http://127.0.0.1:{free_port('127.0.0.1')}/proxy",
        options=LiveOptions(backlog_batches=2, flush_timeout_s=0.02, end_timeout_s=0.2),
    )
    rows = _run_with_live(tmp_path / "run", live)
    live.close()
    assert live.stats.queue_full_batches > 0
    assert live.stats.dropped_rows > 0
    np.testing.assert_array_equal(load_run(tmp_path / "run")["seq"], rows[:, 1])


def test_viewer_that_dies_mid_run_stalls_the_live_stream_not_the_files(tmp_path):
    live = LiveSink.serve_web(
        bind="127.0.0.1", options=LiveOptions(flush_timeout_s=0.02, end_timeout_s=0.2)
    )
    assert live.process is not None
    try:
        rows = _run_with_live(tmp_path / "run", live, n=1500, at_row=(300, live.process.stop))
    finally:
        live.close()
    assert live.stats.sent_batches > 0
    assert live.stats.stalls >= 1 and live.stats.dropped_batches > 0
    np.testing.assert_array_equal(load_run(tmp_path / "run")["seq"], rows[:, 1])


def test_bind_to_all_interfaces_is_possible_when_asked():
    live = LiveSink.serve_web(bind="0.0.0.0")
    try:
        grpc_port = int(live.url.rsplit(":", 1)[1].split("/")[0])
        assert {a for a, _, _ in listening_sockets(grpc_port)} == {"0.0.0.0"}
        assert live.url.startswith("rerun+http://127.0.0.1:")  # local clients use loopback
    finally:
        live.close()
    assert live.process is not None and not live.process.alive()


def _private_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Point the temporary folder (``$TMPDIR``, ``tempfile.gettempdir()``) at a fresh folder."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setattr(tempfile, "tempdir", None)  # gettempdir() caches; read $TMPDIR again
    assert tempfile.gettempdir() == str(tmp)
    return tmp


def test_the_servers_log_is_private_and_removed_on_close(tmp_path, monkeypatch):
    tmp = _private_tmp(tmp_path, monkeypatch)
    live = LiveSink.serve_web(bind="127.0.0.1")
    try:
        assert live.process is not None
        log = live.process.log_path
        assert log.parent.parent == tmp and log.name == "rerun.log"
        assert stat.S_IMODE(log.parent.stat().st_mode) == 0o700
        _run_with_live(tmp_path / "run", live, n=200)
        assert log.is_file()
    finally:
        live.close()
    assert list(tmp.iterdir()) == []
    live.close()  # idempotent


@pytest.mark.xdist_group("wall-clock")  # paced by the wall clock: tests/conftest.py
def test_a_served_run_leaves_no_rerun_log_and_warns_beyond_loopback(tmp_path, monkeypatch):
    """`rig run experiment pi --serve --bind 0.0.0.0`: the warning on the console and in the
    manifest, and nothing left in the temporary folder. The server itself listens on loopback
    (the test must not serve on every interface): only its address is replaced. A real-time run
    on a loaded test machine may abort on overruns (exit 3), which is not the point here."""
    tmp = _private_tmp(tmp_path, monkeypatch)
    binds: list[str] = []
    real_serve_web = LiveSink.serve_web

    def serve_on_loopback(**kwargs: Any) -> LiveSink:
        binds.append(kwargs.pop("bind"))
        return real_serve_web(bind="127.0.0.1", **kwargs)

    monkeypatch.setattr(LiveSink, "serve_web", serve_on_loopback)
    out = tmp_path / "out"
    result = CliRunner().invoke(app, [
        "run", "experiment", "pi", "--serve", "--bind", "0.0.0.0", "--controller", "sw",
        "--duration", "0.1", "--out", str(out)])  # fmt: skip
    assert result.exit_code in (0, 3), result.output
    assert binds == ["0.0.0.0"]
    warning = bind_warning("0.0.0.0")
    assert warning is not None
    lines = result.output.splitlines()
    assert f"warning: {warning}" in lines
    assert not any(ln.startswith("live web viewer:") and "only" in ln for ln in lines)
    (run_dir,) = out.iterdir()
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["outcome"] in ("completed", "aborted")
    assert manifest["warnings"][0] == warning
    assert not (run_dir / "rerun.log").exists()
    assert list(tmp.rglob("*")) == []  # no rerun-*.log, no folder of ours


@pytest.mark.xdist_group("wall-clock")  # paced by the wall clock: tests/conftest.py
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (/usr/bin/chromium)")
def test_served_web_viewer_renders_in_headless_chromium(tmp_path, served):
    _run_with_live(tmp_path / "run", served, n=1500)
    assert served.web_url is not None
    browser = HeadlessChromium(CHROMIUM or "")
    try:
        session = browser.open(served.web_url)
        # the loading screen is a flat dark page (std ≈ 0.01-0.03); the viewer with plots ≈ 0.1+
        deadline = time.monotonic() + 45
        spread = 0.0
        while time.monotonic() < deadline:
            time.sleep(1.0)
            png = browser.screenshot(session)
            img = mpimg.imread(io.BytesIO(png), format="png")
            spread = float(np.std(img[..., :3]))
            if spread > 0.06:
                break
        (tmp_path / "viewer.png").write_bytes(png)
    finally:
        browser.close()
    assert img.shape[1] == 1280
    assert spread > 0.06, f"the web viewer did not render (pixel std {spread:.3f})"
