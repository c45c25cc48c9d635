"""Singularity measures, eq. (4)-(8): analytic configurations, normalisation, the gate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.control import CmgArray, make_law, singularity_measures

from ._support import BACKPACK, CASES, RIG, Case, make_state

PI = math.pi


def measures(case: Case, gamma, tau, Omega=None, omega=(0.0, 0.0, 0.0), params=None):
    p = params or case.params
    st_ = make_state(case, gamma, Omega=Omega, omega=omega)
    model = CmgArray(p, case.geometry)
    A, _, d = model.jacobians(st_.gamma, st_.Omega, st_.omega)
    h = model.rotor_momenta(st_.gamma, st_.Omega)
    return singularity_measures(A, h, np.asarray(tau, float), st_.Omega, case.geometry, p)


def law_measures(case: Case, gamma, M_ref, law="dsr"):
    """The same measures as the fast law computes them (ω = 0, so τ_ref = M_ref)."""
    res = make_law(law, case.params, case.geometry).step(
        make_state(case, gamma), np.asarray(M_ref, float)
    )
    return res


# Reference-aligned singularities: every h_i (anti-)parallel to τ_ref.
RA = [
    (RIG, (0.0,), (5.0, 0, 0), 1),  # saturation
    (RIG, (PI,), (5.0, 0, 0), 0),  # anti-saturation
    (RIG, (PI,), (-5.0, 0, 0), 1),  # saturation of a negative command
    (BACKPACK, (0.0, 0.0), (0, 50.0, 0), 1),  # Fig. 2a
    (BACKPACK, (PI, PI), (0, 50.0, 0), 0),  # Fig. 2b
    (BACKPACK, (0.0, PI), (0, 50.0, 0), 0),  # Fig. 2c/d (internal)
    (BACKPACK, (PI, 0.0), (0, -50.0, 0), 0),
]


@pytest.mark.parametrize(
    ("case", "gamma", "tau", "p"), RA, ids=[f"{c.label}-{g}" for c, g, *_ in RA]
)
def test_delta_O_is_zero_at_reference_aligned_singularities(case, gamma, tau, p) -> None:
    for m in (measures(case, gamma, tau), law_measures(case, gamma, tau)):
        assert m.delta_O == pytest.approx(0.0, abs=1e-12)
        assert m.delta_SR == pytest.approx(0.0, abs=1e-12)
        assert m.p_bin == p
        if p:
            assert (m.delta_sat, m.delta_uns) == pytest.approx((0.0, 1.0), abs=1e-12)
        else:
            assert (m.delta_sat, m.delta_uns) == pytest.approx((1.0, 0.0), abs=1e-12)


FAR = [
    (RIG, (PI / 2,), (5.0, 0, 0)),
    (RIG, (-PI / 2,), (5.0, 0, 0)),
    (RIG, (3 * PI / 2,), (-5.0, 0, 0)),
    (BACKPACK, (PI / 2, PI / 2), (0, 50.0, 0)),
    (BACKPACK, (PI / 2, -PI / 2), (0, 50.0, 0)),
    (BACKPACK, (0.0, 0.0), (50.0, 0, 0)),  # the command along u: both h normal to it
]


@pytest.mark.parametrize(
    ("case", "gamma", "tau"), FAR, ids=[f"{c.label}-{g}-{t}" for c, g, t in FAR]
)
def test_delta_O_is_one_when_every_moment_axis_is_along_the_command(case, gamma, tau) -> None:
    for m in (measures(case, gamma, tau), law_measures(case, gamma, tau)):
        assert m.delta_O == pytest.approx(1.0, abs=1e-9)


def test_unaligned_singularity_has_zero_delta_SR_but_positive_delta_O() -> None:
    """N = 2, spin axes anti-parallel and normal to the command (Fig. 3 at t = 0.18 s)."""
    gamma, tau = (-PI / 2, PI / 2), (0, 50.0, 0)
    model = CmgArray(BACKPACK.params, BACKPACK.geometry)
    h = model.rotor_momenta(np.array(gamma), np.full(2, 1650.0))
    np.testing.assert_allclose(h[:, 0], -h[:, 1], atol=1e-12)  # anti-parallel
    np.testing.assert_allclose(h.T @ np.array(tau), 0.0, atol=1e-10)  # normal to τ
    for m in (measures(BACKPACK, gamma, tau), law_measures(BACKPACK, gamma, tau)):
        assert m.delta_SR == pytest.approx(0.0, abs=1e-12)
        assert m.delta_SDA == pytest.approx(0.0, abs=1e-12)
        assert m.delta_O > 0.5


def test_rig_measures_are_sin_squared() -> None:
    """Rig, ω = 0: δ_O = sin²γ, δ_SR = |sin γ|, δ_SDA = sin²γ; p = 1 on the saturation half."""
    for gamma in np.linspace(-PI, PI, 37):
        m = measures(RIG, (gamma,), (3.0, 0, 0))
        s2 = math.sin(gamma) ** 2
        assert m.delta_O == pytest.approx(s2 * 9.0 / (9.0 + RIG.params.k_O), abs=1e-14)
        assert m.delta_SR == pytest.approx(abs(math.sin(gamma)), abs=1e-12)
        assert m.delta_SDA == pytest.approx(s2, abs=1e-12)
        if abs(math.cos(gamma)) > 1e-9:
            assert m.p_bin == int(math.cos(gamma) > 0)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.label)
def test_delta_sat_and_delta_uns_are_continuous_where_p_switches(case) -> None:
    """With the √N normalisation (PAPER-NOTES 2) δ_O = 1 where the rig's p switches (γ = π/2)."""
    if case.n == 1:
        lo = measures(case, (PI / 2 - 1e-7,), (3.0, 0, 0))
        hi = measures(case, (PI / 2 + 1e-7,), (3.0, 0, 0))
        assert (lo.p_bin, hi.p_bin) == (1, 0)
        # Equal up to the k_O regularisation, |τ|²/(|τ|² + k_O) = 1 − 1e-10 here.
        assert lo.delta_sat == pytest.approx(hi.delta_sat, abs=1e-9)
        assert lo.delta_uns == pytest.approx(hi.delta_uns, abs=1e-9)
    else:
        # N = 2: at the switch one h is normal to τ (its term is 1/2), so δ_O >= 1/2 there.
        for g2 in np.linspace(-PI, PI, 13):
            m = measures(case, (PI / 2 - 1e-9, g2), (0.0, 40.0, 0.0))
            assert m.delta_O >= 0.5 - 1e-9


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.label)
@given(
    gamma=st.lists(st.floats(-7, 7), min_size=2, max_size=2),
    tau=st.lists(st.floats(-200, 200), min_size=3, max_size=3),
    omega=st.lists(st.floats(-5, 5), min_size=3, max_size=3),
    Omega=st.floats(0.0, 2500.0),
)
@settings(max_examples=80, deadline=None)
def test_measures_are_in_range(case, gamma, tau, omega, Omega) -> None:
    m = measures(case, gamma[: case.n], tau, Omega=Omega, omega=omega)
    assert 0.0 <= m.delta_O <= 1.0
    assert 0.0 <= m.delta_sat <= 1.0 and 0.0 <= m.delta_uns <= 1.0
    assert m.delta_SR >= 0.0 and m.delta_SDA >= 0.0
    assert m.p_bin in (0, 1)
    assert min(m.delta_sat, m.delta_uns) == pytest.approx(m.delta_O, abs=1e-15) or (
        m.delta_sat,
        m.delta_uns,
    ) == (1.0, 1.0)


