"""A supply with dynamics in a lockstep run: the bus moves, the gimbal's rate tracking does not.

Issue 19 asked for a supply that makes the gimbal rate lag its reference as in the paper's
Fig. 6. On this rig the gimbal motor needs about 1 V and under 10 W (a current-controlled
drive on a 24 V bus), so no plausible supply, however slow or soft, reaches it through the
drive's voltage headroom: these runs pin that finding (docs/experiments.md, "A supply with
dynamics"). They start steady (no spin-up) to stay short.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rig.cli import app
from rig.experiments.runner import RunRequest, RunResult, run_one
from rig.experiments.states import Phase
from rig.telemetry.run_folder import load_run

ROOT = Path(__file__).resolve().parents[2]

#: The ``supply-weak`` case of benchmarks/timing_laws.py.
WEAK = ("[backend.plant.supply]\nresponse_s = 0.005\ntransient_resistance_ohm = 0.5\n"
        "capacitance_f = 0.00047\ncurrent_limit_a = 30.0\n")


def _drop(_line: str) -> None:
    """A console that prints nothing."""


def _run(out: Path, rig: str) -> RunResult:
    req = RunRequest.from_cli(experiment="pi", controller="dsr", rig=rig, seed=0, out=out)
    req = dataclasses.replace(req, rig=req.rig.with_steady_start(req.experiment.start_angle_rad))
    return run_one(req, "dsr", _drop)


@pytest.mark.slow
def test_a_weak_supply_moves_the_bus_but_not_the_gimbal_rate(tmp_path: Path) -> None:
    text = (ROOT / "profiles" / "rig-mock.toml").read_text(encoding="utf-8")
    weak = tmp_path / "rig-weak.toml"
    weak.write_text(text + "\n" + WEAK, encoding="utf-8")
    figures = {}
    for name, rig in (("static", "mock"), ("weak", str(weak))):
        result = _run(tmp_path / name, rig)
        assert result.outcome == "completed", result.reason
        cols = load_run(result.run_dir).columns
        prof = cols["phase"] == float(Phase.PROFILE)
        err = (cols["gamma_dot_ref"] - cols["gamma_dot"])[prof]
        bus = cols["bus_v"][prof]
        bus = bus[np.isfinite(bus)]
        figures[name] = (float(np.sqrt(np.nanmean(err ** 2))), float(bus.max() - bus.min()))
    (lag_s, bus_s), (lag_w, bus_w) = figures["static"], figures["weak"]
    assert 0.01 < lag_s < 0.1  # the rate loop's own lag (0.033 rad/s rms from the spin-up)
    # The weak supply: the same torques, so the same gimbal motion, to the last bit ...
    assert lag_w == lag_s, figures
    # ... while its bus moves more (the drive's 10 ms reports: 0.056 V against the static
    # supply's 0.035 V of lead droop during the profile).
    assert bus_w > 1.4 * bus_s, figures


def test_a_bad_supply_on_the_command_line_is_one_line_and_exit_2(tmp_path: Path) -> None:
    text = (ROOT / "profiles" / "rig-mock.toml").read_text(encoding="utf-8")
    path = tmp_path / "rig-bad.toml"
    path.write_text(text + "\n[backend.plant.supply]\nresponse_s = 0.005\n", encoding="utf-8")
    result = CliRunner().invoke(app, ["run", "experiment", "pi", "--rig", str(path)])
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "backend.plant.supply.capacitance_f = 0.0" in lines[0], \
        result.output
    assert "Traceback" not in result.output
