"""``rig identify`` on the mock: it recovers the mock's own plant, makes a twin, refuses bad input.

Lockstep runs with fixed seeds (the profiles' seed 0). The mock's plant is the truth: its
gimbal inertia as the drive sees it (``J_Tg + gear_ratio² · motor_inertia``), its friction, its
rotor. The runs are short (a 6 s chirp, a 14 s rotor test): each is shared by the tests that
need it (module fixtures); the lab's identified gimbal also makes the twin.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rig.cli import app
from rig.config import load_rig
from rig.errors import ConfigError
from rig.identify.fit import FloatArray, relative_errors
from rig.identify.run import IdentifyResult, identify
from rig.telemetry.run_folder import load_run

QUIET = """name = "quiet"
[backend]
kind = "mock"
[backend.odrive]
vel_noise_rev_s = 0.0
iq_noise_a = 0.0
[backend.vesc]
erpm_noise = 0.0
current_noise_a = 0.0
[[backend.encoders.encoders]]
address = 0x54
noise_counts = 0.0
"""

#: The shipped mock's plant, with its sensor noise (an empty rig profile is the shipped mock).
NOISY = 'name = "noisy"\n'

#: A "real rig" unlike the shipped mock: more friction, a heavier gimbal motor (and a quicker
#: rotor, to keep the pi-half runs short).
LAB = """name = "lab"
[esc]
spin_up_rate_rad_s2 = 80.0
brake_current_a = 45.0
[backend]
kind = "mock"
plant_from = "profile"   # the truth stays the truth once [identified] is written
[backend.plant.gimbal]
coulomb_nm = 0.25
viscous_nm_s_rad = 0.04
motor_inertia_kg_m2 = 4.0e-5
"""


def _profile(folder: Path, name: str, text: str) -> Path:
    path = folder / f"rig-{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _identify(path: Path, what: str, out: Path, **kw: object) -> IdentifyResult:
    prof, _ = load_rig(str(path))
    lines: list[str] = []
    return identify("gimbal" if what == "gimbal" else "rotor", prof, path, out=out,
                    echo=lines.append, **kw)  # type: ignore[arg-type]


def _gimbal_truth(path: Path) -> dict[str, float]:
    plant = load_rig(str(path))[0].mock_rig_params().plant
    g = plant.gimbal
    return {"J_Tg": plant.cmg.J_Tg + g.gear_ratio**2 * g.motor_inertia_kg_m2,
            "gimbal_viscous_nm_s_rad": g.viscous_nm_s_rad, "gimbal_coulomb_nm": g.coulomb_nm}


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("identify")


@pytest.fixture(scope="module")
def quiet_gimbal(folder: Path) -> tuple[Path, IdentifyResult]:
    path = _profile(folder, "quiet", QUIET)
    return path, _identify(path, "gimbal", folder / "logs", write=False)


@pytest.fixture(scope="module")
def lab_gimbal(folder: Path) -> tuple[Path, IdentifyResult]:
    """The lab's gimbal identified, with the profile's sensor noise, and written (``--yes``)."""
    path = _profile(folder, "lab", LAB)
    return path, _identify(path, "gimbal", folder / "logs", write=True, yes=True)


def test_gimbal_without_noise_within_5_percent(quiet_gimbal: tuple[Path, IdentifyResult]) -> None:
    path, res = quiet_gimbal
    errs = relative_errors(res.fit, _gimbal_truth(path))
    assert max(errs.values()) < 0.05, errs


def test_gimbal_with_the_profiles_noise_within_10_percent(
        lab_gimbal: tuple[Path, IdentifyResult]) -> None:
    path, res = lab_gimbal
    truth = _gimbal_truth(path)
    errs = relative_errors(res.fit, truth)
    assert max(errs.values()) < 0.10, errs
    assert res.fit["gimbal_backlash_rad"].value == 0.0  # the mock's gear is rigid
    for e in res.fit.estimates:
        assert e.se > 0
    assert 0 < res.fit.residual_rel < 0.1


def test_the_run_is_a_normal_run_folder_with_the_fit(
        lab_gimbal: tuple[Path, IdentifyResult]) -> None:
    _, res = lab_gimbal
    names = {p.name for p in res.run_dir.iterdir()}
    assert {"manifest.json", "telemetry.parquet", "can.asc", "serial.log"} <= names
    m = json.loads((res.run_dir / "manifest.json").read_text(encoding="utf-8"))
    assert m["outcome"] == "completed" and m["procedure"]["name"] == "identify-gimbal"
    assert m["rotor_at_end"]["state"] == "stopped"
    ident = m["identification"]
    assert [e["name"] for e in ident["estimates"]][:3] == [
        "J_Tg", "gimbal_viscous_nm_s_rad", "gimbal_coulomb_nm"]
    assert ident["window"][1] - ident["window"][0] == pytest.approx(6.0)


def test_report_draws_measured_against_the_model(
        lab_gimbal: tuple[Path, IdentifyResult], folder: Path) -> None:
    from rig.telemetry.identify_report import gimbal_prediction
    from rig.telemetry.report import write_report

    _, res = lab_gimbal
    data = gimbal_prediction(load_run(res.run_dir))
    assert data is not None
    _, _, measured, predicted = data
    rms = float(np.sqrt(np.mean((measured - predicted) ** 2)))
    assert rms < 0.02 * float(np.abs(measured).max())  # the model follows the gimbal
    paths = write_report([res.run_dir], folder / "report")
    assert any(p.name.startswith("identify_") and p.suffix == ".png" for p in paths)
    md = (folder / "report" / "report.md").read_text(encoding="utf-8")
    assert "## Identification" in md and "`J_Tg`" in md


@pytest.mark.slow
def test_rotor_within_5_percent_with_noise(folder: Path) -> None:
    path = _profile(folder, "rotor", 'name = "rotor"\n')
    res = _identify(path, "rotor", folder / "logs", write=False)
    plant = load_rig(str(path))[0].mock_rig_params().plant
    errs = relative_errors(res.fit, {"J_Ws": plant.cmg.J_Ws,
                                     "rotor_viscous_nm_s_rad": plant.rotor.viscous_nm_s_rad,
                                     "rotor_coulomb_nm": plant.rotor.coulomb_nm})
    assert max(errs.values()) < 0.05, errs
    m = json.loads((res.run_dir / "manifest.json").read_text(encoding="utf-8"))
    assert [s[1] for s in m["identification"]["segments"]] == [
        "spin-up", "coast", "brake", "coast-low"]
    assert m["rotor_at_end"]["state"] == "stopped"


#: The twin's γ(t) over pi-half's profile (DSR) stays within this of the rig's, rad RMS. Measured:
#: 7.8e-5 rad (largest difference 3.8e-4 rad, one encoder count); the shipped mock's plant,
#: unidentified, is 6.6e-3 rad RMS from it (docs/hardware.md).
TWIN_RMS_RAD = 1e-3


def _profile_gamma(run_dir: Path) -> FloatArray:
    c = load_run(run_dir).columns
    gamma: FloatArray = c["gamma"][c["phase"] == 4.0]  # PROFILE
    return gamma


@pytest.mark.slow
def test_the_identified_twin_reproduces_a_pi_half_run(
        lab_gimbal: tuple[Path, IdentifyResult], folder: Path) -> None:
    from rig.experiments.runner import RunRequest, run_request

    lab, res = lab_gimbal
    assert res.written
    text = lab.read_text(encoding="utf-8")
    assert "[identified]" in text and "# ± " in text  # each value with its standard error
    # The twin: the profile with what was identified, the truth's gimbal table left out.
    twin_text = text.replace('plant_from = "profile"', 'plant_from = "identified"')
    start = twin_text.index("[backend.plant.gimbal]")
    end = twin_text.index("\n\n", start) if "\n\n" in twin_text[start:] else len(twin_text)
    twin = _profile(folder, "twin", twin_text[:start] + twin_text[end:])
    assert load_rig(str(twin))[0].mock_rig_params().plant.gimbal.coulomb_nm == pytest.approx(
        0.25, rel=0.05)
    runs = {}
    for name, path in (("lab", lab), ("twin", twin)):
        req = RunRequest.from_cli(experiment="pi-half", controller="dsr", rig=str(path),
                                  out=folder / f"pi-half-{name}")
        lines: list[str] = []
        (r,) = run_request(req, echo=lines.append)
        assert r.outcome == "completed"
        runs[name] = _profile_gamma(r.run_dir)
    n = min(runs["lab"].size, runs["twin"].size)
    rms = float(np.sqrt(np.mean((runs["lab"][:n] - runs["twin"][:n]) ** 2)))
    assert rms < TWIN_RMS_RAD, rms


# ---------------------------------------------------------------------------------- bad input


def _cli(args: list[str]) -> tuple[int, list[str]]:
    result = CliRunner().invoke(app, args)
    return result.exit_code, [ln for ln in result.output.splitlines() if ln.startswith("error")]


def test_an_excitation_beyond_its_budget_is_refused_before_anything_moves(tmp_path: Path) -> None:
    path = _profile(tmp_path, "lab", NOISY)
    before = path.read_bytes()
    out = tmp_path / "logs"
    code, errors = _cli(["identify", "gimbal", "--rig", str(path), "--torque", "3",
                         "--out", str(out)])
    assert code == 2 and errors == ["error: command line: --torque = 3: allowed: 0 < value <= "
                                    "2 N m (identify.torque_nm)"]
    wide = _profile(tmp_path, "wide", NOISY + "[identify]\nf_lo_hz = 0.5\n")
    code, errors = _cli(["identify", "gimbal", "--rig", str(wide), "--out", str(out)])
    assert code == 2 and len(errors) == 1 and "above the budget identify.angle_rad" in errors[0]
    bad = _profile(tmp_path, "bad", NOISY + "[identify]\ntorque_nm = 20.0\n")
    code, errors = _cli(["identify", "gimbal", "--rig", str(bad), "--out", str(out)])
    assert code == 2 and len(errors) == 1 and "identify.torque_nm" in errors[0]
    assert not out.exists() and path.read_bytes() == before  # no run folder, nothing written


def test_a_profile_that_cannot_be_written_is_refused_before_anything_moves(tmp_path: Path) -> None:
    out = tmp_path / "logs"
    code, errors = _cli(["identify", "gimbal", "--rig", "mock", "--out", str(out)])
    assert code == 2 and len(errors) == 1 and "a shipped profile is not edited" in errors[0]
    assert not out.exists()
    if os.geteuid() == 0:
        return  # root writes read-only files
    path = _profile(tmp_path, "ro", NOISY)
    path.chmod(0o444)
    code, errors = _cli(["identify", "rotor", "--rig", str(path), "--out", str(out)])
    assert code == 2 and len(errors) == 1 and "cannot be written (read-only)" in errors[0]
    assert not out.exists()


def test_too_little_excitation_cannot_converge(tmp_path: Path) -> None:
    # 0.05 N m is below the gimbal's Coulomb friction (0.15 N m): it never slides.
    path = _profile(tmp_path, "lab", NOISY)
    before = path.read_bytes()
    out = tmp_path / "logs"
    code, errors = _cli(["identify", "gimbal", "--rig", str(path), "--torque", "0.05",
                         "--duration", "1.5", "--yes", "--out", str(out)])
    assert code == 2 and len(errors) == 1, errors
    assert "identify gimbal: only" in errors[0] and "nothing written" in errors[0]
    assert path.read_bytes() == before
    (run_dir,) = out.iterdir()
    m = json.loads((run_dir / "manifest.json").read_text(encoding="utf-8"))
    assert m["outcome"] == "completed" and m["rotor_at_end"]["state"] == "stopped"
    assert "usable windows" in m["identification"]["error"]


def test_a_profile_changed_during_the_run_is_not_written(tmp_path: Path) -> None:
    path = _profile(tmp_path, "lab", NOISY)

    def someone_edits(question: str) -> bool:
        path.write_text(NOISY + "# edited meanwhile\n", encoding="utf-8")
        return True

    with pytest.raises(ConfigError, match="changed on disk since it was read; nothing written"):
        _identify(path, "gimbal", tmp_path / "logs", duration=2.0, confirm=someone_edits)
    assert path.read_text(encoding="utf-8") == NOISY + "# edited meanwhile\n"


def test_leaving_the_angle_budget_during_the_run_stops_it_safely(tmp_path: Path) -> None:
    # The profile believes J_Tg = 0.0397 (its prediction: 0.43 rad); the mock's gimbal is
    # 3.5 times lighter and the centring hold soft, so the chirp moves it further than
    # predicted: the run's own check stops it.
    path = _profile(tmp_path, "light", NOISY + "[identify]\nhold_bandwidth_hz = 0.2\n"
                    "[backend]\nkind = 'mock'\n[backend.plant.cmg]\nJ_Tg = 0.01\n")
    before = path.read_bytes()
    out = tmp_path / "logs"
    code, errors = _cli(["identify", "gimbal", "--rig", str(path), "--yes", "--out", str(out)])
    assert code == 3 and len(errors) == 1 and "left its angle budget" in errors[0], errors
    assert path.read_bytes() == before
    (run_dir,) = out.iterdir()
    m = json.loads((run_dir / "manifest.json").read_text(encoding="utf-8"))
    assert m["outcome"] == "aborted" and "left its angle budget" in m["reason"]
    phases = [p["phase"] for p in m["phases"]]
    assert phases[-2:] == ["SAFE_STOP", "DONE"] and m["rotor_at_end"]["state"] == "stopped"


def test_the_gimbal_is_not_identified_with_the_rotor_spinning(tmp_path: Path) -> None:
    path = _profile(tmp_path, "spinning", NOISY + "[backend]\nkind = 'mock'\n"
                    "[backend.plant.initial]\nomega_rad_s = 150.0\n")
    code, errors = _cli(["identify", "gimbal", "--rig", str(path), "--no-write",
                         "--out", str(tmp_path / "logs")])
    assert code == 3 and len(errors) == 1 and "the rotor is spinning" in errors[0], errors
    (run_dir,) = (tmp_path / "logs").iterdir()
    m = json.loads((run_dir / "manifest.json").read_text(encoding="utf-8"))
    assert m["outcome"] == "aborted" and m["rotor_at_end"]["state"] == "stopped"
