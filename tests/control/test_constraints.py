"""Hard limits (eq. 19 and the true power): feasibility, KKT, and optimality against brute force."""

from __future__ import annotations

import numpy as np
import pytest

from rig.control import AllocationResult, CmgState, make_law

from ._support import (
    BACKPACK,
    LAW_CASE_IDS,
    LAW_CASES,
    AffineProblem,
    Case,
    affine_problem,
    law_cost,
    make_state,
    random_state,
    sda_direction,
)

REL = 1e-12  # rounding allowance on the limits


def check_limits(case, st, res) -> None:
    p = case.params
    assert np.all(np.abs(res.u) <= p.u_max_nm * (1 + REL))
    assert np.all(np.abs(st.gamma_dot * res.u) <= p.p_max_w * (1 + REL))
    gd_end = st.gamma_dot + p.k_gamma_dot * p.power_horizon_s * (res.gamma_dot_ref - st.gamma_dot)
    assert np.all(np.abs(gd_end * res.u) <= p.p_max_w * (1 + 1e-9))
    if not res.lin_power_dropped:
        assert np.all(np.abs(res.p_lin) <= p.p_max_w * (1 + 1e-9))
    assert np.all(res.lo <= res.gamma_dot_ref) and np.all(res.gamma_dot_ref <= res.hi)
    assert res.kkt_ok
    assert res.clipped == bool(np.any(res.active != 0))


def grid_optimum(
    case: Case, law: str, st: CmgState, M: np.ndarray, res: AllocationResult, n1: int, n2: int
) -> tuple[np.ndarray, float, AffineProblem, np.ndarray | None]:
    """Best feasible point of the law's cost on a grid over the torque box, refined once (N = 2)."""
    ap = affine_problem(case, law, st, delta_uns=res.delta_uns)
    v = sda_direction(case, st, case.params) if law == "sda" else None
    lin = not res.lin_power_dropped
    u_max = case.params.u_max_nm
    lo = (-u_max - ap.u0) / ap.Eu
    hi = (u_max - ap.u0) / ap.Eu

    def best(axes: list[np.ndarray]) -> tuple[np.ndarray, float]:
        X = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, case.n)
        J = law_cost(ap, law, X, M, res, v)
        J[~ap.feasible(X, lin)] = np.inf
        i = int(np.argmin(J))
        return X[i], float(J[i])

    if case.n == 1:
        return (*best([np.linspace(lo[0], hi[0], n1)]), ap, v)
    x, J = best([np.linspace(lo[i], hi[i], n2) for i in range(2)])
    cell = (hi - lo) / (n2 - 1)
    x, J = best([np.linspace(x[i] - 2 * cell[i], x[i] + 2 * cell[i], n2) for i in range(2)])
    return x, J, ap, v


@pytest.mark.parametrize(("case", "law"), LAW_CASES, ids=LAW_CASE_IDS)
def test_limits_hold_and_kkt_on_random_states(case, law) -> None:
    lw = make_law(law, case.params, case.geometry)
    rng = np.random.default_rng(42)
    clipped = 0
    for _ in range(300):
        st, M = random_state(case, rng, body_rate=case.n == 2 or rng.uniform() < 0.5)
        res = lw.step(st, M)
        check_limits(case, st, res)
        clipped += res.clipped
    assert clipped > 30  # the states exercise the limits


@pytest.mark.parametrize(("case", "law"), LAW_CASES, ids=LAW_CASE_IDS)
def test_constrained_solution_is_the_brute_force_optimum(case, law) -> None:
    lw = make_law(law, case.params, case.geometry)
    rng = np.random.default_rng(7)
    clipped = 0
    for _ in range(12 if case.n == 2 else 30):
        st, M = random_state(case, rng)
        res = lw.step(st, M)
        x = res.gamma_dot_ref.copy()
        xg, Jg, ap, v = grid_optimum(case, law, st, M, res, n1=20001, n2=121)
        assert np.isfinite(Jg)
        assert ap.feasible(x[None, :], not res.lin_power_dropped, slack=1e-9)[0]
        J = law_cost(ap, law, x[None, :], M, res, v)[0]
        assert J <= Jg + 1e-9 * abs(Jg) + 1e-12, (J, Jg, x, xg)
        clipped += res.clipped
    assert clipped >= 3


def test_linearised_power_alone_lets_the_true_power_exceed_the_limit() -> None:
    """PAPER-NOTES 9, N = 2: from rest a large torque draws 0 W now, but up to u_max²·h/J_Tg ≈ 111 W
    at the end of the tick, which eq. (16) cannot see (its error is J_Tg·k·(γ̇_ref − γ̇)²)."""
    st = make_state(BACKPACK, (1.0, 2.0), gamma_dot=0.0)
    M = np.array([0.0, 100.0, 0.0])
    p_lin_only = BACKPACK.params.model_copy(update={"power_limit": "linearised"})
    res = make_law("sw", p_lin_only, BACKPACK.geometry).step(st, M)
    h = BACKPACK.params.power_horizon_s
    gd_end = BACKPACK.params.k_gamma_dot * h * res.gamma_dot_ref
    assert np.max(np.abs(gd_end * res.u)) > 1.2 * BACKPACK.params.p_max_w
    res = make_law("sw", BACKPACK.params, BACKPACK.geometry).step(st, M)
    gd_end = BACKPACK.params.k_gamma_dot * h * res.gamma_dot_ref
    assert np.max(np.abs(gd_end * res.u)) <= BACKPACK.params.p_max_w * (1 + 1e-9)
    assert res.clipped and res.kkt_ok


def test_limits_off_returns_the_free_optimum() -> None:
    p = BACKPACK.params.model_copy(update={"enforce_limits": False})
    lw = make_law("dsr", p, BACKPACK.geometry)
    rng = np.random.default_rng(3)
    for _ in range(50):
        st, M = random_state(BACKPACK, rng)
        res = lw.step(st, M)
        np.testing.assert_array_equal(res.gamma_dot_ref, res.gamma_dot_free)
        assert not res.clipped and np.all(np.isinf(res.lo)) and np.all(np.isinf(res.hi))
