"""Allocation laws against analytic results and independent formulations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.control import (
    LAW_NAMES,
    AllocationResult,
    CmgArray,
    CmgState,
    ControlInputError,
    ControlParams,
    make_law,
)
from rig.control.measures import normalised_tracked_jacobian
from rig.control.reference_impl import REFERENCE_LAWS, wie_W_M
from rig.errors import ConfigError

from ._support import (
    BACKPACK,
    CASES,
    LAW_CASE_IDS,
    LAW_CASES,
    RIG,
    Case,
    affine_problem,
    make_state,
    random_state,
)

PI = math.pi


def no_limits(case: Case, **update: object) -> ControlParams:
    return case.params.model_copy(update={"enforce_limits": False, **update})


def weighted_lstsq(
    case: Case,
    law: str,
    st: CmgState,
    M_ref: np.ndarray,
    params: ControlParams,
    extra: tuple[np.ndarray, np.ndarray] | None = None,
    delta_uns: float = 1.0,
) -> np.ndarray:
    """Eq. (18) solved independently: least squares on √W·E, √W·f, from the model's affine maps."""
    ap = affine_problem(case, law, st, params, delta_uns=delta_uns)
    n = case.n
    # u = u0 + Eu∘x  ->  E_u = diag(Eu), f_u = −u0;  p_lin = (u0 + 2·Eu∘γ̇)∘x − Eu∘γ̇².
    E = np.vstack([ap.EM, np.diag(ap.Eu), np.diag(ap.u0 + 2 * ap.Eu * ap.gamma_dot)])
    f = np.concatenate([M_ref - ap.M0, -ap.u0, ap.Eu * ap.gamma_dot**2])
    w, V = np.linalg.eigh(ap.W_M)
    sqW_M = V @ np.diag(np.sqrt(np.clip(w, 0, None))) @ V.T
    S = np.zeros((3 + 2 * n, 3 + 2 * n))
    S[:3, :3] = sqW_M
    S[3 : 3 + n, 3 : 3 + n] = math.sqrt(params.w_u) * np.eye(n)
    S[3 + n :, 3 + n :] = math.sqrt(params.w_p) * np.eye(n)
    A, b = S @ E, S @ f
    if extra is not None:  # extra rows: √D·x ≈ √D·target
        D, target = extra
        w2, V2 = np.linalg.eigh(D)
        sqD = V2 @ np.diag(np.sqrt(np.clip(w2, 0, None))) @ V2.T
        A, b = np.vstack([A, sqD]), np.concatenate([b, sqD @ target])
    x: np.ndarray = np.linalg.lstsq(A, b, rcond=None)[0]
    return x


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.label)
@pytest.mark.parametrize("seed", range(20))
def test_sw_is_the_weighted_pseudo_inverse_of_eq18(case, seed) -> None:
    st, M = random_state(case, np.random.default_rng(seed))
    params = no_limits(case)
    res = make_law("sw", params, case.geometry).step(st, M)
    np.testing.assert_allclose(
        res.gamma_dot_ref, weighted_lstsq(case, "sw", st, M, params), rtol=1e-8, atol=1e-10
    )
    np.testing.assert_allclose(res.gamma_dot_free, res.gamma_dot_ref, rtol=0, atol=0)


