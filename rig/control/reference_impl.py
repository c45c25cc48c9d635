"""Straightforward numpy formulation of the allocation laws, written as the paper writes them.

This is the yardstick for the fast step of :mod:`rig.control.allocation`: the stacked E, f, W of
eq. (12)-(17), ``np.linalg.inv`` of EᵀWE (eq. 18) or of Λ's matrix (eq. 27), and eq. (19) over all
3^N active sets with the KKT conditions checked. It is slow (hundreds of µs per step) but obvious,
and it handles any N, so the laws also use it for N ≥ 3. The tests assert that the fast laws and
this module agree on random states; ``benchmarks/bench_allocation.py`` times both.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rig.control.geometry import CmgGeometry
from rig.control.measures import (
    SingularityMeasures,
    normalised_tracked_jacobian,
    singularity_measures,
)
from rig.control.model import CmgArray
from rig.control.params import ControlParams
from rig.control.records import AllocationResult, CmgState

__all__ = [
    "REFERENCE_LAWS",
    "StackedProblem",
    "constrained_solution",
    "dsr_passivity_matrices",
    "gimbal_intervals",
    "sda_damping_directions",
    "reference_step",
    "stacked_problem",
    "wie_W_M",
]

FloatArray = npt.NDArray[np.float64]

#: Law names understood by :func:`reference_step` (the same as :func:`rig.control.laws.make_law`).
REFERENCE_LAWS: tuple[str, ...] = ("sw", "sw-wie", "dsr", "sr", "sda")


@dataclass(frozen=True, slots=True)
class StackedProblem:
    """The least-squares problem of eq. (11)-(17) at one instant, with its ingredients.

    Attributes:
        E: Stacked matrix of eq. (12), (3 + 2N, N).
        f: Stacked vector of eq. (12), (3 + 2N,).
        W: diag(W_M, W_u, W_p), (3 + 2N, 3 + 2N).
        A: Eq. (2), (3, N). B: eq. (2), (3, N). d: eq. (2), (3,).
        E_M: Eq. (13), (3, N). f_M: eq. (13), (3,).
        E_u: Eq. (14), (N, N). f_u: eq. (14), (N,).
        E_p: Eq. (17), (N, N). f_p: eq. (17), (N,).
        h: Rotor momenta, (3, N).
        tau_ref: M_ref − d, (3,).
        measures: Eq. (4)-(8).
        eps0: ε₀ of eq. (20) if Wie's W_M was used, else 0.
    """

    E: FloatArray
    f: FloatArray
    W: FloatArray
    A: FloatArray
    B: FloatArray
    d: FloatArray
    E_M: FloatArray
    f_M: FloatArray
    E_u: FloatArray
    f_u: FloatArray
    E_p: FloatArray
    f_p: FloatArray
    h: FloatArray
    tau_ref: FloatArray
    measures: SingularityMeasures
    eps0: float


def _inv(M: FloatArray) -> FloatArray:
    """np.linalg.inv, typed as float64."""
    return np.linalg.inv(M).astype(np.float64, copy=False)


def wie_W_M(params: ControlParams, t: float, delta_uns: float) -> tuple[FloatArray, float]:
    """Return Wie's moment weight of eq. (20) and its ε₀.

    ε_i = ε₀·sin(ω_ε·t + φ_i), ε₀ = wie_eps0_max·exp(−wie_k_delta·δ_uns) (capped, PAPER-NOTES 5).

    Args:
        params: Provides w_M and the wie_* fields.
        t: Time, s.
        delta_uns: δ_uns of eq. (8).

    Returns:
        (W_M (3, 3), ε₀).
    """
    eps0 = params.wie_eps0_max * math.exp(-params.wie_k_delta * delta_uns)
    e1, e2, e3 = (
        eps0 * math.sin(params.wie_omega_eps_rad_s * t + phi) for phi in params.wie_phi_rad
    )
    S = np.array([[1.0, e3, e2], [e3, 1.0, e1], [e2, e1, 1.0]])
    W_M: FloatArray = params.w_M * _inv(S)
    return W_M, eps0


def stacked_problem(
    law: str, params: ControlParams, geometry: CmgGeometry, state: CmgState, M_ref: FloatArray
) -> StackedProblem:
    """Build E, f, W of eq. (12)-(17) for ``law`` (only "sw-wie" changes W_M, eq. 20).

    Args:
        law: One of :data:`REFERENCE_LAWS`.
        params: Parameters.
        geometry: Geometry.
        state: Measured state.
        M_ref: Reference moment on the CMG assembly, N·m, (3,).

    Returns:
        The stacked problem.
    """
    p = params
    n = geometry.N
    model = CmgArray(params, geometry)
    fr = model.frames(state.gamma)
    w_s, w_t, _ = model.frame_rates(fr, state.omega)
    A, B, d = model.jacobians(state.gamma, state.Omega, state.omega)
    h = model.rotor_momenta(state.gamma, state.Omega)
    k = p.k_gamma_dot
    E_M = A + B * k  # eq. (13)
    f_M = M_ref - d + B @ (k * state.gamma_dot)
    E_u = p.J_Tg * k * np.eye(n)  # eq. (14), with ĝ_g for the printed ġ_g (PAPER-NOTES 8)
    f_u = (
        p.J_Tg * (k * state.gamma_dot - fr.g_g.T @ state.omega_dot)
        + ((p.J_Ts - p.J_Tt) * w_s + p.J_Ws * state.Omega) * w_t
    )
    E_p = 2.0 * E_u @ np.diag(state.gamma_dot) - np.diag(f_u)  # eq. (17)
    f_p = E_u @ state.gamma_dot**2
    tau_ref = M_ref - d
    meas = singularity_measures(A, h, tau_ref, state.Omega, geometry, params)
    P_c = geometry.tracked_projection() if p.moment_cost == "tracked" else np.eye(3)
    eps0 = 0.0
    if law == "sw-wie":
        W_M0, eps0 = wie_W_M(params, state.t, meas.delta_uns)
    else:
        W_M0 = p.w_M * np.eye(3)
    W_M = P_c @ W_M0 @ P_c
    E = np.vstack([E_M, E_u, E_p])  # eq. (12)
    f = np.concatenate([f_M, f_u, f_p])
    W = np.zeros((3 + 2 * n, 3 + 2 * n))
    W[:3, :3] = W_M
    W[3 : 3 + n, 3 : 3 + n] = p.w_u * np.eye(n)
    W[3 + n :, 3 + n :] = p.w_p * np.eye(n)
    return StackedProblem(
        E=E, f=f, W=W, A=A, B=B, d=d, E_M=E_M, f_M=f_M, E_u=E_u, f_u=f_u, E_p=E_p, f_p=f_p,
        h=h, tau_ref=tau_ref, measures=meas, eps0=eps0,
    )  # fmt: skip


def _dsr_terms(
    params: ControlParams, sp: StackedProblem, state: CmgState, geometry: CmgGeometry
) -> tuple[float, float, FloatArray]:
    """Return (w_sat^#, w_uns, γ̇_uns) of eq. (21)-(24), w_sat^# floored."""
    p = params
    m = sp.measures
    w_sat_inv = max(m.delta_sat**p.k_sat_2 / p.k_sat_1, p.w_sat_inv_floor)
    w_uns = math.exp(
        -(
            p.k_uns_delta * m.delta_uns
            + p.k_uns_gamma_dot * float(state.gamma_dot @ state.gamma_dot)
        )
    )
    tau_q = geometry.tracked_basis().T @ sp.tau_ref
    gamma_dot_uns = np.asarray(p.alpha) * p.k_uns_tau * float(np.linalg.norm(tau_q))
    return w_sat_inv, w_uns, gamma_dot_uns


#: Relative gap below which two squared singular values of Â count as equal (SDA's directions).
SDA_TIE_RTOL = 1e-12
#: Absolute gap for the same (the normalised Gram is O(1); below this there is no authority at all).
SDA_TIE_ATOL = 1e-100


def sda_damping_directions(
    A: FloatArray, Omega: FloatArray, geometry: CmgGeometry, params: ControlParams
) -> FloatArray:
    """Return Σ v·vᵀ over SDA's damping directions: the right singular vector(s) of Â for σ_min.

    σ_min is the smallest of the min(m, N) singular values of Â (as in δ_SDA). When another
    singular value ties it (gap ≤ :data:`SDA_TIE_RTOL`·max + :data:`SDA_TIE_ATOL` in σ², e.g. a
    stopped rotor or Â ∝ an isometry), every tied direction is damped, so the choice is never
    arbitrary.

    Args:
        A: Gyroscopic Jacobian, (3, N).
        Omega: Rotor speeds, rad/s, (N,).
        geometry: Tracked subspace.
        params: Normalisation.

    Returns:
        (N, N) projection on the damped directions.
    """
    n = A.shape[1]
    A_hat = normalised_tracked_jacobian(A, Omega, geometry, params)
    w, V = np.linalg.eigh(A_hat.T @ A_hat)
    j = n - min(n, geometry.tracked_rank)
    tied = np.abs(w - w[j]) <= SDA_TIE_RTOL * float(np.max(np.abs(w))) + SDA_TIE_ATOL
    D: FloatArray = V[:, tied] @ V[:, tied].T
    return D


def dsr_passivity_matrices(
    params: ControlParams, geometry: CmgGeometry, state: CmgState, M_ref: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return E*, E and β* of eq. (26)-(27), as used in the passivity bound of eq. (32).

    Args:
        params: Parameters.
        geometry: Geometry.
        state: Measured state.
        M_ref: Reference moment, N·m, (3,).

    Returns:
        (E* (N, 3 + 2N), E (3 + 2N, N), β* (N, N)).
    """
    sp = stacked_problem("dsr", params, geometry, state, M_ref)
    n = geometry.N
    w_sat_inv, w_uns, _ = _dsr_terms(params, sp, state, geometry)
    W_uns = w_uns * np.eye(n)
    Lam = w_sat_inv * _inv(w_sat_inv * (sp.E.T @ sp.W @ sp.E + W_uns) + np.eye(n))
    return Lam @ sp.E.T @ sp.W, sp.E, Lam @ W_uns


def gimbal_intervals(
    params: ControlParams, sp: StackedProblem, gamma_dot: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, bool]:
    """Return the feasible interval [lo_i, hi_i] of γ̇_ref,i for every gimbal (PAPER-NOTES 9-10).

    Every bound is per gimbal and, written in the torque u_i = E_u,ii·γ̇_ref,i − f_u,i (eq. 14),
    an interval that contains u_i = 0, so their intersection is one interval per gimbal:

    - torque: |u_i| ≤ u_max;
    - true power at the measured rate: |γ̇_i·u_i| ≤ p_max, i.e. |u_i| ≤ p_max/|γ̇_i|;
    - true power at the end of a tick of length h = power_horizon_s (if h > 0), where eq. (9)
      predicts the rate γ̇_i + k_γ̇·h·(γ̇_ref,i − γ̇_i) = b_i + c·u_i with c = h/J_Tg and
      b_i = γ̇_i + c·(f_u,i − E_u,ii·γ̇_i): c·u² + b·u ≤ p_max is the interval between its roots,
      and c·u² + b·u ≥ −p_max excludes at most an open interval not containing 0, of which the
      side containing 0 is kept;
    - linearised power, eq. (16)-(17): |E_p,ii·γ̇_ref,i − f_p,i| ≤ p_max, intersected if that
      leaves a non-empty interval, else dropped for that gimbal (the true power still holds).

    Args:
        params: Limits, ``power_limit`` and ``power_horizon_s``.
        sp: The stacked problem (E_u, f_u, E_p, f_p).
        gamma_dot: Measured gimbal rates, rad/s, (N,).

    Returns:
        (lo (N,), hi (N,), u_lo (N,), u_hi (N,), whether the linearised bound was dropped for some
        gimbal); [u_lo, u_hi] is the torque interval of the true bounds (torque and true power).
    """
    p = params
    n = gamma_dot.shape[0]
    e_u = np.diag(sp.E_u)
    u_lo = np.full(n, -p.u_max_nm)
    u_hi = np.full(n, p.u_max_nm)
    if p.power_limit in ("both", "true"):
        for i in range(n):
            if gamma_dot[i] != 0.0:
                U = min(p.u_max_nm, p.p_max_w / abs(gamma_dot[i]))
                u_lo[i], u_hi[i] = -U, U
            if p.power_horizon_s > 0.0:
                c = p.power_horizon_s / p.J_Tg
                b = gamma_dot[i] + c * (sp.f_u[i] - e_u[i] * gamma_dot[i])
                r = np.roots([c, b, -p.p_max_w])  # end-of-tick power = +p_max
                u_lo[i] = max(u_lo[i], float(np.min(r.real)))
                u_hi[i] = min(u_hi[i], float(np.max(r.real)))
                if b * b > 4.0 * c * p.p_max_w:  # end-of-tick power can reach -p_max
                    r = np.roots([c, b, p.p_max_w]).real
                    if b > 0.0:  # hole at negative u: keep u above it
                        u_lo[i] = max(u_lo[i], float(np.max(r)))
                    else:
                        u_hi[i] = min(u_hi[i], float(np.min(r)))
    lo = (sp.f_u + u_lo) / e_u
    hi = (sp.f_u + u_hi) / e_u
    dropped = False
    if p.power_limit in ("both", "linearised"):
        Ep = np.diag(sp.E_p)
        for i in range(n):
            if Ep[i] != 0.0:
                a = (sp.f_p[i] - p.p_max_w) / Ep[i]
                b = (sp.f_p[i] + p.p_max_w) / Ep[i]
                l2, h2 = min(a, b), max(a, b)
            elif abs(sp.f_p[i]) <= p.p_max_w:
                l2, h2 = -math.inf, math.inf
            else:
                l2, h2 = math.inf, -math.inf
            L, H = max(lo[i], l2), min(hi[i], h2)
            if L <= H:
                lo[i], hi[i] = L, H
            else:
                dropped = True
    return lo, hi, u_lo, u_hi, dropped


def constrained_solution(
    x_free: FloatArray, H_inv: FloatArray, lo: FloatArray, hi: FloatArray, kkt_tol: float
) -> tuple[FloatArray, FloatArray, bool]:
    """Solve the box-constrained problem by eq. (19) over all 3^N active sets, checking KKT.

    For every combination of {lower, free, upper} per gimbal, G selects the active gimbals and h
    their bounds; eq. (19) gives x̄ = x − H⁻¹Gᵀ[G H⁻¹ Gᵀ]⁻¹(G x − h) with multipliers
    μ = [G H⁻¹ Gᵀ]⁻¹(G x − h). KKT: x̄ within the bounds, μ ≥ 0 at upper bounds, μ ≤ 0 at lower.

    Args:
        x_free: Unconstrained optimum (eq. 18 or 26), (N,).
        H_inv: (EᵀWE)⁻¹ or Λ (eq. 27), (N, N).
        lo: Lower bounds, (N,).
        hi: Upper bounds, (N,).
        kkt_tol: Relative tolerance.

    Returns:
        (x̄ (N,), active (N,) in {−1, 0, 1}, whether a KKT point was found; if not, the least-cost
        feasible candidate is returned).
    """
    n = x_free.shape[0]
    best: tuple[FloatArray, FloatArray] | None = None
    best_cost = math.inf
    fallback: tuple[FloatArray, FloatArray] | None = None
    fallback_cost = math.inf
    for combo in itertools.product((-1, 0, 1), repeat=n):
        rows = [i for i in range(n) if combo[i] != 0]
        if rows:
            G = np.eye(n)[rows]
            h = np.array([lo[i] if combo[i] < 0 else hi[i] for i in rows])
            if not np.all(np.isfinite(h)):
                continue
            S_inv = _inv(G @ H_inv @ G.T)
            mu = S_inv @ (G @ x_free - h)
            x = x_free - H_inv @ G.T @ mu  # eq. (19)
            x[rows] = h  # exact on the active bounds
        else:
            mu = np.zeros(0)
            x = x_free.copy()
        tol_x = kkt_tol * (1.0 + np.abs(x))
        if np.any(x < lo - tol_x) or np.any(x > hi + tol_x):
            continue
        cost = float((x - x_free) @ np.linalg.solve(H_inv, x - x_free))
        active = np.array(combo, dtype=float)
        tol_mu = kkt_tol * (float(np.max(np.abs(mu))) if mu.size else 0.0)
        signs = np.array([combo[i] for i in rows], dtype=float)
        if np.all(signs * mu >= -tol_mu):
            if cost < best_cost:
                best, best_cost = (x, active), cost
        elif cost < fallback_cost:
            fallback, fallback_cost = (x, active), cost
    if best is not None:
        return best[0], best[1], True
    if fallback is not None:
        return fallback[0], fallback[1], False
    # No candidate is feasible (cannot happen with non-empty intervals): clip.
    return np.clip(x_free, lo, hi), np.zeros(n), False


def reference_step(
    law: str,
    params: ControlParams,
    geometry: CmgGeometry,
    state: CmgState,
    M_ref: FloatArray,
    out: AllocationResult,
) -> AllocationResult:
    """One allocation step of ``law``, computed the straightforward way; fills ``out``.

    SW (eq. 18), SW with Wie's W_M (eq. 20), DSR (eq. 26-27), SR and SDA (damping added to EᵀWE),
    then the limits by eq. (19) over 3^N active sets, then γ̈ (eq. 9) and u (eq. 3).

    Args:
        law: One of :data:`REFERENCE_LAWS`.
        params: Parameters.
        geometry: Geometry.
        state: Measured state.
        M_ref: Reference moment on the CMG assembly, N·m, (3,).
        out: Result record for N CMGs, overwritten.

    Returns:
        ``out``.

    Raises:
        ValueError: If ``law`` is unknown.
    """
    if law not in REFERENCE_LAWS:
        raise ValueError(f"unknown law {law!r}; valid: {', '.join(REFERENCE_LAWS)}")
    p = params
    n = geometry.N
    sp = stacked_problem(law, params, geometry, state, M_ref)
    m = sp.measures
    EtWE = sp.E.T @ sp.W @ sp.E
    EtWf = sp.E.T @ sp.W @ sp.f
    w_sat_inv, w_uns, gamma_dot_uns = _dsr_terms(params, sp, state, geometry)
    scale = p.w_M * float(
        np.mean(
            (math.sqrt(n) * p.J_Ws * np.maximum(np.abs(state.Omega), p.Omega_norm_min_rad_s)) ** 2
        )
    )
    damping = 0.0
    if law in ("sw", "sw-wie"):
        H_inv = _inv(EtWE)  # eq. (18)
        x_free = H_inv @ EtWf
    elif law == "dsr":
        W_uns = w_uns * np.eye(n)
        H_inv = w_sat_inv * _inv(w_sat_inv * (EtWE + W_uns) + np.eye(n))  # Λ, eq. (27)
        x_free = H_inv @ EtWf + H_inv @ W_uns @ gamma_dot_uns  # eq. (26)
    elif law == "sr":
        damping = scale * p.sr_lambda0 * math.exp(-p.sr_mu * m.delta_SR**2)
        H_inv = _inv(EtWE + damping * np.eye(n))
        x_free = H_inv @ EtWf
    else:  # "sda"
        damping = scale * p.sda_lambda0 * math.exp(-p.sda_mu * m.delta_SDA)
        H_inv = _inv(EtWE + damping * sda_damping_directions(sp.A, state.Omega, geometry, params))
        x_free = H_inv @ EtWf

    if p.enforce_limits:
        with np.errstate(over="ignore"):  # a subnormal γ̇ or E_p gives an infinite bound: right
            lo, hi, u_lo, u_hi, dropped = gimbal_intervals(params, sp, state.gamma_dot)
        x, active, kkt_ok = constrained_solution(x_free, H_inv, lo, hi, p.kkt_tol)
    else:
        lo, hi, dropped = np.full(n, -math.inf), np.full(n, math.inf), False
        u_lo, u_hi = lo, hi
        x, active, kkt_ok = x_free.copy(), np.zeros(n), True

    gamma_ddot = p.k_gamma_dot * (x - state.gamma_dot)  # eq. (9)
    # eq. (3) with eq. (9), written as eq. (14); the clip only removes rounding (x is feasible).
    u = np.clip(sp.E_u @ x - sp.f_u, u_lo, u_hi)
    out.gamma_dot_ref[:] = x
    out.gamma_ddot[:] = gamma_ddot
    out.u[:] = u
    out.p[:] = state.gamma_dot * u
    out.p_lin[:] = sp.E_p @ x - sp.f_p  # eq. (16)
    out.M_pred[:] = sp.A @ x + sp.B @ gamma_ddot + sp.d  # eq. (10)
    out.tau_ref[:] = sp.tau_ref
    out.d[:] = sp.d
    out.H[:] = sp.h.sum(axis=1)
    out.gamma_dot_uns[:] = gamma_dot_uns
    out.gamma_dot_free[:] = x_free
    out.lo[:] = lo
    out.hi[:] = hi
    out.active[:] = active
    for name, value in (
        ("delta_SR", m.delta_SR),
        ("delta_SDA", m.delta_SDA),
        ("delta_O", m.delta_O),
        ("delta_sat", m.delta_sat),
        ("delta_uns", m.delta_uns),
        ("p_bin", float(m.p_bin)),
        ("w_sat_inv", w_sat_inv),
        ("w_uns", w_uns),
        ("eps0", sp.eps0),
        ("damping", damping),
        ("gated", float(m.gated)),
        ("clipped", float(np.any(active != 0.0))),
        ("kkt_ok", float(kkt_ok)),
        ("lin_power_dropped", float(dropped)),
    ):
        out.set_scalar(name, value)
    return out
