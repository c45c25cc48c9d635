"""Closed loop on the rig (N = 1, ω = 0): the paper's Fig. 6 and Fig. 7 behaviour.

A tiny integrator: every 2 ms the law runs on the exact state and its torque u is held for the
tick (with ω = 0, eq. 3 is u = J_Tg·γ̈, so γ̈ = u/J_Tg, the γ̈ of eq. 9 within the limits).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.control import CmgArray, make_law, make_reference, paper_ramp_exp

from ._support import RIG

DT = 0.002
P = RIG.params


def run(law_name: str, gamma0: float, duration_s: float) -> dict[str, np.ndarray]:
    law = make_law(law_name, P, RIG.geometry)
    model = CmgArray(P, RIG.geometry)
    ref = make_reference(paper_ramp_exp())
    state = law.new_state()
    M_ref = np.zeros(3)
    g, gd = gamma0, 0.0
    rows = []
    for k in range(round(duration_s / DT)):
        t = k * DT
        state.t = t
        state.gamma[0] = g
        state.gamma_dot[0] = gd
        res = law.step(state, ref.evaluate(t, M_ref))
        acc = res.u[0] / P.J_Tg
        M = model.net_moment(
            state.gamma, state.gamma_dot, np.array([acc]), state.Omega, state.omega
        )
        rows.append((t, g, gd, res.gamma_dot_ref[0], res.u[0], res.p[0], M[0], M_ref[0]))
        assert abs(res.u[0]) <= P.u_max_nm * (1 + 1e-12)
        assert abs(gd * res.u[0]) <= P.p_max_w * (1 + 1e-12)
        assert abs((gd + acc * DT) * res.u[0]) <= P.p_max_w * (1 + 1e-9)  # end-of-tick power
        g += gd * DT + 0.5 * acc * DT * DT
        gd += acc * DT
    a = np.array(rows)
    keys = ("t", "gamma", "gamma_dot", "gamma_dot_ref", "u", "p", "M", "M_ref")
    return {k: a[:, i] for i, k in enumerate(keys)}


@pytest.fixture(scope="module")
def from_pi() -> dict[str, dict[str, np.ndarray]]:
    return {name: run(name, math.pi, 3.0) for name in ("sw", "dsr")}


@pytest.fixture(scope="module")
def from_half_pi() -> dict[str, dict[str, np.ndarray]]:
    return {name: run(name, math.pi / 2, 3.0) for name in ("sw", "dsr")}


def test_sw_stays_locked_at_the_anti_saturation_singularity(from_pi) -> None:
    """Fig. 6, SW. In exact arithmetic SW stays at γ = π for ever; in floating point sin(π) ≈ 1e-16
    seeds the unstable equilibrium, which grows at about √(k·w_M·J_Ws·Ω·‖τ‖/(w_u·(J_Tg·k)²)) ≈ 37/s
    and lets go after ~1.4 s. For the first second it is locked."""
    r = from_pi["sw"]
    first = r["t"] <= 1.0
    assert np.max(np.abs(r["gamma"][first] - math.pi)) < 1e-6
    assert np.max(np.abs(r["gamma_dot_ref"][first])) < 1e-6
    assert np.max(np.abs(r["M"][first])) < 1e-4
    assert r["M_ref"][first][-1] == pytest.approx(10.0)


def test_dsr_escapes_and_tracks(from_pi) -> None:
    """Fig. 6, DSR: α = +1 drives γ from π towards 3π/2; the commanded moment is produced."""
    r = from_pi["dsr"]
    t = r["t"]
    assert r["gamma"][t <= 0.2][-1] > math.pi + 0.2  # escaped in positive γ (α = +1)
    hold = (t >= 0.4) & (t <= 1.4)
    np.testing.assert_allclose(r["M"][hold], 10.0, rtol=0.05)
    assert np.max(r["gamma"]) < 2 * math.pi  # does not pass the saturation singularity (2π ≡ 0)


def test_dsr_comes_to_rest_at_saturation_without_passing_it(from_half_pi) -> None:
    """Fig. 7, DSR: the gimbal runs from π/2 towards 0 and is damped to rest before it."""
    r = from_half_pi["dsr"]
    t = r["t"]
    assert np.min(r["gamma"]) > 0.0
    assert r["gamma"][-1] < 0.15
    assert np.max(np.abs(r["gamma_dot"][t >= 2.5])) < 0.05
    np.testing.assert_allclose(r["M"][(t >= 0.1) & (t <= 0.6)], 10.0, rtol=0.02)
    gd_late = r["gamma_dot"][t >= 1.0]
    assert np.all(gd_late <= 1e-9)  # no swing back: the rate never changes sign


def test_sw_overshoots_the_saturation_singularity(from_half_pi) -> None:
    """Fig. 7, SW: the gimbal passes γ = 0 and swings about it."""
    r = from_half_pi["sw"]
    late = r["t"] >= 1.0
    assert np.min(r["gamma"]) < -0.1
    sign_changes = np.count_nonzero(np.diff(np.sign(r["gamma_dot"][late])) != 0)
    assert sign_changes >= 4
    assert np.max(np.abs(r["M"][late] - r["M_ref"][late])) > 5.0  # the output moment fluctuates
