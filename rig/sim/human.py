"""The falling human of the paper's simulation (Sec. V.A), with N CMGs on the torso.

A rigid 3-DOF inverted pendulum on one foot carries N parallel-gimbal CMGs.

Frames. Inertial 𝒩 = {x̂, ŷ, ẑ} with ẑ up and the pivot (the foot) at the origin; body ℬ = {û, v̂, ŵ}
(anterior, left, longitudinal; Fig. 4a), the CMG geometry's x, y, z. The attitude is the unit
quaternion q = (w, x, y, z) that maps body to inertial vectors (v_𝒩 = R(q)·v_ℬ); it is integrated
as a quaternion and only reported as Euler 3-2-3 angles θ = [θ₁, θ₂, θ₃],
R = R_z(θ₁)·R_y(θ₂)·R_z(θ₃), which are singular upright (θ₂ = 0; PAPER-NOTES 13).

Human (Table I 'sim'). The centre of mass lies on the longitudinal axis at h_H above the pivot.
J_H = diag(69, 69, 3.15) kg m² is taken about the **pivot** (:data:`INERTIA_ABOUT_DEFAULT`): a
70 kg body with its centre of mass at 0.85 m has m·h² = 50.6 kg m², leaving 18.4 kg m² about the
centre of mass, which is what a 1.7 m slender body gives (m·L²/12 = 16.9 kg m²); read about the
centre of mass instead, the pivot inertia would be 119.6 kg m², a radius of gyration of 1.31 m,
implausible for a standing adult. ``inertia_about="com"`` adds m·h² to J_u and J_v (parallel axes;
the pivot lies on the w axis, so J_w is the same either way).

CMGs (Sec. II, PAPER-NOTES 1). Schaub's convention, ĝ_t = ĝ_g × ĝ_s, γ right-handed about ĝ_g. The
moment on the CMG assembly is eq. (1)-(2), M = A·γ̇ + B·γ̈ + d with ω the torso rate in body axes,
and the torso receives −M. As in the paper, the assembly's rigid-body terms are left to the human
(its mass and inertia are part of J_H), so the torso obeys

    J_H·ω̇ + ω × (J_H·ω) = τ_g − M,        τ_g = (h_H·ŵ) × (−m_H·g·ẑ)  (body axes).

This module computes A, d and the gimbal torque of eq. (3) with its own arithmetic, independently
of :mod:`rig.control.model` (the tests compare the two). Rotor speeds are constant (fixed-speed
CMGs; Ω of Table I). With J_T,s = J_T,t this M is exactly the rate of change of
H_c = Σ J_W,s·Ω_i·ĝ_s,i + J_T,g·γ̇_i·ĝ_g,i, so L = R·(J_H·ω + H_c) then changes only by the gravity
moment (:func:`angular_momentum`; gravity's moment is horizontal, so L_z is conserved).

Gimbals (the control input, :data:`GimbalModel`):

- ``"accel"`` (default): the gimbals follow the commanded acceleration exactly, held over the
  tick: u = γ̈, the law's γ̈ = k_γ̇·(γ̇_ref − γ̇) of eq. (9) evaluated at the sample. Eq. (1) names γ̈
  the control input; the gimbal motor torque is then what eq. (3) requires (logged, not limited).
- ``"rate"``: an ideal rate loop: u = γ̇_ref held, γ̈ = k_γ̇·(γ̇_ref − γ̇(t)) continuously (eq. 9
  inside the tick).
- ``"torque"``: u = gimbal motor torque held; γ̈ follows from eq. (3), solved together with the
  torso's equation (eq. 3 has ĝ_gᵀ·ω̇, and ω̇ has B·γ̈).

State x = [q_w, q_x, q_y, q_z, ω_u, ω_v, ω_w, γ_1..γ_N, γ̇_1..γ̇_N]; the plant is the pure function
:func:`dynamics` ``(t, x, u, params) -> ẋ`` and :mod:`rig.sim.integrate` steps it with RK4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from rig.control.geometry import CmgGeometry
from rig.control.params import ControlParams, HumanParams

__all__ = [
    "G_M_S2",
    "INERTIA_ABOUT_DEFAULT",
    "GimbalModel",
    "InertiaAbout",
    "PlantOutputs",
    "PlantParams",
    "angular_momentum",
    "cmg_moment",
    "dynamics",
    "euler323_from_matrix",
    "euler323_from_quat",
    "euler323_rate_2",
    "fall_axis",
    "gimbal_torque",
    "human_inertia",
    "initial_state",
    "make_plant_params",
    "matrix_from_euler323",
    "matrix_from_quat",
    "outputs",
    "pendulum_energy",
    "quat_from_euler323",
    "quat_multiply",
    "split_state",
]

FloatArray = npt.NDArray[np.float64]

#: Standard gravity, m/s².
G_M_S2 = 9.80665

GimbalModel = Literal["accel", "rate", "torque"]
InertiaAbout = Literal["pivot", "com"]

#: Reference point of Table I's J_H (PAPER-NOTES 13): see the module docstring for the reason.
INERTIA_ABOUT_DEFAULT: InertiaAbout = "pivot"


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Everything the plant needs, resolved (SI units, body axes).

    Attributes:
        J_H: Human (plus device) inertia about the pivot, kg m², (3, 3).
        J_H_inv: Its inverse, (3, 3).
        m_kg: Human mass.
        h_m: Height of the centre of mass above the pivot, along ŵ.
        g_m_s2: Gravity (0 switches it off).
        N: Number of CMGs.
        J_Ws: Flywheel inertia about ĝ_s, kg m².
        J_Ts: Gimbal + flywheel inertia about ĝ_s, kg m².
        J_Tt: Gimbal + flywheel inertia about ĝ_t, kg m².
        J_Tg: Gimbal + flywheel inertia about ĝ_g, kg m².
        Omega: Rotor speeds Ω_i, rad/s, (N,) (constant).
        k_gamma_dot: Rate-loop gain k_γ̇ of eq. (9), 1/s (``"rate"`` model only).
        g_g: Gimbal axes ĝ_g,i as columns, (3, N).
        g_s0: Spin axes at γ = 0 as columns, (3, N).
        g_t0: ĝ_g × ĝ_s0 as columns, (3, N).
        gimbal_model: What the input u is (see the module docstring).
    """

    J_H: FloatArray
    J_H_inv: FloatArray
    m_kg: float
    h_m: float
    g_m_s2: float
    N: int
    J_Ws: float
    J_Ts: float
    J_Tt: float
    J_Tg: float
    Omega: FloatArray
    k_gamma_dot: float
    g_g: FloatArray
    g_s0: FloatArray
    g_t0: FloatArray
    gimbal_model: GimbalModel

    @property
    def state_size(self) -> int:
        """Length of the state vector, 7 + 2N."""
        return 7 + 2 * self.N


