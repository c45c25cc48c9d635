"""The plain damped least-squares inverse, written against cmg-rig's law protocol.

γ̇_ref = D⁻¹·(ÂᵀÂ + λ²·I)⁻¹·Âᵀ·Qᵀ·(M_ref − d): Â = Qᵀ·A·D⁻¹ is the gyroscopic Jacobian A of
eq. (2) projected on the tracked subspace Q and normalised by D = √N·J_Ws·max(|Ω|, Ω_min), as
the paper's measures are (eq. 4-6); λ is the one parameter of its own (``lambda_rel``). There
is no moment weight, no torque or power term and no escape: near a singularity the damping
only keeps the rate finite (from γ = π the gimbal stays where it is, as SW's does).

The torque for torque mode is eq. (3) with the γ̈ of eq. (9), γ̈ = k_γ̇·(γ̇_ref − γ̇). The law
keeps its own torque within |u| ≤ u_max and |γ̇·u| ≤ p_max (u is affine in γ̇_ref, so that is
a clip of γ̇_ref); the framework would hold those limits anyway, whatever a law returns.

Everything here is public cmg-rig API: :class:`rig.control.CmgArray` (eq. 1-3),
:func:`rig.control.singularity_measures` (eq. 4-8), the records of :mod:`rig.control.records`.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from rig.control import (
    AllocationResult,
    CmgArray,
    CmgGeometry,
    CmgState,
    ControlParams,
    singularity_measures,
)
from rig.control.measures import normalised_tracked_jacobian

__all__ = ["DlsLaw", "DlsParams"]

FloatArray = npt.NDArray[np.float64]


class DlsParams(BaseModel):
    """The law's own parameters, from the experiment profile's ``[controller.params.dls]``.

    Attributes:
        lambda_rel: The damping λ, relative to the normalised Jacobian (whose largest singular
            value is 1 for a CMG whose whole momentum is useful): λ² is added to ÂᵀÂ.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    lambda_rel: float = Field(0.05, gt=0, le=10)


class DlsLaw:
    """Plain damped least-squares inverse (example plugin law), with its own torque/power clip.

    Args:
        params: cmg-rig's control parameters (Table I with the rig's physics and limits).
        geometry: The CMG geometry.
        law_params: Its own parameters (validated by the framework from the profile).
    """

    name = "dls"
    Params = DlsParams

    def __init__(self, params: ControlParams, geometry: CmgGeometry,
                 law_params: DlsParams) -> None:
        self.params = params
        self.geometry = geometry
        self.N = geometry.N
        self.law_params = law_params
        self.model = CmgArray(params, geometry)
        self._Q = geometry.tracked_basis()
        self._lam2 = law_params.lambda_rel**2
        self.result = self.new_result()

    def new_state(self) -> CmgState:
        """A state record for N CMGs, at rest, rotors at the nominal Ω."""
        return CmgState(self.N, self.params.Omega_rad_s)

    def new_result(self) -> AllocationResult:
        """A result record; the fields this law has no value for are NaN."""
        res = AllocationResult(self.N)
        res.values[:] = math.nan
        return res

    def step(self, state: CmgState, M_ref: FloatArray,
             out: AllocationResult | None = None) -> AllocationResult:
        """One step: γ̇_ref by damped least squares, then u by eq. (9) and (3), within limits.

        Raises:
            ValueError: The state or M_ref is not finite (the framework stops the run safely).
        """
        if out is None:
            out = self.result
        if not (math.isfinite(state.t) and np.all(np.isfinite(state.values))
                and np.all(np.isfinite(M_ref))):
            raise ValueError("non-finite state or M_ref")
        p, model = self.params, self.model
        g, gd, Om, w, wd = state.gamma, state.gamma_dot, state.Omega, state.omega, state.omega_dot
        A, _, d = model.jacobians(g, Om, w)
        tau = M_ref - d
        A_hat = normalised_tracked_jacobian(A, Om, self.geometry, p)
        scale = math.sqrt(self.N) * p.J_Ws * np.maximum(np.abs(Om), p.Omega_norm_min_rad_s)
        lhs = A_hat.T @ A_hat + self._lam2 * np.eye(self.N)
        x = np.linalg.solve(lhs, A_hat.T @ (self._Q.T @ tau)) / scale
        # u(x) = kJ·(x − γ̇) + u_0 (eq. 9 in eq. 3): the limits on u are an interval of x.
        kJ = p.J_Tg * p.k_gamma_dot
        u0 = model.gimbal_torque(g, np.zeros(self.N), Om, w, wd)
        with np.errstate(divide="ignore"):
            u_lim = np.minimum(p.u_max_nm, p.p_max_w / np.abs(gd))
        lo = gd + (-u_lim - u0) / kJ
        hi = gd + (u_lim - u0) / kJ
        x_free = x
        x = np.clip(x, lo, hi)
        gdd = p.k_gamma_dot * (x - gd)
        u = np.clip(kJ * (x - gd) + u0, -u_lim, u_lim)  # the clip only removes rounding
        ms = singularity_measures(A, model.rotor_momenta(g, Om), tau, Om, self.geometry, p)
        out.gamma_dot_ref[:] = x
        out.gamma_ddot[:] = gdd
        out.u[:] = u
        out.p[:] = gd * u
        out.M_pred[:] = model.net_moment(g, x, gdd, Om, w)
        out.tau_ref[:] = tau
        out.d[:] = d
        out.H[:] = model.momentum(g, Om)
        out.gamma_dot_free[:] = x_free
        out.lo[:] = lo
        out.hi[:] = hi
        out.active[:] = np.where(x > x_free, -1.0, np.where(x < x_free, 1.0, 0.0))
        for key, value in (("delta_SR", ms.delta_SR), ("delta_SDA", ms.delta_SDA),
                           ("delta_O", ms.delta_O), ("delta_sat", ms.delta_sat),
                           ("delta_uns", ms.delta_uns), ("p_bin", float(ms.p_bin)),
                           ("gated", float(ms.gated)), ("damping", self._lam2),
                           ("clipped", float(bool(np.any(x != x_free))))):
            out.set_scalar(key, value)
        return out
