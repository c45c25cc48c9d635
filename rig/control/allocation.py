"""The allocation step all laws share: :class:`AllocationLaw` and the hooks a law overrides.

Every law maps the measured state and a reference moment to a reference gimbal rate γ̇_ref
(velocity mode), the γ̈ of eq. (9) and the gimbal torque u of eq. (3) with that γ̈ (torque mode),
plus diagnostics, all written into a preallocated :class:`~rig.control.records.AllocationResult`.

The laws share one structure. The moment, torque and power terms of eq. (11) give the quadratic
cost ½·xᵀH·x − gᵀ·x in x = γ̇_ref with H = EᵀWE and g = EᵀWf (eq. 12-17). Each law changes H and g
(the paper's laws are in :mod:`rig.control.laws`, the SR and SDA baselines in
:mod:`rig.control.baselines`).

Then the hard limits: the torque, true-power and linearised-power bounds of every gimbal intersect
to one interval of γ̇_ref,i (:func:`rig.control.reference_impl.gimbal_intervals`), and the box QP is
solved exactly — for N = 1 by clipping, for N = 2 by the free optimum or the best of the four edge
minimisers (the same point eq. (19) gives for the one active set out of 3^N that satisfies KKT),
with the KKT conditions checked on the result.

Code structure: :class:`AllocationLaw` owns the step — every gimbal's terms from the one kernel
:func:`rig.control.kernel.gimbal_terms`, the measures, H and g, the limits, the outputs. A law is a
subclass that overrides its hooks: :meth:`AllocationLaw._W_M` (the moment weight, Wie's eq. 20)
and ``_system1``/``_system2`` (what it does to H and g for N = 1 and N = 2). For N = 1 and N = 2
the step is written in scalar float arithmetic (numpy's per-call overhead of about 1 µs would
dominate 2 × 2 algebra). For N ≥ 3 the step uses the straightforward implementation of
:mod:`rig.control.reference_impl`. The tests check that both give the same results.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from math import exp, inf, isfinite, sqrt
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from rig.control.errors import ControlInputError
from rig.control.geometry import CmgGeometry
from rig.control.kernel import box_qp2, gimbal_interval, gimbal_terms
from rig.control.measures import P_TIE_RTOL as _P_TIE_RTOL
from rig.control.params import ControlParams
from rig.control.records import AllocationResult, CmgState
from rig.control.reference_impl import reference_step
from rig.errors import ConfigError

__all__ = ["AllocationLaw", "System1", "System2", "Terms1", "Terms2"]

FloatArray = npt.NDArray[np.float64]
#: What the base hands a law's N = 1 hook besides H and g: (w_sat^# of eq. 27 floored, w_uns of
#: eq. 24, γ̇_uns of eq. 23 in rad/s, the normalisation ν = 1/(√N·J_Ws·max(|Ω|, Ω_min)) of
#: eq. 4-6, δ_SR, δ_SDA).
Terms1 = tuple[float, float, float, float, float, float]
#: The same for N = 2: (w_sat^#, w_uns, γ̇_uns,1, γ̇_uns,2, ν_1, ν_2, δ_SR, δ_SDA, then the Gram
#: ÂᵀÂ of the normalised tracked A: G11, G12, G22, its det and its largest eigenvalue).
Terms2 = tuple[
    float, float, float, float, float, float, float, float, float, float, float, float, float
]
#: (M11, q1, λ) of a law's N = 1 system M·x = q.
System1 = tuple[float, float, float]
#: (M11, M12, M22, q1, q2, λ) of a law's N = 2 system M·x = q (M symmetric).
System2 = tuple[float, float, float, float, float, float]

_UNIQUE = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


class AllocationLaw(ABC):
    """Base of the allocation laws: one step from measured state and M_ref to commands.

    Construct with :func:`~rig.control.laws.make_law`. The object preallocates its work and its
    default result record; :meth:`step` performs no array allocation for N ≤ 2. The base owns the
    step; a law overrides :meth:`_system1` and :meth:`_system2` (its change to H and g) and, if its
    moment weight is not the static w_M·P, :meth:`_W_M`.

    Args:
        params: Parameters (``params.N`` must equal ``geometry.N``).
        geometry: Gimbal/spin axes and tracked subspace.

    Raises:
        ConfigError: If N disagrees between params and geometry, or the law does not support N.
    """

    #: Registry name of the law.
    name: ClassVar[str] = ""

    def __init__(self, params: ControlParams, geometry: CmgGeometry) -> None:
        if geometry.N != params.N:
            raise ConfigError(
                f"law {self.name!r}: geometry has N = {geometry.N} CMGs but params.N = {params.N}"
            )
        self.params = params
        self.geometry = geometry
        self.N = geometry.N
        self.result = AllocationResult(self.N)
        p = params
        gg = geometry.g_g().T
        gs0 = geometry.g_s0().T
        gt0 = geometry.g_t0().T
        #: Per gimbal: ĝ_s0, ĝ_t0, ĝ_g (9 floats), the kernel's ``axes``.
        self._axes = tuple(
            tuple(float(v) for v in (*gs0[i], *gt0[i], *gg[i])) for i in range(self.N)
        )
        P_m = geometry.tracked_projection()
        P_c = P_m if p.moment_cost == "tracked" else np.eye(3)
        self._P_c = P_c
        W = p.w_M * P_c
        self._W = tuple(float(W[i, j]) for i, j in _UNIQUE)
        self._Pm = tuple(float(P_m[i, j]) for i, j in _UNIQUE)
        kJ = p.J_Tg * p.k_gamma_dot
        #: The kernel's ``consts``.
        self._kernel = (
            p.J_Ws,
            p.J_Ts - p.J_Tt + p.J_Tg,
            p.J_Ts - p.J_Tt - p.J_Tg,
            p.J_Ts - p.J_Tt,
            p.J_Tg,
            kJ,
            math.sqrt(self.N) * p.J_Ws,
            p.Omega_norm_min_rad_s,
            *self._Pm,
        )
        # The step's constants in a few tuples (one load and unpack each, on the hot path).
        # Then the ĝ_g of every gimbal; wu·kJ·kJ and wu·kJ are formed left to right, as always.
        self._cost = (
            p.k_gamma_dot,
            p.J_Tg,
            kJ,
            p.w_u * kJ * kJ,
            p.w_u * kJ,
            p.w_p,
            *(float(v) for i in range(self.N) for v in gg[i]),
        )
        self._meas = (geometry.tracked_rank, p.k_O, p.small_command_nm**2, *self._Pm)
        self._dsr = (
            p.k_sat_1,
            p.k_sat_2,
            p.w_sat_inv_floor,
            p.k_uns_delta,
            p.k_uns_gamma_dot,
            p.k_uns_tau,
            *(float(a) for a in p.alpha),
        )
        self._lim = (
            p.enforce_limits,
            p.u_max_nm,
            p.p_max_w,
            p.power_horizon_s / p.J_Tg,
            p.power_limit in ("both", "true"),
            p.power_limit in ("both", "linearised"),
            p.kkt_tol,
        )

    def new_state(self) -> CmgState:
        """Return a state record for this law's N, at rest, rotors at the nominal Ω."""
        return CmgState(self.N, self.params.Omega_rad_s)

    def new_result(self) -> AllocationResult:
        """Return a fresh result record for this law's N."""
        return AllocationResult(self.N)

    def step(
        self, state: CmgState, M_ref: FloatArray, out: AllocationResult | None = None
    ) -> AllocationResult:
        """Compute one allocation step (eq. 9-27 as configured, then the limits, eq. 19).

        Args:
            state: Measured state (γ, γ̇, Ω of shape (N,); ω, ω̇ of shape (3,); t in s).
            M_ref: Reference moment on the CMG assembly, N·m, shape (3,) (the body receives −M).
            out: Record to fill; defaults to this law's own :attr:`result` (overwritten every
                step: copy it to keep it).

        Returns:
            The filled record: ``gamma_dot_ref`` for velocity mode, ``u`` (and ``gamma_ddot``) for
            torque mode, and the diagnostics.

        Raises:
            ControlInputError: If the state or M_ref contains NaN or inf, or a size is wrong.
        """
        if out is None:
            out = self.result
        if state.n != self.N or out.n != self.N or M_ref.shape != (3,):
            raise ControlInputError(
                f"law {self.name!r} is for N = {self.N}: got a state for N = {state.n}, a result "
                f"for N = {out.n} and M_ref of shape {M_ref.shape} (expected (3,))"
            )
        if self.N == 1:
            self._step1(state, M_ref, out)
        elif self.N == 2:
            self._step2(state, M_ref, out)
        else:
            if not (
                math.isfinite(state.t)
                and np.all(np.isfinite(state.values))
                and np.all(np.isfinite(M_ref))
            ):
                raise ControlInputError(f"law {self.name!r}: non-finite state or M_ref")
            reference_step(self.name, self.params, self.geometry, state, M_ref, out)
        return out

    # -- hooks ----------------------------------------------------------------------------

    def _W_M(self, t: float, delta_uns: float) -> tuple[tuple[float, ...], float]:
        """Return the moment weight W_M of eq. (11) and ε₀ (0 here: the static w_M·P_c).

        Args:
            t: Time, s.
            delta_uns: δ_uns of eq. (8).

        Returns:
            (the 6 unique entries W11, W12, W13, W22, W23, W33 of the symmetric 3 × 3, ε₀).
        """
        return self._W, 0.0

    @abstractmethod
    def _system1(self, H11: float, G1: float, m: Terms1) -> System1:
        """Return the law's system for N = 1: H = EᵀWE, g = EᵀWf (eq. 12-17) as it changes them.

        Args:
            H11: EᵀWE.
            G1: EᵀWf.
            m: The step's other terms, see :data:`Terms1`.

        Returns:
            (M11, q1, λ): x_free = q1/M11 minimises the law's cost (the base then applies the
            limits of eq. 19); λ is the reported damping (0 if none).
        """

    @abstractmethod
    def _system2(
        self, H11: float, H12: float, H22: float, G1: float, G2: float, m: Terms2
    ) -> System2:
        """Return the law's system for N = 2, as :meth:`_system1` (H, M symmetric 2 × 2).

        Args:
            H11: EᵀWE, entry (1, 1); likewise ``H12``, ``H22``.
            H12: EᵀWE, (1, 2).
            H22: EᵀWE, (2, 2).
            G1: EᵀWf, entry 1; likewise ``G2``.
            G2: EᵀWf, entry 2.
            m: The step's other terms, see :data:`Terms2`.

        Returns:
            (M11, M12, M22, q1, q2, λ): x_free = M⁻¹q.
        """

    # -- N = 1 ----------------------------------------------------------------------------

    def _step1(self, st: CmgState, M_ref: FloatArray, out: AllocationResult) -> None:
        g1, gd1, O1, wx, wy, wz, ox, oy, oz = st.values.tolist()
        Mx, My, Mz = M_ref.tolist()
        t = st.t
        if not isfinite(g1 + gd1 + O1 + wx + wy + wz + ox + oy + oz + Mx + My + Mz + t):
            raise ControlInputError(f"law {self.name!r}: non-finite state or M_ref")
        (axes,) = self._axes
        k, JTg, kJ, Du, wukJ, wp, n1x, n1y, n1z = self._cost

        # Frame, A column, f_u, d, E_M column, E_p, f_p (Fig. 1, eq. 2, 13, 14, 17).
        (
            gsx, gsy, gsz, ax, ay, az, ex, ey, ez, fu, Ep, fp,
            dx, dy, dz, JO, Pax, Pay, Paz, inv1,
        ) = gimbal_terms(g1, gd1, O1, wx, wy, wz, ox, oy, oz, axes, self._kernel)  # fmt: skip
        tx = Mx - dx
        ty = My - dy
        tz = Mz - dz

        # Measures, eq. (4)-(8).
        _, kO, gate2, P11, P12, P13, P22, P23, P33 = self._meas
        tmx = P11 * tx + P12 * ty + P13 * tz
        tmy = P12 * tx + P22 * ty + P23 * tz
        tmz = P13 * tx + P23 * ty + P33 * tz
        tau2 = tmx * tx + tmy * ty + tmz * tz
        G11 = (ax * Pax + ay * Pay + az * Paz) * inv1 * inv1
        dSR = sqrt(G11)
        dSDA = G11
        gated = tau2 < gate2
        if gated:
            dO = 0.0
            pb = 1.0
        else:
            r = (ax * tmx + ay * tmy + az * tmz) * inv1
            dO = r * r / (tau2 + kO)
            if dO > 1.0:
                dO = 1.0
            # p: h·Pτ ≥ 0 within P_TIE_RTOL·‖h‖·‖Pτ‖ (measures.P_TIE_RTOL, same rule).
            tol = _P_TIE_RTOL * sqrt(tau2)
            pb = 1.0 if JO * (gsx * tmx + gsy * tmy + gsz * tmz) >= -tol * abs(JO) else 0.0
        if pb:
            dsat = dO
            duns = 1.0
        else:
            dsat = 1.0
            duns = dO
        ksat1, ksat2, floor, kud, kug, kut, al1 = self._dsr
        wsi = dsat**ksat2 / ksat1
        if wsi < floor:
            wsi = floor
        wuns = exp(-(kud * duns + kug * gd1 * gd1))
        gu1 = al1 * kut * sqrt(tau2)

        # Cost, eq. (11)-(17): H = EᵀWE, g = EᵀWf; then the law's system.
        (W11, W12, W13, W22, W23, W33), eps0 = self._W_M(t, duns)
        fMx = tx + kJ * n1x * gd1
        fMy = ty + kJ * n1y * gd1
        fMz = tz + kJ * n1z * gd1
        Wex = W11 * ex + W12 * ey + W13 * ez
        Wey = W12 * ex + W22 * ey + W23 * ez
        Wez = W13 * ex + W23 * ey + W33 * ez
        H11 = ex * Wex + ey * Wey + ez * Wez + Du + wp * Ep * Ep
        G1 = Wex * fMx + Wey * fMy + Wez * fMz + wukJ * fu + wp * Ep * fp
        M11, q1, lam = self._system1(H11, G1, (wsi, wuns, gu1, inv1, dSR, dSDA))
        xu1 = q1 / M11

        enforce, u_max, p_max, c_h, use_true, use_lin, _ = self._lim
        if enforce:
            lo1, hi1, ul1, uh1, dropped = gimbal_interval(
                gd1, fu, Ep, fp, kJ, u_max, p_max, c_h, use_true, use_lin
            )
            x1 = lo1 if xu1 < lo1 else (hi1 if xu1 > hi1 else xu1)
            act1 = 0.0 if x1 == xu1 else (1.0 if x1 == hi1 else (-1.0 if x1 == lo1 else 0.0))
        else:
            lo1, hi1, dropped = -inf, inf, False
            ul1, uh1 = -inf, inf
            x1 = xu1
            act1 = 0.0

        # Outputs: eq. (9), eq. (3) via eq. (14), p = γ̇·u, eq. (16), eq. (10). The clamp of u
        # only removes rounding (x is feasible).
        gdd1 = k * (x1 - gd1)
        u1 = kJ * x1 - fu
        u1 = ul1 if u1 < ul1 else (uh1 if u1 > uh1 else u1)
        # The fields of records._FIELDS, in order.
        out._pack(
            x1, gdd1, u1, gd1 * u1,
            ax * x1 + JTg * n1x * gdd1 + dx,
            ay * x1 + JTg * n1y * gdd1 + dy,
            az * x1 + JTg * n1z * gdd1 + dz,
            tx, ty, tz, dx, dy, dz, JO * gsx, JO * gsy, JO * gsz,
            dSR, dSDA, dO, dsat, duns, pb, wsi, wuns, eps0, lam,
            1.0 if gated else 0.0, 1.0 if act1 != 0.0 else 0.0, 1.0, 1.0 if dropped else 0.0,
            gu1, xu1, lo1, hi1, act1, Ep * x1 - fp,
        )  # fmt: skip

    # -- N = 2 ----------------------------------------------------------------------------

    def _step2(self, st: CmgState, M_ref: FloatArray, out: AllocationResult) -> None:
        g1, g2, gd1, gd2, O1, O2, wx, wy, wz, ox, oy, oz = st.values.tolist()
        Mx, My, Mz = M_ref.tolist()
        t = st.t
        if not isfinite(
            g1 + g2 + gd1 + gd2 + O1 + O2 + wx + wy + wz + ox + oy + oz + Mx + My + Mz + t
        ):
            raise ControlInputError(f"law {self.name!r}: non-finite state or M_ref")
        axes1, axes2 = self._axes
        k, JTg, kJ, Du, wukJ, wp, n1x, n1y, n1z, n2x, n2y, n2z = self._cost
        kc = self._kernel

        # Each gimbal: frame, A column, f_u, d, E_M column, E_p, f_p (Fig. 1, eq. 2, 13-17).
        (
            gs1x, gs1y, gs1z, a1x, a1y, a1z, e1x, e1y, e1z, fu1, Ep1, fp1,
            d1x, d1y, d1z, JO1, Pa1x, Pa1y, Pa1z, inv1,
        ) = gimbal_terms(g1, gd1, O1, wx, wy, wz, ox, oy, oz, axes1, kc)  # fmt: skip
        (
            gs2x, gs2y, gs2z, a2x, a2y, a2z, e2x, e2y, e2z, fu2, Ep2, fp2,
            d2x, d2y, d2z, JO2, Pa2x, Pa2y, Pa2z, inv2,
        ) = gimbal_terms(g2, gd2, O2, wx, wy, wz, ox, oy, oz, axes2, kc)  # fmt: skip
        dx = d1x + d2x
        dy = d1y + d2y
        dz = d1z + d2z
        tx = Mx - dx
        ty = My - dy
        tz = Mz - dz

        # Measures, eq. (4)-(8).
        m_rank, kO, gate2, P11, P12, P13, P22, P23, P33 = self._meas
        tmx = P11 * tx + P12 * ty + P13 * tz
        tmy = P12 * tx + P22 * ty + P23 * tz
        tmz = P13 * tx + P23 * ty + P33 * tz
        tau2 = tmx * tx + tmy * ty + tmz * tz
        p1x = Pa1x * inv1
        p1y = Pa1y * inv1
        p1z = Pa1z * inv1
        p2x = Pa2x * inv2
        p2y = Pa2y * inv2
        p2z = Pa2z * inv2
        G11 = p1x * p1x + p1y * p1y + p1z * p1z
        G12 = p1x * p2x + p1y * p2y + p1z * p2z
        G22 = p2x * p2x + p2y * p2y + p2z * p2z
        # Eigenvalues of the Gram ÂᵀÂ; det by Lagrange's identity (no cancellation).
        cx = p1y * p2z - p1z * p2y
        cy = p1z * p2x - p1x * p2z
        cz = p1x * p2y - p1y * p2x
        det = cx * cx + cy * cy + cz * cz
        hd = 0.5 * (G11 - G22)
        lmax = 0.5 * (G11 + G22) + sqrt(hd * hd + G12 * G12)
        if m_rank >= 2:
            dSR = sqrt(det)
            dSDA = det / lmax if lmax > 0.0 else 0.0
        else:
            dSR = sqrt(lmax)
            dSDA = lmax
        gated = tau2 < gate2
        if gated:
            dO = 0.0
            pb = 1.0
        else:
            r1 = (a1x * tmx + a1y * tmy + a1z * tmz) * inv1
            r2 = (a2x * tmx + a2y * tmy + a2z * tmz) * inv2
            dO = (r1 * r1 + r2 * r2) / (tau2 + kO)
            if dO > 1.0:
                dO = 1.0
            # p: h_i·Pτ ≥ 0 within P_TIE_RTOL·‖h_i‖·‖Pτ‖ (measures.P_TIE_RTOL, same rule).
            tol = _P_TIE_RTOL * sqrt(tau2)
            pb = (
                1.0
                if JO1 * (gs1x * tmx + gs1y * tmy + gs1z * tmz) >= -tol * abs(JO1)
                and JO2 * (gs2x * tmx + gs2y * tmy + gs2z * tmz) >= -tol * abs(JO2)
                else 0.0
            )
        if pb:
            dsat = dO
            duns = 1.0
        else:
            dsat = 1.0
            duns = dO
        ksat1, ksat2, floor, kud, kug, kut, al1, al2 = self._dsr
        wsi = dsat**ksat2 / ksat1
        if wsi < floor:
            wsi = floor
        wuns = exp(-(kud * duns + kug * (gd1 * gd1 + gd2 * gd2)))
        tn = kut * sqrt(tau2)
        gu1 = al1 * tn
        gu2 = al2 * tn

        # Cost, eq. (11)-(17): H = EᵀWE, g = EᵀWf; then the law's system.
        (W11, W12, W13, W22, W23, W33), eps0 = self._W_M(t, duns)
        fMx = tx + kJ * (n1x * gd1 + n2x * gd2)
        fMy = ty + kJ * (n1y * gd1 + n2y * gd2)
        fMz = tz + kJ * (n1z * gd1 + n2z * gd2)
        We1x = W11 * e1x + W12 * e1y + W13 * e1z
        We1y = W12 * e1x + W22 * e1y + W23 * e1z
        We1z = W13 * e1x + W23 * e1y + W33 * e1z
        We2x = W11 * e2x + W12 * e2y + W13 * e2z
        We2y = W12 * e2x + W22 * e2y + W23 * e2z
        We2z = W13 * e2x + W23 * e2y + W33 * e2z
        H11 = e1x * We1x + e1y * We1y + e1z * We1z + Du + wp * Ep1 * Ep1
        H12 = e2x * We1x + e2y * We1y + e2z * We1z
        H22 = e2x * We2x + e2y * We2y + e2z * We2z + Du + wp * Ep2 * Ep2
        G1 = We1x * fMx + We1y * fMy + We1z * fMz + wukJ * fu1 + wp * Ep1 * fp1
        G2 = We2x * fMx + We2y * fMy + We2z * fMz + wukJ * fu2 + wp * Ep2 * fp2
        M11, M12, M22, q1, q2, lam = self._system2(
            H11,
            H12,
            H22,
            G1,
            G2,
            (wsi, wuns, gu1, gu2, inv1, inv2, dSR, dSDA, G11, G12, G22, det, lmax),
        )
        dM = M11 * M22 - M12 * M12
        xu1 = (M22 * q1 - M12 * q2) / dM
        xu2 = (M11 * q2 - M12 * q1) / dM

        enforce, u_max, p_max, c_h, use_true, use_lin, tol = self._lim
        if enforce:
            lo1, hi1, ul1, uh1, dr1 = gimbal_interval(
                gd1, fu1, Ep1, fp1, kJ, u_max, p_max, c_h, use_true, use_lin
            )
            lo2, hi2, ul2, uh2, dr2 = gimbal_interval(
                gd2, fu2, Ep2, fp2, kJ, u_max, p_max, c_h, use_true, use_lin
            )
            x1, x2, kkt = box_qp2(M11, M12, M22, q1, q2, xu1, xu2, lo1, hi1, lo2, hi2, tol)
            # ``active``: the bound that holds x away from x_free, if any.
            act1 = 0.0 if x1 == xu1 else (1.0 if x1 == hi1 else (-1.0 if x1 == lo1 else 0.0))
            act2 = 0.0 if x2 == xu2 else (1.0 if x2 == hi2 else (-1.0 if x2 == lo2 else 0.0))
            dropped = dr1 or dr2
        else:
            lo1 = lo2 = ul1 = ul2 = -inf
            hi1 = hi2 = uh1 = uh2 = inf
            x1, x2, kkt = xu1, xu2, True
            act1 = act2 = 0.0
            dropped = False

        # Outputs: eq. (9), eq. (3) via eq. (14), p = γ̇·u, eq. (16), eq. (10). The clamp of u
        # only removes rounding (x is feasible).
        gdd1 = k * (x1 - gd1)
        gdd2 = k * (x2 - gd2)
        u1 = kJ * x1 - fu1
        u2 = kJ * x2 - fu2
        u1 = ul1 if u1 < ul1 else (uh1 if u1 > uh1 else u1)
        u2 = ul2 if u2 < ul2 else (uh2 if u2 > uh2 else u2)
        # The fields of records._FIELDS, in order.
        out._pack(
            x1, x2, gdd1, gdd2, u1, u2, gd1 * u1, gd2 * u2,
            a1x * x1 + a2x * x2 + JTg * (n1x * gdd1 + n2x * gdd2) + dx,
            a1y * x1 + a2y * x2 + JTg * (n1y * gdd1 + n2y * gdd2) + dy,
            a1z * x1 + a2z * x2 + JTg * (n1z * gdd1 + n2z * gdd2) + dz,
            tx, ty, tz, dx, dy, dz,
            JO1 * gs1x + JO2 * gs2x, JO1 * gs1y + JO2 * gs2y, JO1 * gs1z + JO2 * gs2z,
            dSR, dSDA, dO, dsat, duns, pb, wsi, wuns, eps0, lam,
            1.0 if gated else 0.0,
            1.0 if (act1 != 0.0 or act2 != 0.0) else 0.0,
            1.0 if kkt else 0.0,
            1.0 if dropped else 0.0,
            gu1, gu2, xu1, xu2, lo1, lo2, hi1, hi2, act1, act2, Ep1 * x1 - fp1, Ep2 * x2 - fp2,
        )  # fmt: skip
