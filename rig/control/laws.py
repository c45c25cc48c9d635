"""The paper's allocation laws SW, SW + Wie and DSR, and :func:`make_law`, which builds any law.

Each law is a subclass of :class:`~rig.control.allocation.AllocationLaw`, which owns the step; a
law only overrides the hooks that change the cost ½·xᵀH·x − gᵀ·x of eq. (11)-(17) (H = EᵀWE,
g = EᵀWf) and, for Wie, the moment weight. :func:`make_law` knows all five laws:

===========  ================================================================================
``sw``       eq. (18): H, g as they are (static weights).
``sw-wie``   eq. (20): W_M = w_M·S(ε)⁻¹ with ε_i = ε₀·sin(ω_ε·t + φ_i), ε₀ capped; N ≥ 2.
``dsr``      eq. (21)-(27): H + (w_sat + w_uns)·I and g + w_uns·γ̇_uns, solved in the scaled
             form w_sat^#·(H + w_uns·I) + I, which stays well conditioned as w_sat^# → 0.
``sr``       Bedrossian's singularity-robust inverse: H + λ·I, λ = λ₀·exp(−μ·δ_SR²)
             (:mod:`rig.control.baselines`).
``sda``      Ford & Hall's singular direction avoidance: H + λ·v·vᵀ along the weakest singular
             direction v of the normalised A, λ = λ₀·exp(−μ·δ_SDA) (:mod:`rig.control.baselines`).
===========  ================================================================================
"""

from __future__ import annotations

from collections.abc import Mapping
from math import exp, sin
from types import MappingProxyType

from rig.control.allocation import AllocationLaw, System1, System2, Terms1, Terms2
from rig.control.baselines import SdaLaw, SrLaw
from rig.control.geometry import CmgGeometry
from rig.control.params import ControlParams
from rig.errors import ConfigError

__all__ = [
    "BUILTIN_LAWS",
    "LAW_NAMES",
    "DsrLaw",
    "SwLaw",
    "SwWieLaw",
    "make_law",
]


class SwLaw(AllocationLaw):
    """Static-weight law, eq. (9)-(19): the weighted pseudo-inverse of eq. (18) with limits."""

    name = "sw"

    def _system1(self, H11: float, G1: float, m: Terms1) -> System1:
        """Return H and g as they are, eq. (18)."""
        return H11, G1, 0.0

    def _system2(
        self, H11: float, H12: float, H22: float, G1: float, G2: float, m: Terms2
    ) -> System2:
        """Return H and g as they are, eq. (18)."""
        return H11, H12, H22, G1, G2, 0.0


class SwWieLaw(SwLaw):
    """SW with Wie's perturbed moment weight, eq. (20); needs N ≥ 2 (Sec. V.B).

    W_M(t) = w_M·S(ε)⁻¹, S with unit diagonal and off-diagonal ε_i = ε₀·sin(ω_ε·t + φ_i),
    ε₀ = wie_eps0_max·exp(−wie_k_delta·δ_uns). The cap keeps S positive definite
    (PAPER-NOTES 5); with ``moment_cost='tracked'`` the weight is projected, P·W_M·P.

    Raises:
        ConfigError: If N < 2 (eq. 20 cannot perturb tracking in a single dimension).
    """

    name = "sw-wie"

    def __init__(self, params: ControlParams, geometry: CmgGeometry) -> None:
        if params.N < 2:
            raise ConfigError(
                "law 'sw-wie' needs N >= 2 (eq. 20 does not apply to one tracked axis); "
                f"N = {params.N}"
            )
        super().__init__(params, geometry)
        p = params
        self._wie = (p.w_M, p.wie_eps0_max, p.wie_k_delta, p.wie_omega_eps_rad_s, *p.wie_phi_rad)
        self._full = p.moment_cost == "full"
        self._Pc9 = tuple(float(v) for v in self._P_c.ravel())

    def _W_M(self, t: float, delta_uns: float) -> tuple[tuple[float, ...], float]:
        """Return P·w_M·S(ε)⁻¹·P (6 unique entries) and ε₀, eq. (20), by the adjugate of S."""
        w_M, eps_max, k_d, w_eps, ph1, ph2, ph3 = self._wie
        eps0 = eps_max * exp(-k_d * delta_uns)
        wt = w_eps * t
        e1 = eps0 * sin(wt + ph1)
        e2 = eps0 * sin(wt + ph2)
        e3 = eps0 * sin(wt + ph3)
        f = w_M / (1.0 + 2.0 * e1 * e2 * e3 - e1 * e1 - e2 * e2 - e3 * e3)
        S11 = (1.0 - e1 * e1) * f
        S22 = (1.0 - e2 * e2) * f
        S33 = (1.0 - e3 * e3) * f
        S12 = (e1 * e2 - e3) * f
        S13 = (e1 * e3 - e2) * f
        S23 = (e2 * e3 - e1) * f
        if self._full:
            return (S11, S12, S13, S22, S23, S33), eps0
        P11, P12, P13, _, P22, P23, _, _, P33 = self._Pc9
        # T = S·P (columns), then P·T; P and S symmetric.
        T11 = S11 * P11 + S12 * P12 + S13 * P13
        T12 = S11 * P12 + S12 * P22 + S13 * P23
        T13 = S11 * P13 + S12 * P23 + S13 * P33
        T21 = S12 * P11 + S22 * P12 + S23 * P13
        T22 = S12 * P12 + S22 * P22 + S23 * P23
        T23 = S12 * P13 + S22 * P23 + S23 * P33
        T31 = S13 * P11 + S23 * P12 + S33 * P13
        T32 = S13 * P12 + S23 * P22 + S33 * P23
        T33 = S13 * P13 + S23 * P23 + S33 * P33
        return (
            P11 * T11 + P12 * T21 + P13 * T31,
            P11 * T12 + P12 * T22 + P13 * T32,
            P11 * T13 + P12 * T23 + P13 * T33,
            P12 * T12 + P22 * T22 + P23 * T32,
            P12 * T13 + P22 * T23 + P23 * T33,
            P13 * T13 + P23 * T23 + P33 * T33,
        ), eps0


