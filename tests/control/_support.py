"""Helpers for the control tests: cases, random states, and an independent cost evaluation."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rig.control import (
    TABLE_I_EXP,
    TABLE_I_SIM,
    AllocationResult,
    CmgArray,
    CmgGeometry,
    CmgState,
    ControlParams,
    backpack_geometry,
    rig_geometry,
)
from rig.control.reference_impl import wie_W_M

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Case:
    """A parameter set with its geometry and a typical moment scale."""

    label: str
    params: ControlParams
    geometry: CmgGeometry
    peak_nm: float

    @property
    def n(self) -> int:
        return self.geometry.N


RIG = Case("rig", TABLE_I_EXP, rig_geometry(), 10.0)
BACKPACK = Case("backpack", TABLE_I_SIM, backpack_geometry(), 100.0)
CASES = (RIG, BACKPACK)


def laws_for(case: Case) -> tuple[str, ...]:
    """Law names that apply to a case (sw-wie needs N >= 2)."""
    return ("sw", "dsr", "sr", "sda") if case.n == 1 else ("sw", "sw-wie", "dsr", "sr", "sda")


LAW_CASES = [(c, name) for c in CASES for name in laws_for(c)]
LAW_CASE_IDS = [f"{c.label}-{name}" for c, name in LAW_CASES]


def make_state(
    case: Case,
    gamma: npt.ArrayLike,
    gamma_dot: npt.ArrayLike = 0.0,
    Omega: npt.ArrayLike | None = None,
    omega: npt.ArrayLike = (0.0, 0.0, 0.0),
    omega_dot: npt.ArrayLike = (0.0, 0.0, 0.0),
    t: float = 0.0,
) -> CmgState:
    st = CmgState(case.n, case.params.Omega_rad_s)
    st.t = t
    st.gamma = np.broadcast_to(np.asarray(gamma, dtype=float), (case.n,))
    st.gamma_dot = np.broadcast_to(np.asarray(gamma_dot, dtype=float), (case.n,))
    if Omega is not None:
        st.Omega = np.broadcast_to(np.asarray(Omega, dtype=float), (case.n,))
    st.omega = omega
    st.omega_dot = omega_dot
    return st


def random_state(
    case: Case, rng: np.random.Generator, body_rate: bool = True
) -> tuple[CmgState, np.ndarray]:
    """A random state and M_ref that often hits the limits and the singularities' surroundings."""
    n = case.n
    st = CmgState(n)
    st.t = float(rng.uniform(0.0, 1.0))
    st.gamma = rng.uniform(-2 * math.pi, 2 * math.pi, n)
    st.gamma_dot = rng.uniform(-6.0, 6.0, n) * (rng.uniform() < 0.8)
    st.Omega = case.params.Omega_rad_s * rng.uniform(0.5, 1.1, n)
    if body_rate:
        st.omega = rng.normal(0.0, 1.0, 3)
        st.omega_dot = rng.normal(0.0, 5.0, 3)
    M = rng.normal(0.0, 1.0, 3)
    M *= rng.uniform(0.0, 2.0 * case.peak_nm) / np.linalg.norm(M)
    return st, M


