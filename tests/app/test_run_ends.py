"""Every run ends, and says truly how (issue 17, sections 1 and 2).

A failure that keeps failing (a full disk) must not stop the safe stop from running to its end;
a rotor that does not follow its command is found in the phase where it happens; a rotor left
spinning is said on the console, in the manifest and in its warnings.
"""

from __future__ import annotations

import errno
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from rig.config import load_rig
from rig.experiments.rotor import RotorWatch, coast_time_s, describe_duration
from rig.experiments.runner import RunRequest, RunResult, run_one
from rig.experiments.session import Phase


def _run(out: Path, faults: list[str], echo: Any = None,
         safe_stop_s: float | None = None) -> RunResult:
    req = RunRequest.from_cli(
        experiment="pi", controller="dsr", rig="mock", backend=None, lockstep=True,
        duration=None, seed=0, out=out, view=False, serve=False, bind="127.0.0.1",
        faults=faults,
    )
    if safe_stop_s is not None:  # the safe stop's time limit (60 s on the shipped mock)
        seq = req.rig.sequence.model_copy(update={"safe_stop_timeout_s": safe_stop_s})
        req.rig = req.rig.model_copy(update={"sequence": seq})
    return run_one(req, "dsr", echo=echo or (lambda s: None))


def _manifest(r: RunResult) -> dict[str, Any]:
    m = json.loads((r.run_dir / "manifest.json").read_text())
    assert isinstance(m, dict)
    return m


