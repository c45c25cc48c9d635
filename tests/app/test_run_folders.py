"""Run folders from the command line: damaged runs in ``rig logs`` and ``rig report``, ``-n``,
and a full disk at the start and at the end of a run (docs/telemetry.md, docs/safety.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from rig.cli import app
from rig.experiments.runner import RunRequest, run_one
from tests.telemetry._support import FailingWrites, write_run


def _request(out: Path) -> RunRequest:
    return RunRequest.from_cli(
        experiment="pi", controller="dsr", rig="mock", backend=None, lockstep=True,
        duration=None, seed=0, out=out, view=False, serve=False, bind="127.0.0.1", faults=[],
    )


def _no_room_for_manifests(monkeypatch: pytest.MonkeyPatch, larger_than: int,
                           after: int = 0) -> list[int]:
    """``manifest.json.tmp`` writes longer than ``larger_than`` raise ENOSPC, after ``after``
    successful manifest writes. Returns the list of attempted write sizes."""
    real_open = Path.open
    sizes: list[int] = []

    def full(n: int) -> bool:
        return len(sizes) > after and n > larger_than

    def fake_open(path: Path, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
        f = real_open(path, mode, *args, **kwargs)
        if path.name == "manifest.json.tmp" and "w" in mode:
            return FailingWrites(f, full, sizes)
        return f

    monkeypatch.setattr(Path, "open", fake_open)
    return sizes


def test_a_full_out_fails_the_start_with_one_line(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    _no_room_for_manifests(monkeypatch, larger_than=0)
    out = tmp_path / "logs"
    r = CliRunner().invoke(app, ["run", "experiment", "pi", "--out", str(out)])
    assert r.exit_code == 2, r.output
    err = r.stderr.splitlines()
    assert len(err) == 1, r.stderr
    assert err[0].startswith(f"error: --out {out}: cannot write {out}/")
    assert err[0].endswith("_pi_sw/manifest.json (No space left on device); no run was started: "
                           "free some space there or choose another --out")
    assert "internal error" not in r.output and "Traceback" not in r.output
    assert list(out.iterdir()) == []  # no 0-byte manifest.json.tmp, no empty run folder


def test_a_disk_full_at_the_end_still_records_the_outcome(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    sizes = _no_room_for_manifests(monkeypatch, larger_than=2000, after=1)
    lines: list[str] = []
    r = run_one(_request(tmp_path), "dsr", echo=lines.append)
    assert r.outcome == "completed", r.reason
    assert len(sizes) == 3 and sizes[0] > 2000 and sizes[1] > sizes[0] > 2000 > sizes[2]
    m = json.loads((r.run_dir / "manifest.json").read_text())
    assert m["outcome"] == "completed" and m["reason"] is None and m["ended_utc"]
    assert m["minimal_manifest"] == ("the full manifest could not be written (No space left on "
                                     "device)")
    assert "metrics" not in m and m["controller"] == "dsr"
    assert not (r.run_dir / "manifest.json.tmp").exists()
    path = r.run_dir / "manifest.json"
    assert (f"  [dsr] could not write the full {path} (No space left on device); wrote a minimal "
            "one (outcome, reason, fault tick, end time)") in "\n".join(lines)
    assert lines[-1] == f"  [dsr] completed; logs in {r.run_dir}"
    res = CliRunner().invoke(app, ["logs", "--out", str(tmp_path)])
    assert res.exit_code == 0
    row = res.output.splitlines()[2]
    assert row.startswith(f"{r.run_dir.name}   completed "), res.output
    assert row.endswith("minimal manifest: the full one did not fit")


def test_cli_logs_lists_damaged_runs_and_checks_n(tmp_path: Path) -> None:
    ok = write_run(tmp_path / "20261213T200000Z_pi_dsr", controller="dsr", start_angle_rad=np.pi,
                   metrics={"rms_error_nm": 3.0})
    bad = write_run(tmp_path / "20261213T200100Z_pi_sw", controller="sw", start_angle_rad=np.pi)
    (bad / "manifest.json").write_bytes(b"\xff\xfe")
    copy = write_run(tmp_path / "20261213T200200Z_pi_sr", controller="sr", start_angle_rad=np.pi)
    (copy / "manifest.json").unlink()
    m = json.loads((ok / "manifest.json").read_text())
    m["rotor_at_end"] = {"state": "coasting", "speed_rad_s": 348.0, "coast_time_s": None}
    (ok / "manifest.json").write_text(json.dumps(m))
    r = CliRunner().invoke(app, ["logs", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    head, rule, *rows = r.output.splitlines()
    assert "\x1b" not in r.output  # CliRunner is not a terminal: plain text
    assert head.split("  ")[0] == "run (newest first)"
    for col in ("outcome", "escape 50 % [s]", "RMS error [N m]", "peak |u| [N m]",
                "peak |p| [W]", "overshoot [rad]", "notes"):
        assert col in head, head
    assert set(rule) == {"-"} and len(rule) == max(len(x) for x in (head, *rows))
    # Newest first, each cell under its header (right-aligned numbers end where theirs does).
    assert [x.split()[0] for x in rows] == [copy.name, bad.name, ok.name]
    at = head.index("outcome")
    assert [x[at:].split()[0] for x in rows] == ["damaged", "damaged", "completed"]
    rms_end = head.index("RMS error [N m]") + len("RMS error [N m]")
    assert [x[:rms_end].split()[-1] for x in rows] == ["-", "-", "3"]
    notes = head.index("notes")
    assert [x[notes:] for x in rows] == [
        "no manifest.json beside the telemetry: a partial copy, or not written by rig run",
        "manifest.json is not UTF-8: byte 0xff at offset 0",
        "ROTOR COASTING ~348 rad/s",
    ]
    r = CliRunner().invoke(app, ["logs", "--out", str(tmp_path), "-n", "1"])
    assert r.exit_code == 0 and len(r.output.splitlines()) == 3
    assert r.output.splitlines()[2].startswith(copy.name)
    for n in ("0", "-1"):
        r = CliRunner().invoke(app, ["logs", "--out", str(tmp_path), "-n", n])
        assert r.exit_code == 2
        assert r.output == (f"error: -n {n}: must be at least 1 (the number of recent runs to "
                            "list)\n")


def test_cli_report_goes_on_without_an_unreadable_run(tmp_path: Path) -> None:
    good = write_run(tmp_path / "good", controller="dsr", start_angle_rad=np.pi)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "telemetry.parquet").write_bytes(b"garbage")
    r = CliRunner().invoke(app, ["report", str(good), str(bad), "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    err = r.stderr.splitlines()
    assert len(err) == 1, r.stderr
    assert err[0].startswith(f"left out {bad}: {bad}/telemetry.parquet: unreadable (")
    assert f"report in {tmp_path / 'out'}/: " in r.stdout and "report.md" in r.stdout
    r = CliRunner().invoke(app, ["report", str(bad)])
    assert r.exit_code == 1
    assert len(r.output.splitlines()) == 1 and r.output.startswith(f"error: {bad}/telemetry.")
    assert "internal error" not in r.output
