"""The plant alone: attitude conversions, eq. (1)-(3) against the control core's model, a falling
pendulum against an independent 1-DOF integration, and conservation laws."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.control import TABLE_I_SIM, TABLE_I_SIM_HUMAN, CmgArray, backpack_geometry
from rig.sim.human import (
    G_M_S2,
    angular_momentum,
    cmg_moment,
    dynamics,
    euler323_from_quat,
    euler323_rate_2,
    fall_axis,
    gimbal_torque,
    initial_state,
    make_plant_params,
    matrix_from_euler323,
    matrix_from_quat,
    outputs,
    pendulum_energy,
    quat_from_euler323,
)
from rig.sim.integrate import integrate_hold, rk4_step
from rig.sim.simulate import SimConfig, anti_saturation_angles, setup, simulate

angle = st.floats(-math.pi + 1e-3, math.pi - 1e-3)
tilt = st.floats(0.02, math.pi - 0.02)


@settings(max_examples=200, deadline=None)
@given(angle, tilt, angle)
def test_euler323_round_trips_away_from_its_singularity(t1, t2, t3):
    theta = np.array([t1, t2, t3])
    q = quat_from_euler323(theta)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-14
    np.testing.assert_allclose(matrix_from_quat(q), matrix_from_euler323(theta), atol=1e-14)
    np.testing.assert_allclose(euler323_from_quat(q), theta, atol=1e-9)


def test_euler323_convention_is_z_y_z():
    # θ₂ alone tilts the body's w axis from the vertical towards +x (leaning forward)
    R = matrix_from_quat(quat_from_euler323(np.array([0.0, 0.3, 0.0])))
    np.testing.assert_allclose(R[:, 2], [math.sin(0.3), 0.0, math.cos(0.3)], atol=1e-15)


@settings(max_examples=50, deadline=None)
@given(angle, tilt, angle, st.lists(st.floats(-3, 3), min_size=3, max_size=3))
def test_theta2_rate_matches_finite_difference(t1, t2, t3, w):
    P = make_plant_params(TABLE_I_SIM, TABLE_I_SIM_HUMAN, backpack_geometry(), Omega_rad_s=0.0)
    x = initial_state(np.array([t1, t2, t3]), np.array(w), np.zeros(2), np.zeros(2))
    h = 1e-6
    xp = rk4_step(dynamics, 0.0, x, np.zeros(2), P, h)
    xm = rk4_step(dynamics, 0.0, x, np.zeros(2), P, -h)
    fd = (euler323_from_quat(xp[0:4])[1] - euler323_from_quat(xm[0:4])[1]) / (2 * h)
    assert euler323_rate_2(np.array([t1, t2, t3]), x[4:7]) == pytest.approx(fd, abs=1e-5)


def test_plant_cmg_terms_agree_with_the_control_model():
    rng = np.random.default_rng(7)
    geo = backpack_geometry()
    P = make_plant_params(TABLE_I_SIM, TABLE_I_SIM_HUMAN, geo)
    model = CmgArray(TABLE_I_SIM, geo)
    for _ in range(50):
        gamma, gd, gdd = rng.uniform(-4, 4, 2), rng.normal(0, 10, 2), rng.normal(0, 500, 2)
        omega, omega_dot = rng.normal(0, 2, 3), rng.normal(0, 5, 3)
        x = initial_state(rng.uniform(-1, 1, 3), omega, gamma, gd)
        np.testing.assert_allclose(
            cmg_moment(x, gdd, P), model.net_moment(gamma, gd, gdd, P.Omega, omega), atol=1e-12
        )
        np.testing.assert_allclose(
            gimbal_torque(x, gdd, omega_dot, P),
            model.gimbal_torque(gamma, gdd, P.Omega, omega, omega_dot),
            atol=1e-12,
        )


@pytest.mark.parametrize("model", ["accel", "rate", "torque"])
def test_gimbal_models_are_consistent_with_eq3(model):
    # whatever the input, the logged torque is eq. (3) of the motion that results
    P = make_plant_params(TABLE_I_SIM, TABLE_I_SIM_HUMAN, backpack_geometry(), gimbal_model=model)
    x = initial_state(
        np.array([0.1, 0.2, 0.3]),
        np.array([0.4, -0.5, 0.6]),
        np.array([1.0, 2.0]),
        np.array([3.0, -4.0]),
    )
    u = np.array([2.0, -1.5])
    out = outputs(0.0, x, u, P)
    xdot = dynamics(0.0, x, u, P)
    np.testing.assert_allclose(out.gamma_ddot, xdot[9:11])
    np.testing.assert_allclose(out.omega_dot, xdot[4:7])
    if model == "torque":
        np.testing.assert_allclose(out.u, u, atol=1e-12)
    if model == "accel":
        np.testing.assert_allclose(out.gamma_ddot, u)
    # the torso obeys J_H·ω̇ + ω × J_H·ω = τ_g − M
    w = x[4:7]
    R = matrix_from_quat(x[0:4])
    up = R.T @ np.array([0.0, 0.0, 1.0])
    tau_g = np.cross([0.0, 0.0, P.h_m], -P.m_kg * P.g_m_s2 * up)
    np.testing.assert_allclose(
        P.J_H @ out.omega_dot + np.cross(w, P.J_H @ w), tau_g - out.M, atol=1e-9
    )


def test_rk4_is_fourth_order():
    def f(t, x, u, p):
        return np.array([x[1], -x[0]])

    x0 = np.array([1.0, 0.0])
    errs = []
    for n in (10, 20):
        x = integrate_hold(f, 0.0, x0, np.zeros(0), None, 1.0, n)
        errs.append(abs(x[0] - math.cos(1.0)))
    assert 14.0 < errs[0] / errs[1] < 18.0


def _pendulum_1dof(theta0: float, J: float, mgh: float, t_end: float, dt: float):
    """Velocity Verlet of θ̈ = m·g·h·sin θ / J (independent of the 3-D plant and its RK4)."""
    n = int(round(t_end / dt))
    th, thd = theta0, 0.0
    out = [th]
    acc = mgh * math.sin(th) / J
    for _ in range(n):
        thd += 0.5 * dt * acc
        th += dt * thd
        acc = mgh * math.sin(th) / J
        thd += 0.5 * dt * acc
        out.append(th)
    return np.array(out)


@pytest.mark.parametrize("about", ["pivot", "com"])
def test_cmgs_off_the_human_falls_as_a_pendulum(about):
    h = TABLE_I_SIM_HUMAN
    cfg = SimConfig(controller="off", Omega_rad_s=0.0, duration_s=0.6, inertia_about=about)
    res = simulate(cfg)
    J = h.J_H_v + (h.m_H * h.h_H**2 if about == "com" else 0.0)
    dt = 1e-5
    ref = _pendulum_1dof(math.radians(5.0), J, h.m_H * G_M_S2 * h.h_H, 0.6, dt)
    t = res["t"]
    expect = ref[np.rint(t / dt).astype(int)]
    np.testing.assert_allclose(res["theta_2"], expect, atol=1e-8)
    np.testing.assert_allclose(res["theta_1"], 0.0, atol=1e-12)
    np.testing.assert_allclose(res["M_v"], 0.0, atol=0.0)
    assert res["theta_2"][-1] > math.radians(10.0 if about == "pivot" else 8.0)


def test_heavy_top_conserves_vertical_momentum_spin_and_energy():
    # CMGs off (rotors stopped), gravity on, a spinning, tilted start: gravity's moment about the
    # pivot is horizontal and normal to w, so L_z, ω_w (J_u = J_v) and the energy are conserved
    human = TABLE_I_SIM_HUMAN.model_copy(
        update={"theta0_deg": (20.0, 25.0, -10.0), "omega0_rad_s": (0.5, -0.3, 2.0)}
    )
    cfg = SimConfig(controller="off", Omega_rad_s=0.0, duration_s=1.0, human=human)
    su = setup(cfg)
    res = simulate(su)
    L0 = res["L_z"][0]
    assert abs(L0) > 1.0
    np.testing.assert_allclose(res["L_z"], L0, rtol=1e-10)
    np.testing.assert_allclose(res["omega_w"], 2.0, rtol=1e-10)
    E0 = pendulum_energy(su.x0, su.plant)
    assert pendulum_energy(res.x_final, su.plant) == pytest.approx(E0, rel=1e-10)
    assert np.max(np.abs(res["q_norm"] - 1.0)) < 1e-12
    assert res["lean_rad"][-1] != pytest.approx(res["lean_rad"][0], abs=1e-3)  # it moved


@pytest.mark.parametrize("g", [0.0, G_M_S2])
def test_momentum_is_conserved_with_the_cmgs_working(g):
    # with J_Ts = J_Tt, eq. (1) is exactly the rate of change of the CMGs' momentum, so the torso
    # receiving −M conserves L_z (all of L without gravity): this checks the sign and the
    # ω-coupled terms of the plant
    cp = TABLE_I_SIM.model_copy(update={"J_Tt": TABLE_I_SIM.J_Ts})
    P = make_plant_params(cp, TABLE_I_SIM_HUMAN, backpack_geometry(), g_m_s2=g)
    x = initial_state(
        np.radians([10.0, 5.0, -20.0]),
        np.array([0.2, -0.1, 0.3]),
        np.array([3.0, 3.3]),
        np.array([0.0, 0.0]),
    )
    L0 = angular_momentum(x, P)
    dt = 0.002
    for k in range(200):
        t = k * dt
        gdd = np.array([300.0 * math.sin(40.0 * t), -250.0 * math.cos(55.0 * t)])
        x = integrate_hold(dynamics, t, x, gdd, P, dt, 10)
        L = angular_momentum(x, P)
        if g == 0.0:
            np.testing.assert_allclose(L, L0, atol=1e-9)
        else:
            assert L[2] == pytest.approx(L0[2], abs=1e-9)
    assert np.max(np.abs(x[9:11])) > 1.0  # the gimbals did move
    if g:
        assert abs(L[0] - L0[0]) > 1e-3  # gravity changed the horizontal momentum


def test_the_fall_axis_and_the_singularities_of_the_paper():
    su = setup(SimConfig(controller="dsr"))
    np.testing.assert_allclose(fall_axis(su.x0, su.plant), [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(su.reference_dir, [0.0, 1.0, 0.0], atol=1e-15)
    sat, anti = anti_saturation_angles(backpack_geometry(), np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(sat, [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(anti, [math.pi, math.pi], atol=1e-15)
    np.testing.assert_allclose(su.gamma0, [math.pi - 1e-6, math.pi + 1e-6], atol=1e-15)
    # gravity's moment on the leaning human is along +v, the CMG moment that stops it too
    # (the human receives −M)
    xdot = dynamics(0.0, su.x0, np.zeros(2), su.plant)
    assert xdot[5] > 0.0


def test_seeded_asymmetry_is_logged_and_reproducible():
    a = setup(SimConfig(controller="sw-wie", seed=3, asymmetry_rad=1e-4)).gamma0
    b = setup(SimConfig(controller="sw-wie", seed=3, asymmetry_rad=1e-4)).gamma0
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - math.pi)) == pytest.approx(1e-4)