@pytest.mark.parametrize("seed", range(10))
def test_sw_wie_is_eq18_with_the_W_M_of_eq20(seed) -> None:
    st, M = random_state(BACKPACK, np.random.default_rng(seed))
    params = no_limits(BACKPACK)
    res = make_law("sw-wie", params, BACKPACK.geometry).step(st, M)
    assert res.eps0 == pytest.approx(
        params.wie_eps0_max * math.exp(-params.wie_k_delta * res.delta_uns)
    )
    x = weighted_lstsq(BACKPACK, "sw-wie", st, M, params, delta_uns=res.delta_uns)
    np.testing.assert_allclose(res.gamma_dot_ref, x, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("seed", range(10))
def test_sr_and_sda_are_eq18_with_their_damping(seed) -> None:
    for case in CASES:
        st, M = random_state(case, np.random.default_rng(100 + seed))
        params = no_limits(case)
        res = make_law("sr", params, case.geometry).step(st, M)
        D = res.damping * np.eye(case.n)
        x = weighted_lstsq(case, "sr", st, M, params, extra=(D, np.zeros(case.n)))
        np.testing.assert_allclose(res.gamma_dot_ref, x, rtol=1e-8, atol=1e-10)
        res = make_law("sda", params, case.geometry).step(st, M)
        A = CmgArray(params, case.geometry).jacobians(st.gamma, st.Omega, st.omega)[0]
        A_hat = normalised_tracked_jacobian(A, st.Omega, case.geometry, params)
        _, V = np.linalg.eigh(A_hat.T @ A_hat)
        v = V[:, case.n - min(case.n, case.geometry.tracked_rank)]
        x = weighted_lstsq(
            case, "sda", st, M, params, extra=(res.damping * np.outer(v, v), np.zeros(case.n))
        )
        np.testing.assert_allclose(res.gamma_dot_ref, x, rtol=1e-7, atol=1e-10)


@pytest.mark.parametrize("seed", range(10))
def test_dsr_is_eq25_stacked_and_solved_as_eq18(seed) -> None:
    """Eq. (26)-(27) (what the law solves) equals eq. (25) solved as a plain least squares."""
    for case in CASES:
        st, M = random_state(case, np.random.default_rng(200 + seed))
        params = no_limits(case)
        res = make_law("dsr", params, case.geometry).step(st, M)
        n = case.n
        D = np.vstack([np.eye(n) / res.w_sat_inv, res.w_uns * np.eye(n)])
        # Both rows of eq. (25): W_sat·(x − 0)² and W_uns·(x − γ̇_uns)², as one weighted target.
        w_tot = 1.0 / res.w_sat_inv + res.w_uns
        target = res.w_uns * res.gamma_dot_uns / w_tot
        x = weighted_lstsq(case, "dsr", st, M, params, extra=(w_tot * np.eye(n), target))
        assert D.shape == (2 * n, n)
        np.testing.assert_allclose(res.gamma_dot_ref, x, rtol=1e-7, atol=1e-10)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.label)
