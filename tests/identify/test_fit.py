"""The identification's pure parts: the chirp and its budget, the fits, the profile's sections.

No run here: synthetic data from the models themselves (fixed seeds), so these take
milliseconds; the runs on the mock are in ``test_identify_mock.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.config import RigProfile
from rig.config.identify import IdentifiedSection, IdentifySection
from rig.errors import ConfigError
from rig.identify.excitation import Chirp, check_budget, predict
from rig.identify.fit import (
    GimbalData,
    IdentificationError,
    RotorData,
    fit_backlash,
    fit_gimbal,
    fit_rotor,
    least_squares,
    relative_errors,
)
from rig.identify.predict import simulate_gimbal, simulate_rotor


def test_chirp_is_zero_outside_its_window_and_bounded_inside() -> None:
    c = Chirp(1.5, 1.0, 8.0, 4.0, 0.5)
    assert c(-0.1) == 0.0 and c(0.0) == 0.0 and c(4.0) == 0.0 and c(5.0) == 0.0
    ts = np.linspace(0, 4, 4001)
    u = np.array([c(t) for t in ts])
    assert np.abs(u).max() <= 1.5 + 1e-12
    assert np.abs(u).max() > 1.45  # the full amplitude is reached between the fades
    assert np.abs(u[ts < 0.05]).max() < 0.02  # faded in


def test_predicted_excursion_scales_as_the_frictionless_model() -> None:
    # A linear system: twice the torque, twice the excursion; twice the inertia, half of it
    # (the hold's stiffness scales with J, so the shape stays).
    base = predict(Chirp(0.5, 1.5, 8.0, 6.0, 0.5), 0.04, 0.5, 0.002)
    double_u = predict(Chirp(1.0, 1.5, 8.0, 6.0, 0.5), 0.04, 0.5, 0.002)
    double_J = predict(Chirp(0.5, 1.5, 8.0, 6.0, 0.5), 0.08, 0.5, 0.002)
    assert double_u.angle_rad == pytest.approx(2 * base.angle_rad, rel=1e-9)
    assert double_J.angle_rad == pytest.approx(0.5 * base.angle_rad, rel=1e-9)
    # at least the steady amplitude A / (J ω²) at the lowest frequency
    assert base.angle_rad > 0.5 / (0.04 * (2 * math.pi * 1.5) ** 2)


def test_budget_refuses_torque_excursion_and_frequency_with_one_line() -> None:
    rig = RigProfile()
    ident = rig.identify
    with pytest.raises(ConfigError, match=r"above the budget identify.torque_nm = 2 N m"):
        check_budget(rig, Chirp.from_profile(ident, amplitude=2.5), "x.toml")
    with pytest.raises(ConfigError, match=r"identify.angle_rad = 0.6"):
        check_budget(rig, Chirp(1.0, 0.5, 8.0, 6.0, 0.5), "x.toml")
    with pytest.raises(ConfigError, match=r"loop.rate_hz / 10 = 50 Hz"):
        check_budget(rig, Chirp(0.2, 10.0, 80.0, 6.0, 0.5), "x.toml")
    pred = check_budget(rig, Chirp.from_profile(ident), "x.toml")
    assert 0 < pred.angle_rad < ident.angle_rad


def _gimbal_data(J: float, b: float, c: float, noise: float, seed: int = 1) -> GimbalData:
    dt = 0.002
    chirp = Chirp(1.0, 1.5, 8.0, 6.0, 0.5)
    u = np.array([chirp(k * dt) for k in range(3000)])
    gd = simulate_gimbal(u, 0.0, dt, J, b, c)
    g = np.concatenate([[0.0], np.cumsum(0.5 * (gd[1:] + gd[:-1]) * dt)])
    rng = np.random.default_rng(seed)
    return GimbalData(gamma=g + rng.normal(0, noise * 0.2, g.size),
                      gamma_dot=gd + rng.normal(0, noise, gd.size), u=u, dt=dt)


def test_gimbal_fit_recovers_its_own_model() -> None:
    truth = {"J_Tg": 0.0417, "gimbal_viscous_nm_s_rad": 0.02, "gimbal_coulomb_nm": 0.15}
    J, b, c = truth.values()
    fit = fit_gimbal(_gimbal_data(J, b, c, noise=0.0))
    assert max(relative_errors(fit, truth).values()) < 0.01
    noisy = fit_gimbal(_gimbal_data(J, b, c, noise=2e-3))
    assert max(relative_errors(noisy, truth).values()) < 0.05
    # the standard errors are honest: every estimate within 4 of them
    for name, v in truth.items():
        assert abs(noisy[name].value - v) < 4 * noisy[name].se + 1e-3 * v, name


def test_gimbal_fit_finds_the_drives_latency() -> None:
    d = _gimbal_data(0.0417, 0.02, 0.15, noise=0.0)
    late = GimbalData(d.gamma[:-2], d.gamma_dot[:-2], d.u[2:], d.dt)  # u acts 2 ticks late
    assert fit_gimbal(late).extra["latency_ticks"] == 2.0


def test_an_unexcited_gimbal_cannot_be_fitted() -> None:
    n = 3000
    still = GimbalData(np.zeros(n), np.zeros(n), np.full(n, 0.05), 0.002)
    with pytest.raises(IdentificationError, match="identify gimbal: only 0 usable windows"):
        fit_gimbal(still)


def test_a_singular_fit_is_refused() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=200)
    X = np.column_stack([x, 2.0 * x, rng.normal(size=200)])  # two columns the same
    with pytest.raises(IdentificationError, match="singular"):
        least_squares(X, x + 0.1, ("a", "b", "c"), ("1", "1", "1"), "gimbal")
    Z = np.column_stack([x, np.zeros(200)])
    with pytest.raises(IdentificationError, match="nothing in the run excites b"):
        least_squares(Z, x, ("a", "b"), ("1", "1"), "gimbal")


def test_backlash_from_the_two_encoders() -> None:
    rng = np.random.default_rng(3)
    u = np.sin(np.linspace(0, 40, 4000))
    g = rng.normal(0, 1e-4, u.size)
    play = 0.004
    drive = g + 0.01 + 0.5 * play * np.sign(u) + u / 2000.0 + rng.normal(0, 1e-4, u.size)
    est = fit_backlash(g, drive, u)
    assert est is not None and est.value == pytest.approx(play, rel=0.05)
    rigid = fit_backlash(g, g + 0.01 + rng.normal(0, 1e-4, u.size), u)
    assert rigid is not None and rigid.value == 0.0  # not resolved: counted as rigid


def test_rotor_fit_recovers_its_own_model() -> None:
    J, b, c, kt = 0.02, 5e-5, 0.005, 0.035
    t_parts, om_parts, i_parts, seg_parts = [], [], [], []
    t0, om = 0.0, 0.0
    rng = np.random.default_rng(2)
    for k, (cur, T) in enumerate(((20.0, 4.0), (0.0, 3.0), (-20.0, 2.5), (0.0, 3.0))):
        ts = t0 + np.arange(0, T, 0.02)
        cs = np.full(ts.size, cur)
        w = simulate_rotor(ts, cs, om, kt, J, b, c)
        t_parts.append(ts)
        om_parts.append(w)
        i_parts.append(cs)
        seg_parts.append(np.full(ts.size, k))
        t0, om = ts[-1] + 0.02, float(w[-1] + (kt * cur - b * w[-1] - c) / J * 0.02)
    omega = np.concatenate(om_parts) + rng.normal(0, 0.07, sum(p.size for p in t_parts))
    d = RotorData(np.concatenate(t_parts), omega.astype(np.float64), np.concatenate(i_parts),
                  np.concatenate(seg_parts).astype(np.int64))
    fit = fit_rotor(d, kt)
    errs = relative_errors(fit, {"J_Ws": J, "rotor_viscous_nm_s_rad": b, "rotor_coulomb_nm": c})
    assert max(errs.values()) < 0.1, errs
    assert errs["J_Ws"] < 0.01


def test_a_rotor_that_never_spun_cannot_be_fitted() -> None:
    n = 300
    t = np.arange(n, dtype=np.float64) * 0.02
    d = RotorData(t, np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.int64))
    with pytest.raises(IdentificationError, match="too few samples of a spinning rotor"):
        fit_rotor(d, 0.035)


def test_identify_section_checks_its_own_order_and_the_limits() -> None:
    with pytest.raises(ValueError, match="f_hi_hz"):
        IdentifySection(f_lo_hz=5.0, f_hi_hz=2.0)
    with pytest.raises(ValueError, match="excitation_nm"):
        IdentifySection(torque_nm=1.0, excitation_nm=1.5)
    with pytest.raises(ValueError, match=r"identify.torque_nm.*limits.u_max_nm = 10"):
        RigProfile.model_validate({"identify": {"torque_nm": 11.0, "excitation_nm": 1.0}})


def test_the_mock_adopts_the_identified_plant() -> None:
    ident = {"J_Tg": 0.05, "gimbal_viscous_nm_s_rad": 0.03, "gimbal_coulomb_nm": 0.2,
             "J_Ws": 0.021, "rotor_coulomb_nm": 0.004}
    auto = RigProfile.model_validate({"identified": ident}).mock_rig_params().plant
    reflected = auto.gimbal.gear_ratio**2 * auto.gimbal.motor_inertia_kg_m2
    assert auto.cmg.J_Tg + reflected == pytest.approx(0.05)
    assert (auto.gimbal.viscous_nm_s_rad, auto.gimbal.coulomb_nm) == (0.03, 0.2)
    assert (auto.cmg.J_Ws, auto.rotor.coulomb_nm) == (0.021, 0.004)
    # plant_from = "profile" keeps the profile's plant, identified or not
    kept = RigProfile.model_validate({"identified": ident, "backend": {
        "kind": "mock", "plant_from": "profile"}}).mock_rig_params().plant
    assert kept.gimbal.coulomb_nm == 0.15 and kept.cmg.J_Tg == 0.0397
    with pytest.raises(ValueError, match=r"backend.plant_from = 'identified': needs an "
                                         r"\[identified\] section"):
        RigProfile.model_validate({"backend": {"kind": "mock", "plant_from": "identified"}})
    assert IdentifiedSection().plant_overrides(10.0, 2e-5) == {}