def human_inertia(human: HumanParams, inertia_about: InertiaAbout) -> FloatArray:
    """Return J_H about the pivot, kg m², (3, 3).

    Args:
        human: Table I's human rows.
        inertia_about: Where Table I's J_H is taken: ``"pivot"`` (as is) or ``"com"`` (then
            m·h² is added to J_u and J_v by the parallel-axis theorem).

    Returns:
        The diagonal inertia about the pivot in body axes.
    """
    extra = human.m_H * human.h_H**2 if inertia_about == "com" else 0.0
    return np.diag([human.J_H_u + extra, human.J_H_v + extra, human.J_H_w])


def make_plant_params(
    control: ControlParams,
    human: HumanParams,
    geometry: CmgGeometry,
    *,
    inertia_about: InertiaAbout = INERTIA_ABOUT_DEFAULT,
    g_m_s2: float = G_M_S2,
    Omega_rad_s: float | None = None,
    gimbal_model: GimbalModel = "accel",
) -> PlantParams:
    """Resolve the plant parameters from Table I's columns and the CMG geometry.

    Args:
        control: CMG inertias, rotor speed and k_γ̇ (Table I 'sim').
        human: The human rows of Table I.
        geometry: Gimbal and spin axes (body frame).
        inertia_about: Reference point of ``human``'s J_H.
        g_m_s2: Gravity, m/s² (≥ 0).
        Omega_rad_s: Rotor speed of every CMG (default ``control.Omega_rad_s``; 0 stops them).
        gimbal_model: ``"accel"``, ``"rate"`` or ``"torque"``.

    Returns:
        The parameters.

    Raises:
        ValueError: If N disagrees between ``control`` and ``geometry``.
    """
    if geometry.N != control.N:
        raise ValueError(f"geometry has N = {geometry.N} CMGs, control params N = {control.N}")
    J_H = human_inertia(human, inertia_about)
    Omega = control.Omega_rad_s if Omega_rad_s is None else Omega_rad_s
    return PlantParams(
        J_H=J_H,
        J_H_inv=np.asarray(np.linalg.inv(J_H), dtype=np.float64),
        m_kg=human.m_H,
        h_m=human.h_H,
        g_m_s2=g_m_s2,
        N=geometry.N,
        J_Ws=control.J_Ws,
        J_Ts=control.J_Ts,
        J_Tt=control.J_Tt,
        J_Tg=control.J_Tg,
        Omega=np.full(geometry.N, float(Omega)),
        k_gamma_dot=control.k_gamma_dot,
        g_g=geometry.g_g(),
        g_s0=geometry.g_s0(),
        g_t0=geometry.g_t0(),
        gimbal_model=gimbal_model,
    )


