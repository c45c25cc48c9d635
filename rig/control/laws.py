"""Allocation laws (gimbal steering laws): SW, SW + Wie, DSR, SR, SDA behind one interface.

Every law maps the measured state and a reference moment to a reference gimbal rate γ̇_ref
(velocity mode), the γ̈ of eq. (9) and the gimbal torque u of eq. (3) with that γ̈ (torque mode),
plus diagnostics, all written into a preallocated :class:`~rig.control.records.AllocationResult`.

The laws share one structure. The moment, torque and power terms of eq. (11) give the quadratic
cost ½·xᵀH·x − gᵀ·x in x = γ̇_ref with H = EᵀWE and g = EᵀWf (eq. 12-17). Each law changes H and g:

===========  ================================================================================
``sw``       eq. (18): H, g as they are (static weights).
``sw-wie``   eq. (20): W_M = w_M·S(ε)⁻¹ with ε_i = ε₀·sin(ω_ε·t + φ_i), ε₀ capped; N ≥ 2.
``dsr``      eq. (21)-(27): H + (w_sat + w_uns)·I and g + w_uns·γ̇_uns, solved in the scaled
             form w_sat^#·(H + w_uns·I) + I, which stays well conditioned as w_sat^# → 0.
``sr``       Bedrossian's singularity-robust inverse: H + λ·I, λ = λ₀·exp(−μ·δ_SR²).
``sda``      Ford & Hall's singular direction avoidance: H + λ·v·vᵀ along the weakest singular
             direction v of the normalised A, λ = λ₀·exp(−μ·δ_SDA).
===========  ================================================================================

Then the hard limits: the torque, true-power and linearised-power bounds of every gimbal intersect
to one interval of γ̇_ref,i (:func:`rig.control.reference_impl.gimbal_intervals`), and the box QP is
solved exactly — for N = 1 by clipping, for N = 2 by the free optimum or the best of the four edge
minimisers (the same point eq. (19) gives for the one active set out of 3^N that satisfies KKT),
with the KKT conditions checked on the result.

For N = 1 and N = 2 the step is written in scalar float arithmetic (no numpy calls on the hot
path beyond reading the inputs and one buffer assignment; numpy's per-call overhead of about 1 µs
would dominate 2 × 2 algebra). For N ≥ 3 the step uses the straightforward implementation of
:mod:`rig.control.reference_impl`. The tests check that both give the same results.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from rig.control.errors import ControlInputError
from rig.control.geometry import CmgGeometry
from rig.control.measures import P_TIE_RTOL as _P_TIE_RTOL
from rig.control.params import ControlParams
from rig.control.records import AllocationResult, CmgState
from rig.control.reference_impl import SDA_TIE_ATOL as _SDA_TIE_ATOL
from rig.control.reference_impl import SDA_TIE_RTOL as _SDA_TIE_RTOL
from rig.control.reference_impl import reference_step
from rig.errors import ConfigError

__all__ = [
    "LAW_NAMES",
    "AllocationLaw",
    "DsrLaw",
    "SdaLaw",
    "SrLaw",
    "SwLaw",
    "SwWieLaw",
    "make_law",
]

FloatArray = npt.NDArray[np.float64]

_SW, _WIE, _DSR, _SR, _SDA = range(5)
_INF = math.inf


def _interval(
    gd: float,
    fu: float,
    Ep: float,
    fp: float,
    kJ: float,
    u_max: float,
    p_max: float,
    c: float,
    use_true: bool,
    use_lin: bool,
) -> tuple[float, float, float, float, bool]:
    """Return the feasible interval of γ̇_ref,i, the true-bound torque interval, and a drop flag.

    Same rule as :func:`rig.control.reference_impl.gimbal_intervals`, in the torque
    u = kJ·γ̇_ref − f_u: |u| ≤ u_max; |γ̇·u| ≤ p_max; if c = h/J_Tg > 0, the end-of-tick power
    c·u² + b·u within ±p_max (roots in their cancellation-free forms); then, in γ̇_ref,
    |E_p·γ̇_ref − f_p| ≤ p_max if it intersects, else dropped.

    Returns:
        (lo, hi, u_lo, u_hi, dropped).
    """
    ulo = -u_max
    uhi = u_max
    if use_true:
        if gd != 0.0:
            U = p_max / abs(gd)
            if U < u_max:
                ulo = -U
                uhi = U
        if c > 0.0:
            b = gd + c * (fu - kJ * gd)
            sD = math.sqrt(b * b + 4.0 * c * p_max)
            if b >= 0.0:
                eh = 2.0 * p_max / (b + sD)
                el = -(b + sD) / (2.0 * c)
            else:
                eh = (sD - b) / (2.0 * c)
                el = -2.0 * p_max / (sD - b)
            if el > ulo:
                ulo = el
            if eh < uhi:
                uhi = eh
            D2 = b * b - 4.0 * c * p_max
            if D2 > 0.0:
                if b > 0.0:
                    e = -2.0 * p_max / (b + math.sqrt(D2))
                    if e > ulo:
                        ulo = e
                else:
                    e = 2.0 * p_max / (math.sqrt(D2) - b)
                    if e < uhi:
                        uhi = e
    lo = (fu + ulo) / kJ
    hi = (fu + uhi) / kJ
    if not use_lin:
        return lo, hi, ulo, uhi, False
    if Ep != 0.0:
        a = (fp - p_max) / Ep
        bb = (fp + p_max) / Ep
        if a > bb:
            a, bb = bb, a
    elif abs(fp) <= p_max:
        return lo, hi, ulo, uhi, False
    else:
        return lo, hi, ulo, uhi, True
    lo2 = a if a > lo else lo
    hi2 = bb if bb < hi else hi
    if lo2 <= hi2:
        return lo2, hi2, ulo, uhi, False
    return lo, hi, ulo, uhi, True


def _kkt1(g: float, x: float, lo: float, hi: float, tol: float) -> bool:
    """KKT of one coordinate of a box QP: gradient g = ∂J/∂x_i at x."""
    if x == hi:
        return g <= tol
    if x == lo:
        return g >= -tol
    return abs(g) <= tol


def _box_qp2(
    M11: float,
    M12: float,
    M22: float,
    q1: float,
    q2: float,
    x1: float,
    x2: float,
    lo1: float,
    hi1: float,
    lo2: float,
    hi2: float,
    tol: float,
) -> tuple[float, float, bool]:
    """Minimise ½xᵀMx − qᵀx over the box [lo1, hi1] × [lo2, hi2] (M 2 × 2 positive definite).

    (x1, x2) is the free optimum M⁻¹q. If it is infeasible the optimum lies on an edge; the edge
    minimisers are 1-D clipped solves, and the best of the four is the optimum (it is the point
    eq. (19) gives for the KKT active set). The KKT conditions are then checked on the gradient.

    Returns:
        (x1, x2, kkt_ok).
    """
    if not (lo1 <= x1 <= hi1 and lo2 <= x2 <= hi2):
        xu1, xu2 = x1, x2
        best = _INF
        for fixed_first, b in ((True, lo1), (True, hi1), (False, lo2), (False, hi2)):
            if fixed_first:
                c1 = b
                c2 = (q2 - M12 * b) / M22
                c2 = lo2 if c2 < lo2 else (hi2 if c2 > hi2 else c2)
            else:
                c2 = b
                c1 = (q1 - M12 * b) / M11
                c1 = lo1 if c1 < lo1 else (hi1 if c1 > hi1 else c1)
            e1 = c1 - xu1
            e2 = c2 - xu2
            cost = M11 * e1 * e1 + 2.0 * M12 * e1 * e2 + M22 * e2 * e2
            if cost < best:
                best, x1, x2 = cost, c1, c2
    a1 = M11 * x1
    b1 = M12 * x2
    a2 = M12 * x1
    b2 = M22 * x2
    ok = _kkt1(a1 + b1 - q1, x1, lo1, hi1, tol * (abs(a1) + abs(b1) + abs(q1)) + 1e-300) and _kkt1(
        a2 + b2 - q2, x2, lo2, hi2, tol * (abs(a2) + abs(b2) + abs(q2)) + 1e-300
    )
    return x1, x2, ok


def _active(x: float, lo: float, hi: float) -> float:
    return 1.0 if x == hi else (-1.0 if x == lo else 0.0)


class AllocationLaw:
    """Base of the allocation laws: one step from measured state and M_ref to commands.

    Construct with :func:`make_law`. The object preallocates its work and its default result
    record; :meth:`step` performs no array allocation for N ≤ 2.

    Args:
        params: Parameters (``params.N`` must equal ``geometry.N``).
        geometry: Gimbal/spin axes and tracked subspace.

    Raises:
        ConfigError: If N disagrees between params and geometry, or the law does not support N.
    """

    #: Registry name of the law.
    name: ClassVar[str] = ""
    _kind: ClassVar[int] = _SW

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
        geo: list[float] = []
        for i in range(self.N):
            geo.extend(float(v) for v in (*gs0[i], *gt0[i], *gg[i]))
        self._geo = tuple(geo)
        self._phys = (
            p.J_Ws,
            p.J_Ts - p.J_Tt + p.J_Tg,
            p.J_Ts - p.J_Tt - p.J_Tg,
            p.J_Ts - p.J_Tt,
            p.J_Tg,
            p.k_gamma_dot,
            p.J_Tg * p.k_gamma_dot,
            p.w_u,
            p.w_p,
        )
        P_m = geometry.tracked_projection()
        P_c = P_m if p.moment_cost == "tracked" else np.eye(3)
        self._P_c = P_c
        W = p.w_M * P_c
        self._W = tuple(float(W[i, j]) for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))
        self._Pm = tuple(
            float(P_m[i, j]) for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
        )
        self._meas = (
            geometry.tracked_rank,
            math.sqrt(self.N) * p.J_Ws,
            p.Omega_norm_min_rad_s,
            p.k_O,
            p.small_command_nm**2,
        )
        self._dsr = (
            p.k_sat_1,
            p.k_sat_2,
            p.w_sat_inv_floor,
            p.k_uns_delta,
            p.k_uns_gamma_dot,
            p.k_uns_tau,
        )
        self._alpha = tuple(float(a) for a in p.alpha)
        self._lim = (
            p.enforce_limits,
            p.u_max_nm,
            p.p_max_w,
            p.power_horizon_s / p.J_Tg,
            p.power_limit in ("both", "true"),
            p.power_limit in ("both", "linearised"),
            p.kkt_tol,
        )
        lam0, mu = (p.sr_lambda0, p.sr_mu) if self._kind == _SR else (p.sda_lambda0, p.sda_mu)
        self._damp = (p.w_M * lam0, mu)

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

    # -- law-specific hooks (scalar) ------------------------------------------------------

    def _W_M(self, t: float, delta_uns: float) -> tuple[tuple[float, ...], float]:
        """Return the moment weight (6 unique entries of the symmetric 3 × 3) and ε₀."""
        return self._W, 0.0

    # -- N = 1 ----------------------------------------------------------------------------

    def _step1(self, st: CmgState, M_ref: FloatArray, out: AllocationResult) -> None:
        g1, gd1, O1, wx, wy, wz, ox, oy, oz = st.values.tolist()
        Mx, My, Mz = M_ref.tolist()
        t = st.t
        if not math.isfinite(g1 + gd1 + O1 + wx + wy + wz + ox + oy + oz + Mx + My + Mz + t):
            raise ControlInputError(f"law {self.name!r}: non-finite state or M_ref")
        s1x, s1y, s1z, t1x, t1y, t1z, n1x, n1y, n1z = self._geo
        JWs, C1, C2, C3, JTg, k, kJ, wu, wp = self._phys

        # Gimbal frame (Fig. 1), body-rate components, A column, f_u, d (eq. 2, 14).
        c = math.cos(g1)
        s = math.sin(g1)
        gsx = c * s1x + s * t1x
        gsy = c * s1y + s * t1y
        gsz = c * s1z + s * t1z
        gtx = c * t1x - s * s1x
        gty = c * t1y - s * s1y
        gtz = c * t1z - s * s1z
        ws = gsx * wx + gsy * wy + gsz * wz
        wt = gtx * wx + gty * wy + gtz * wz
        wg = n1x * wx + n1y * wy + n1z * wz
        JO = JWs * O1
        ca = C1 * wt
        cb = C2 * ws + JO
        ax = gsx * ca + gtx * cb
        ay = gsy * ca + gty * cb
        az = gsz * ca + gtz * cb
        fu = kJ * gd1 - JTg * (n1x * ox + n1y * oy + n1z * oz) + (C3 * ws + JO) * wt
        dx = JO * (gtx * wg - n1x * wt)
        dy = JO * (gty * wg - n1y * wt)
        dz = JO * (gtz * wg - n1z * wt)
        tx = Mx - dx
        ty = My - dy
        tz = Mz - dz

        # Measures, eq. (4)-(8).
        _, sqN_JWs, Omin, kO, gate2 = self._meas
        P11, P12, P13, P22, P23, P33 = self._Pm
        tmx = P11 * tx + P12 * ty + P13 * tz
        tmy = P12 * tx + P22 * ty + P23 * tz
        tmz = P13 * tx + P23 * ty + P33 * tz
        tau2 = tmx * tx + tmy * ty + tmz * tz
        aO = abs(O1)
        inv1 = 1.0 / (sqN_JWs * (aO if aO > Omin else Omin))
        Pax = P11 * ax + P12 * ay + P13 * az
        Pay = P12 * ax + P22 * ay + P23 * az
        Paz = P13 * ax + P23 * ay + P33 * az
        G11 = (ax * Pax + ay * Pay + az * Paz) * inv1 * inv1
        dSR = math.sqrt(G11)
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
            tol = _P_TIE_RTOL * math.sqrt(tau2)
            pb = 1.0 if JO * (gsx * tmx + gsy * tmy + gsz * tmz) >= -tol * abs(JO) else 0.0
        if pb:
            dsat = dO
            duns = 1.0
        else:
            dsat = 1.0
            duns = dO
        ksat1, ksat2, floor, kud, kug, kut = self._dsr
        wsi = dsat**ksat2 / ksat1
        if wsi < floor:
            wsi = floor
        wuns = math.exp(-(kud * duns + kug * gd1 * gd1))
        gu1 = self._alpha[0] * kut * math.sqrt(tau2)

        # Cost, eq. (11)-(17): H = EᵀWE, g = EᵀWf.
        (W11, W12, W13, W22, W23, W33), eps0 = self._W_M(t, duns)
        ex = ax + kJ * n1x
        ey = ay + kJ * n1y
        ez = az + kJ * n1z
        fMx = tx + kJ * n1x * gd1
        fMy = ty + kJ * n1y * gd1
        fMz = tz + kJ * n1z * gd1
        Wex = W11 * ex + W12 * ey + W13 * ez
        Wey = W12 * ex + W22 * ey + W23 * ez
        Wez = W13 * ex + W23 * ey + W33 * ez
        Ep = 2.0 * kJ * gd1 - fu
        fp = kJ * gd1 * gd1
        H11 = ex * Wex + ey * Wey + ez * Wez + wu * kJ * kJ + wp * Ep * Ep
        G1 = Wex * fMx + Wey * fMy + Wez * fMz + wu * kJ * fu + wp * Ep * fp

        kind = self._kind
        lam = 0.0
        if kind == _DSR:
            M11 = wsi * (H11 + wuns) + 1.0
            q1 = wsi * (G1 + wuns * gu1)
        elif kind == _SR or kind == _SDA:
            lam0, mu = self._damp
            scale = lam0 / (inv1 * inv1)
            lam = scale * math.exp(-mu * (dSR * dSR if kind == _SR else dSDA))
            M11 = H11 + lam
            q1 = G1
        else:
            M11 = H11
            q1 = G1
        xu1 = q1 / M11

        enforce, u_max, p_max, c_h, use_true, use_lin, tol = self._lim
        if enforce:
            lo1, hi1, ul1, uh1, dropped = _interval(
                gd1, fu, Ep, fp, kJ, u_max, p_max, c_h, use_true, use_lin
            )
            x1 = lo1 if xu1 < lo1 else (hi1 if xu1 > hi1 else xu1)
            act1 = _active(x1, lo1, hi1) if x1 != xu1 else 0.0
        else:
            lo1, hi1, dropped = -_INF, _INF, False
            ul1, uh1 = -_INF, _INF
            x1 = xu1
            act1 = 0.0

        # Outputs: eq. (9), eq. (3) via eq. (14), p = γ̇·u, eq. (16), eq. (10). The clamp of u
        # only removes rounding (x is feasible).
        gdd1 = k * (x1 - gd1)
        u1 = kJ * x1 - fu
        u1 = ul1 if u1 < ul1 else (uh1 if u1 > uh1 else u1)
        out._pack(
            x1,
            gdd1,
            u1,
            gd1 * u1,
            ax * x1 + JTg * n1x * gdd1 + dx,
            ay * x1 + JTg * n1y * gdd1 + dy,
            az * x1 + JTg * n1z * gdd1 + dz,
            tx,
            ty,
            tz,
            dx,
            dy,
            dz,
            JO * gsx,
            JO * gsy,
            JO * gsz,
            dSR,
            dSDA,
            dO,
            dsat,
            duns,
            pb,
            wsi,
            wuns,
            eps0,
            lam,
            1.0 if gated else 0.0,
            1.0 if act1 != 0.0 else 0.0,
            1.0,
            1.0 if dropped else 0.0,
            gu1,
            xu1,
            lo1,
            hi1,
            act1,
            Ep * x1 - fp,
        )

    # -- N = 2 ----------------------------------------------------------------------------

    def _step2(self, st: CmgState, M_ref: FloatArray, out: AllocationResult) -> None:
        g1, g2, gd1, gd2, O1, O2, wx, wy, wz, ox, oy, oz = st.values.tolist()
        Mx, My, Mz = M_ref.tolist()
        t = st.t
        if not math.isfinite(
            g1 + g2 + gd1 + gd2 + O1 + O2 + wx + wy + wz + ox + oy + oz + Mx + My + Mz + t
        ):
            raise ControlInputError(f"law {self.name!r}: non-finite state or M_ref")
        (
            s1x, s1y, s1z, t1x, t1y, t1z, n1x, n1y, n1z,
            s2x, s2y, s2z, t2x, t2y, t2z, n2x, n2y, n2z,
        ) = self._geo  # fmt: skip
        JWs, C1, C2, C3, JTg, k, kJ, wu, wp = self._phys

        # Gimbal 1: frame, rate components, A column, f_u, d (eq. 2, 14).
        c = math.cos(g1)
        s = math.sin(g1)
        gs1x = c * s1x + s * t1x
        gs1y = c * s1y + s * t1y
        gs1z = c * s1z + s * t1z
        gt1x = c * t1x - s * s1x
        gt1y = c * t1y - s * s1y
        gt1z = c * t1z - s * s1z
        ws = gs1x * wx + gs1y * wy + gs1z * wz
        wt = gt1x * wx + gt1y * wy + gt1z * wz
        wg = n1x * wx + n1y * wy + n1z * wz
        JO1 = JWs * O1
        ca = C1 * wt
        cb = C2 * ws + JO1
        a1x = gs1x * ca + gt1x * cb
        a1y = gs1y * ca + gt1y * cb
        a1z = gs1z * ca + gt1z * cb
        fu1 = kJ * gd1 - JTg * (n1x * ox + n1y * oy + n1z * oz) + (C3 * ws + JO1) * wt
        dx = JO1 * (gt1x * wg - n1x * wt)
        dy = JO1 * (gt1y * wg - n1y * wt)
        dz = JO1 * (gt1z * wg - n1z * wt)

        # Gimbal 2.
        c = math.cos(g2)
        s = math.sin(g2)
        gs2x = c * s2x + s * t2x
        gs2y = c * s2y + s * t2y
        gs2z = c * s2z + s * t2z
        gt2x = c * t2x - s * s2x
        gt2y = c * t2y - s * s2y
        gt2z = c * t2z - s * s2z
        ws = gs2x * wx + gs2y * wy + gs2z * wz
        wt = gt2x * wx + gt2y * wy + gt2z * wz
        wg = n2x * wx + n2y * wy + n2z * wz
        JO2 = JWs * O2
        ca = C1 * wt
        cb = C2 * ws + JO2
        a2x = gs2x * ca + gt2x * cb
        a2y = gs2y * ca + gt2y * cb
        a2z = gs2z * ca + gt2z * cb
        fu2 = kJ * gd2 - JTg * (n2x * ox + n2y * oy + n2z * oz) + (C3 * ws + JO2) * wt
        dx += JO2 * (gt2x * wg - n2x * wt)
        dy += JO2 * (gt2y * wg - n2y * wt)
        dz += JO2 * (gt2z * wg - n2z * wt)
        tx = Mx - dx
        ty = My - dy
        tz = Mz - dz

        # Measures, eq. (4)-(8).
        m_rank, sqN_JWs, Omin, kO, gate2 = self._meas
        P11, P12, P13, P22, P23, P33 = self._Pm
        tmx = P11 * tx + P12 * ty + P13 * tz
        tmy = P12 * tx + P22 * ty + P23 * tz
        tmz = P13 * tx + P23 * ty + P33 * tz
        tau2 = tmx * tx + tmy * ty + tmz * tz
        aO = abs(O1)
        inv1 = 1.0 / (sqN_JWs * (aO if aO > Omin else Omin))
        aO = abs(O2)
        inv2 = 1.0 / (sqN_JWs * (aO if aO > Omin else Omin))
        p1x = (P11 * a1x + P12 * a1y + P13 * a1z) * inv1
        p1y = (P12 * a1x + P22 * a1y + P23 * a1z) * inv1
        p1z = (P13 * a1x + P23 * a1y + P33 * a1z) * inv1
        p2x = (P11 * a2x + P12 * a2y + P13 * a2z) * inv2
        p2y = (P12 * a2x + P22 * a2y + P23 * a2z) * inv2
        p2z = (P13 * a2x + P23 * a2y + P33 * a2z) * inv2
        G11 = p1x * p1x + p1y * p1y + p1z * p1z
        G12 = p1x * p2x + p1y * p2y + p1z * p2z
        G22 = p2x * p2x + p2y * p2y + p2z * p2z
        # Eigenvalues of the Gram ÂᵀÂ; det by Lagrange's identity (no cancellation).
        cx = p1y * p2z - p1z * p2y
        cy = p1z * p2x - p1x * p2z
        cz = p1x * p2y - p1y * p2x
        det = cx * cx + cy * cy + cz * cz
        hd = 0.5 * (G11 - G22)
        lmax = 0.5 * (G11 + G22) + math.sqrt(hd * hd + G12 * G12)
        if m_rank >= 2:
            dSR = math.sqrt(det)
            dSDA = det / lmax if lmax > 0.0 else 0.0
            lsel = dSDA
        else:
            dSR = math.sqrt(lmax)
            dSDA = lmax
            lsel = lmax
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
            tol = _P_TIE_RTOL * math.sqrt(tau2)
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
        ksat1, ksat2, floor, kud, kug, kut = self._dsr
        wsi = dsat**ksat2 / ksat1
        if wsi < floor:
            wsi = floor
        wuns = math.exp(-(kud * duns + kug * (gd1 * gd1 + gd2 * gd2)))
        tn = kut * math.sqrt(tau2)
        al1, al2 = self._alpha
        gu1 = al1 * tn
        gu2 = al2 * tn

        # Cost, eq. (11)-(17): H = EᵀWE, g = EᵀWf.
        (W11, W12, W13, W22, W23, W33), eps0 = self._W_M(t, duns)
        e1x = a1x + kJ * n1x
        e1y = a1y + kJ * n1y
        e1z = a1z + kJ * n1z
        e2x = a2x + kJ * n2x
        e2y = a2y + kJ * n2y
        e2z = a2z + kJ * n2z
        fMx = tx + kJ * (n1x * gd1 + n2x * gd2)
        fMy = ty + kJ * (n1y * gd1 + n2y * gd2)
        fMz = tz + kJ * (n1z * gd1 + n2z * gd2)
        We1x = W11 * e1x + W12 * e1y + W13 * e1z
        We1y = W12 * e1x + W22 * e1y + W23 * e1z
        We1z = W13 * e1x + W23 * e1y + W33 * e1z
        We2x = W11 * e2x + W12 * e2y + W13 * e2z
        We2y = W12 * e2x + W22 * e2y + W23 * e2z
        We2z = W13 * e2x + W23 * e2y + W33 * e2z
        Ep1 = 2.0 * kJ * gd1 - fu1
        Ep2 = 2.0 * kJ * gd2 - fu2
        fp1 = kJ * gd1 * gd1
        fp2 = kJ * gd2 * gd2
        Du = wu * kJ * kJ
        H11 = e1x * We1x + e1y * We1y + e1z * We1z + Du + wp * Ep1 * Ep1
        H12 = e2x * We1x + e2y * We1y + e2z * We1z
        H22 = e2x * We2x + e2y * We2y + e2z * We2z + Du + wp * Ep2 * Ep2
        G1 = We1x * fMx + We1y * fMy + We1z * fMz + wu * kJ * fu1 + wp * Ep1 * fp1
        G2 = We2x * fMx + We2y * fMy + We2z * fMz + wu * kJ * fu2 + wp * Ep2 * fp2

        kind = self._kind
        lam = 0.0
        if kind == _DSR:
            b = 1.0 + wsi * wuns
            M11 = wsi * H11 + b
            M12 = wsi * H12
            M22 = wsi * H22 + b
            q1 = wsi * (G1 + wuns * gu1)
            q2 = wsi * (G2 + wuns * gu2)
        elif kind == _SR:
            lam0, mu = self._damp
            lam = (
                lam0 * 0.5 * (1.0 / (inv1 * inv1) + 1.0 / (inv2 * inv2)) * math.exp(-mu * dSR * dSR)
            )
            M11 = H11 + lam
            M12 = H12
            M22 = H22 + lam
            q1 = G1
            q2 = G2
        elif kind == _SDA:
            lam0, mu = self._damp
            lam = lam0 * 0.5 * (1.0 / (inv1 * inv1) + 1.0 / (inv2 * inv2)) * math.exp(-mu * dSDA)
            # v·vᵀ for the Gram's eigenvector of the selected eigenvalue; both directions when
            # the two eigenvalues tie (reference_impl.sda_damping_directions, same rule).
            lmin = det / lmax if lmax > 0.0 else 0.0
            if lmax - lmin <= _SDA_TIE_RTOL * lmax + _SDA_TIE_ATOL:
                v11, v12, v22 = 1.0, 0.0, 1.0
            else:
                va, vb = G12, lsel - G11
                vc, vd = lsel - G22, G12
                if va * va + vb * vb < vc * vc + vd * vd:
                    va, vb = vc, vd
                nv = va * va + vb * vb
                v11 = va * va / nv
                v12 = va * vb / nv
                v22 = vb * vb / nv
            M11 = H11 + lam * v11
            M12 = H12 + lam * v12
            M22 = H22 + lam * v22
            q1 = G1
            q2 = G2
        else:
            M11 = H11
            M12 = H12
            M22 = H22
            q1 = G1
            q2 = G2
        dM = M11 * M22 - M12 * M12
        xu1 = (M22 * q1 - M12 * q2) / dM
        xu2 = (M11 * q2 - M12 * q1) / dM

        enforce, u_max, p_max, c_h, use_true, use_lin, tol = self._lim
        if enforce:
            lo1, hi1, ul1, uh1, dr1 = _interval(
                gd1, fu1, Ep1, fp1, kJ, u_max, p_max, c_h, use_true, use_lin
            )
            lo2, hi2, ul2, uh2, dr2 = _interval(
                gd2, fu2, Ep2, fp2, kJ, u_max, p_max, c_h, use_true, use_lin
            )
            x1, x2, kkt = _box_qp2(M11, M12, M22, q1, q2, xu1, xu2, lo1, hi1, lo2, hi2, tol)
            act1 = _active(x1, lo1, hi1) if x1 != xu1 else 0.0
            act2 = _active(x2, lo2, hi2) if x2 != xu2 else 0.0
            dropped = dr1 or dr2
        else:
            lo1 = lo2 = ul1 = ul2 = -_INF
            hi1 = hi2 = uh1 = uh2 = _INF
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
        out._pack(
            x1,
            x2,
            gdd1,
            gdd2,
            u1,
            u2,
            gd1 * u1,
            gd2 * u2,
            a1x * x1 + a2x * x2 + JTg * (n1x * gdd1 + n2x * gdd2) + dx,
            a1y * x1 + a2y * x2 + JTg * (n1y * gdd1 + n2y * gdd2) + dy,
            a1z * x1 + a2z * x2 + JTg * (n1z * gdd1 + n2z * gdd2) + dz,
            tx,
            ty,
            tz,
            dx,
            dy,
            dz,
            JO1 * gs1x + JO2 * gs2x,
            JO1 * gs1y + JO2 * gs2y,
            JO1 * gs1z + JO2 * gs2z,
            dSR,
            dSDA,
            dO,
            dsat,
            duns,
            pb,
            wsi,
            wuns,
            eps0,
            lam,
            1.0 if gated else 0.0,
            1.0 if (act1 != 0.0 or act2 != 0.0) else 0.0,
            1.0 if kkt else 0.0,
            1.0 if dropped else 0.0,
            gu1,
            gu2,
            xu1,
            xu2,
            lo1,
            lo2,
            hi1,
            hi2,
            act1,
            act2,
            Ep1 * x1 - fp1,
            Ep2 * x2 - fp2,
        )


class SwLaw(AllocationLaw):
    """Static-weight law, eq. (9)-(19): the weighted pseudo-inverse of eq. (18) with limits."""

    name = "sw"
    _kind = _SW


class SwWieLaw(AllocationLaw):
    """SW with Wie's perturbed moment weight, eq. (20); needs N ≥ 2 (Sec. V.B).

    W_M(t) = w_M·S(ε)⁻¹, S with unit diagonal and off-diagonal ε_i = ε₀·sin(ω_ε·t + φ_i),
    ε₀ = wie_eps0_max·exp(−wie_k_delta·δ_uns). The cap keeps S positive definite
    (PAPER-NOTES 5); with ``moment_cost='tracked'`` the weight is projected, P·W_M·P.

    Raises:
        ConfigError: If N < 2 (eq. 20 cannot perturb tracking in a single dimension).
    """

    name = "sw-wie"
    _kind = _WIE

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
        eps0 = eps_max * math.exp(-k_d * delta_uns)
        wt = w_eps * t
        e1 = eps0 * math.sin(wt + ph1)
        e2 = eps0 * math.sin(wt + ph2)
        e3 = eps0 * math.sin(wt + ph3)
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
    _kind = _DSR


class SrLaw(AllocationLaw):
    """Baseline: Bedrossian's singularity-robust inverse, as damping λ·I on the SW cost."""

    name = "sr"
    _kind = _SR


class SdaLaw(AllocationLaw):
    """Baseline: Ford & Hall's singular direction avoidance, as damping λ·v·vᵀ on the SW cost."""

    name = "sda"
    _kind = _SDA


_REGISTRY: dict[str, type[AllocationLaw]] = {
    cls.name: cls for cls in (SwLaw, SwWieLaw, DsrLaw, SrLaw, SdaLaw)
}

#: Names accepted by :func:`make_law`.
LAW_NAMES: tuple[str, ...] = tuple(_REGISTRY)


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
