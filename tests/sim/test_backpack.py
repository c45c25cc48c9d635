"""The paper's claims (Sec. V.C) on the backpack simulation, the run folders, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from rig.errors import ConfigError
from rig.sim.backpack import compare, result_metrics, run_backpack, summary_table
from rig.sim.cli import parse_controllers, sim_app, validate_backpack_options
from rig.sim.simulate import SimConfig, simulate


@pytest.fixture(scope="module")
def pair():
    """SW + Wie and DSR from the anti-saturation singularity, on into saturation."""
    out = {}
    for law in ("sw-wie", "dsr"):
        res = simulate(SimConfig(controller=law, duration_s=0.36))
        out[law] = (res, result_metrics(res))
    return out


def test_dsr_escapes_the_anti_saturation_singularity_sooner(pair):
    (_, sw), (_, dsr) = pair["sw-wie"], pair["dsr"]
    assert dsr["escape_time_10_s"] < sw["escape_time_10_s"]
    assert dsr["escape_time_50_s"] < sw["escape_time_50_s"]
    ratio = compare({"sw-wie": sw, "dsr": dsr})["dsr_over_sw_wie_escape_delay_10_s"]
    assert ratio is not None and ratio < 0.6


def test_dsr_damps_the_saturation_singularity_sw_wie_overshoots(pair):
    (_, sw), (_, dsr) = pair["sw-wie"], pair["dsr"]
    assert dsr["t_saturation_s"] is not None and sw["t_saturation_s"] is not None
    assert 0.25 < dsr["t_saturation_s"] < 0.32
    assert dsr["overshoot_rad"] < 0.01
    assert sw["overshoot_rad"] > 0.2
    assert 0.25 < sw["t_overshoot_s"] < 0.33  # the paper: "~ 0.3 s"
    assert dsr["gamma_dot_sign_changes_after_sat"] == 0
    assert sw["gamma_dot_sign_changes_after_sat"] >= 2


def test_both_arrest_the_fall_and_push_the_human_back(pair):
    for res, m in pair.values():
        assert m["fall_arrested"] == 1.0
        assert m["theta2_max_deg"] < 5.2
        assert res["theta_2"][-1] < math.radians(4.0)
        assert np.max(np.abs(res["q_norm"] - 1.0)) < 1e-12


def test_dsr_energy_and_power_are_those_of_the_paper(pair):
    # the paper: "on average 16 W of power when the gimbals are active or 5 J per manoeuvre"
    m = pair["dsr"][1]
    assert 4.0 < m["energy_j"] < 6.0
    assert 10.0 < m["mean_power_w"] < 25.0
    assert m["peak_u_nm"] <= 10.0 + 1e-6
    assert m["peak_p_w"] <= 80.0 + 1e-3


def test_dsr_scissor_has_no_cross_axis_moment_wie_dithers(pair):
    (_, sw), (_, dsr) = pair["sw-wie"], pair["dsr"]
    assert dsr["cross_axis_rms_nm"] < 0.1
    assert sw["cross_axis_rms_nm"] > 10.0 * dsr["cross_axis_rms_nm"]


def test_sw_wie_escape_is_set_by_the_initial_asymmetry():
    # PAPER-NOTES 6: two identical CMGs at anti-saturation; Wie's W_M cannot split their rates
    def t10(a: float) -> float | None:
        res = simulate(SimConfig(controller="sw-wie", duration_s=0.06, asymmetry_rad=a))
        return result_metrics(res)["escape_time_10_s"]

    assert t10(0.0) is None
    sooner, later = t10(1e-3), t10(1e-9)  # the larger asymmetry escapes sooner
    assert sooner is not None and later is not None and sooner < later


def test_runs_are_deterministic():
    a = simulate(SimConfig(controller="sw-wie", duration_s=0.03))
    b = simulate(SimConfig(controller="sw-wie", duration_s=0.03))
    for name in a.columns:
        np.testing.assert_array_equal(a[name], b[name])


def test_run_folders_have_telemetry_manifest_and_figures(tmp_path):
    from rig.telemetry.run_folder import load_run

    report = run_backpack(("sw-wie", "dsr"), duration_s=0.04, out=tmp_path, asymmetry_rad=1e-5)
    assert [r.controller for r in report.runs] == ["sw-wie", "dsr"]
    assert report.overlay is not None and report.overlay.exists()
    for r in report.runs:
        assert r.run_dir is not None
        for name in (
            "manifest.json",
            "telemetry.arrows",
            "telemetry.parquet",
            "recording.rrd",
            "fig5.png",
        ):
            assert (r.run_dir / name).exists(), name
        man = json.loads((r.run_dir / "manifest.json").read_text())
        assert man["experiment"] == "backpack"
        assert man["controller"] == r.controller
        assert man["outcome"] == "completed"
        assert man["asymmetry_rad"] == 1e-5
        assert "seed" in man
        assert man["parameters"]["plant"]["gimbal_model"] == "accel"
        assert man["parameters"]["sim"]["control"]["w_M"] == 100.0
        assert man["metrics"]["escape_time_10_s"] == r.metrics["escape_time_10_s"]
        assert "dsr_over_sw_wie_escape_delay_10_s" in man["comparison"]
        run = load_run(r.run_dir)
        np.testing.assert_array_equal(run["M_v"], r.result["M_v"])
        assert run.meta["gimbal_axes"] == [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]
    table = summary_table(report)
    assert "SW + Wie" in table and "DSR" in table and "escape time 10 %" in table


def _app() -> typer.Typer:
    app = typer.Typer()
    app.add_typer(sim_app, name="sim")

    @app.callback()
    def _root() -> None:
        pass

    return app


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--asymmetry", "-1"], "--asymmetry -1.0"),
        (["--asymmetry", "nan"], "--asymmetry nan"),
        (["--duration", "0"], "--duration 0.0"),
        (["--duration", "100"], "--duration 100.0"),
        (["--controller", "pid"], "valid: sw-wie|dsr|sr|sda|sw|all"),
    ],
)
def test_cli_rejects_bad_values_in_one_line(tmp_path, args, needle):
    res = CliRunner().invoke(_app(), ["sim", "backpack", "--out", str(tmp_path), *args])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], res.output
    assert not list(tmp_path.iterdir())


def test_option_checks_raise_config_error(tmp_path):
    with pytest.raises(ConfigError, match="--duration"):
        validate_backpack_options(1e-6, -1.0, tmp_path)
    f = tmp_path / "file"
    f.write_text("")
    with pytest.raises(ConfigError, match="--out"):
        validate_backpack_options(1e-6, 0.5, f)
    assert parse_controllers(None) == ("sw-wie", "dsr")
    assert parse_controllers("all") == ("sw-wie", "dsr", "sr", "sda")
    assert parse_controllers("dsr,sw,dsr") == ("dsr", "sw")


def test_cli_backpack_prints_the_table_and_the_logs(tmp_path):
    res = CliRunner().invoke(
        _app(),
        ["sim", "backpack", "--controller", "dsr", "--duration", "0.02", "--out", str(tmp_path)],
    )
    assert res.exit_code == 0, res.output
    assert "escape time 10 %" in res.output
    assert "logs [dsr]:" in res.output
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert run_dir.name.endswith("_backpack_dsr")
