"""The viewer's layout: the profile's window, ``tick`` out of the plots, the overlay of runs."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from rig.telemetry.rerun_blueprint import (
    WINDOW_PAD_S,
    ProfileWindow,
    WindowTracker,
    make_blueprint,
    profile_window,
)
from rig.telemetry.ring import TelemetryRing
from rig.telemetry.viewer import (
    COMPARE_APPLICATION_ID,
    PROFILE_TIMELINE,
    find_run,
    prepare,
    write_comparison_rrd,
)
from rig.telemetry.writer import TelemetryWriter

from ._support import COLUMNS_N1, META_N1

PHASES = {"0": "ARM", "3": "STEADY", "4": "PROFILE", "5": "ARREST", "8": "DONE"}
META = {**META_N1, "phases": PHASES, "profile_duration_s": 1.0}
COLUMNS = ("t", "phase", "tick", "t_profile", "M_ref", "M_est", "gamma", "gamma_dot",
           "enc_age_s", "tick_late_s")  # fmt: skip


def _rows(n: int, profile: tuple[float, float], rate: float = 500.0) -> np.ndarray:
    """Rows with the profile phase (4) from ``profile[0]`` to ``profile[1]`` s, STEADY before."""
    t = np.arange(n) / rate
    phase = np.where(t < profile[0], 3, np.where(t <= profile[1], 4, 5)).astype(float)
    out = np.zeros((n, len(COLUMNS)))
    for j, c in enumerate(COLUMNS):
        out[:, j] = {"t": t, "phase": phase, "tick": np.arange(n), "t_profile": t - profile[0],
                     "M_ref": np.minimum(280 * np.clip(t - profile[0], 0, None), 10.0)
                     }.get(c, np.sin(t * (j + 1)))  # fmt: skip
    return out


def _write(run_dir: Path, controller: str, profile: tuple[float, float], n: int = 1500) -> Path:
    import json

    ring = TelemetryRing(COLUMNS, n + 10)
    with TelemetryWriter(ring, run_dir, meta={**META, "controller": controller},
                         flush_period_s=0.01) as w:  # fmt: skip
        for r in _rows(n, profile):
            assert ring.push(r)
    (run_dir / "manifest.json").write_text(json.dumps({
        "experiment": "pi", "controller": controller, "start_angle_rad": np.pi,
        "backend": "mock", "outcome": "completed", "metrics": {}}))  # fmt: skip
    assert w.stats.rows_written == n
    return run_dir


def _views(bp: rrb.Blueprint) -> list[Any]:
    out: list[Any] = []

    def walk(node: Any) -> None:
        if isinstance(node, rrb.View):
            out.append(node)
        else:
            for child in node.contents:
                walk(child)

    walk(bp.root_container)
    return out


def _series_views(bp: rrb.Blueprint) -> list[Any]:
    return [v for v in _views(bp) if isinstance(v, rrb.TimeSeriesView)]


def _view_range_s(view: Any) -> tuple[float, float] | None:
    axis = view.properties.get("TimeAxis")
    if axis is None or axis.view_range is None:
        return None
    arr = axis.view_range.as_arrow_array()
    start, end = arr.field(0)[0].value.as_py(), arr.field(1)[0].value.as_py()
    return start / 1e9, end / 1e9


def test_profile_window_from_the_phase_column():
    rows = _rows(2000, (1.0, 2.0))
    t, phase = rows[:, 0], rows[:, 1]
    w = profile_window(t, phase, META)
    assert w == ProfileWindow(1.0, 2.0)
    assert profile_window(t, np.full_like(phase, 3), META) is None  # no profile ran
    assert profile_window(t, phase, META_N1) is None  # no phase names in the meta


def test_the_tracker_finds_the_window_batch_by_batch_and_plans_its_end():
    rows = _rows(2000, (1.0, 2.0))
    tr = WindowTracker(COLUMNS, META)
    began = [tr.update(rows[k : k + 100]) for k in range(0, 600, 100)]  # up to t = 1.2 s
    assert began == [False] * 5 + [True]
    assert tr.window() == ProfileWindow(1.0, 1.198)
    assert tr.window(planned=True) == ProfileWindow(1.0, 2.0)  # profile_duration_s = 1 s
    for k in range(600, 2000, 100):
        assert not tr.update(rows[k : k + 100])
    assert tr.window() == ProfileWindow(1.0, 2.0)
    assert not WindowTracker(COLUMNS_N1, META_N1).active


def test_every_plot_opens_on_the_window_and_tick_is_never_plotted():
    bp = make_blueprint(COLUMNS, window=ProfileWindow(14.0, 17.0))
    views = _series_views(bp)
    assert len(views) >= 4
    for v in views:
        assert _view_range_s(v) == pytest.approx((14.0 - WINDOW_PAD_S, 17.0 + WINDOW_PAD_S))
    contents = [c for v in views for c in v.contents]
    assert "/other/enc_age_s" in contents and "/timing/tick_late_s" in contents
    assert not [c for c in contents if c.endswith("/tick")]
    by_name = {v.name: [str(c) for c in v.contents] for v in views}
    assert by_name["Other: ages and clocks [s]"] == ["/other/t_profile", "/other/enc_age_s"]
    assert "/other/phase" in by_name["Other"]  # the rest of "other", apart from the seconds
    whole = make_blueprint(COLUMNS)  # no window: the whole run, as before
    assert all(_view_range_s(v) is None for v in _series_views(whole))


def test_the_recording_file_ends_with_the_windows_blueprint(tmp_path):
    run = _write(tmp_path / "run", "sw", (1.0, 2.0))
    reader = RrdReader(run / "recording.rrd")
    columns: set[str] = set()
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            columns |= set(chunk.to_record_batch().schema.names)
    assert "TimeAxis:view_range" in columns


def test_prepare_gives_each_recording_its_own_ids_and_the_runs_window(tmp_path):
    sw = _write(tmp_path / "sw_pi", "sw", (1.0, 2.0))
    dsr = _write(tmp_path / "dsr_pi", "dsr", (1.2, 2.2))
    opened = prepare([sw, dsr], compare=True, scratch=tmp_path)
    cmp_rec, sw_rec, dsr_rec = opened.recordings
    assert cmp_rec.application_id == COMPARE_APPLICATION_ID and cmp_rec.path == opened.comparison
    for rec, run in ((sw_rec, sw), (dsr_rec, dsr)):
        assert rec.path == run / "recording.rrd"
        (store,) = RrdReader(rec.path).recordings()
        assert (rec.application_id, rec.recording_id) == (store.application_id,
                                                           store.recording_id)  # fmt: skip
    assert RrdReader(cmp_rec.path).recordings()[0].recording_id == cmp_rec.recording_id
    assert opened.window == ProfileWindow(1.0, 2.2)  # both runs' profiles
    assert opened.blueprint is not None
    ranges = [_view_range_s(v) for v in _series_views(opened.blueprint)]
    assert ranges and all(r == pytest.approx((1.0 - WINDOW_PAD_S, 2.2 + WINDOW_PAD_S))
                          for r in ranges)  # fmt: skip


def test_the_overlay_aligns_the_runs_on_their_profile_start(tmp_path):
    sw = _write(tmp_path / "sw_pi", "sw", (1.0, 2.0))
    dsr = _write(tmp_path / "dsr_pi", "dsr", (1.2, 2.2))
    path = write_comparison_rrd([sw, dsr], tmp_path / "cmp.rrd")
    starts: dict[str, float] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if PROFILE_TIMELINE not in batch.schema.names:
            continue
        if chunk.entity_path.endswith("/moment/M_ref"):
            pt = batch.column(PROFILE_TIMELINE).cast("int64").to_numpy() / 1e9
            m_ref = np.asarray(batch.column("Scalars:scalars").to_pylist(), dtype=float).ravel()
            starts[chunk.entity_path] = float(pt[np.argmax(m_ref > 0)])
    # the ramp starts at profile_time 0 in both runs (its first positive sample, 2 ms later)
    assert sorted(starts) == ["/runs/DSR/moment/M_ref", "/runs/SW/moment/M_ref"]
    assert all(v == pytest.approx(0.002, abs=1e-9) for v in starts.values())
    entities = {c.entity_path for c in RrdReader(path).stream()}
    assert "/runs/SW/other/enc_age_s" in entities and "/runs/SW/other/tick" not in entities


def test_a_bare_run_name_is_found_in_rig_logs(tmp_path, monkeypatch):
    logs = tmp_path / "elsewhere"
    (logs / "20261217T093410Z_pi_sw").mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("RIG_LOGS", str(logs))
    assert find_run(Path("20261217T093410Z_pi_sw")) == logs / "20261217T093410Z_pi_sw"
    assert find_run(Path("nothing")) == Path("nothing")  # left as given: the error names it
    (tmp_path / "20261217T093410Z_pi_sw").mkdir()
    assert find_run(Path("20261217T093410Z_pi_sw")) == Path("20261217T093410Z_pi_sw")


def test_the_live_view_follows_the_cursor_then_shows_the_planned_and_the_actual_window(
    tmp_path, monkeypatch
):
    import rig.telemetry.rerun_live as live_mod
    from rig.telemetry.rerun_live import LiveSink

    made: list[tuple[ProfileWindow | None, bool]] = []
    real = make_blueprint

    def recording(columns: Any, **kw: Any) -> rrb.Blueprint:
        made.append((kw.get("window"), kw.get("time_axis") is not None))
        return real(columns, **kw)

    monkeypatch.setattr(live_mod, "make_blueprint", recording)
    live = LiveSink.serve_web(bind="127.0.0.1")
    try:
        n = 1500
        ring = TelemetryRing(COLUMNS, n + 10)
        meta = {**META, "profile_duration_s": 1.5}  # planned 1.5 s, ran 1.0 s
        with TelemetryWriter(ring, tmp_path / "run", meta=meta, flush_period_s=0.01,
                             live=live) as w:  # fmt: skip
            for k, r in enumerate(_rows(n, (1.0, 2.0))):
                assert ring.push(r)
                w.check()
                if k % 100 == 99:
                    time.sleep(0.02)
    finally:
        live.close()
    assert live.stats.last_error is None and live.stats.dropped_batches == 0
    assert made[0] == (None, True)  # the cursor-following axis first
    assert made[1:] == [(ProfileWindow(1.0, 2.5), False), (ProfileWindow(1.0, 2.0), False)]
