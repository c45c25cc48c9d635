"""Property tests on random states: no NaN/inf anywhere, and the passivity bound of eq. (32)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.control import CmgState, make_law
from rig.control.reference_impl import dsr_passivity_matrices

from ._support import CASES, LAW_CASES


def draw_state(data, case) -> tuple[CmgState, np.ndarray]:
    n = case.n
    s = CmgState(n)
    s.t = data.draw(st.floats(0.0, 100.0))
    s.gamma = data.draw(st.lists(st.floats(-100, 100), min_size=n, max_size=n))
    s.gamma_dot = data.draw(st.lists(st.floats(-100, 100), min_size=n, max_size=n))
    s.Omega = data.draw(st.lists(st.floats(-3000, 3000), min_size=n, max_size=n))
    s.omega = data.draw(st.lists(st.floats(-20, 20), min_size=3, max_size=3))
    s.omega_dot = data.draw(st.lists(st.floats(-200, 200), min_size=3, max_size=3))
    M = np.array(data.draw(st.lists(st.floats(-1000, 1000), min_size=3, max_size=3)))
    return s, M


@given(data=st.data(), which=st.sampled_from(LAW_CASES))
@settings(max_examples=400, deadline=None)
def test_no_nan_or_inf_anywhere(data, which) -> None:
    case, law = which
    s, M = draw_state(data, case)
    res = make_law(law, case.params, case.geometry).step(s, M)
    assert np.all(np.isfinite(res.values)), dict(zip(res.names, res.values, strict=True))
    p = case.params
    assert np.all(np.abs(res.u) <= p.u_max_nm * (1 + 1e-12))
    assert np.all(np.abs(s.gamma_dot * res.u) <= p.p_max_w * (1 + 1e-12))
    assert res.kkt_ok


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.label)
@given(data=st.data())
@settings(max_examples=150, deadline=None)
def test_passivity_bound_eq32(case, data) -> None:
    """eig(E*·E) and eig(β*) lie in [0, 1] (eq. 32), so the law never stores more energy than the
    reference would inject; both vanish as w_sat^# → 0 at saturation."""
    s, M = draw_state(data, case)
    E_star, E, beta_star = dsr_passivity_matrices(case.params, case.geometry, s, M)
    for Mx in (E_star @ E, beta_star):
        ev = np.linalg.eigvals(Mx)
        assert np.all(np.abs(ev.imag) <= 1e-9 * (1 + np.abs(ev.real)))
        assert np.all(ev.real >= -1e-9) and np.all(ev.real <= 1 + 1e-9)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.label)
def test_passivity_matrices_vanish_at_saturation(case) -> None:
    s = CmgState(case.n, case.params.Omega_rad_s)  # γ = 0: h ∥ +x (rig) / +y (backpack)
    M = np.array([10.0, 0, 0]) if case.n == 1 else np.array([0, 100.0, 0])
    E_star, E, beta_star = dsr_passivity_matrices(case.params, case.geometry, s, M)
    assert np.max(np.abs(np.linalg.eigvals(E_star @ E))) < 1e-6
    assert np.max(np.abs(beta_star)) < 1e-11
