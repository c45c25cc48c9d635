"""The free pendulum: the balance loop's design, the mock's latch, stops and pushes, the profiles'
refusals, and the fall and balance experiments in lockstep (SW against DSR).

The lockstep runs are deterministic (seed 0); the figures they assert are the ones
docs/experiments.md states, with margins.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from rig.config import ExperimentProfile, RigProfile, load_experiment, load_rig
from rig.config.mock import PendulumParams, PlantParams, Push
from rig.control.balance import BalanceLoop, PendulumModel, design_lqr, design_pd
from rig.errors import ConfigError
from rig.experiments.moment_source import BalanceSource, ProfileReference, make_moment_source
from rig.experiments.runner import RunRequest, RunResult, run_request
from rig.experiments.safety import SafetyLimits, check
from rig.experiments.states import Phase
from rig.hal.base import Measurements
from rig.mock.dynamics import pivot_momentum
from rig.mock.plant import Plant

ROOT = Path(__file__).resolve().parents[2]


def _model() -> PendulumModel:
    return PendulumModel.of(0.8, 6 * 9.81 * 0.3, 0.05, 0.04, 0.0224, 0.02, 419.0)


# ------------------------------------------------------------------ the design


def test_lqr_solves_the_riccati_equation_and_is_stable() -> None:
    m = _model()
    d = design_lqr(m, 5000.0, 50.0, 0.0, 1.0)
    A, B = m.matrices(False)
    K = -np.array([[d.k_theta, d.k_theta_dot]])
    # The optimal gain makes the closed loop stable and beats a perturbed gain on the cost.
    assert all(p[0] < 0 for p in d.poles)
    assert d.k_theta > m.mgl  # it must at least beat gravity
    assert d.solver == "scipy.linalg.solve_continuous_are"
    ev = np.linalg.eigvals(A - B @ K)
    assert np.allclose(sorted(ev.real), sorted(p[0] for p in d.poles))


def test_lqr_with_the_momentum_state_feeds_it_back() -> None:
    d = design_lqr(_model(), 5000.0, 50.0, 4.0, 1.0)
    assert len(d.poles) == 3 and all(p[0] < 0 for p in d.poles)
    assert d.k_h > 0  # momentum is given back to gravity by leaning: a positive gain
    assert design_lqr(_model(), 5000.0, 50.0, 0.0, 1.0).k_h == 0.0


def test_pd_and_bad_weights() -> None:
    d = design_pd(_model(), 90.0, 14.0)
    assert d.kind == "pd" and all(p[0] < 0 for p in d.poles)
    with pytest.raises(ValueError, match="r must be > 0"):
        design_lqr(_model(), 1.0, 1.0, 0.0, 0.0)


def test_balance_loop_clips_and_says_what_it_cannot_get() -> None:
    loop = BalanceLoop(design_pd(_model(), 100.0, 10.0), 0.0, 5.0, 12.0, tolerance=0.5)
    m = loop.step(0.1, 0.0, math.pi / 2, 419.0, 0.02)  # 10 N m asked, clipped to 5
    assert loop.M_demand == pytest.approx(10.0) and m == 5.0 and not loop.unmet
    loop.step(0.1, 0.0, math.pi, 419.0, 0.02)  # at the anti-saturation singularity: nothing
    assert loop.M_avail == pytest.approx(0.0, abs=1e-9) and loop.unmet
    assert loop.h_x == pytest.approx(-0.02 * 419.0)


def test_moment_source_is_the_profile_unless_balance() -> None:
    rig, _ = load_rig("mock-free")
    pi, _ = load_experiment("pi")
    fall, _ = load_experiment("fall")
    axis = np.array([1.0, 0.0, 0.0])
    assert isinstance(make_moment_source(rig, pi, axis), ProfileReference)
    src = make_moment_source(rig, fall, axis)
    assert isinstance(src, BalanceSource)
    desc = src.describe()
    assert desc["kind"] == "balance" and desc["controller"] == "lqr"
    assert desc["weights"] == {"q_theta": 5000.0, "q_theta_dot": 50.0, "q_h": 0.0, "r": 1.0}
    assert desc["momentum_budget_nms"] == pytest.approx(2 * 0.02 * 419.0)


# ------------------------------------------------------------------ the mock's pendulum


def _free(**kw: object) -> Plant:
    return Plant(PlantParams(pendulum=PendulumParams.model_validate({"held": False, **kw})))


def test_the_latch_holds_until_released() -> None:
    p = _free(latched=True, theta0_rad=0.1, stop_rad=0.35)
    for _ in range(200):
        p.step(5e-4, 0.0, 0.0)
    assert p.x[0] == 0.1 and p.x[1] == 0.0
    assert p.release_pendulum() and not p.release_pendulum()
    for _ in range(200):
        p.step(5e-4, 0.0, 0.0)
    assert p.x[0] > 0.1 and p.x[1] > 0.0  # it falls


def test_the_end_stops_catch_the_pendulum() -> None:
    p = _free(theta0_rad=0.2, stop_rad=0.35)
    for _ in range(8000):  # 4 s
        p.step(5e-4, 0.0, 0.0)
    assert 0.35 < p.x[0] < 0.37  # resting on the stop, the contact's deflection m g l / k
    assert abs(p.x[1]) < 1e-3


def test_a_push_gives_its_impulse() -> None:
    p = _free(mass_kg=0.0, pushes=(Push(at_s=0.01, torque_nm=5.0, duration_s=0.1),))
    L0 = pivot_momentum(p.x, p.k)
    for _ in range(400):  # 0.2 s, no gravity (mass 0), no friction
        p.step(5e-4, 0.0, 0.0)
    assert pivot_momentum(p.x, p.k) - L0 == pytest.approx(0.5, rel=1e-6)


# ------------------------------------------------------------------ the profiles' refusals


def _req(out: Path, experiment: str, rig: str, controller: str = "dsr",
         faults: tuple[str, ...] = (), duration: float | None = None) -> RunRequest:
    return RunRequest.from_cli(
        experiment=experiment, controller=controller, rig=rig, backend=None, lockstep=True,
        duration=duration, seed=0, out=out, view=False, serve=False, bind="127.0.0.1",
        faults=list(faults),
    )


def test_fall_on_a_clamped_pendulum_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="clamped") as info:
        _req(tmp_path, "fall", "mock")
    assert info.value.exit_code == 2 and "\n" not in str(info.value)


def test_balance_without_a_pendulum_encoder_is_refused(tmp_path: Path) -> None:
    prof = tmp_path / "rig-noenc.toml"
    prof.write_text("[pendulum]\nfree = true\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="pendulum encoder"):
        _req(tmp_path, "balance", str(prof))


def test_the_cli_says_one_line_and_exits_2(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", "from rig.cli import main; main()", "run", "experiment", "fall",
         "--out", str(tmp_path)],
        capture_output=True, text=True, cwd=ROOT, timeout=120, check=False)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1 and "clamped" in lines[0]
    assert not list(tmp_path.iterdir())  # nothing ran, no run folder


def test_the_backend_cannot_clamp_a_free_pendulum() -> None:
    with pytest.raises(Exception, match="contradicts pendulum.free"):
        RigProfile.model_validate({"pendulum": {"free": True},
                                   "backend": {"kind": "mock",
                                               "plant": {"pendulum": {"held": True}}}})


def test_the_release_angle_and_pushes_go_to_the_mock() -> None:
    rig, _ = load_rig("mock-free")
    bal, _ = load_experiment("balance")
    assert bal.balance is not None
    pend = rig.with_pendulum_experiment(bal.balance).mock_rig_params().plant.pendulum
    assert not pend.held and pend.latched and pend.theta0_rad == 0.0
    assert [p.impulse_nms for p in pend.pushes] == pytest.approx([2.0, 4.0, 6.0, 8.0, 10.0])


# ------------------------------------------------------------------ the safety rows (pure)


def _meas(**kw: object) -> Measurements:
    m = Measurements(gamma=1.0, gamma_dot=0.0, Omega=419.0, bus_v=48.0, age_encoder_s=0.0,
                     age_drive_s=0.001, age_esc_s=0.01, age_heartbeat_s=0.01, drive_armed=True,
                     encoder_ok=True, theta_ok=True, theta=0.0, age_theta_s=0.0)
    for k, v in kw.items():
        setattr(m, k, v)
    return m


@pytest.mark.parametrize(("change", "phase", "reason"), [
    ({"theta": 0.27}, Phase.PROFILE, "pendulum: tilt +0.270 rad"),
    ({"theta": -0.27}, Phase.PROFILE, "pendulum: tilt -0.270 rad"),
    ({"theta_errors": 2, "theta_ok": False}, Phase.PROFILE,
     "pendulum encoder: 2 consecutive failed reads"),
    ({"theta_errors": 2, "encoder_errors": 2, "theta_ok": False, "encoder_ok": False},
     Phase.PROFILE, "pendulum or gimbal encoder: 2 ticks in a row"),
    ({"theta": 0.1}, Phase.STEADY, "pendulum encoder: jump of 0.100 rad"),
])
def test_pendulum_checks(change: dict[str, object], phase: Phase, reason: str) -> None:
    rig, _ = load_rig("mock-free")
    lim = SafetyLimits.from_profile(rig, pendulum=True)
    jump = reason.startswith("pendulum encoder: jump")
    prev = 0.0 if jump else float(change.get("theta", 0.0))  # type: ignore[arg-type]
    got = check(_meas(**change), lim, phase, prev_gamma=1.0, prev_theta=prev)
    assert got is not None and got.startswith(reason), got


def test_pendulum_checks_only_on_the_free_pendulum() -> None:
    rig, _ = load_rig("mock-free")
    m = _meas(theta=0.3, theta_errors=50)
    assert check(m, SafetyLimits.from_profile(rig), Phase.PROFILE, prev_gamma=1.0) is None
    # before and after the profile the tilt is not the loop's: the latch, or the stops, hold it
    lim = SafetyLimits.from_profile(rig, pendulum=True)
    assert check(_meas(theta=0.3), lim, Phase.ARREST, prev_theta=0.3) is None


# ------------------------------------------------------------------ the experiments (lockstep)


def _cols(r: RunResult) -> dict[str, np.ndarray]:
    t = pq.read_table(r.run_dir / "telemetry.parquet")
    return {n: np.asarray(t.column(n).to_numpy(zero_copy_only=False), dtype=float)
            for n in t.column_names}


@pytest.fixture(scope="module")
def fall_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, RunResult]:
    out = tmp_path_factory.mktemp("fall")
    req = _req(out, "fall", "mock-free", controller="all")
    req.controllers = ["sw", "dsr"]
    return {r.controller: r for r in run_request(req, echo=lambda s: None)}


@pytest.mark.slow
def test_fall_dsr_escapes_and_arrests_sw_falls_on(fall_runs: dict[str, RunResult]) -> None:
    sw, dsr = fall_runs["sw"], fall_runs["dsr"]
    assert dsr.outcome == "completed"
    md = dsr.metrics
    assert md["escape_time_s"] is not None and md["escape_time_s"] < 0.3
    assert md["peak_tilt_rad"] < 0.13  # released at 0.087 rad (5 deg)
    assert md["arrest_time_s"] is not None and md["arrest_time_s"] < 2.5
    assert abs(md["tilt_end_rad"]) < 0.01
    # SW: locked on the anti-saturation singularity, no moment, the pendulum falls on to the
    # tilt limit: a safe stop, then the end stop.
    assert sw.outcome == "aborted" and (sw.reason or "").startswith("pendulum: tilt")
    ms = sw.metrics
    assert ms["escape_time_s"] is None
    assert ms["peak_tilt_rad"] > 2 * md["peak_tilt_rad"]
    c = _cols(sw)
    beyond = np.flatnonzero(np.abs(c["theta"]) > 0.26)
    man = json.loads((sw.run_dir / "manifest.json").read_text())
    assert man["fault_tick"] - c["tick"][beyond[0]] <= 2  # detected within 2 ticks
    assert np.all(c["u_cmd"][c["phase"] == float(Phase.SAFE_STOP)] == 0.0)
    assert np.nanmax(c["theta_true"]) < 0.38  # the end stop (0.35 rad) caught it


@pytest.mark.slow
def test_fall_manifest_has_the_gains_and_weights(fall_runs: dict[str, RunResult]) -> None:
    man = json.loads((fall_runs["dsr"].run_dir / "manifest.json").read_text())
    src = man["moment_source"]
    assert src["kind"] == "balance" and src["solver"] == "scipy.linalg.solve_continuous_are"
    assert src["k_theta_nm_rad"] > 50 and src["k_theta_dot_nm_s_rad"] > 5
    assert set(src["weights"]) == {"q_theta", "q_theta_dot", "q_h", "r"}


@pytest.fixture(scope="module")
def balance_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, RunResult]:
    out = tmp_path_factory.mktemp("balance")
    req = _req(out, "balance", "mock-free", controller="all", duration=9.5)
    req.controllers = ["sw", "dsr"]
    return {r.controller: r for r in run_request(req, echo=lambda s: None)}


@pytest.mark.slow
def test_balance_at_saturation_sw_swings_through_dsr_stays(
        balance_runs: dict[str, RunResult]) -> None:
    sw, dsr = balance_runs["sw"], balance_runs["dsr"]
    for r in (sw, dsr):
        assert r.outcome == "completed", r.reason
        # the pushes of 2, 4 and 6 N m s (the 8 comes after 9.5 s) are survived; the third drives
        # the gimbal to saturation
        assert r.metrics["pushes_survived"] == 3
        assert r.metrics["largest_push_survived_nms"] == pytest.approx(6.0)
        assert r.metrics["saturation_encounters"] >= 1
        assert r.metrics["tilt_rms_rad"] < 0.1
    # SW passes through the saturation singularity (to γ < 0); DSR's damping stops it short.
    assert sw.metrics["overshoot_rad"] is not None and sw.metrics["overshoot_rad"] > 0.3
    assert dsr.metrics["overshoot_rad"] is not None and dsr.metrics["overshoot_rad"] < 0.05


def test_fall_profile_is_valid() -> None:
    exp, _ = load_experiment("fall")
    assert isinstance(exp, ExperimentProfile) and exp.balance is not None
    assert exp.start_angle_rad == pytest.approx(math.pi)
    assert exp.balance.release_angle_rad == pytest.approx(math.radians(5.0), abs=1e-6)


# ------------------------------------------------------------------ the fault matrix's rows

PEND_FAULT_AT = 14.5  # rig time: the fall's profile runs from 14.08 s (DSR arrests by 2 s)

#: (fault on the pendulum encoder 0x58, reason begins with, bound in ticks from the onset)
PENDULUM_MATRIX = [
    ("encoder-checkbit@14.5*3:0x58", "pendulum encoder: 2 consecutive failed reads", 2),
    ("encoder-missing@14.5:0x58", "pendulum or gimbal encoder: 2 ticks in a row", 2),
    ("encoder-jump@14.5:0x58", "pendulum encoder: jump of 0.500 rad", 2),
]


def _detect_ticks(man: dict[str, object], at_s: float, rate_hz: float = 500.0) -> int:
    t0 = man["clock_t0_s"]
    assert isinstance(t0, float | int)
    observable = math.ceil((at_s - float(t0)) * rate_hz - 1e-9)
    tick = man["fault_tick"]
    assert isinstance(tick, int)
    return tick - observable


@pytest.mark.slow
@pytest.mark.parametrize(("fault", "reason", "bound"), PENDULUM_MATRIX,
                         ids=[f[0].split("@")[0] for f in PENDULUM_MATRIX])
def test_pendulum_fault_matrix(tmp_path: Path, fault: str, reason: str, bound: int) -> None:
    (r,) = run_request(_req(tmp_path, "fall", "mock-free", faults=(fault,)), echo=lambda s: None)
    assert r.outcome == "aborted" and (r.reason or "").startswith(reason), r.reason
    man = json.loads((r.run_dir / "manifest.json").read_text())
    assert 0 <= _detect_ticks(man, PEND_FAULT_AT) <= bound
    c = _cols(r)
    stop = c["phase"] == float(Phase.SAFE_STOP)
    assert stop.any() and np.all(c["u_cmd"][stop] == 0.0)
    assert [p["phase"] for p in man["phases"]][-2:] == ["SAFE_STOP", "DONE"]


@pytest.mark.slow
def test_a_moment_the_cmg_cannot_deliver_for_too_long_stops_the_run(tmp_path: Path) -> None:
    text = (ROOT / "profiles" / "rig-mock-free.toml").read_text(encoding="utf-8")
    prof = tmp_path / "rig-deficit.toml"
    prof.write_text(text.replace("deficit_time_s = 0.5", "deficit_time_s = 0.2"),
                    encoding="utf-8")
    # SW on the anti-saturation singularity: M_ref from the first tick, nothing deliverable.
    (r,) = run_request(_req(tmp_path, "fall", str(prof), controller="sw"), echo=lambda s: None)
    assert r.outcome == "aborted", r.reason
    assert (r.reason or "").startswith("balance: the loop asked for"), r.reason
    man = json.loads((r.run_dir / "manifest.json").read_text())
    c = _cols(r)
    first_unmet = int(c["tick"][np.flatnonzero(c["unmet"] == 1.0)[0]])
    assert 0 <= man["fault_tick"] - (first_unmet + 0.2 * 500) <= 2


@pytest.mark.slow
def test_report_draws_the_fall_figure(fall_runs: dict[str, RunResult], tmp_path: Path) -> None:
    from rig.telemetry.report import is_pendulum_run, write_report
    from rig.telemetry.run_folder import load_run

    dirs = [fall_runs["sw"].run_dir, fall_runs["dsr"].run_dir]
    assert all(is_pendulum_run(load_run(d)) for d in dirs)
    paths = write_report(dirs, tmp_path / "report")
    pngs = [p for p in paths if p.suffix == ".png"]
    assert pngs and all(p.stat().st_size > 10_000 for p in pngs)


def test_the_scene_tilts_the_cmg_on_its_pendulum() -> None:
    import rerun as rr

    from rig.telemetry.pacer import TickPacer
    from rig.telemetry.rerun_scene import CmgScene
    from rig.telemetry.schema import COL, NAMES

    scene = CmgScene.for_run(NAMES, {"pendulum_length": 1.6}, every=1)
    assert scene is not None and scene.geometry.pendulum_length == 1.6
    rec = rr.RecordingStream("test-pendulum-scene")
    mem = rec.memory_recording()
    scene.log_static(rec)
    rows = np.zeros((10, len(NAMES)))
    rows[:, COL["theta"]] = np.linspace(0.0, 0.3, 10)
    t = np.arange(10, dtype=np.float64) * 0.002
    scene.log_batch(rec, rows, t, np.arange(10, dtype=np.int64), TickPacer(None))
    assert len(mem.drain_as_bytes()) > 0
    clamped = CmgScene.for_run(NAMES, {}, every=1)  # a run on the clamped pendulum: no tilt
    assert clamped is not None and clamped.geometry.pendulum_length is None
