"""Singularity measures, eq. (4)-(8), in plain numpy (any N).

All measures use the *normalised, tracked* gyroscopic Jacobian

    Â := Qᵀ·A·D⁻¹,    D = diag(√N·J_Ws·max(|Ω_i|, Omega_norm_min_rad_s)),

with Q (3 × m) an orthonormal basis of the tracked subspace (the axial plane for the backpack, the
commanded axis for the rig). With this normalisation (PAPER-NOTES 2) δ_O spans [0, 1]; with ω = 0
each column of Â has norm ≤ 1/√N. The allocation laws compute the same quantities with scalar
arithmetic; the tests check that both agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rig.control.geometry import CmgGeometry
from rig.control.params import ControlParams

__all__ = [
    "P_TIE_RTOL",
    "SingularityMeasures",
    "normalised_tracked_jacobian",
    "singularity_measures",
]

FloatArray = npt.NDArray[np.float64]

#: p of eq. (7)-(8) counts h_iᵀ·P·τ as non-negative down to −P_TIE_RTOL·‖h_i‖·‖P·τ‖, so an h_i
#: normal to τ (its ĝ_t along τ) gives the same p whatever the rounding of an exact zero.
P_TIE_RTOL = 1e-12


@dataclass(frozen=True, slots=True)
class SingularityMeasures:
    """The measures of eq. (4)-(8) at one instant.

    Attributes:
        delta_SR: √det(ÂÂᵀ) generalised to the product of the min(m, N) singular values of Â,
            eq. (4).
        delta_SDA: σ_min²(Â), eq. (5) (σ_min over the min(m, N) singular values).
        delta_O: Orthogonality index, eq. (6), clipped to [0, 1].
        p_bin: 1 if every h_iᵀ·P·τ_ref ≥ 0 (within :data:`P_TIE_RTOL`), else 0 (Sec. III.B).
        delta_sat: Eq. (7).
        delta_uns: Eq. (8).
        gated: The small-command gate was closed (then δ_O = 0 and p = 1).
    """

    delta_SR: float
    delta_SDA: float
    delta_O: float
    p_bin: int
    delta_sat: float
    delta_uns: float
    gated: bool


def normalised_tracked_jacobian(
    A: FloatArray, Omega: FloatArray, geometry: CmgGeometry, params: ControlParams
) -> FloatArray:
    """Return Â = Qᵀ·A·D⁻¹, the tracked Jacobian normalised by √N·J_Ws·|Ω_i| (PAPER-NOTES 2).

    Args:
        A: Gyroscopic Jacobian of eq. (2), (3, N).
        Omega: Rotor speeds, rad/s, (N,).
        geometry: Provides the tracked basis Q (3, m).
        params: Provides J_Ws and Omega_norm_min_rad_s.

    Returns:
        Â, (m, N), dimensionless.
    """
    n = A.shape[1]
    scale = math.sqrt(n) * params.J_Ws * np.maximum(np.abs(Omega), params.Omega_norm_min_rad_s)
    A_hat: FloatArray = geometry.tracked_basis().T @ (A / scale)
    return A_hat


def singularity_measures(
    A: FloatArray,
    h: FloatArray,
    tau_ref: FloatArray,
    Omega: FloatArray,
    geometry: CmgGeometry,
    params: ControlParams,
) -> SingularityMeasures:
    """Return δ_SR, δ_SDA, δ_O, p, δ_sat, δ_uns of eq. (4)-(8).

    Args:
        A: Gyroscopic Jacobian of eq. (2), (3, N).
        h: Rotor momenta h_i as columns, N·m·s, (3, N).
        tau_ref: Compensated reference τ_ref = M_ref − d, N·m, (3,).
        Omega: Rotor speeds, rad/s, (N,).
        geometry: Provides the tracked subspace.
        params: Provides k_O, small_command_nm and the normalisation floor.

    Returns:
        The measures.
    """
    A_hat = normalised_tracked_jacobian(A, Omega, geometry, params)
    s = np.linalg.svd(A_hat, compute_uv=False)
    delta_SR = float(np.prod(s))
    delta_SDA = float(s[-1] ** 2)
    Q = geometry.tracked_basis()
    tau_q = Q.T @ tau_ref
    tau2 = float(tau_q @ tau_q)
    gated = tau2 < params.small_command_nm**2
    if gated:
        delta_O = 0.0
        p_bin = 1
    else:
        r = A_hat.T @ tau_q
        delta_O = min(1.0, max(0.0, float(r @ r) / (tau2 + params.k_O)))
        tol = P_TIE_RTOL * params.J_Ws * np.abs(Omega) * math.sqrt(tau2)  # ‖h_i‖ = J_Ws·|Ω_i|
        p_bin = int(bool(np.all((Q.T @ h).T @ tau_q >= -tol)))
    delta_sat = 1.0 + p_bin * (delta_O - 1.0)
    delta_uns = 1.0 + (1 - p_bin) * (delta_O - 1.0)
    return SingularityMeasures(
        delta_SR=delta_SR,
        delta_SDA=delta_SDA,
        delta_O=delta_O,
        p_bin=p_bin,
        delta_sat=delta_sat,
        delta_uns=delta_uns,
        gated=gated,
    )
