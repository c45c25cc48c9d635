"""The plant: conservation laws, eq. (1)-(3), friction, backlash, supply, parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from rig.config.mock import (
    CmgParams,
    GimbalDriveParams,
    InitialState,
    PendulumParams,
    PlantParams,
    RotorParams,
    SupplyParams,
)
from rig.mock.dynamics import (
    GAMMA_DOT,
    OMEGA,
    ZERO_INPUT,
    PlantConstants,
    PlantInput,
    State,
    dynamics,
    electrical,
    energy,
    initial_state,
    pivot_momentum,
)
from rig.mock.plant import Plant, _rk4_free_rigid, _rk4_held_rigid, rk4_step

H = 0.002 / 8

FRICTIONLESS = {
    "gimbal": GimbalDriveParams(viscous_nm_s_rad=0.0, coulomb_nm=0.0),
    "rotor": RotorParams(viscous_nm_s_rad=0.0, coulomb_nm=0.0),
}


def _free(**kw: object) -> PlantParams:
    pend = kw.pop("pendulum", PendulumParams(held=False, theta0_rad=0.05))
    init = kw.pop("initial", InitialState(gamma_rad=0.3, gamma_dot_rad_s=1.5, omega_rad_s=419.0,
                                          theta_dot_rad_s=0.2))
    return PlantParams(pendulum=pend, initial=init, **{**FRICTIONLESS, **kw})


def _integrate(p: PlantParams, seconds: float, u: PlantInput = ZERO_INPUT,
               h: float = H) -> list[State]:
    k = PlantConstants.from_params(p)
    x = initial_state(p)
    out = [x]
    for _ in range(round(seconds / h)):
        x = rk4_step(x, u, h, k)
        out.append(x)
    return out


def test_energy_is_conserved_without_friction() -> None:
    """Free pendulum under gravity, spinning rotor, free gimbal, no torques: E is constant."""
    p = _free()
    k = PlantConstants.from_params(p)
    xs = _integrate(p, 2.0)
    e = np.array([energy(x, k) for x in xs])
    # The motion is not trivial: the pendulum falls and the gimbal swings.
    assert abs(xs[-1][0] - xs[0][0]) > 1.0
    assert np.ptp([x[GAMMA_DOT] for x in xs]) > 0.5
    drift = np.abs(e - e[0]).max()
    assert drift / abs(e[0]) < 1e-6
    # The rotor's spin energy dominates E; the exchanged part is conserved too.
    exchanged = np.ptp([0.5 * k.J_Ws * x[OMEGA] ** 2 for x in xs])
    assert exchanged > 1e-3
    assert drift < 1e-6 * exchanged
    # The same through the stateful integrator (its unrolled free-pendulum RK4, zero currents).
    plant = Plant(p)
    for _ in range(round(2.0 / H)):
        plant.step(H, 0.0, 0.0)
    assert abs(plant.truth().energy_j - e[0]) < 1e-6 * exchanged
    np.testing.assert_allclose(plant.x, xs[-1], rtol=1e-9, atol=1e-9)


def test_energy_is_conserved_with_backlash_and_no_damping() -> None:
    gimbal = GimbalDriveParams(viscous_nm_s_rad=0.0, coulomb_nm=0.0, backlash_rad=0.01,
                               gear_damping_nm_s_rad=0.0, motor_inertia_kg_m2=2e-5)
    p = _free(gimbal=gimbal, initial=InitialState(gamma_rad=0.3, gamma_dot_rad_s=1.5,
                                                  omega_rad_s=200.0, theta_dot_rad_s=0.1))
    k = PlantConstants.from_params(p)
    x0 = initial_state(p)
    # The motor side moves against the gimbal: the teeth hit.
    k_state: State = (*x0[:5], -1.0, *x0[6:])
    e0 = energy(k_state, k)
    xs = [k_state]
    for _ in range(4000):
        xs.append(rk4_step(xs[-1], PlantInput(), H / 2, k))
    e = np.array([energy(s, k) for s in xs])
    assert np.ptp([s[4] - s[2] for s in xs]) > 0.01  # the gear crossed its dead band
    assert np.abs(e - e0).max() / e0 < 1e-6
    # The contact is not smooth, so RK4 is less exact across it: within 5 % of the motor side's
    # impact energy (½ J_mr γ̇_m²).
    assert np.abs(e - e0).max() < 0.05 * 0.5 * k.J_mr * 1.0**2


def test_pivot_momentum_is_conserved_without_gravity() -> None:
    p = _free(pendulum=PendulumParams(held=False, gravity_m_s2=0.0))
    k = PlantConstants.from_params(p)
    xs = _integrate(p, 1.0)
    L = np.array([pivot_momentum(x, k) for x in xs])
    assert np.ptp([x[0] for x in xs]) > 0.05
    np.testing.assert_allclose(L, L[0], rtol=0, atol=1e-9 * abs(L[0]) + 1e-12)


def test_pivot_momentum_rate_is_the_gravity_torque() -> None:
    """dL/dt = m g l sin θ (the only external torque on the free pendulum)."""
    p = _free()
    k = PlantConstants.from_params(p)
    xs = _integrate(p, 0.5)
    L = np.array([pivot_momentum(x, k) for x in xs])
    dL = (L[2:] - L[:-2]) / (2 * H)
    grav = np.array([k.mgl * math.sin(x[0]) for x in xs[1:-1]])
    np.testing.assert_allclose(dL, grav, rtol=0, atol=1e-5 * np.abs(grav).max())


def _eq1_moment(gamma: float, gd: float, gdd: float, om: float, omd: float, thd: float,
                p: CmgParams) -> np.ndarray:
    """Eq. (1)-(2) + the reaction-wheel term, written out independently with vectors."""
    gs = np.array([math.cos(gamma), math.sin(gamma), 0.0])
    gg = np.array([0.0, 0.0, 1.0])
    gt = np.cross(gg, gs)
    w = np.array([thd, 0.0, 0.0])
    ws, wt, wg = w @ gs, w @ gt, w @ gg
    a = gs * (p.J_Ts - p.J_Tt + p.J_Tg) * wt + gt * ((p.J_Ts - p.J_Tt - p.J_Tg) * ws + p.J_Ws * om)
    b = p.J_Tg * gg
    d = p.J_Ws * om * (gt * wg - gg * wt)
    return np.asarray(a * gd + b * gdd + d + p.J_Ws * omd * gs)


def test_held_pendulum_moment_matches_eq1_and_momentum_rate() -> None:
    """Held pendulum: M_x = J_Ws Ω γ̇ (ĝ_t·x̂) + J_Ws Ω̇ (ĝ_s·x̂) = the clamp's torque = dL_x/dt."""
    p = PlantParams(initial=InitialState(gamma_rad=2.0, omega_rad_s=419.0), **FRICTIONLESS)
    plant = Plant(p)
    k = plant.k
    Ls, Ms, holds = [], [], []
    for i in range(400):
        plant.step(H, 8.0 * math.cos(0.02 * i), 5.0)  # gimbal and rotor both accelerate
        tr = plant.truth()
        Ls.append(pivot_momentum(plant.x, k))
        Ms.append(_eq1_moment(tr.gamma, tr.gamma_dot, tr.gamma_ddot, tr.Omega, tr.Omega_dot,
                              0.0, p.cmg))
        np.testing.assert_allclose(tr.moment_nm, Ms[-1], rtol=1e-12, atol=1e-12)
        holds.append(tr.holding_torque_nm)
    tr = plant.truth()
    assert abs(tr.gamma_dot) > 1.0 and tr.Omega_dot > 1.0
    # Only the x component is eq. (1)'s gyroscopic + reaction-wheel moment: check it by hand.
    mx = p.cmg.J_Ws * tr.Omega * tr.gamma_dot * -math.sin(tr.gamma) + \
        p.cmg.J_Ws * tr.Omega_dot * math.cos(tr.gamma)
    assert tr.moment_nm[0] == pytest.approx(mx, rel=1e-12)
    # The clamp's torque is the rate of the whole system's momentum about the pivot.
    # (The step's inputs are held, so the discrete derivative is taken within the last steps.)
    dL = (np.array(Ls[2:]) - np.array(Ls[:-2])) / (2 * H)
    np.testing.assert_allclose(dL, np.array(holds[1:-1]), rtol=0, atol=2e-3 * np.ptp(holds))


