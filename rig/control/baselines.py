"""The baseline allocation laws from the literature: Bedrossian's SR and Ford & Hall's SDA.

Both add damping to the SW cost of eq. (11)-(18) as hooks of
:class:`~rig.control.allocation.AllocationLaw`; the paper cites them (refs. [14], [17]) as the
regularised least-squares methods DSR improves on. Build them with
:func:`rig.control.laws.make_law` (``"sr"``, ``"sda"``).
"""

from __future__ import annotations

from math import exp

from rig.control.allocation import AllocationLaw, System1, System2, Terms1, Terms2
from rig.control.geometry import CmgGeometry
from rig.control.params import ControlParams
from rig.control.reference_impl import SDA_TIE_ATOL as _SDA_TIE_ATOL
from rig.control.reference_impl import SDA_TIE_RTOL as _SDA_TIE_RTOL

__all__ = ["SdaLaw", "SrLaw"]


class SrLaw(AllocationLaw):
    """Baseline: Bedrossian's singularity-robust inverse, as damping λ·I on the SW cost.

    λ = w_M·λ₀·mean_i(ν_i⁻²)·exp(−μ·δ_SR²), ν_i the normalisation of eq. (4)-(6)
    (``sr_lambda0``, ``sr_mu``).
    """

    name = "sr"

    def __init__(self, params: ControlParams, geometry: CmgGeometry) -> None:
        super().__init__(params, geometry)
        self._damp = (params.w_M * params.sr_lambda0, params.sr_mu)

    def _system1(self, H11: float, G1: float, m: Terms1) -> System1:
        """Return H + λ and g."""
        lam0, mu = self._damp
        _, _, _, inv1, dSR, _ = m
        lam = lam0 / (inv1 * inv1) * exp(-mu * (dSR * dSR))
        return H11 + lam, G1, lam

    def _system2(
        self, H11: float, H12: float, H22: float, G1: float, G2: float, m: Terms2
    ) -> System2:
        """Return H + λ·I and g."""
        lam0, mu = self._damp
        _, _, _, _, inv1, inv2, dSR, _, _, _, _, _, _ = m
        lam = lam0 * 0.5 * (1.0 / (inv1 * inv1) + 1.0 / (inv2 * inv2)) * exp(-mu * dSR * dSR)
        return H11 + lam, H12, H22 + lam, G1, G2, lam


class SdaLaw(AllocationLaw):
    """Baseline: Ford & Hall's singular direction avoidance, as damping λ·v·vᵀ on the SW cost.

    λ = w_M·λ₀·mean_i(ν_i⁻²)·exp(−μ·δ_SDA) (``sda_lambda0``, ``sda_mu``); v·vᵀ projects on the
    Gram's eigenvector of δ_SDA, on both when the eigenvalues tie
    (:func:`rig.control.reference_impl.sda_damping_directions`, same rule).
    """

    name = "sda"

    def __init__(self, params: ControlParams, geometry: CmgGeometry) -> None:
        super().__init__(params, geometry)
        self._damp = (params.w_M * params.sda_lambda0, params.sda_mu)

    def _system1(self, H11: float, G1: float, m: Terms1) -> System1:
        """Return H + λ and g (for N = 1, v·vᵀ = 1)."""
        lam0, mu = self._damp
        _, _, _, inv1, _, dSDA = m
        lam = lam0 / (inv1 * inv1) * exp(-mu * dSDA)
        return H11 + lam, G1, lam

    def _system2(
        self, H11: float, H12: float, H22: float, G1: float, G2: float, m: Terms2
    ) -> System2:
        """Return H + λ·v·vᵀ and g."""
        lam0, mu = self._damp
        _, _, _, _, inv1, inv2, _, dSDA, G11, G12, G22, det, lmax = m
        lam = lam0 * 0.5 * (1.0 / (inv1 * inv1) + 1.0 / (inv2 * inv2)) * exp(-mu * dSDA)
        lmin = det / lmax if lmax > 0.0 else 0.0
        if lmax - lmin <= _SDA_TIE_RTOL * lmax + _SDA_TIE_ATOL:
            v11, v12, v22 = 1.0, 0.0, 1.0
        else:
            # The eigenvector of δ_SDA from the larger row of Gram − δ_SDA·I.
            va, vb = G12, dSDA - G11
            vc, vd = dSDA - G22, G12
            if va * va + vb * vb < vc * vc + vd * vd:
                va, vb = vc, vd
            nv = va * va + vb * vb
            v11 = va * va / nv
            v12 = va * vb / nv
            v22 = vb * vb / nv
        return H11 + lam * v11, H12 + lam * v12, H22 + lam * v22, G1, G2, lam