class DsrLaw(AllocationLaw):
    """Directional singularity-robust law, eq. (21)-(27), with the limits of eq. (19).

    Adds the saturation damping w_sat = k_sat,1·δ_sat^(−k_sat,2) (eq. 21) and the escape term
    W_uns·(γ̇_ref − γ̇_uns)² (eq. 23-25); solves eq. (26)-(27) in the scaled form
    w_sat^#·(EᵀWE + W_uns) + I, which is exact for any w_sat^# ≥ 0.
    """

    name = "dsr"

    def _system1(self, H11: float, G1: float, m: Terms1) -> System1:
        """Return w_sat^#·(H + w_uns) + 1 and w_sat^#·(g + w_uns·γ̇_uns), eq. (26)-(27)."""
        wsi, wuns, gu1, _, _, _ = m
        return wsi * (H11 + wuns) + 1.0, wsi * (G1 + wuns * gu1), 0.0

    def _system2(
        self, H11: float, H12: float, H22: float, G1: float, G2: float, m: Terms2
    ) -> System2:
        """Return w_sat^#·(H + w_uns·I) + I and w_sat^#·(g + w_uns·γ̇_uns), eq. (26)-(27)."""
        wsi, wuns, gu1, gu2, _, _, _, _, _, _, _, _, _ = m
        b = 1.0 + wsi * wuns
        return (
            wsi * H11 + b,
            wsi * H12,
            wsi * H22 + b,
            wsi * (G1 + wuns * gu1),
            wsi * (G2 + wuns * gu2),
            0.0,
        )


_REGISTRY: dict[str, type[AllocationLaw]] = {
    cls.name: cls for cls in (SwLaw, SwWieLaw, DsrLaw, SrLaw, SdaLaw)
}

#: Names accepted by :func:`make_law`.
LAW_NAMES: tuple[str, ...] = tuple(_REGISTRY)

#: The built-in law classes by name (read-only; plugin laws: :mod:`rig.control.plugins`).
BUILTIN_LAWS: Mapping[str, type[AllocationLaw]] = MappingProxyType(_REGISTRY)


def make_law(name: str, params: ControlParams, geometry: CmgGeometry) -> AllocationLaw:
    """Return the allocation law ``name`` for the given parameters and geometry.

    Args:
        name: One of :data:`LAW_NAMES`: "sw", "sw-wie", "dsr", "sr", "sda".
        params: Parameters (e.g. :data:`~rig.control.params.TABLE_I_EXP`).
        geometry: Geometry (e.g. :func:`~rig.control.geometry.rig_geometry`).

    Returns:
        The law, ready to :meth:`~AllocationLaw.step`.

    Raises:
        ConfigError: If the name is unknown (the message lists the valid ones) or the law does not
            fit the parameters/geometry.
    """
    try:
        cls = _REGISTRY[name]
    except KeyError:
        raise ConfigError(
            f"unknown allocation law {name!r}; valid: {', '.join(LAW_NAMES)}"
        ) from None
    return cls(params, geometry)