@dataclass(frozen=True)
class AffineProblem:
    """Every quantity of eq. (10)-(17) as an affine map of x = γ̇_ref, built from the model only."""

    M0: FloatArray  # (3,)  predicted moment at x = 0, eq. (10)
    EM: FloatArray  # (3, N)
    u0: FloatArray  # (N,)  torque at x = 0, eq. (3) with eq. (9)
    Eu: FloatArray  # (N,)  ∂u_i/∂x_i
    W_M: FloatArray  # (3, 3)
    gamma_dot: FloatArray
    k: float
    params: ControlParams

    def moment(self, X: np.ndarray) -> np.ndarray:
        """X: (..., N) -> predicted moment (..., 3)."""
        return self.M0 + X @ self.EM.T

    def torque(self, X: np.ndarray) -> np.ndarray:
        return self.u0 + X * self.Eu

    def p_lin(self, X: np.ndarray) -> np.ndarray:
        """Eq. (16): the true future power x·u minus the linearisation error kJ·(x − γ̇)²."""
        power: FloatArray = X * self.torque(X) - self.Eu * (X - self.gamma_dot) ** 2
        return power

    def sw_cost(self, X: np.ndarray, M_ref: np.ndarray) -> np.ndarray:
        """Eq. (11) with the moment error weighted by W_M."""
        e = M_ref - self.moment(X)
        u = self.torque(X)
        pl = self.p_lin(X)
        p = self.params
        cost: FloatArray = (
            np.einsum("...i,ij,...j->...", e, self.W_M, e)
            + p.w_u * (u * u).sum(-1)
            + p.w_p * (pl * pl).sum(-1)
        )
        return cost

    def feasible(self, X: np.ndarray, lin: bool, slack: float = 1e-9) -> np.ndarray:
        """Torque, true power (now and at the end of the tick), and optionally linearised power."""
        p = self.params
        u = self.torque(X)
        gd_end = self.gamma_dot + self.k * p.power_horizon_s * (X - self.gamma_dot)
        ok = (np.abs(u) <= p.u_max_nm * (1 + slack)) & (
            np.abs(self.gamma_dot * u) <= p.p_max_w * (1 + slack)
        )
        ok &= np.abs(gd_end * u) <= p.p_max_w * (1 + slack)
        if lin:
            ok &= np.abs(self.p_lin(X)) <= p.p_max_w * (1 + slack)
        every: np.ndarray = ok.all(-1)
        return every


def affine_problem(
    case: Case, law: str, st: CmgState, params: ControlParams | None = None, delta_uns: float = 1.0
) -> AffineProblem:
    p = params or case.params
    model = CmgArray(p, case.geometry)
    n = case.n
    k = p.k_gamma_dot

    def moment(x: np.ndarray) -> np.ndarray:
        return model.net_moment(st.gamma, x, k * (x - st.gamma_dot), st.Omega, st.omega)

    def torque(x: np.ndarray) -> np.ndarray:
        return model.gimbal_torque(
            st.gamma, k * (x - st.gamma_dot), st.Omega, st.omega, st.omega_dot
        )

    z = np.zeros(n)
    M0, u0 = moment(z), torque(z)
    EM = np.column_stack([moment(np.eye(n)[i]) - M0 for i in range(n)])
    Eu = np.array([torque(np.eye(n)[i])[i] - u0[i] for i in range(n)])
    P = case.geometry.tracked_projection() if p.moment_cost == "tracked" else np.eye(3)
    W0 = wie_W_M(p, st.t, delta_uns)[0] if law == "sw-wie" else p.w_M * np.eye(3)
    return AffineProblem(M0, EM, u0, Eu, P @ W0 @ P, st.gamma_dot.copy(), k, p)


def sda_direction(case: Case, st: CmgState, params: ControlParams) -> np.ndarray:
    """The weakest right singular vector of the normalised tracked A (SDA's damping direction)."""
    from rig.control.measures import normalised_tracked_jacobian

    A = CmgArray(params, case.geometry).jacobians(st.gamma, st.Omega, st.omega)[0]
    A_hat = normalised_tracked_jacobian(A, st.Omega, case.geometry, params)
    _, V = np.linalg.eigh(A_hat.T @ A_hat)
    return V[:, case.n - min(case.n, case.geometry.tracked_rank)]


def law_cost(
    ap: AffineProblem,
    law: str,
    X: np.ndarray,
    M_ref: np.ndarray,
    res: AllocationResult,
    v: np.ndarray | None = None,
) -> np.ndarray:
    """The cost each law minimises, from the model (DSR/SR/SDA terms from the diagnostics)."""
    J = ap.sw_cost(X, M_ref)
    if law == "dsr":
        J = J + (X * X).sum(-1) / res.w_sat_inv + res.w_uns * ((X - res.gamma_dot_uns) ** 2).sum(-1)
    elif law == "sr":
        J = J + res.damping * (X * X).sum(-1)
    elif law == "sda":
        assert v is not None
        J = J + res.damping * (X @ v) ** 2
    return J