# --- attitude ---------------------------------------------------------------------------------


def quat_multiply(a: FloatArray, b: FloatArray) -> FloatArray:
    """Return the Hamilton product a ⊗ b of quaternions (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def matrix_from_quat(q: FloatArray) -> FloatArray:
    """Return R(q), body to inertial, (3, 3), for a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array(
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ]
    )


def matrix_from_euler323(theta: FloatArray) -> FloatArray:
    """Return R = R_z(θ₁)·R_y(θ₂)·R_z(θ₃) (body to inertial), (3, 3).

    Args:
        theta: Euler 3-2-3 angles [θ₁, θ₂, θ₃], rad.
    """
    c1, c2, c3 = np.cos(theta)
    s1, s2, s3 = np.sin(theta)
    return np.array(
        [
            [c1 * c2 * c3 - s1 * s3, -c1 * c2 * s3 - s1 * c3, c1 * s2],
            [s1 * c2 * c3 + c1 * s3, -s1 * c2 * s3 + c1 * c3, s1 * s2],
            [-s2 * c3, s2 * s3, c2],
        ]
    )


def quat_from_euler323(theta: FloatArray) -> FloatArray:
    """Return the unit quaternion of Euler 3-2-3 angles: q_z(θ₁) ⊗ q_y(θ₂) ⊗ q_z(θ₃).

    Args:
        theta: [θ₁, θ₂, θ₃], rad.

    Returns:
        q = (w, x, y, z) with w ≥ 0.
    """
    h1, h2, h3 = 0.5 * np.asarray(theta, dtype=float)
    qz1 = np.array([math.cos(h1), 0.0, 0.0, math.sin(h1)])
    qy2 = np.array([math.cos(h2), 0.0, math.sin(h2), 0.0])
    qz3 = np.array([math.cos(h3), 0.0, 0.0, math.sin(h3)])
    q = quat_multiply(quat_multiply(qz1, qy2), qz3)
    return q if q[0] >= 0.0 else -q


def euler323_from_matrix(R: FloatArray) -> FloatArray:
    """Return Euler 3-2-3 angles [θ₁, θ₂, θ₃] of a rotation matrix (body to inertial).

    θ₂ ∈ [0, π]; θ₁, θ₃ ∈ (−π, π]. At θ₂ = 0 or π only θ₁ ± θ₃ is defined (the representation's
    singularity): θ₃ is then reported as 0.

    Args:
        R: Rotation matrix, (3, 3).

    Returns:
        The angles, rad, (3,).
    """
    s2 = math.hypot(float(R[0, 2]), float(R[1, 2]))
    theta2 = math.atan2(s2, float(R[2, 2]))
    if s2 > 1e-12:
        theta1 = math.atan2(float(R[1, 2]), float(R[0, 2]))
        theta3 = math.atan2(float(R[2, 1]), -float(R[2, 0]))
    else:
        theta1 = math.atan2(float(R[1, 0]), float(R[0, 0]))
        theta3 = 0.0
    return np.array([theta1, theta2, theta3])


