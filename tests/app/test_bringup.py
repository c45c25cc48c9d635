"""The bring-up commands on the mock: jog, spin, check, the encoder's calibration, bad input.

Every procedure is a lockstep run (deterministic) with a run folder that ends in ``DONE``; the
calibration is checked against the mock's own encoder mounting (``[backend.encoder_mount]``),
which the rig profile under test does not know.
"""

from __future__ import annotations

import math
import os
import tomllib
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from rig.bringup.calibrate import CalibrationError
from rig.bringup.commands import calibrate_encoder, jog, spin
from rig.cli import app
from rig.config import load_rig
from rig.config.finding import PROFILES_DIR
from rig.errors import ConfigError
from rig.telemetry.run_folder import load_manifest, load_run
from rig.terminal import Terminal


def _profile(tmp_path: Path, extra: str = "", name: str = "rig-bench.toml") -> Path:
    """A user's copy of the shipped mock profile, with ``extra`` TOML appended."""
    text = (PROFILES_DIR / "rig-mock.toml").read_text(encoding="utf-8")
    path = tmp_path / name
    path.write_text(text + "\n" + extra, encoding="utf-8")
    return path


def _mount(offset_rad: float, direction: int, gamma0_rad: float = 0.3) -> str:
    return (f"[backend.encoder_mount]\noffset_rad = {offset_rad!r}\ndirection = {direction}\n"
            f"[backend.plant.initial]\ngamma_rad = {gamma0_rad!r}\n")


def _term(lines: list[str]) -> Terminal:
    return Terminal(lines.append)


def _runs(out: Path) -> list[Path]:
    return sorted(p for p in out.iterdir() if p.is_dir()) if out.exists() else []


def _ended_safely(run_dir: Path) -> dict[str, Any]:
    manifest = load_manifest(run_dir)
    assert manifest["phases"][-1]["phase"] == "DONE"
    assert manifest["rotor_at_end"]["state"] == "stopped"
    return manifest


def _no_answers(question: str) -> str | None:
    raise AssertionError(f"asked {question!r}")


# ---------------------------------------------------------------------------------- jog, spin


def test_jog_to_an_angle_shows_encoder_and_drive_agreeing(tmp_path: Path) -> None:
    lines: list[str] = []
    proc = jog(str(_profile(tmp_path)), None, to_deg=20.0, by_deg=None, rate_deg_s=15.0,
               for_s=None, out=tmp_path / "logs", term=_term(lines))
    assert math.degrees(proc.end[0]) == pytest.approx(20.0, abs=0.5)
    assert any("γ encoder" in ln and "γ drive" in ln and "difference" in ln for ln in lines)
    assert "encoder and drive: agree" in lines[-1]
    (run_dir,) = _runs(tmp_path / "logs")
    assert run_dir.name.endswith("_jog_procedure")
    manifest = _ended_safely(run_dir)
    assert manifest["outcome"] == "completed"
    assert manifest["procedure"]["to_rad"] == pytest.approx(math.radians(20.0))
    cols = load_run(run_dir).columns
    # Velocity mode within the profile's rate limit, rotor at rest throughout.
    assert float(abs(cols["gamma_dot"]).max()) <= math.radians(15.0) * 1.2
    assert float(cols["Omega"][-1]) < 10.0


def test_a_rate_jog_with_a_flipped_encoder_says_they_disagree(tmp_path: Path) -> None:
    lines: list[str] = []
    proc = jog(str(_profile(tmp_path, _mount(0.0, -1, 0.0))), None, to_deg=None, by_deg=None,
               rate_deg_s=-10.0, for_s=1.0, out=tmp_path / "logs", term=_term(lines))
    enc, drive = proc.moved()
    assert drive == pytest.approx(-math.radians(12.0), abs=math.radians(1.0))  # 1 s + ramps
    assert enc == pytest.approx(-drive, abs=math.radians(0.2))
    assert "DISAGREE IN SIGN" in lines[-1]


