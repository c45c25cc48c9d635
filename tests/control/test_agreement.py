"""The fast laws agree with the straightforward formulation (rig.control.reference_impl)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.control import AllocationResult, CmgState, make_law
from rig.control.reference_impl import reference_step

from ._support import BACKPACK, CASES, LAW_CASE_IDS, LAW_CASES, RIG, random_state


def assert_same(fast: AllocationResult, ref: AllocationResult) -> None:
    """Every field, to a tight tolerance relative to its own scale."""
    for name, a, b in zip(fast.names, fast.values, ref.values, strict=True):
        if math.isinf(b):
            assert a == b, name
        else:
            assert a == pytest.approx(b, rel=1e-8, abs=1e-9), name


@pytest.mark.parametrize(("case", "law"), LAW_CASES, ids=LAW_CASE_IDS)
def test_fast_equals_reference_on_random_states(case, law) -> None:
    lw = make_law(law, case.params, case.geometry)
    ref = lw.new_result()
    rng = np.random.default_rng(2024)
    for i in range(250):
        st_, M = random_state(case, rng, body_rate=i % 3 != 0)
        if i % 10 == 0:
            M *= 1e-3  # around the small-command gate
        reference_step(law, case.params, case.geometry, st_, M, ref)
        assert_same(lw.step(st_, M), ref)


@pytest.mark.parametrize(
    "update",
    [
        {"power_limit": "true"},
        {"power_limit": "linearised"},
        {"power_horizon_s": 0.0},
        {"enforce_limits": False},
        {"moment_cost": "full"},
        {"small_command_nm": 0.0},
        {"k_uns_gamma_dot": 0.05},
    ],
    ids=lambda u: ",".join(f"{k}={v}" for k, v in u.items()),
)
@pytest.mark.parametrize("case", CASES, ids=lambda c: c.label)
def test_fast_equals_reference_for_every_choice(case, update) -> None:
    params = case.params.model_copy(update=update)
    rng = np.random.default_rng(99)
    for law in ("sw", "dsr", "sda"):
        lw = make_law(law, params, case.geometry)
        ref = lw.new_result()
        for _ in range(40):
            st_, M = random_state(case, rng)
            reference_step(law, params, case.geometry, st_, M, ref)
            assert_same(lw.step(st_, M), ref)


finite = st.floats(allow_nan=False, allow_infinity=False)


@given(
    data=st.data(),
    which=st.sampled_from(LAW_CASES),
)
@settings(max_examples=300, deadline=None)
def test_fast_equals_reference_hypothesis(data, which) -> None:
    case, law = which
    n = case.n
    s = CmgState(n)
    s.t = data.draw(st.floats(0.0, 10.0))
    s.gamma = data.draw(st.lists(st.floats(-10, 10), min_size=n, max_size=n))
    s.gamma_dot = data.draw(st.lists(st.floats(-30, 30), min_size=n, max_size=n))
    s.Omega = data.draw(st.lists(st.floats(-2500, 2500), min_size=n, max_size=n))
    s.omega = data.draw(st.lists(st.floats(-5, 5), min_size=3, max_size=3))
    s.omega_dot = data.draw(st.lists(st.floats(-50, 50), min_size=3, max_size=3))
    M = np.array(data.draw(st.lists(st.floats(-300, 300), min_size=3, max_size=3)))
    lw = make_law(law, case.params, case.geometry)
    ref = lw.new_result()
    reference_step(law, case.params, case.geometry, s, M, ref)
    assert_same(lw.step(s, M), ref)


def test_n3_uses_the_reference_path_and_respects_limits() -> None:
    """Any N: three CMGs on orthogonal gimbal axes (the general numpy path)."""
    from rig.control import CmgGeometry

    geo = CmgGeometry(
        gimbal_axes=((1, 0, 0), (0, 1, 0), (0, 0, 1)),
        spin_axes_0=((0, 1, 0), (0, 0, 1), (1, 0, 0)),
        tracked_axes=((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    )
    params = BACKPACK.params.model_copy(update={"N": 3, "alpha": (1.0, -1.0, 1.0)})
    rng = np.random.default_rng(5)
    for law in ("sw", "sw-wie", "dsr", "sr", "sda"):
        lw = make_law(law, params, geo)
        for _ in range(10):
            s = CmgState(3, params.Omega_rad_s)
            s.gamma = rng.uniform(-3, 3, 3)
            s.gamma_dot = rng.uniform(-5, 5, 3)
            res = lw.step(s, rng.normal(0, 50, 3))
            assert np.all(np.isfinite(res.values)) and res.kkt_ok
            assert np.all(np.abs(res.u) <= params.u_max_nm * (1 + 1e-12))
            assert np.all(np.abs(s.gamma_dot * res.u) <= params.p_max_w * (1 + 1e-12))
    assert RIG.n == 1
