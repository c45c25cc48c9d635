"""Fig. 3: SR and SDA flag the unaligned singularity, δ_O does not."""

from __future__ import annotations

import math

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from rig.sim.backpack import result_metrics
from rig.sim.cli import sim_app
from rig.sim.fig3_measures import measure_minima, run_measures


@pytest.fixture(scope="module")
def report():
    return run_measures(None)


def test_all_measures_flag_the_start_and_saturation(report):
    t_sat = result_metrics(report.result)["t_saturation_s"]
    assert t_sat is not None
    for name in ("delta_SR", "delta_SDA", "delta_O"):
        times = report.minima[name]
        assert times[0] < 0.01, name
        assert any(abs(tm - t_sat) < 0.02 for tm in times), (name, times, t_sat)


def test_only_sr_and_sda_flag_the_unaligned_singularity(report):
    t_sat = result_metrics(report.result)["t_saturation_s"]
    assert t_sat is not None
    cols = report.result.columns
    t = cols["t"]
    inside = {
        name: [tm for tm in report.minima[name] if 0.05 < tm < t_sat - 0.05]
        for name in ("delta_SR", "delta_SDA", "delta_O")
    }
    assert len(inside["delta_SR"]) == 1 and len(inside["delta_SDA"]) == 1
    assert inside["delta_O"] == []
    (tm,) = inside["delta_SR"]
    assert inside["delta_SDA"][0] == pytest.approx(tm, abs=0.005)
    k = int(np.argmin(np.abs(t - tm)))
    assert report.normalised["delta_O"][k] > 0.95
    # there the spin axes are anti-parallel and normal to the command (v)
    g1, g2 = cols["gamma_1"][k], cols["gamma_2"][k]
    assert abs(math.cos(g1 - g2) + 1.0) < 0.01
    assert abs(math.cos(g1)) < 0.05 and abs(math.cos(g2)) < 0.05  # ĝ_s·v = cos γ
    # and the moment is still tracked
    assert cols["M_v"][k] == pytest.approx(cols["M_ref_v"][k], rel=0.05)


def test_minima_are_found_per_stretch():
    t = np.linspace(0.0, 1.0, 11)
    y = np.array([0.0, 0.5, 1.0, 0.04, 0.01, 0.03, 1.0, 1.0, 0.02, 0.5, 0.0])
    assert measure_minima(t, y) == pytest.approx([0.0, 0.4, 0.8, 1.0])


def test_cli_measures_writes_the_figure_and_prints_the_minima(tmp_path):
    app = typer.Typer()
    app.add_typer(sim_app, name="sim")

    @app.callback()
    def _root():
        pass

    res = CliRunner().invoke(app, ["sim", "measures", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert "delta_SR" in res.output and "minima at t =" in res.output
    (png,) = tmp_path.glob("*_measures_fig3.png")
    assert png.stat().st_size > 10_000
