"""The CMG array model, eq. (1)-(3), against analytic cases and an independent Euler derivation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.control import (
    TABLE_I_EXP,
    TABLE_I_SIM,
    CmgArray,
    CmgGeometry,
    ControlParams,
    backpack_geometry,
    rig_geometry,
)

from ._support import BACKPACK, CASES, RIG

angles = st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False)
rates = st.floats(-20.0, 20.0, allow_nan=False)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.label)
@given(gamma=st.lists(angles, min_size=2, max_size=2))
@settings(max_examples=50, deadline=None)
def test_frames_are_right_handed_orthonormal(case, gamma) -> None:
    fr = CmgArray(case.params, case.geometry).frames(np.array(gamma[: case.n]))
    for i in range(case.n):
        R = np.column_stack([fr.g_s[:, i], fr.g_t[:, i], fr.g_g[:, i]])
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(np.cross(fr.g_g[:, i], fr.g_s[:, i]), fr.g_t[:, i], atol=1e-14)


@pytest.mark.parametrize(
    ("gamma", "g_s", "g_t"),
    [
        (0.0, (1, 0, 0), (0, 1, 0)),
        (math.pi / 2, (0, 1, 0), (-1, 0, 0)),
        (math.pi, (-1, 0, 0), (0, -1, 0)),
        (3 * math.pi / 2, (0, -1, 0), (1, 0, 0)),
    ],
)
def test_rig_frames_follow_architecture_doc(gamma, g_s, g_t) -> None:
    """docs/architecture.md: g_g = +z, g_s(0) = +x; at 3π/2, g_t = +x (positive γ̇ gives +M_x)."""
    fr = CmgArray(TABLE_I_EXP, rig_geometry()).frames(np.array([gamma]))
    np.testing.assert_allclose(fr.g_s[:, 0], g_s, atol=1e-15)
    np.testing.assert_allclose(fr.g_t[:, 0], g_t, atol=1e-15)
    np.testing.assert_allclose(fr.g_g[:, 0], (0, 0, 1), atol=0)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.label)
@given(gamma=st.lists(angles, min_size=2, max_size=2), Omega=st.floats(10.0, 2000.0))
@settings(max_examples=50, deadline=None)
def test_at_rest_body_A_is_JWs_Omega_gt_and_u_is_JTg_gamma_ddot(case, gamma, Omega) -> None:
    p = case.params
    model = CmgArray(p, case.geometry)
    g = np.array(gamma[: case.n])
    Om = np.full(case.n, Omega)
    A, B, d = model.jacobians(g, Om, np.zeros(3))
    np.testing.assert_allclose(A, p.J_Ws * Omega * model.frames(g).g_t, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(B, p.J_Tg * case.geometry.g_g(), rtol=1e-15)
    np.testing.assert_allclose(d, 0.0, atol=0)
    gdd = np.linspace(-3.0, 5.0, case.n)
    u = model.gimbal_torque(g, gdd, Om, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(u, p.J_Tg * gdd, rtol=1e-15)


def test_rig_moment_about_tracked_axis() -> None:
    """M_x = −J_Ws·Ω·γ̇·sin γ on the rig (the estimator's formula, PAPER-NOTES 12)."""
    p = TABLE_I_EXP
    model = CmgArray(p, rig_geometry())
    for gamma in np.linspace(-4, 4, 17):
        M = model.net_moment(
            np.array([gamma]), np.array([1.3]), np.array([0.0]), np.array([419.0]), np.zeros(3)
        )
        np.testing.assert_allclose(M[0], -p.J_Ws * 419.0 * 1.3 * math.sin(gamma), atol=1e-13)


def test_momentum_derivative_is_net_moment_at_rest_body() -> None:
    """With ω = 0, M of eq. (1) is d/dt of Σ(J_Ws·Ω·ĝ_s + J_Tg·γ̇·ĝ_g) (finite difference)."""
    p = TABLE_I_SIM
    model = CmgArray(p, backpack_geometry())
    Om = np.array([1650.0, 1600.0])

    def H_total(t: float) -> np.ndarray:
        g = np.array([0.3 + 2.0 * t + 1.5 * t * t, -1.0 - 0.7 * t + 3.0 * t * t])
        gd = np.array([2.0 + 3.0 * t, -0.7 + 6.0 * t])
        fr = model.frames(g)
        H: np.ndarray = (p.J_Ws * Om * fr.g_s + p.J_Tg * gd * fr.g_g).sum(axis=1)
        return H

    t, h = 0.4, 1e-5
    dH = (H_total(t + h) - H_total(t - h)) / (2 * h)
    g = np.array([0.3 + 2.0 * t + 1.5 * t * t, -1.0 - 0.7 * t + 3.0 * t * t])
    gd = np.array([2.0 + 3.0 * t, -0.7 + 6.0 * t])
    M = model.net_moment(g, gd, np.array([3.0, 6.0]), Om, np.zeros(3))
    np.testing.assert_allclose(M, dH, rtol=1e-8, atol=1e-8)


def _euler(
    p: ControlParams,
    g_s: np.ndarray,
    g_t: np.ndarray,
    g_g: np.ndarray,
    gamma_dot: float,
    gamma_ddot: float,
    Omega: float,
    omega: np.ndarray,
    omega_dot: np.ndarray,
) -> np.ndarray:
    """ḣ + ω_G × h of one gimbal+rotor body, body frame (Schaub's derivation, written out here).

    h in the gimbal frame: (J_Ts·ω_s + J_Ws·Ω, J_Tt·ω_t, J_Tg·(ω_g + γ̇)); the frame turns at
    ω_G = ω + γ̇·ĝ_g, so d(ω_s)/dt = ĝ_s·ω̇ + γ̇·ω_t and d(ω_t)/dt = ĝ_t·ω̇ − γ̇·ω_s.
    """
    R = np.column_stack([g_s, g_t, g_g])
    w = R.T @ omega
    wd = R.T @ omega_dot
    h = np.array([p.J_Ts * w[0] + p.J_Ws * Omega, p.J_Tt * w[1], p.J_Tg * (w[2] + gamma_dot)])
    hdot = np.array(
        [
            p.J_Ts * (wd[0] + gamma_dot * w[1]),
            p.J_Tt * (wd[1] - gamma_dot * w[0]),
            p.J_Tg * (wd[2] + gamma_ddot),
        ]
    )
    wG = w + np.array([0.0, 0.0, gamma_dot])
    rate: np.ndarray = R @ (hdot + np.cross(wG, h))
    return rate


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.label)
@given(
    gamma=st.lists(angles, min_size=2, max_size=2),
    gamma_dot=st.lists(rates, min_size=2, max_size=2),
    gamma_ddot=st.lists(rates, min_size=2, max_size=2),
    omega=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    omega_dot=st.lists(st.floats(-10, 10), min_size=3, max_size=3),
)
@settings(max_examples=60, deadline=None)
def test_eq1_to_eq3_match_euler_equations(
    case, gamma, gamma_dot, gamma_ddot, omega, omega_dot
) -> None:
    """Eq. (1)-(2) are the Euler equations minus the terms in ω, ω̇ alone (the rigid-body terms the
    paper leaves to the body model); eq. (3) is the ĝ_g component in full."""
    p = case.params
    n = case.n
    model = CmgArray(p, case.geometry)
    g, gd, gdd = (np.array(v[:n]) for v in (gamma, gamma_dot, gamma_ddot))
    om, omd = np.array(omega), np.array(omega_dot)
    Om = np.full(n, p.Omega_rad_s)
    fr = model.frames(g)
    full = np.zeros(3)
    rigid = np.zeros(3)
    u_ref = np.zeros(n)
    for i in range(n):
        args = (p, fr.g_s[:, i], fr.g_t[:, i], fr.g_g[:, i])
        e_full = _euler(*args, gd[i], gdd[i], Om[i], om, omd)
        full += e_full
        rigid += _euler(*args, 0.0, 0.0, 0.0, om, omd)
        u_ref[i] = fr.g_g[:, i] @ e_full
    M = model.net_moment(g, gd, gdd, Om, om)
    np.testing.assert_allclose(M, full - rigid, rtol=1e-11, atol=1e-10)
    u = model.gimbal_torque(g, gdd, Om, om, omd)
    np.testing.assert_allclose(u, u_ref, rtol=1e-11, atol=1e-10)


def test_power_and_momentum() -> None:
    model = CmgArray(TABLE_I_SIM, backpack_geometry())
    np.testing.assert_allclose(
        model.power(np.array([2.0, -3.0]), np.array([1.5, 4.0])), [3.0, -12.0]
    )
    H = model.momentum(np.array([math.pi, math.pi]), np.array([1650.0, 1650.0]))
    np.testing.assert_allclose(H, [0.0, -2 * 3.6e-3 * 1650.0, 0.0], atol=1e-12)


def test_model_rejects_mismatched_N() -> None:
    with pytest.raises(ValueError, match="N = 2"):
        CmgArray(TABLE_I_EXP, backpack_geometry())
    assert isinstance(RIG.geometry, CmgGeometry) and BACKPACK.n == 2
