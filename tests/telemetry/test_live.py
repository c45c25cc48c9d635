from __future__ import annotations

import io
import time

import matplotlib.image as mpimg
import numpy as np
import pytest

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