def test_gimbal_equation_is_eq3() -> None:
    """u = J_Tg(ĝ_gᵀω̇ + γ̈) − (J_Ts − J_Tt) ω_s ω_t − J_Ws Ω ω_t on the free pendulum."""
    gimbal = GimbalDriveParams(viscous_nm_s_rad=0.0, coulomb_nm=0.0, motor_inertia_kg_m2=0.0)
    p = _free(gimbal=gimbal)
    k = PlantConstants.from_params(p)
    x = initial_state(p)
    u = PlantInput(motor_torque_nm=0.3)
    for _ in range(200):
        x = rk4_step(x, u, H, k)
        xd = dynamics(0.0, x, u, k)
        th_d, gam, om = x[1], x[2], x[OMEGA]
        ws, wt = th_d * math.cos(gam), -th_d * math.sin(gam)
        u_eq3 = k.J_Tg * xd[GAMMA_DOT] - (k.J_Ts - k.J_Tt) * ws * wt - k.J_Ws * om * wt
        assert u_eq3 == pytest.approx(k.N * u.motor_torque_nm, rel=1e-9, abs=1e-12)


def test_fast_free_path_equals_general_rk4() -> None:
    gimbal = GimbalDriveParams(viscous_nm_s_rad=0.02, coulomb_nm=0.1)
    p = _free(gimbal=gimbal, pendulum=PendulumParams(held=False, theta0_rad=0.3,
                                                      viscous_nm_s_rad=0.5))
    k = PlantConstants.from_params(p)
    x = initial_state(p)
    for u in (PlantInput(), PlantInput(0.5, 0.2, False, 1.0), PlantInput(-1.2, 0.0, True, 0.0)):
        fast = _rk4_free_rigid(x, u, H, k)
        slow = list(rk4_step(x, u, H, k))
        if u.rotor_locked:
            slow[OMEGA] = 0.0  # Plant.step holds Ω at 0 after the general step
        np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-12)