def test_small_command_gate_holds() -> None:
    """PAPER-NOTES 3: below small_command_nm the measures read as at zero command."""
    gate = RIG.params.small_command_nm
    m = measures(RIG, (PI,), (0.5 * gate, 0, 0))
    assert (
        m.gated and m.p_bin == 1 and m.delta_O == 0.0 and m.delta_sat == 0.0 and m.delta_uns == 1.0
    )
    m = measures(RIG, (PI,), (2.0 * gate, 0, 0))
    assert not m.gated and m.p_bin == 0 and m.delta_uns == pytest.approx(0.0, abs=1e-12)
    # Without the gate, the paper's raw definition: τ = 0 gives p = 1 and δ_O = 0 (k_O guards 0/0).
    raw = RIG.params.model_copy(update={"small_command_nm": 0.0})
    m = measures(RIG, (PI / 2,), (0.0, 0, 0), params=raw)
    assert not m.gated and m.p_bin == 1 and m.delta_O == 0.0
    m = measures(RIG, (PI / 2,), (1e-4, 0, 0), params=raw)
    assert m.delta_O == pytest.approx(1e-8 / (1e-8 + raw.k_O), rel=1e-12)


def test_tracked_projection_ignores_untracked_components() -> None:
    """Rig: a moment request along y (untracked) does not count; backpack: w does not count."""
    m = measures(RIG, (0.3,), (0.0, 50.0, 0.0))
    assert m.gated
    a = measures(BACKPACK, (0.4, 1.9), (3.0, 40.0, 0.0))
    b = measures(BACKPACK, (0.4, 1.9), (3.0, 40.0, 77.0))
    assert (a.delta_O, a.p_bin) == (b.delta_O, b.p_bin)


def test_stopped_rotor_reads_as_no_authority() -> None:
    m = measures(RIG, (PI / 2,), (3.0, 0, 0), Omega=0.0)
    assert np.isfinite(m.delta_O) and m.delta_O == 0.0
