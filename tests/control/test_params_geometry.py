"""Table I presets, parameter validation, geometry presets and validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from rig.control import (
    TABLE_I_EXP,
    TABLE_I_SIM,
    TABLE_I_SIM_HUMAN,
    CmgGeometry,
    backpack_geometry,
    k_uns_tau_from_delta_gamma,
    rig_geometry,
)
from rig.control.params import WIE_EPS0_PD_BOUND

# Table I, row by row: (field, sim, exp).
TABLE_I = [
    ("N", 2, 1),
    ("Omega_rad_s", 1650.0, 419.0),
    ("J_Ws", 3.60e-3, 2.00e-2),
    ("J_Ts", 3.60e-3, 4.00e-2),
    ("J_Tt", 1.80e-3, 2.24e-2),
    ("J_Tg", 1.8e-3, 3.97e-2),
    ("u_max_nm", 10.0, 10.0),
    ("p_max_w", 80.0, 150.0),
    ("k_gamma_dot", 500.0, 378.0),
    ("w_M", 100.0, 100.0),
    ("w_u", 10.0, 10.0),
    ("w_p", 1.0, 1.0),
    ("k_sat_1", 1.0, 1.0),
    ("k_sat_2", 2.0, 2.0),
    ("alpha", (-1.0, 1.0), (1.0,)),
    ("k_uns_tau", 5.0, 5.0),
    ("k_uns_delta", 1e4, 1e4),
    ("k_uns_gamma_dot", 0.0, 0.0),
]


@pytest.mark.parametrize(("field", "sim", "exp"), TABLE_I, ids=[r[0] for r in TABLE_I])
def test_presets_are_table_I(field, sim, exp) -> None:
    assert getattr(TABLE_I_SIM, field) == sim
    assert getattr(TABLE_I_EXP, field) == exp


def test_human_rows_of_table_I() -> None:
    h = TABLE_I_SIM_HUMAN
    assert (h.J_H_u, h.J_H_v, h.J_H_w, h.m_H, h.h_H) == (69.0, 69.0, 3.15, 70.0, 0.85)
    assert h.theta0_deg == (0.0, 5.0, 0.0) and h.omega0_rad_s == (0.0, 0.0, 0.0)


def test_wie_defaults_follow_section_VA() -> None:
    p = TABLE_I_SIM
    np.testing.assert_allclose(p.wie_omega_eps_rad_s, 2 * math.pi * 100)
    np.testing.assert_allclose(p.wie_phi_rad, [2 * math.pi / 3, 4 * math.pi / 3, 2 * math.pi])
    assert p.wie_k_delta == 1e4 and p.wie_eps0_max < WIE_EPS0_PD_BOUND


@pytest.mark.parametrize(
    ("update", "match"),
    [
        ({"alpha": (1.0, 1.0)}, "alpha has 2 entries"),
        ({"alpha": (0.5,)}, "must be -1, 0 or 1"),
        ({"w_u": 0.0}, "greater than 0"),
        ({"wie_eps0_max": 0.75}, "less than"),
        ({"k_gamma_dot": -1.0}, "greater than 0"),
        ({"moment_cost": "axial"}, "tracked"),
        ({"bogus": 1.0}, "Extra inputs"),
    ],
)
def test_invalid_params_are_refused(update, match) -> None:
    with pytest.raises(ValidationError, match=match):
        type(TABLE_I_EXP).model_validate({**TABLE_I_EXP.model_dump(), **update})


def test_wie_bound_is_where_eq20_loses_definiteness() -> None:
    """The matrix of eq. (20) is PD at every phase below the bound, and not just above it."""
    phases = np.linspace(0.0, 2 * math.pi, 2001)

    def min_eig(eps0: float) -> float:
        worst = math.inf
        for th in phases:
            e = [eps0 * math.sin(th + i * 2 * math.pi / 3) for i in (1, 2, 3)]
            S = np.array([[1, e[2], e[1]], [e[2], 1, e[0]], [e[1], e[0], 1]])
            worst = min(worst, float(np.linalg.eigvalsh(S)[0]))
        return worst

    assert min_eig(WIE_EPS0_PD_BOUND * 0.999) > 0.0
    assert min_eig(WIE_EPS0_PD_BOUND * 1.001) < 0.0
    assert min_eig(1.0) == pytest.approx(-0.366, abs=1e-3)  # PAPER-NOTES 5


def test_k_uns_tau_from_eq22() -> None:
    """PAPER-NOTES 7: k_uns,τ = 5 rad/(N·m·s) is Δγ ≈ 1° in eq. (22), for both columns."""
    for p in (TABLE_I_EXP, TABLE_I_SIM):
        dg = math.asin(1.0 / (p.N * p.J_Ws * p.Omega_rad_s * 5.0))
        assert 0.9 < math.degrees(dg) < 1.4
        assert k_uns_tau_from_delta_gamma(p.N, p.J_Ws, p.Omega_rad_s, dg) == pytest.approx(5.0)
    with pytest.raises(ValueError, match="delta_gamma"):
        k_uns_tau_from_delta_gamma(1, 0.02, 419.0, 0.0)


def test_rig_geometry() -> None:
    g = rig_geometry()
    assert g.N == 1 and g.tracked_rank == 1
    np.testing.assert_allclose(g.g_g()[:, 0], [0, 0, 1])
    np.testing.assert_allclose(g.g_s0()[:, 0], [1, 0, 0])
    np.testing.assert_allclose(g.g_t0()[:, 0], [0, 1, 0])
    np.testing.assert_allclose(g.tracked_projection(), np.diag([1.0, 0, 0]))


def test_backpack_geometry() -> None:
    g = backpack_geometry()
    assert g.N == 2 and g.tracked_rank == 2
    np.testing.assert_allclose(g.g_g(), [[0, 0], [0, 0], [1, 1]])
    np.testing.assert_allclose(g.g_s0(), [[0, 0], [1, 1], [0, 0]])
    np.testing.assert_allclose(g.tracked_projection(), np.diag([1.0, 1.0, 0.0]))


def test_geometry_normalises_and_orthonormalises() -> None:
    g = CmgGeometry(
        gimbal_axes=((0, 0, 2.0),), spin_axes_0=((3.0, 0, 0),), tracked_axes=((1, 1, 0), (1, 0, 0))
    )
    np.testing.assert_allclose(g.g_g()[:, 0], [0, 0, 1])
    Q = g.tracked_basis()
    np.testing.assert_allclose(Q.T @ Q, np.eye(2), atol=1e-15)
    np.testing.assert_allclose(g.tracked_projection(), np.diag([1.0, 1.0, 0.0]), atol=1e-15)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"spin_axes_0": ((1, 0, 0.1),)}, "not normal"),
        ({"spin_axes_0": ((1, 0, 0), (0, 1, 0))}, "one spin axis per gimbal"),
        ({"tracked_axes": ((1, 0, 0), (2, 0, 0))}, "not independent"),
        ({"tracked_axes": ()}, "1 to 3"),
        ({"gimbal_axes": ((0, 0, 0),)}, "no direction"),
    ],
)
def test_invalid_geometry_is_refused(kw, match) -> None:
    base = {"gimbal_axes": ((0, 0, 1),), "spin_axes_0": ((1, 0, 0),), "tracked_axes": ((1, 0, 0),)}
    with pytest.raises(ValidationError, match=match):
        CmgGeometry(**{**base, **kw})


def test_with_changes_validates() -> None:
    p = TABLE_I_EXP.with_changes({"k_uns_tau": 4.0, "small_command_nm": 0.0})
    assert (p.k_uns_tau, p.small_command_nm, p.J_Tg) == (4.0, 0.0, TABLE_I_EXP.J_Tg)
    with pytest.raises(ValidationError, match="Extra inputs"):
        TABLE_I_EXP.with_changes({"k_uns_tua": 4.0})
    with pytest.raises(ValidationError, match="alpha has 1 entries"):
        TABLE_I_EXP.with_changes({"N": 2})