def test_fast_held_path_equals_general_rk4() -> None:
    p = PlantParams(initial=InitialState(gamma_rad=1.0, gamma_dot_rad_s=0.3, omega_rad_s=400.0))
    k = PlantConstants.from_params(p)
    x = initial_state(p)
    for tau_m, tau_r in ((0.0, 0.0), (0.5, 0.2), (-1.2, -0.4)):
        fast = _rk4_held_rigid(x, tau_m, tau_r, False, H, k)
        slow = rk4_step(x, PlantInput(tau_m, tau_r), H, k)
        np.testing.assert_allclose(fast, slow, rtol=1e-13, atol=1e-13)


def test_coulomb_and_viscous_friction_stop_the_gimbal() -> None:
    plant = Plant(PlantParams(initial=InitialState(gamma_dot_rad_s=1.5)))
    for _ in range(8000):  # 2 s
        plant.step(H, 0.0, 0.0)
    assert abs(plant.truth().gamma_dot) < 0.01
    assert 0.5 < plant.truth().gamma < 1.5


def test_backlash_dead_band_decouples_motor_and_gimbal() -> None:
    g = GimbalDriveParams(backlash_rad=0.02, coulomb_nm=0.0, viscous_nm_s_rad=0.0)
    plant = Plant(PlantParams(gimbal=g))
    # A small motor torque: the motor side crosses the play before the gimbal moves.
    while plant.x[4] - plant.x[2] < 0.0099:
        plant.step(H, 0.01 / 0.08, 0.0)
        assert abs(plant.x[2]) < 1e-12
    for _ in range(400):
        plant.step(H, 0.01 / 0.08, 0.0)
    tr = plant.truth()
    assert tr.gamma > 1e-4 and tr.gimbal_torque_nm > 0
    assert tr.gamma_motor - tr.gamma == pytest.approx(0.01, abs=2e-3)


