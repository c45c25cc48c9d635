"""Scalar kernels of the fast allocation step: one gimbal's terms, its limits, the 2 × 2 box QP.

The step of :mod:`rig.control.allocation` is assembled for N = 1 and N = 2 from these functions,
so every gimbal goes through the same arithmetic. They take and return Python floats (no numpy:
its per-call overhead of about 1 µs would dominate this algebra) and keep the floating-point
operation order the laws have always had, so the results are the same to the bit.
"""

from __future__ import annotations

from math import cos, inf, sin, sqrt

__all__ = ["box_qp2", "gimbal_interval", "gimbal_terms"]

#: What :func:`gimbal_terms` returns: 20 floats, see there.
GimbalTerms = tuple[
    float, float, float, float, float, float, float, float, float, float,
    float, float, float, float, float, float, float, float, float, float,
]  # fmt: skip


def gimbal_terms(
    gamma: float,
    gamma_dot: float,
    Omega: float,
    wx: float,
    wy: float,
    wz: float,
    ox: float,
    oy: float,
    oz: float,
    axes: tuple[float, ...],
    consts: tuple[float, ...],
) -> GimbalTerms:
    """Return the terms of one gimbal i: frame, A column, d_i, f_u,i, E and measure pieces.

    Fig. 1 frame ĝ_s, ĝ_t at γ_i; the body rate in it (ω_s, ω_t, ω_g); the column a_i of A and the
    parasitic moment d_i of eq. (2); f_u,i of eq. (14) with E_u,ii = J_Tg·k_γ̇; the column
    e_i = a_i + E_u,ii·ĝ_g of E_M, eq. (13); E_p,ii and f_p,i of eq. (17); P·a_i (P the tracked
    projection) and 1/(√N·J_Ws·max(|Ω_i|, Ω_min)), the normalisation of eq. (4)-(6).

    Args:
        gamma: γ_i, rad.
        gamma_dot: Measured γ̇_i, rad/s.
        Omega: Ω_i, rad/s.
        wx: ω_x of the body, rad/s (likewise ``wy``, ``wz``).
        wy: ω_y, rad/s.
        wz: ω_z, rad/s.
        ox: ω̇_x of the body, rad/s² (likewise ``oy``, ``oz``).
        oy: ω̇_y, rad/s².
        oz: ω̇_z, rad/s².
        axes: ĝ_s0, ĝ_t0, ĝ_g of gimbal i, 9 floats.
        consts: (J_Ws, J_Ts − J_Tt + J_Tg, J_Ts − J_Tt − J_Tg, J_Ts − J_Tt, J_Tg, J_Tg·k_γ̇,
            √N·J_Ws, Ω_min, P11, P12, P13, P22, P23, P33).

    Returns:
        (ĝ_s (3), a_i (3), e_i (3), f_u,i, E_p,ii, f_p,i, d_i (3), J_Ws·Ω_i, P·a_i (3), the
        normalisation), all in SI units; the rotor momentum is h_i = J_Ws·Ω_i·ĝ_s.
    """
    s0x, s0y, s0z, t0x, t0y, t0z, nx, ny, nz = axes
    JWs, C1, C2, C3, JTg, kJ, sqN_JWs, Omin, P11, P12, P13, P22, P23, P33 = consts
    c = cos(gamma)
    s = sin(gamma)
    gsx = c * s0x + s * t0x
    gsy = c * s0y + s * t0y
    gsz = c * s0z + s * t0z
    gtx = c * t0x - s * s0x
    gty = c * t0y - s * s0y
    gtz = c * t0z - s * s0z
    ws = gsx * wx + gsy * wy + gsz * wz
    wt = gtx * wx + gty * wy + gtz * wz
    wg = nx * wx + ny * wy + nz * wz
    JO = JWs * Omega
    ca = C1 * wt
    cb = C2 * ws + JO
    ax = gsx * ca + gtx * cb
    ay = gsy * ca + gty * cb
    az = gsz * ca + gtz * cb
    fu = kJ * gamma_dot - JTg * (nx * ox + ny * oy + nz * oz) + (C3 * ws + JO) * wt
    aO = abs(Omega)
    return (
        gsx,
        gsy,
        gsz,
        ax,
        ay,
        az,
        ax + kJ * nx,
        ay + kJ * ny,
        az + kJ * nz,
        fu,
        2.0 * kJ * gamma_dot - fu,
        kJ * gamma_dot * gamma_dot,
        JO * (gtx * wg - nx * wt),
        JO * (gty * wg - ny * wt),
        JO * (gtz * wg - nz * wt),
        JO,
        P11 * ax + P12 * ay + P13 * az,
        P12 * ax + P22 * ay + P23 * az,
        P13 * ax + P23 * ay + P33 * az,
        1.0 / (sqN_JWs * (aO if aO > Omin else Omin)),
    )


def gimbal_interval(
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
    u = kJ·γ̇_ref − f_u (eq. 14): |u| ≤ u_max; |γ̇·u| ≤ p_max; if c = h/J_Tg > 0, the end-of-tick
    power c·u² + b·u within ±p_max (roots in their cancellation-free forms); then, in γ̇_ref,
    |E_p·γ̇_ref − f_p| ≤ p_max (eq. 16-17) if it intersects, else dropped.

    Args:
        gd: Measured γ̇_i, rad/s.
        fu: f_u,i of eq. (14), N·m.
        Ep: E_p,ii of eq. (17).
        fp: f_p,i of eq. (17), W.
        kJ: E_u,ii = J_Tg·k_γ̇.
        u_max: Torque limit, N·m.
        p_max: Power limit, W.
        c: power_horizon_s / J_Tg.
        use_true: Apply the true-power bounds.
        use_lin: Apply the linearised-power bound.

    Returns:
        (lo, hi, u_lo, u_hi, dropped): γ̇_ref,i ∈ [lo, hi] rad/s, u_i ∈ [u_lo, u_hi] N·m.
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
            sD = sqrt(b * b + 4.0 * c * p_max)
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
                    e = -2.0 * p_max / (b + sqrt(D2))
                    if e > ulo:
                        ulo = e
                else:
                    e = 2.0 * p_max / (sqrt(D2) - b)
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


def box_qp2(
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
    eq. (19) gives for the KKT active set). The KKT conditions are then checked on the gradient
    Mx − q, coordinate by coordinate, to the relative tolerance ``tol``.

    Returns:
        (x1, x2, kkt_ok).
    """
    if not (lo1 <= x1 <= hi1 and lo2 <= x2 <= hi2):
        xu1, xu2 = x1, x2
        best = inf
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
    g = a1 + b1 - q1
    t = tol * (abs(a1) + abs(b1) + abs(q1)) + 1e-300
    # KKT per coordinate: g ≤ 0 at the upper bound, g ≥ 0 at the lower, g = 0 inside.
    if not (g <= t if x1 == hi1 else (g >= -t if x1 == lo1 else abs(g) <= t)):
        return x1, x2, False
    a2 = M12 * x1
    b2 = M22 * x2
    g = a2 + b2 - q2
    t = tol * (abs(a2) + abs(b2) + abs(q2)) + 1e-300
    return x1, x2, (g <= t if x2 == hi2 else (g >= -t if x2 == lo2 else abs(g) <= t))
