"""The mock's steady start gives the same profile phase as a full spin-up, within the noise.

The steady start (``rig sweep --steady-start``, ``[backend] steady_start``) puts the plant at
the rotor's steady speed and the experiment's start angle and skips the spin-up and spin-down.
The noise is drawn in another order (fewer ticks before the profile), so the runs are not the
same bit for bit; what matters is that the profile phase, which every metric is computed
from, is the same to within what another seed changes.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from rig.experiments.runner import RunRequest, RunResult, run_one
from rig.experiments.states import Phase
from rig.telemetry.run_folder import load_run

pytestmark = pytest.mark.slow


def _drop(_line: str) -> None:
    """A console that prints nothing."""



def _steady_run(out: Path, controller: str) -> RunResult:
    req = RunRequest.from_cli(experiment="pi", controller=controller, rig="mock", seed=0,
                              out=out)
    req = dataclasses.replace(req, rig=req.rig.with_steady_start(req.experiment.start_angle_rad))
    return run_one(req, controller, _drop)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory,
         reference_run: Callable[[str], RunResult]) -> dict[tuple[str, bool], RunResult]:
    """The steady starts, and the full spin-ups: the same requests as the reference runs of
    ``pi/dsr`` and ``pi/sw`` (the shipped mock, lockstep, seed 0), so those runs are used."""
    out = tmp_path_factory.mktemp("steady")
    full = {(c, False): reference_run(f"pi/{c}") for c in ("dsr", "sw")}
    return {**{(c, True): _steady_run(out, c) for c in ("dsr", "sw")}, **full}


def _profile(r: RunResult) -> dict[str, np.ndarray]:
    cols = load_run(r.run_dir).columns
    sel = cols["phase"] == float(Phase.PROFILE)
    return {k: v[sel] for k, v in cols.items()}


def test_the_steady_start_skips_the_spin_up_and_says_so(runs) -> None:
    for c in ("dsr", "sw"):
        steady = json.loads((runs[c, True].run_dir / "manifest.json").read_text())
        full = json.loads((runs[c, False].run_dir / "manifest.json").read_text())
        assert steady["profiles"]["rig"]["values"]["backend"]["steady_start"] is True
        assert full["profiles"]["rig"]["values"]["backend"]["steady_start"] is False
        t = {p["phase"]: p["t"] for p in steady["phases"]}
        tf = {p["phase"]: p["t"] for p in full["phases"]}
        assert t["STEADY"] - t["SPINUP"] < 0.01  # no ramp
        assert tf["STEADY"] - tf["SPINUP"] > 5.0  # 419 rad/s at 50 rad/s²
        assert t["DONE"] - t["SPINDOWN"] < 0.01  # no spin-down
        assert steady["outcome"] == full["outcome"] == "completed"
        assert steady["rotor_at_end"]["state"] == "simulated"
        assert steady["warnings"] == []


def test_dsr_profile_matches_a_full_spin_up(runs) -> None:
    s, f = runs["dsr", True].metrics, runs["dsr", False].metrics
    assert abs(s["escape_time_10_s"] - f["escape_time_10_s"]) <= 0.006  # 3 ticks
    assert abs(s["escape_time_50_s"] - f["escape_time_50_s"]) <= 0.006
    for key, rel in (("rms_error_nm", 0.01), ("energy_j", 0.02), ("peak_u_nm", 0.03),
                     ("peak_p_w", 0.03)):
        assert s[key] == pytest.approx(f[key], rel=rel), key
    ps, pf = _profile(runs["dsr", True]), _profile(runs["dsr", False])
    n = min(ps["M_est"].size, pf["M_est"].size)
    assert n > 1400
    d = ps["M_est"][:n] - pf["M_est"][:n]
    # The estimated moment along the whole profile: within 2 % of the 10 N m peak (RMS).
    assert math.sqrt(float(np.nanmean(d * d))) < 0.2
    # The gimbal's path, the wrap of ±π aside: within 0.05 rad all along.
    dg = np.angle(np.exp(1j * (ps["gamma"][:n] - pf["gamma"][:n])))
    assert float(np.nanmax(np.abs(dg))) < 0.05


def test_sw_stays_locked_as_after_a_full_spin_up(runs) -> None:
    s, f = runs["sw", True].metrics, runs["sw", False].metrics
    assert s["escape_time_10_s"] is None and f["escape_time_10_s"] is None
    assert s["rms_error_nm"] == pytest.approx(f["rms_error_nm"], rel=1e-3)
    assert s["peak_u_nm"] < 0.1 and f["peak_u_nm"] < 0.1