def test_weak_supply_sags_and_limits_torque() -> None:
    supply = SupplyParams(voltage_v=24.0, resistance_ohm=0.5, current_limit_a=2.0)
    p = PlantParams(supply=supply, initial=InitialState(omega_rad_s=300.0))
    k = PlantConstants.from_params(p)
    x = initial_state(p)
    e = electrical(x, 15.0, 30.0, k)  # asks for far more than 2 A at 24 V
    assert e.limited
    assert e.bus_current_a == pytest.approx(2.0, rel=1e-9)
    assert e.bus_voltage_v == pytest.approx(24.0 - 0.5 * 2.0, rel=1e-9)
    assert e.motor_current_a / 15.0 == pytest.approx(e.rotor_current_a / 30.0, rel=1e-9)
    ideal = electrical(x, 15.0, 30.0, PlantConstants.from_params(
        PlantParams(initial=InitialState(omega_rad_s=300.0), supply=SupplyParams(enabled=False))))
    assert ideal.bus_voltage_v == 24.0 and ideal.motor_current_a == 15.0


def test_back_emf_headroom_limits_current() -> None:
    p = PlantParams(supply=SupplyParams(enabled=False),
                    initial=InitialState(omega_rad_s=650.0))  # Kt·Ω = 22.75 V of 22.8 V
    k = PlantConstants.from_params(p)
    e = electrical(initial_state(p), 0.0, 40.0, k)
    assert e.limited and 0 < e.rotor_current_a < 2.0


def test_rotor_lock_holds_omega_at_zero() -> None:
    plant = Plant(PlantParams(initial=InitialState(omega_rad_s=100.0)))
    plant.rotor_locked = True
    plant.set_state(Omega=0.0)
    for _ in range(100):
        plant.step(H, 1.0, 20.0)
    assert plant.truth().Omega == 0.0 and plant.truth().rotor_locked


def test_truth_as_dict_is_flat_floats() -> None:
    d = Plant().truth().as_dict()
    assert {"gamma", "Omega", "moment_x_nm", "moment_z_nm", "holding_torque_nm"} <= set(d)
    assert all(isinstance(v, float) for v in d.values())


@pytest.mark.parametrize("held", [True, False])
def test_row_truth_is_truth_bit_for_bit(held: bool) -> None:
    """What the mock backend puts in every row is the full snapshot's numbers, exactly."""
    pend = PendulumParams(held=held, theta0_rad=0.0 if held else 0.05)
    plant = Plant(PlantParams(pendulum=pend, initial=InitialState(
        gamma_rad=0.3, gamma_dot_rad_s=1.5, omega_rad_s=419.0)))
    for i in range(40):
        plant.step(H, 2.0 * math.sin(i / 5.0), 3.0)
        tr = plant.truth()
        assert plant.row_truth() == (tr.theta, tr.theta_dot, tr.gamma, tr.gamma_dot, tr.Omega,
                                     tr.moment_nm[0])


@pytest.mark.parametrize(
    ("model", "kwargs"),
    [
        (CmgParams, {"J_Ws": 0.05}),  # J_Ts < J_Ws
        (GimbalDriveParams, {"backlash_rad": 0.01, "motor_inertia_kg_m2": 0.0}),
        (GimbalDriveParams, {"gear_ratio": -1.0}),
        (PlantParams, {"typo": 1}),
        (SupplyParams, {"max_duty": 1.5}),
    ],
)
def test_parameters_are_validated(model: type, kwargs: dict[str, object]) -> None:
    with pytest.raises(ValidationError):
        model(**kwargs)


def test_set_state_rejects_unknown_names() -> None:
    with pytest.raises(KeyError, match="valid"):
        Plant().set_state(gama=1.0)