def euler323_from_quat(q: FloatArray) -> FloatArray:
    """Return Euler 3-2-3 angles of a quaternion (see :func:`euler323_from_matrix`)."""
    return euler323_from_matrix(matrix_from_quat(q / np.linalg.norm(q)))


def euler323_rate_2(theta: FloatArray, omega: FloatArray) -> float:
    """Return θ̇₂ from the body rate: θ̇₂ = sin θ₃·ω_u + cos θ₃·ω_v (regular even upright).

    Args:
        theta: Euler 3-2-3 angles, rad, (3,).
        omega: Body rate, rad/s, (3,).

    Returns:
        θ̇₂, rad/s.
    """
    return float(math.sin(theta[2]) * omega[0] + math.cos(theta[2]) * omega[1])


# --- state ------------------------------------------------------------------------------------


def split_state(x: FloatArray, N: int) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Return views (q (4,), ω (3,), γ (N,), γ̇ (N,)) into a state vector."""
    return x[0:4], x[4:7], x[7 : 7 + N], x[7 + N : 7 + 2 * N]


def initial_state(
    theta0_rad: FloatArray, omega0_rad_s: FloatArray, gamma0: FloatArray, gamma_dot0: FloatArray
) -> FloatArray:
    """Return the state vector for an attitude (Euler 3-2-3), a body rate and gimbal states.

    Args:
        theta0_rad: Initial [θ₁, θ₂, θ₃], rad.
        omega0_rad_s: Initial body rate, rad/s, (3,).
        gamma0: Initial gimbal angles, rad, (N,).
        gamma_dot0: Initial gimbal rates, rad/s, (N,).

    Returns:
        x, (7 + 2N,).
    """
    return np.concatenate(
        [
            quat_from_euler323(np.asarray(theta0_rad, dtype=float)),
            np.asarray(omega0_rad_s, dtype=float),
            np.asarray(gamma0, dtype=float),
            np.asarray(gamma_dot0, dtype=float),
        ]
    )


def fall_axis(x: FloatArray, P: PlantParams) -> FloatArray:
    """Return the unit direction (body axes) of gravity's toppling moment on the human.

    The CMG moment on the assembly that arrests the fall points the same way: the human receives
    −M, which then opposes gravity.

    Raises:
        ValueError: If the human is exactly upright (no toppling moment).
    """
    tau = _gravity_moment(matrix_from_quat(x[0:4]), P.m_kg * P.h_m * max(P.g_m_s2, 1.0))
    n = float(np.linalg.norm(tau))
    if n < 1e-12:
        raise ValueError("the human is upright: gravity has no toppling moment")
    out: FloatArray = tau / n
    return out


# --- the model --------------------------------------------------------------------------------


def _gravity_moment(R: FloatArray, mgh: float) -> FloatArray:
    # τ = (h·ŵ) × (−m·g·ẑ_ℬ), with ẑ_ℬ = Rᵀ·ẑ the up direction in body axes (third row of R)
    zx, zy = R[2, 0], R[2, 1]
    return np.array([mgh * zy, -mgh * zx, 0.0])


def _cmg_terms(
    gamma: FloatArray, omega: FloatArray, P: PlantParams
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Return A (3, N), d (3,), ĝ_s (3, N), ω_s (N,), ω_t (N,) of eq. (2)."""
    c = np.cos(gamma)
    s = np.sin(gamma)
    g_s = P.g_s0 * c + P.g_t0 * s
    g_t = P.g_t0 * c - P.g_s0 * s
    w_s = omega @ g_s
    w_t = omega @ g_t
    w_g = omega @ P.g_g
    h = P.J_Ws * P.Omega
    A = g_s * ((P.J_Ts - P.J_Tt + P.J_Tg) * w_t) + g_t * ((P.J_Ts - P.J_Tt - P.J_Tg) * w_s + h)
    d = g_t @ (h * w_g) - P.g_g @ (h * w_t)
    return A, d, g_s, w_s, w_t


