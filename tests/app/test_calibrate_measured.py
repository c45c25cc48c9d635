"""``rig calibrate encoder --measured`` on the mock: the offset from the pendulum's response.

The mock's pendulum hangs free below its pivot (``[backend.plant.pendulum] held = false``,
``theta0_rad = π``: a stable rest, no end stops), its encoder fitted (``[encoder]
pendulum_address``); the gimbal encoder has a mounting of its own (``[backend.encoder_mount]``)
that the rig profile under test does not know. Every run is lockstep (deterministic).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from rig.bringup.calibrate import CalibrationError
from rig.bringup.commands import calibrate_encoder_measured
from rig.bringup.measured import SweepPlan, fit_offset
from rig.cli import app
from rig.config import load_rig
from rig.config.finding import PROFILES_DIR
from rig.errors import ConfigError
from rig.telemetry.run_folder import Run, load_manifest
from rig.terminal import Terminal


def _profile(tmp_path: Path, offset_rad: float, direction: int, *, pendulum_encoder: bool = True,
             hanging: bool = True) -> Path:
    """A user's copy of the shipped mock profile, its pendulum hanging free (or clamped)."""
    text = (PROFILES_DIR / "rig-mock.toml").read_text(encoding="utf-8")
    if pendulum_encoder:
        text = text.replace("[encoder]", "[encoder]\npendulum_address = 0x58", 1)
    text += (f"\n[backend.encoder_mount]\noffset_rad = {offset_rad!r}\ndirection = {direction}\n"
             "[backend.plant.initial]\ngamma_rad = 0.3\n")
    if hanging:
        text += (f"[backend.plant.pendulum]\nheld = false\ntheta0_rad = {math.pi!r}\n"
                 "viscous_nm_s_rad = 0.5\n")
    path = tmp_path / "rig-bench.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _runs(out: Path) -> list[Path]:
    return sorted(p for p in out.iterdir() if p.is_dir()) if out.exists() else []


def _ended_safely(run_dir: Path) -> None:
    manifest = load_manifest(run_dir)
    assert manifest["phases"][-1]["phase"] == "DONE"
    assert manifest["rotor_at_end"]["state"] == "stopped"


def _run(cols: dict[str, np.ndarray[Any, np.dtype[np.float64]]]) -> Run:
    return Run(path=Path("."), manifest={}, meta={}, columns=cols, source="parquet",
               complete=True)


def _cli(args: list[str]) -> tuple[int, list[str]]:
    result = CliRunner().invoke(app, args)
    assert "Traceback" not in result.output
    return result.exit_code, [ln for ln in result.output.splitlines() if ln.strip()]


@pytest.mark.parametrize(("offset_deg", "direction"), [(3.0, 1), (7.0, -1)])
def test_the_measured_calibration_recovers_the_mocks_mounting(
        tmp_path: Path, offset_deg: float, direction: int) -> None:
    offset = math.radians(offset_deg)
    path = _profile(tmp_path, offset, direction)
    comments = [ln for ln in path.read_text(encoding="utf-8").splitlines()
                if ln.lstrip().startswith("#")]
    lines: list[str] = []
    calibrate_encoder_measured(str(path), None, amplitude_deg=10.0, period_s=4.0, cycles=3,
                               yes=True, out=tmp_path / "logs", term=Terminal(lines.append),
                               ask=None)
    after = path.read_text(encoding="utf-8")
    enc = tomllib.loads(after)["encoder"]
    # γ = d·raw + o must read the plant's γ: d = the mount's sign, o = −d·offset.
    assert enc["direction"] == direction
    err = (enc["angle_offset_rad"] + direction * offset + math.pi) % (2 * math.pi) - math.pi
    assert abs(math.degrees(err)) <= 0.5
    assert all(c in after for c in comments)
    assert any(ln.startswith("+") and "angle_offset_rad" in ln for ln in lines)
    (run_dir,) = _runs(tmp_path / "logs")
    assert run_dir.name.endswith("_calibrate-encoder-measured_procedure")
    _ended_safely(run_dir)
    # What the fit found is kept with the run; the pendulum swung a few degrees, no more.
    fit = json.loads((run_dir / "calibration.json").read_text(encoding="utf-8"))
    assert fit["sign"] == direction
    assert math.radians(1.0) < fit["theta_swing_rad"] < math.radians(15.0)
    assert fit["delta_se_rad"] < math.radians(0.5)
    assert fit["delta_se_rad"] < fit["halves_rad"] < math.radians(2.0)
    # The new calibration reads the plant's γ.
    new = load_rig(str(path))[0]
    assert new.encoder.direction == direction