def test_spin_holds_omega_and_ends_with_the_rotor_stopped(tmp_path: Path) -> None:
    lines: list[str] = []
    proc = spin(str(_profile(tmp_path)), None, omega=150.0, hold_s=1.5, out=tmp_path / "logs",
                term=_term(lines))
    assert proc.reached_rad_s == pytest.approx(150.0, rel=0.05)
    shown = [ln for ln in lines if "ESC current" in ln]
    assert shown and all("bus" in ln and "temperatures" in ln for ln in shown)
    assert any("ESC FET  32.0" in ln for ln in shown)  # the mock VESC's temperature, polled
    (run_dir,) = _runs(tmp_path / "logs")
    manifest = _ended_safely(run_dir)
    assert [p["phase"] for p in manifest["phases"]] == [
        "ARM", "MOVE", "SPINUP", "STEADY", "SPINDOWN", "DONE"]


def test_check_on_the_mock_says_it_is_the_mock() -> None:
    result = CliRunner().invoke(app, ["check"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].startswith("backend: MOCK (no hardware)")
    assert any("simulated ODrive" in ln and "firmware 0.6.10" in ln for ln in lines)
    assert any("simulated VESC" in ln for ln in lines)
    rows = [ln for ln in lines if ln[:4] in ("ok  ", "sim ", "FAIL")]
    assert rows and all(ln.startswith("sim ") for ln in rows)


# ---------------------------------------------------------------------------------- calibrate


@pytest.mark.parametrize(("offset_rad", "direction"),
                         [(0.7, -1), (-2.1, 1), (3.0, -1)])
def test_calibration_recovers_the_mocks_mounting(tmp_path: Path, offset_rad: float,
                                                 direction: int) -> None:
    path = _profile(tmp_path, _mount(offset_rad, direction))
    before = path.read_text(encoding="utf-8")
    lines: list[str] = []
    calibrate_encoder(str(path), None, step_deg=5.0, rate_deg_s=None, mark_reached=True,
                      yes=True, out=tmp_path / "logs", term=_term(lines), ask=_no_answers)
    enc = tomllib.loads(path.read_text(encoding="utf-8"))["encoder"]
    # γ = d·raw + o must read 0 at the mark: d = the mount's sign, o = −d·offset (wrapped).
    want = (-direction * offset_rad + math.pi) % (2 * math.pi) - math.pi
    assert enc["direction"] == direction
    err = (enc["angle_offset_rad"] - want + math.pi) % (2 * math.pi) - math.pi
    assert abs(math.degrees(err)) <= 0.5
    # Only those two lines changed; every comment of the profile is still there.
    comments = [ln for ln in before.splitlines() if ln.lstrip().startswith("#")]
    after = path.read_text(encoding="utf-8")
    assert all(c in after for c in comments)
    assert any(ln.startswith("+") and "angle_offset_rad" in ln for ln in lines)
    (run_dir,) = _runs(tmp_path / "logs")
    _ended_safely(run_dir)
    # The new calibration sticks: a jog to γ = 0 by the encoder puts the mock's true γ there.
    jog(str(path), None, to_deg=0.0, by_deg=None, rate_deg_s=None, for_s=None,
        out=tmp_path / "logs2", term=_term([]))
    (run2,) = _runs(tmp_path / "logs2")
    truth = load_run(run2).columns["gamma_true"]
    assert abs(math.degrees(float(truth[-1]))) <= 0.5


def test_an_already_calibrated_profile_is_not_rewritten(tmp_path: Path) -> None:
    path = _profile(tmp_path, _mount(0.0, 1, 0.2))
    before = path.read_bytes()
    lines: list[str] = []
    calibrate_encoder(str(path), None, step_deg=5.0, rate_deg_s=None, mark_reached=True,
                      yes=True, out=tmp_path / "logs", term=_term(lines), ask=_no_answers)
    # The averaged offset differs from 0 by noise only: below the 6 digits written.
    enc = tomllib.loads(path.read_text(encoding="utf-8"))["encoder"]
    assert abs(enc.get("angle_offset_rad", 0.0)) < math.radians(0.05)
    assert enc.get("direction", 1) == 1
    assert len(path.read_bytes()) >= len(before) - 2


# ---------------------------------------------------------------------------------- bad input


def _cli(args: list[str]) -> tuple[int, list[str]]:
    result = CliRunner().invoke(app, args)
    assert "Traceback" not in result.output
    return result.exit_code, [ln for ln in result.output.splitlines() if ln.strip()]


@pytest.mark.parametrize(("args", "expected"), [
    (["jog", "--rate", "1000", "--for", "1"], "--rate = 1000: allowed: 0 < |rate| <= 687.5"),
    (["jog", "--to", "400"], "--to = 400: allowed: -360 to 360 degrees"),
    (["jog", "--to", "10", "--for", "1", "--rate", "5"], "give one of --to DEG, --by DEG"),
    (["jog", "--for", "1"], "--for needs --rate"),
    (["jog", "--rate", "5", "--for", "500"], "--for = 500: allowed: 0 < for <= 120 s"),
    (["spin", "--omega", "900"], "--omega = 900: allowed: 0 < omega < 460 rad/s"),
    (["spin", "--omega", "-5"], "--omega = -5: allowed"),
    (["spin", "--hold", "1e6"], "--hold = 1e+06: allowed: 0 to 600 s"),
])
def test_a_target_outside_the_limits_is_one_line_exit_2_nothing_run(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str], expected: str) -> None:
    monkeypatch.chdir(tmp_path)
    code, lines = _cli(args)
    assert code == 2
    assert len(lines) == 1 and expected in lines[0], lines
    assert not (tmp_path / "logs").exists()