def test_dsr_reduces_to_sw_far_from_singularities(case) -> None:
    """Far from singularity δ_sat = 1 (or δ_O ≈ 1) and W_uns ≈ 0: DSR adds only w_sat = 1/k_sat1."""
    rng = np.random.default_rng(5)
    gamma = (3 * PI / 2 + 0.2,) if case.n == 1 else (PI / 2 + 0.3, -PI / 2 - 0.2)
    M = (case.peak_nm, 0, 0) if case.n == 1 else (0, case.peak_nm, 0)
    for _ in range(10):
        st = make_state(case, gamma, gamma_dot=rng.uniform(-1, 1, case.n))
        sw = make_law("sw", no_limits(case), case.geometry).step(st, np.array(M, float)).copy()
        dsr = make_law("dsr", no_limits(case), case.geometry).step(st, np.array(M, float))
        assert dsr.w_uns < 1e-100 and dsr.delta_O > 0.5
        np.testing.assert_allclose(dsr.gamma_dot_ref, sw.gamma_dot_ref, rtol=5e-3)
        # ... and exactly SW when the damping term vanishes (k_sat,1 → 0).
        soft = make_law("dsr", no_limits(case, k_sat_1=1e-12), case.geometry).step(
            st, np.array(M, float)
        )
        np.testing.assert_allclose(soft.gamma_dot_ref, sw.gamma_dot_ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("alpha", [1.0, -1.0])
def test_rig_anti_saturation_sw_zero_rate_dsr_escape_rate(alpha) -> None:
    """γ = π, γ̇ = 0, M = +10 N·m about x: A has no x component, so SW gives γ̇_ref = 0; DSR gives
    α·k_uns,τ·‖τ‖·w_uns / (EᵀWE + w_sat + w_uns), w_uns = 1, w_sat = 1 (δ_uns = 0, δ_sat = 1)."""
    p = RIG.params.model_copy(update={"alpha": (alpha,)})
    st = make_state(RIG, (PI,))
    M = np.array([10.0, 0, 0])
    sw = make_law("sw", p, RIG.geometry).step(st, M)
    assert abs(sw.gamma_dot_ref[0]) < 1e-12 and abs(sw.M_pred[0]) < 1e-12
    dsr = make_law("dsr", p, RIG.geometry).step(st, M)
    assert (dsr.delta_uns, dsr.w_uns, dsr.w_sat_inv) == pytest.approx((0.0, 1.0, 1.0), abs=1e-12)
    H = p.w_u * (p.J_Tg * p.k_gamma_dot) ** 2  # moment row is zero, power row is zero at γ̇ = 0
    expected = alpha * p.k_uns_tau * 10.0 / (H + 1.0 + 1.0)
    np.testing.assert_allclose(dsr.gamma_dot_ref[0], expected, rtol=1e-9)
    np.testing.assert_allclose(dsr.gamma_dot_uns[0], alpha * p.k_uns_tau * 10.0, rtol=1e-12)
    assert not dsr.clipped


def test_backpack_anti_saturation_sw_zero_dsr_scissors() -> None:
    """Fig. 2b: both h anti-parallel to τ. SW: zero rates; DSR: α = (−1, +1) drives them apart."""
    st = make_state(BACKPACK, (PI, PI))
    M = np.array([0.0, 100.0, 0.0])
    sw = make_law("sw", BACKPACK.params, BACKPACK.geometry).step(st, M)
    np.testing.assert_allclose(sw.gamma_dot_ref, 0.0, atol=1e-12)
    dsr = make_law("dsr", BACKPACK.params, BACKPACK.geometry).step(st, M)
    x1, x2 = dsr.gamma_dot_ref
    assert x1 < -0.1 and x2 > 0.1
    np.testing.assert_allclose(x1, -x2, rtol=1e-9)


def test_dsr_holds_at_saturation_and_sw_does_not() -> None:
    """Approaching γ = 0 (h ∥ τ) at the rate that tracks M: SW keeps that rate, which grows like
    1/sin γ (it overshoots); DSR keeps a share of it that falls to 0 with w_sat^# ∝ sin⁴γ (the
    share is w^#·H/(w^#·H + 1) with H ∝ 1/sin²γ through the power term, so ∝ sin²γ)."""
    p = RIG.params
    M = np.array([10.0, 0, 0])
    prev_share = 1.0
    for g in (0.3, 0.1, 0.03, 0.01, 0.003):
        track = -10.0 / (p.J_Ws * p.Omega_rad_s * math.sin(g))  # M_x = −J_Ws·Ω·γ̇·sin γ = 10
        st = make_state(RIG, (g,), gamma_dot=track)
        dsr = make_law("dsr", no_limits(RIG), RIG.geometry).step(st, M).gamma_dot_ref[0]
        sw = make_law("sw", no_limits(RIG), RIG.geometry).step(st, M).gamma_dot_ref[0]
        np.testing.assert_allclose(sw, track, rtol=1e-9)
        share = dsr / track
        assert 0.0 < share < prev_share
        prev_share = share
    assert prev_share < 1e-2
    at = make_law("dsr", p, RIG.geometry).step(make_state(RIG, (0.0,)), M)
    assert at.w_sat_inv == p.w_sat_inv_floor and abs(at.gamma_dot_ref[0]) < 1e-12


def test_dsr_at_saturation_brakes_at_the_limit() -> None:
    """Moving through saturation, DSR asks γ̇_ref ≈ 0; above ~0.67 rad/s that needs more than u_max
    (PAPER-NOTES budgets), so the limit is active and the gimbal is braked as hard as allowed."""
    p = RIG.params
    for gd in (-3.0, 1.0, 4.0, 12.0):
        res = make_law("dsr", p, RIG.geometry).step(
            make_state(RIG, (0.0,), gamma_dot=gd), np.array([10.0, 0, 0])
        )
        assert abs(res.gamma_dot_free[0]) < 1e-6
        assert res.clipped and res.kkt_ok and res.active[0] != 0
        assert res.u[0] * gd < 0 and abs(res.gamma_dot_ref[0]) < abs(gd)
        U = min(p.u_max_nm, p.p_max_w / abs(gd))
        assert abs(res.u[0]) == pytest.approx(U, rel=1e-12)


@pytest.mark.parametrize(("case", "law"), LAW_CASES, ids=LAW_CASE_IDS)
def test_outputs_are_eq9_eq3_and_eq10(case, law) -> None:
    """γ̈ = k·(γ̇_ref − γ̇); u from eq. (3) with that γ̈; M_pred from eq. (1) at γ̇_ref (eq. 10)."""
    rng = np.random.default_rng(11)
    lw = make_law(law, case.params, case.geometry)
    model = CmgArray(case.params, case.geometry)
    for _ in range(20):
        st, M = random_state(case, rng)
        res = lw.step(st, M)
        k = case.params.k_gamma_dot
        np.testing.assert_allclose(
            res.gamma_ddot, k * (res.gamma_dot_ref - st.gamma_dot), rtol=1e-12, atol=1e-9
        )
        u = model.gimbal_torque(st.gamma, res.gamma_ddot, st.Omega, st.omega, st.omega_dot)
        np.testing.assert_allclose(res.u, u, rtol=1e-9, atol=1e-9)
        M_pred = model.net_moment(st.gamma, res.gamma_dot_ref, res.gamma_ddot, st.Omega, st.omega)
        np.testing.assert_allclose(res.M_pred, M_pred, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(res.p, st.gamma_dot * res.u, rtol=1e-15)
        np.testing.assert_allclose(
            res.H, model.momentum(st.gamma, st.Omega), rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(res.tau_ref, M - res.d, rtol=1e-15, atol=1e-15)


def test_sw_wie_modulation() -> None:
    """ε₀ is the cap at an unsaturated singularity and ~0 away from it; ω_ε can be set."""
    st = make_state(BACKPACK, (PI, PI))
    M = np.array([0.0, 100.0, 0.0])
    res = make_law("sw-wie", BACKPACK.params, BACKPACK.geometry).step(st, M)
    assert (
        res.delta_uns == pytest.approx(0.0, abs=1e-12) and res.eps0 == BACKPACK.params.wie_eps0_max
    )
    W_M, eps0 = wie_W_M(BACKPACK.params, 0.0123, 0.0)
    assert float(np.linalg.eigvalsh(W_M)[0]) > 0.0 and eps0 == BACKPACK.params.wie_eps0_max
    far = make_law("sw-wie", BACKPACK.params, BACKPACK.geometry).step(
        make_state(BACKPACK, (2.0, 0.5)), M
    )
    assert far.eps0 < 1e-100
    sw = make_law("sw", BACKPACK.params, BACKPACK.geometry).step(
        make_state(BACKPACK, (2.0, 0.5)), M
    )
    np.testing.assert_allclose(far.gamma_dot_ref, sw.gamma_dot_ref, rtol=1e-12)
    st.t = 0.001
    st.gamma = (PI, PI + 1e-3)
    a = make_law("sw-wie", BACKPACK.params, BACKPACK.geometry).step(st, M).copy()
    slow = BACKPACK.params.model_copy(update={"wie_omega_eps_rad_s": 1.0})
    b = make_law("sw-wie", slow, BACKPACK.geometry).step(st, M)
    assert not np.allclose(a.gamma_dot_ref, b.gamma_dot_ref, rtol=1e-6)


def test_registry() -> None:
    assert set(LAW_NAMES) == set(REFERENCE_LAWS) == {"sw", "sw-wie", "dsr", "sr", "sda"}
    for name in LAW_NAMES:
        case = BACKPACK
        assert make_law(name, case.params, case.geometry).name == name
    with pytest.raises(ConfigError, match="valid: sw, sw-wie, dsr, sr, sda"):
        make_law("gsr", RIG.params, RIG.geometry)
    with pytest.raises(ConfigError, match="N >= 2"):
        make_law("sw-wie", RIG.params, RIG.geometry)
    with pytest.raises(ConfigError, match="N = 2 CMGs but params.N = 1"):
        make_law("dsr", RIG.params, BACKPACK.geometry)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.label)
@pytest.mark.parametrize(
    "where", ["gamma", "gamma_dot", "Omega", "omega", "omega_dot", "M_ref", "t"]
)
def test_non_finite_input_is_refused(case, where) -> None:
    law = make_law("dsr", case.params, case.geometry)
    st = make_state(case, 0.3)
    M = np.array([1.0, 2.0, 0.0])
    if where == "M_ref":
        M[1] = math.nan
    elif where == "t":
        st.t = math.inf
    else:
        getattr(st, where)[0] = math.nan
    with pytest.raises(ControlInputError, match="non-finite"):
        law.step(st, M)


def test_step_reuses_its_records() -> None:
    law = make_law("dsr", BACKPACK.params, BACKPACK.geometry)
    st, M = random_state(BACKPACK, np.random.default_rng(0))
    buf = law.result.values
    r1 = law.step(st, M)
    r2 = law.step(st, M)
    assert r1 is r2 is law.result and law.result.values is buf
    mine = AllocationResult(2)
    assert law.step(st, M, out=mine) is mine
    np.testing.assert_array_equal(mine.values, r1.values)
    st.gamma = (0.1, 0.2)  # assignment copies into the state's buffer
    assert st.values[0] == 0.1 and st.gamma.base is st.values
    assert (
        dict(zip(mine.names, mine.values, strict=True))["gamma_dot_ref[1]"] == mine.gamma_dot_ref[1]
    )


def test_wrong_sizes_are_refused() -> None:
    law = make_law("sw", RIG.params, RIG.geometry)
    with pytest.raises(ControlInputError, match="N = 2"):
        law.step(make_state(BACKPACK, 0.0), np.zeros(3))
    with pytest.raises(ControlInputError, match=r"shape \(2,\)"):
        law.step(make_state(RIG, 0.0), np.zeros(2))
    with pytest.raises(ControlInputError, match="result for N = 2"):
        law.step(make_state(RIG, 0.0), np.zeros(3), out=AllocationResult(2))