def test_a_clamped_pendulum_cannot_converge_exit_2_nothing_written(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    path = _profile(tmp_path, math.radians(3.0), 1, hanging=False)
    before = path.read_bytes()
    code, lines = _cli(["calibrate", "encoder", "--measured", "--rig", str(path), "--yes",
                        "--cycles", "3", "--period", "2", "--amplitude", "5"])
    assert code == 2
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert errors == [lines[-1]]
    assert "cannot converge" in lines[-1] and "nothing written" in lines[-1]
    assert "too little pendulum response" in lines[-1]
    assert path.read_bytes() == before
    (run_dir,) = _runs(tmp_path / "logs")
    _ended_safely(run_dir)
    assert not (run_dir / "calibration.json").exists()


def test_without_a_pendulum_encoder_it_is_refused_before_anything_moves(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    path = _profile(tmp_path, 0.0, 1, pendulum_encoder=False)
    code, lines = _cli(["calibrate", "encoder", "--measured", "--rig", str(path), "--yes"])
    assert code == 2 and len(lines) == 1, lines
    assert "[encoder] pendulum_address is not set" in lines[0]
    assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize(("amplitude", "period", "cycles", "expected"), [
    (60.0, 4.0, 3, "--amplitude = 60: allowed: 1 to 45 degrees"),
    (10.0, 0.1, 3, "--period = 0.1: allowed: 0.5 to 60 s"),
    (10.0, 4.0, 1, "--cycles = 1: allowed: 3 to 50"),
    (45.0, 4.0, 3, "allowed: up to 57.3°/s (limits.gimbal_rate_max_rad_s)"),
])
def test_a_sweep_outside_its_limits_is_one_line(tmp_path: Path, amplitude: float,
                                                 period: float, cycles: int,
                                                 expected: str) -> None:
    prof = load_rig(str(_profile(tmp_path, 0.0, 1)))[0]
    prof = prof.model_copy(update={"limits": prof.limits.model_copy(
        update={"gimbal_rate_max_rad_s": 1.0})})
    with pytest.raises(ConfigError) as info:
        SweepPlan.from_options(prof, amplitude_deg=amplitude, period_s=period, cycles=cycles)
    assert expected in str(info.value)


def test_the_fit_finds_the_offset_of_a_synthetic_response() -> None:
    # The momentum balance of a hanging pendulum, integrated finely: I·θ̈ = −c θ̇ − k θ
    # + J_Ws Ω γ̇ sin γ, the encoder reading γ_m = −γ + δ (a mirrored mounting).
    inertia, c, k, h, omega0 = 0.84, 0.5, 17.7, 8.38, 419.0
    delta = math.radians(-40.0)
    dt = 0.002
    t = np.arange(0.0, 12.0, dt)
    gamma = 0.3 + 0.17 * np.sin(2 * math.pi * t / 4.0)
    gdot = 0.17 * 2 * math.pi / 4.0 * np.cos(2 * math.pi * t / 4.0)
    th, thd = np.zeros_like(t), 0.0
    for i in range(1, len(t)):
        acc = (-c * thd - k * th[i - 1] + h * gdot[i - 1] * math.sin(gamma[i - 1])) / inertia
        thd += acc * dt
        th[i] = th[i - 1] + thd * dt
    q = 2 * math.pi / 2**14  # the encoders' 14 bits
    cols = {"t": t, "gamma": np.round((delta - gamma) / q) * q, "gamma_drive": gamma,
            "Omega": np.full_like(t, omega0), "theta": np.round((math.pi + th) / q) * q}
    fit = fit_offset(_run(cols), (0.0, 12.0), omega0)
    assert fit.sign == -1
    assert abs(math.degrees(fit.delta_rad - delta)) < 0.2
    assert fit.response_rad_s == pytest.approx(h / inertia, rel=0.05)
    # The same run with the pendulum still: no response to fit.
    cols["theta"] = np.full_like(t, math.pi)
    with pytest.raises(CalibrationError, match="did not move"):
        fit_offset(_run(cols), (0.0, 12.0), omega0)


def test_measured_and_mark_reached_together_are_one_line(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    path = _profile(tmp_path, 0.0, 1)
    code, lines = _cli(["calibrate", "encoder", "--measured", "--mark-reached", "--rig",
                        str(path), "--yes"])
    assert code == 2 and len(lines) == 1, lines
    assert "--mark-reached is for the guided calibration" in lines[0]
    assert not (tmp_path / "logs").exists()