def test_a_failure_that_repeats_does_not_stop_the_safe_stop(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The traffic log's disk fills up: its error is latched once, the stop runs to its end."""
    from rig.telemetry import traffic

    original = traffic.TrafficFiles.write

    def write(self: Any, can_records: Any, serial_records: Any) -> Any:
        # The disk is full from the records of t = 8 s on (the rotor spinning up): a point of
        # the run, not a count of batches (how the records are batched is the machine's pace).
        can_list, serial_list = list(can_records), list(serial_records)
        if any(r[0] > 8.0 for r in can_list) or any(r[0] > 8.0 for r in serial_list):
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(self, can_list, serial_list)

    monkeypatch.setattr(traffic.TrafficFiles, "write", write)
    # The traffic logs written by a thread here (a whole run's writer process writes them
    # itself; its traffic failure: tests/telemetry/test_process_writer.py).
    from rig.experiments import runner

    monkeypatch.setattr(runner, "_writer_kind", lambda req: "thread")
    lines: list[str] = []
    r = _run(tmp_path, [], echo=lines.append)
    m = _manifest(r)
    assert m["outcome"] == "aborted" and "logging failed" in (m["reason"] or "")
    assert [p["phase"] for p in m["phases"]][-2:] == ["SAFE_STOP", "DONE"]
    t_stop = next(p["t"] for p in m["phases"] if p["phase"] == "SAFE_STOP")
    assert t_stop > 8.0  # not before the disk filled (how soon after is the machine's pace)
    assert m["rotor_at_end"]["state"] in ("stopped", "unknown")
    t = pq.read_table(r.run_dir / "telemetry.parquet").to_pydict()
    phase = np.asarray(t["phase"])
    omega = np.asarray(t["Omega"], dtype=float)
    stop = phase == int(Phase.SAFE_STOP)
    assert stop.sum() < 60 * 500  # it ended well inside its time limit
    assert omega[-1] < 10.0 or math.isnan(omega[-1])  # the brake was sent and acted


def test_a_stalled_rotor_is_found_during_spin_up(tmp_path: Path) -> None:
    r = _run(tmp_path, ["rotor-stall@6.0"])
    m = _manifest(r)
    assert "below its command" in (m["reason"] or ""), m["reason"]
    t_stop = next(p["t"] for p in m["phases"] if p["phase"] == "SAFE_STOP")
    assert t_stop - 6.0 < 2.0  # was 16 s ("not steady after 10 s")
    assert [p["phase"] for p in m["phases"]][-3] == "SPINUP"


def test_a_brake_without_effect_is_said_and_the_rotor_reported(tmp_path: Path) -> None:
    lines: list[str] = []
    # The faulted ESC's rotor coasts until the safe stop's limit: 5 s (two of the brake's
    # 2 s checks, esc.brake_check_s) instead of the shipped 60 s of coasting.
    r = _run(tmp_path, ["vesc-fault@15.5"], echo=lines.append, safe_stop_s=5.0)
    m = _manifest(r)
    assert any("the brake has no effect" in n["text"] for n in m["notes"])
    rotor = m["rotor_at_end"]
    assert rotor["state"] == "coasting" and rotor["speed_rad_s"] > 300
    assert 300 < rotor["coast_time_s"] < 1200
    assert any("still spinning" in w for w in m["warnings"])
    assert any("ROTOR STILL SPINNING" in ln for ln in lines)
    assert any("note: ESC: the brake has no effect" in ln for ln in lines)


def test_a_lost_esc_link_says_the_rotor_coasts(tmp_path: Path) -> None:
    lines: list[str] = []
    r = _run(tmp_path, ["serial-disconnect@15.5:vesc"], echo=lines.append)
    m = _manifest(r)
    assert any("left to coast" in n["text"] for n in m["notes"])
    assert m["rotor_at_end"]["state"] == "coasting"
    assert any("still spinning" in w for w in m["warnings"])
    assert lines[-1].startswith("  [dsr] ABORTED: ESC: serial link lost")
    assert "ROTOR STILL SPINNING" in lines[-1]
    # events.jsonl (and rerun's /events): the note, the warning and the end at WARNING.
    events = [json.loads(x) for x in (r.run_dir / "events.jsonl").read_text().splitlines()]
    warned = [e["text"] for e in events if e["level"] == "WARNING"]
    assert any(t.startswith("SAFE STOP: ") and "ESC: serial link lost" in t for t in warned)
    assert any(t.startswith("ESC link lost: the rotor is left to coast") for t in warned)
    assert any(t.startswith("warning: the rotor was still spinning") for t in warned)
    assert warned[-1].startswith("aborted: ESC: serial link lost")
    assert {e["level"] for e in events} == {"INFO", "WARNING"}


def test_a_law_that_keeps_returning_nan_stops_the_run(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from rig.experiments.law_adapter import LawAdapter

    original = LawAdapter.step

    def step(self: LawAdapter, *args: Any) -> None:
        original(self, *args)
        self.u_cmd = math.nan

    monkeypatch.setattr(LawAdapter, "step", step)
    r = _run(tmp_path, [])
    m = _manifest(r)
    assert "setpoints not finite for 4 ticks in a row" in (m["reason"] or ""), m["reason"]
    t = pq.read_table(r.run_dir / "telemetry.parquet").to_pydict()
    assert np.all(np.isfinite(np.asarray(t["u_cmd"], dtype=float)))  # the guard sent zero


def test_rotor_watch_tracking_and_braking() -> None:
    rig, _ = load_rig("mock")
    w = RotorWatch(rig.esc)
    assert w.step(0.0, "speed", 100.0, 130.0) is None  # a lag within the limit
    assert w.step(0.0, "speed", 10.0, 100.0) is None  # too far behind: the clock starts
    assert w.step(0.9, "speed", 10.0, 100.0) is None
    got = w.step(1.0, "speed", 10.0, 100.0)
    assert got is not None and "90 rad/s below its command" in got
    assert w.step(1.1, "speed", math.nan, 100.0) is None  # no sample: nothing to say
    assert w.step(2.0, "brake", 400.0, 0.0) is None
    assert w.step(4.0, "brake", 350.0, 0.0) is None  # 25 rad/s² acts
    got = w.step(6.0, "brake", 348.0, 0.0)
    assert got is not None and "the brake has no effect" in got
    assert w.step(6.1, "coast", 348.0, 0.0) is None


def test_coast_time() -> None:
    rig, _ = load_rig("mock")
    c = rig.cmg
    t = coast_time_s(c, 420.0)
    assert t is not None
    expected = c.J_Ws / c.rotor_viscous_nm_s_rad * math.log1p(
        c.rotor_viscous_nm_s_rad * 420.0 / c.rotor_coulomb_nm)
    assert t == pytest.approx(expected)
    assert coast_time_s(c, math.nan) is None
    no_friction = c.model_copy(update={"rotor_coulomb_nm": 0.0, "rotor_viscous_nm_s_rad": 0.0})
    assert coast_time_s(no_friction, 420.0) is None
    assert describe_duration(30.0) == "30 s" and describe_duration(660.0) == "11 min"