def _accelerations(
    x: FloatArray, u: FloatArray, P: PlantParams
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Return (ω̇, γ̈, M, R) for state x and held input u."""
    N = P.N
    q, omega, gamma, gamma_dot = split_state(x, N)
    R = matrix_from_quat(q)
    tau_g = _gravity_moment(R, P.m_kg * P.g_m_s2 * P.h_m)
    A, d, _, w_s, w_t = _cmg_terms(gamma, omega, P)
    Jw = P.J_H @ omega
    w1, w2, w3 = omega
    gyro = np.array([w2 * Jw[2] - w3 * Jw[1], w3 * Jw[0] - w1 * Jw[2], w1 * Jw[1] - w2 * Jw[0]])
    rhs = tau_g - gyro - A @ gamma_dot - d
    model = P.gimbal_model
    if model == "torque":
        # eq. (3): J_Tg·γ̈ = u + (J_Ts − J_Tt)·ω_s·ω_t + J_Ws·Ω·ω_t − J_Tg·ĝ_gᵀ·ω̇
        #                =: J_Tg·(c − ĝ_gᵀ·ω̇)
        c = (u + (P.J_Ts - P.J_Tt) * w_s * w_t + P.J_Ws * P.Omega * w_t) / P.J_Tg
        K = P.J_H - P.J_Tg * (P.g_g @ P.g_g.T)
        omega_dot: FloatArray = np.asarray(
            np.linalg.solve(K, rhs - P.J_Tg * (P.g_g @ c)), dtype=np.float64
        )
        gamma_ddot = c - P.g_g.T @ omega_dot
    else:
        gamma_ddot = u if model == "accel" else P.k_gamma_dot * (u - gamma_dot)
        omega_dot = P.J_H_inv @ (rhs - P.J_Tg * (P.g_g @ gamma_ddot))
    M = A @ gamma_dot + P.J_Tg * (P.g_g @ gamma_ddot) + d
    return omega_dot, gamma_ddot, M, R


def dynamics(t: float, x: FloatArray, u: FloatArray, P: PlantParams) -> FloatArray:
    """Return ẋ of the human with its CMGs: the plant as a pure function (python-control style).

    Args:
        t: Time, s (unused: the plant is time-invariant).
        x: State [q (4), ω (3), γ (N), γ̇ (N)].
        u: Gimbal input, (N,): γ̈ (rad/s²), γ̇_ref (rad/s) or motor torque (N·m), per
            ``P.gimbal_model``.
        P: Plant parameters.

    Returns:
        ẋ, same shape as x.
    """
    N = P.N
    omega_dot, gamma_ddot, _, _ = _accelerations(x, u, P)
    qw, qx, qy, qz = x[0:4]
    w1, w2, w3 = x[4:7]
    xdot = np.empty_like(x)
    # q̇ = ½·q ⊗ (0, ω), ω in body axes
    xdot[0] = -0.5 * (qx * w1 + qy * w2 + qz * w3)
    xdot[1] = 0.5 * (qw * w1 + qy * w3 - qz * w2)
    xdot[2] = 0.5 * (qw * w2 + qz * w1 - qx * w3)
    xdot[3] = 0.5 * (qw * w3 + qx * w2 - qy * w1)
    xdot[4:7] = omega_dot
    xdot[7 : 7 + N] = x[7 + N : 7 + 2 * N]
    xdot[7 + N : 7 + 2 * N] = gamma_ddot
    return xdot


def cmg_moment(x: FloatArray, gamma_ddot: FloatArray, P: PlantParams) -> FloatArray:
    """Return the moment on the CMG assembly, eq. (1): M = A·γ̇ + B·γ̈ + d (body axes, N·m).

    The human receives −M.
    """
    q, omega, gamma, gamma_dot = split_state(x, P.N)
    A, d, _, _, _ = _cmg_terms(gamma, omega, P)
    M: FloatArray = A @ gamma_dot + P.J_Tg * (P.g_g @ gamma_ddot) + d
    return M


def gimbal_torque(
    x: FloatArray, gamma_ddot: FloatArray, omega_dot: FloatArray, P: PlantParams
) -> FloatArray:
    """Return the gimbal motor torques of eq. (3), N·m, (N,).

    u_i = J_Tg·(ĝ_g,iᵀ·ω̇ + γ̈_i) − (J_Ts − J_Tt)·ω_s,i·ω_t,i − J_Ws·Ω_i·ω_t,i.
    """
    _, omega, gamma, _ = split_state(x, P.N)
    _, _, _, w_s, w_t = _cmg_terms(gamma, omega, P)
    u: FloatArray = (
        P.J_Tg * (P.g_g.T @ omega_dot + gamma_ddot)
        - (P.J_Ts - P.J_Tt) * w_s * w_t
        - P.J_Ws * P.Omega * w_t
    )
    return u


@dataclass(frozen=True, slots=True)
class PlantOutputs:
    """What the plant does at one instant under a held input.

    Attributes:
        M: Moment on the CMG assembly (eq. 1), N·m, body axes, (3,); the human receives −M.
        gamma_ddot: Gimbal accelerations, rad/s², (N,).
        omega_dot: Torso angular acceleration, rad/s², body axes, (3,).
        u: Gimbal motor torques (eq. 3), N·m, (N,).
        p: Gimbal motor powers γ̇_i·u_i, W, (N,).
        theta: Euler 3-2-3 attitude, rad, (3,).
        theta_dot_2: θ̇₂, rad/s.
        lean_rad: Angle of the longitudinal axis from the vertical, rad.
        q_norm: ‖q‖ (1 up to the integration error; the state is never renormalised).
        L: Angular momentum about the pivot, inertial axes, N·m·s, (3,)
            (:func:`angular_momentum`).
    """

    M: FloatArray
    gamma_ddot: FloatArray
    omega_dot: FloatArray
    u: FloatArray
    p: FloatArray
    theta: FloatArray
    theta_dot_2: float
    lean_rad: float
    q_norm: float
    L: FloatArray


def outputs(t: float, x: FloatArray, u: FloatArray, P: PlantParams) -> PlantOutputs:
    """Return the plant's outputs at state x under the held input u (see :class:`PlantOutputs`).

    Args:
        t: Time, s (unused).
        x: State.
        u: Gimbal input (as for :func:`dynamics`).
        P: Plant parameters.
    """
    omega_dot, gamma_ddot, M, R = _accelerations(x, u, P)
    torque = gimbal_torque(x, gamma_ddot, omega_dot, P)
    gamma_dot = x[7 + P.N : 7 + 2 * P.N]
    theta = euler323_from_matrix(R)
    return PlantOutputs(
        M=M,
        gamma_ddot=gamma_ddot,
        omega_dot=omega_dot,
        u=torque,
        p=gamma_dot * torque,
        theta=theta,
        theta_dot_2=euler323_rate_2(theta, x[4:7]),
        lean_rad=math.acos(max(-1.0, min(1.0, float(R[2, 2])))),
        q_norm=float(np.linalg.norm(x[0:4])),
        L=angular_momentum(x, P),
    )


def angular_momentum(x: FloatArray, P: PlantParams) -> FloatArray:
    """Return L = R·(J_H·ω + Σ J_Ws·Ω_i·ĝ_s,i + J_Tg·γ̇_i·ĝ_g,i) about the pivot, inertial axes.

    dL/dt = R·τ_g exactly when J_Ts = J_Tt (then eq. 1 is the rate of change of the bracket's CMG
    part), so L_z is conserved (gravity's moment is horizontal) and, without gravity, all of L.
    For J_Ts ≠ J_Tt eq. (1) omits the assembly's rigid-body terms (Sec. II) and L drifts by
    O(J_T·ω).

    Args:
        x: State.
        P: Plant parameters.

    Returns:
        L, N·m·s, (3,).
    """
    q, omega, gamma, gamma_dot = split_state(x, P.N)
    _, _, g_s, _, _ = _cmg_terms(gamma, omega, P)
    body = P.J_H @ omega + g_s @ (P.J_Ws * P.Omega) + P.g_g @ (P.J_Tg * gamma_dot)
    L: FloatArray = matrix_from_quat(q) @ body
    return L


def pendulum_energy(x: FloatArray, P: PlantParams) -> float:
    """Return the human's mechanical energy ½·ωᵀ·J_H·ω + m·g·h·cos(lean), J (pivot at height 0)."""
    q, omega, _, _ = split_state(x, P.N)
    R = matrix_from_quat(q)
    return float(0.5 * omega @ P.J_H @ omega + P.m_kg * P.g_m_s2 * P.h_m * R[2, 2])
