"""Tests of the example law: the least-squares solution, its damping, its limits, its plugin entry.

Run them on the installed package: ``pip install ./examples/custom-law`` then
``pytest examples/custom-law/tests`` (CI does both).
"""

from __future__ import annotations

import importlib.metadata
import math

import numpy as np
import pytest
from cmg_rig_dls import DlsLaw, DlsParams
from pydantic import ValidationError

from rig.control import TABLE_I_EXP, rig_geometry
from rig.control.plugins import LawProtocol, build_law, resolve_law

P = TABLE_I_EXP


def _law(lambda_rel: float = 0.05) -> DlsLaw:
    return DlsLaw(P, rig_geometry(), DlsParams(lambda_rel=lambda_rel))


def test_it_is_a_law() -> None:
    """The class satisfies cmg-rig's law protocol (mypy checks the assignment too)."""
    law: LawProtocol = _law()
    assert isinstance(law, LawProtocol) and law.N == 1


@pytest.mark.parametrize("gamma", [0.3, 1.0, 2.0, -1.2])
def test_the_damped_least_squares_solution(gamma: float) -> None:
    """N = 1 on the rig: γ̇_ref = â·τ_x / ((â² + λ²)·J_Ws·Ω), â = −sin γ (A_x = −J_Ws·Ω·sin γ)."""
    law = _law(0.05)
    state = law.new_state()
    state.gamma[0] = gamma
    res = law.step(state, np.array([0.5, 0.0, 0.0]))
    a = -math.sin(gamma)
    expected = a * 0.5 / ((a * a + 0.05**2) * P.J_Ws * P.Omega_rad_s)
    assert res.gamma_dot_ref[0] == pytest.approx(expected, rel=1e-12)
    assert not res.clipped and res.damping == pytest.approx(0.05**2)
    assert res.delta_SR == pytest.approx(abs(a), rel=1e-12)


def test_at_the_singularity_the_rate_stays_finite() -> None:
    """At γ = π no moment along x can be made: the damped inverse asks for no rate at all."""
    law = _law()
    state = law.new_state()
    state.gamma[0] = math.pi
    res = law.step(state, np.array([10.0, 0.0, 0.0]))
    assert abs(res.gamma_dot_ref[0]) < 1e-12


def test_it_keeps_its_own_torque_and_power_limits() -> None:
    law = _law()
    state = law.new_state()
    state.gamma[0] = 1.0
    state.gamma_dot[0] = 20.0  # the power limit binds: |u| <= 150 W / 20 rad/s = 7.5 N m
    for M in (1000.0, -1000.0):
        res = law.step(state, np.array([M, 0.0, 0.0]))
        assert res.clipped
        assert abs(res.u[0]) <= P.u_max_nm
        assert abs(res.u[0] * state.gamma_dot[0]) <= P.p_max_w * (1 + 1e-12)
        assert abs(res.u[0]) == pytest.approx(P.p_max_w / 20.0)


def test_a_state_that_is_not_finite_is_refused() -> None:
    law = _law()
    state = law.new_state()
    state.gamma[0] = math.nan
    with pytest.raises(ValueError, match="non-finite"):
        law.step(state, np.zeros(3))


def test_its_parameters_are_checked() -> None:
    with pytest.raises(ValidationError):
        DlsParams(lambda_rel=-1.0)
    with pytest.raises(ValidationError):
        DlsParams.model_validate({"lambda": 0.1})  # unknown key


def test_installed_it_is_found_by_its_entry_point() -> None:
    eps = importlib.metadata.entry_points(group="cmg_rig.laws", name="dls")
    assert [ep.value for ep in eps] == ["cmg_rig_dls:DlsLaw"]
    spec = resolve_law("dls")
    assert spec.cls is DlsLaw and spec.Params is DlsParams and "cmg-rig-dls" in spec.origin
    law = build_law(spec, P, rig_geometry(), DlsParams(), probe=True)
    assert isinstance(law, DlsLaw)