def test_calibrating_a_shipped_profile_is_refused_before_anything_moves(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, lines = _cli(["calibrate", "encoder", "--rig", "mock", "--mark-reached", "--yes"])
    assert code == 2 and len(lines) == 1
    assert "a shipped profile is not edited" in lines[0]
    assert not (tmp_path / "logs").exists()


def test_a_bad_step_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    path = _profile(tmp_path)
    code, lines = _cli(["calibrate", "encoder", "--rig", str(path), "--step", "90",
                        "--mark-reached", "--yes"])
    assert code == 2 and len(lines) == 1 and "--step = 90: allowed: 0.5 to 30" in lines[0]
    assert not (tmp_path / "logs").exists()


def test_a_read_only_profile_is_refused_before_anything_moves(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    path = _profile(tmp_path, _mount(0.5, -1))
    before = path.read_bytes()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if mode == os.W_OK
                        else real_access(p, mode))
    code, lines = _cli(["calibrate", "encoder", "--rig", str(path), "--mark-reached", "--yes"])
    assert code == 2 and len(lines) == 1, lines
    assert "cannot be written (read-only); nothing written" in lines[0]
    assert path.read_bytes() == before
    assert not (tmp_path / "logs").exists()


def test_a_profile_changed_on_disk_during_the_calibration_is_not_overwritten(
        tmp_path: Path) -> None:
    path = _profile(tmp_path, _mount(0.5, -1))

    def edit_elsewhere(question: str) -> str:
        assert "write this change" in question
        path.write_text(path.read_text(encoding="utf-8") + "# edited elsewhere\n",
                        encoding="utf-8")
        return "y"

    with pytest.raises(ConfigError, match="changed on disk since it was read; nothing written"):
        calibrate_encoder(str(path), None, step_deg=5.0, rate_deg_s=None, mark_reached=True,
                          yes=False, out=tmp_path / "logs", term=_term([]), ask=edit_elsewhere)
    text = path.read_text(encoding="utf-8")
    assert text.endswith("# edited elsewhere\n")
    assert tomllib.loads(text).get("encoder", {}).get("direction", 1) == 1
    (run_dir,) = _runs(tmp_path / "logs")
    _ended_safely(run_dir)


def test_an_unconfirmed_change_is_not_written(tmp_path: Path) -> None:
    path = _profile(tmp_path, _mount(0.5, -1))
    before = path.read_bytes()
    with pytest.raises(ConfigError, match="not confirmed; nothing written"):
        calibrate_encoder(str(path), None, step_deg=5.0, rate_deg_s=None, mark_reached=True,
                          yes=False, out=tmp_path / "logs", term=_term([]),
                          ask=lambda q: "n")
    assert path.read_bytes() == before


def test_a_calibration_that_cannot_converge_is_exit_2_nothing_written(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # The mock's gear has twice the ratio the profile believes: the encoder moves half as far
    # as the drive says, whatever the offset.
    monkeypatch.chdir(tmp_path)
    path = _profile(tmp_path)
    text = path.read_text(encoding="utf-8")
    path.write_text(text.replace("[backend.plant.gimbal]", "[backend.plant.gimbal]\n"
                                 "gear_ratio = 20.0", 1), encoding="utf-8")
    before = path.read_bytes()
    with pytest.raises(CalibrationError, match=r"cannot converge: the encoder moved \+2\.5"):
        calibrate_encoder(str(path), None, step_deg=5.0, rate_deg_s=None, mark_reached=True,
                          yes=True, out=tmp_path / "logs", term=_term([]), ask=_no_answers)
    code, lines = _cli(["calibrate", "encoder", "--rig", str(path), "--mark-reached", "--yes"])
    assert code == 2
    assert [ln for ln in lines if ln.startswith("error:")] == [lines[-1]]
    assert "nothing written" in lines[-1]
    assert path.read_bytes() == before
    for run_dir in _runs(tmp_path / "logs"):
        _ended_safely(run_dir)


def test_without_a_terminal_the_guided_calibration_needs_mark_reached(tmp_path: Path) -> None:
    path = _profile(tmp_path)
    with pytest.raises(ConfigError, match="needs --mark-reached when it is not run at a "
                                          "terminal"):
        calibrate_encoder(str(path), None, step_deg=5.0, rate_deg_s=None, mark_reached=False,
                          yes=True, out=tmp_path / "logs", term=_term([]), ask=None)
    assert not (tmp_path / "logs").exists()


def test_the_guided_jogs_follow_the_answers(tmp_path: Path) -> None:
    path = _profile(tmp_path, _mount(0.0, 1, math.radians(-3.0)))
    answers = iter(["1.5", "nonsense", "1.5", "y"])
    lines: list[str] = []
    calibrate_encoder(str(path), None, step_deg=5.0, rate_deg_s=None, mark_reached=False,
                      yes=True, out=tmp_path / "logs", term=_term(lines),
                      ask=lambda q: next(answers))
    # Two jogs of +1.5° from −3° put the true γ on the mark: the offset found is ~0.
    enc = tomllib.loads(path.read_text(encoding="utf-8")).get("encoder", {})
    assert abs(math.degrees(enc.get("angle_offset_rad", 0.0))) <= 0.5
    assert any("not a number" in ln for ln in lines)
    (run_dir,) = _runs(tmp_path / "logs")  # the jogs and the measurement: one run
    _ended_safely(run_dir)


def test_stopping_the_guided_jogs_is_a_safe_stop_and_nothing_written(tmp_path: Path) -> None:
    path = _profile(tmp_path, _mount(0.4, -1))
    before = path.read_bytes()
    answers = iter(["2", "q"])
    with pytest.raises(ConfigError, match="stopped by the user before the mark; nothing written"):
        calibrate_encoder(str(path), None, step_deg=5.0, rate_deg_s=None, mark_reached=False,
                          yes=True, out=tmp_path / "logs", term=_term([]),
                          ask=lambda q: next(answers))
    assert path.read_bytes() == before
    (run_dir,) = _runs(tmp_path / "logs")
    manifest = load_manifest(run_dir)
    assert manifest["outcome"] == "aborted" and "SAFE_STOP" in [
        p["phase"] for p in manifest["phases"]]


# ---------------------------------------------------------------------------------- hardware


def _unanswering_rig(tmp_path: Path) -> Path:
    """A hardware profile whose buses open and whose devices never answer."""
    text = (PROFILES_DIR / "rig.toml").read_text(encoding="utf-8")
    data = tomllib.loads(text)
    assert data["backend"]["kind"] == "hardware"
    path = tmp_path / "rig-silent.toml"
    path.write_text(text.replace(f'interface = "{data["drive"]["interface"]}"',
                                 'interface = "virtual"', 1)
                    .replace(f'port = "{data["esc"]["port"]}"', 'port = "loop://"', 1)
                    .replace(f'port = "{data["encoder"]["port"]}"', 'port = "loop://"', 1),
                    encoding="utf-8")
    prof, _ = load_rig(str(path))
    assert (prof.drive.interface, prof.esc.port, prof.encoder.port) == (
        "virtual", "loop://", "loop://")
    return path


@pytest.mark.parametrize("args", [["run", "experiment", "pi"],
                                  ["run", "experiment", "pi", "--controller", "all"],
                                  ["jog", "--by", "5"], ["spin"]])
def test_a_rig_that_does_not_answer_stops_before_any_run_folder(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str]) -> None:
    monkeypatch.chdir(tmp_path)
    code, lines = _cli([*args, "--rig", str(_unanswering_rig(tmp_path))])
    assert code != 0
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1 and "the rig does not answer" in errors[0], lines
    assert "ODrive heartbeat" in errors[0] and "no run folder made" in errors[0]
    assert not (tmp_path / "logs").exists()
