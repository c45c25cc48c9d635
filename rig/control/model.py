"""CMG array model, eq. (1)-(3): gimbal frames, A, B, d, net moment, gimbal torque, power, momentum.

Plain numpy for any N and any geometry; clear rather than fast (the allocation step in
:mod:`rig.control.allocation` has its own allocation-free arithmetic for N ≤ 2, checked against
this model by the tests). Shapes: per-CMG vectors are (N,), body-frame vectors (3,), the gimbal
frame vectors are columns of (3, N) arrays.

Sign convention (PAPER-NOTES 1): ĝ_t = ĝ_g × ĝ_s, γ right-handed about ĝ_g; M of eq. (1) is the
moment on the CMG assembly, the body receives −M.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rig.control.geometry import CmgGeometry
from rig.control.params import ControlParams

__all__ = ["CmgArray", "GimbalFrames"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class GimbalFrames:
    """Gimbal-fixed unit vectors of every CMG (body frame), each of shape (3, N)."""

    g_s: FloatArray
    g_t: FloatArray
    g_g: FloatArray


class CmgArray:
    """N single-gimbal CMGs: the model of eq. (1)-(3).

    Args:
        params: Inertias and the rate gain (only the model fields are used here).
        geometry: Gimbal and spin axes; ``geometry.N`` must equal ``params.N``.

    Raises:
        ValueError: If the geometry and the parameters disagree on N.
    """

    def __init__(self, params: ControlParams, geometry: CmgGeometry) -> None:
        if geometry.N != params.N:
            raise ValueError(f"geometry has N = {geometry.N} CMGs, params have N = {params.N}")
        self.params = params
        self.geometry = geometry
        self.N = geometry.N
        self._g_g = geometry.g_g()
        self._g_s0 = geometry.g_s0()
        self._g_t0 = geometry.g_t0()

    def frames(self, gamma: FloatArray) -> GimbalFrames:
        """Return the gimbal frames ĝ_s, ĝ_t, ĝ_g at the gimbal angles (Fig. 1).

        Args:
            gamma: Gimbal angles γ, rad, shape (N,).

        Returns:
            The frames, each (3, N).
        """
        c = np.cos(gamma)
        s = np.sin(gamma)
        g_s = self._g_s0 * c + self._g_t0 * s
        g_t = -self._g_s0 * s + self._g_t0 * c
        return GimbalFrames(g_s=g_s, g_t=g_t, g_g=self._g_g.copy())

    @staticmethod
    def frame_rates(
        frames: GimbalFrames, omega: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return the gimbal-frame components ω_s, ω_t, ω_g of the body rate (eq. 2).

        Args:
            frames: Gimbal frames.
            omega: Body angular velocity ω, rad/s, shape (3,).

        Returns:
            (ω_s, ω_t, ω_g), each (N,), rad/s.
        """
        return frames.g_s.T @ omega, frames.g_t.T @ omega, frames.g_g.T @ omega

    def jacobians(
        self, gamma: FloatArray, Omega: FloatArray, omega: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return A, B and the parasitic moment d of eq. (2).

        Args:
            gamma: Gimbal angles γ, rad, (N,).
            Omega: Rotor speeds Ω, rad/s, (N,).
            omega: Body rate ω, rad/s, (3,).

        Returns:
            A (3, N) in N·m·s/rad, B (3, N) in kg·m², d (3,) in N·m.
        """
        p = self.params
        fr = self.frames(gamma)
        w_s, w_t, w_g = self.frame_rates(fr, omega)
        A = fr.g_s * ((p.J_Ts - p.J_Tt + p.J_Tg) * w_t) + fr.g_t * (
            (p.J_Ts - p.J_Tt - p.J_Tg) * w_s + p.J_Ws * Omega
        )
        B = p.J_Tg * fr.g_g
        d = p.J_Ws * ((fr.g_t * (Omega * w_g)).sum(axis=1) - (fr.g_g * (Omega * w_t)).sum(axis=1))
        return A, B, d

    def net_moment(
        self,
        gamma: FloatArray,
        gamma_dot: FloatArray,
        gamma_ddot: FloatArray,
        Omega: FloatArray,
        omega: FloatArray,
    ) -> FloatArray:
        """Return the net moment on the CMG assembly, eq. (1): M = A·γ̇ + B·γ̈ + d.

        Args:
            gamma: Gimbal angles, rad, (N,).
            gamma_dot: Gimbal rates γ̇, rad/s, (N,).
            gamma_ddot: Gimbal accelerations γ̈, rad/s², (N,).
            Omega: Rotor speeds, rad/s, (N,).
            omega: Body rate, rad/s, (3,).

        Returns:
            M, N·m, (3,). The body receives −M.
        """
        A, B, d = self.jacobians(gamma, Omega, omega)
        M: FloatArray = A @ gamma_dot + B @ gamma_ddot + d
        return M

    def gimbal_torque(
        self,
        gamma: FloatArray,
        gamma_ddot: FloatArray,
        Omega: FloatArray,
        omega: FloatArray,
        omega_dot: FloatArray,
    ) -> FloatArray:
        """Return the gimbal motor torques, eq. (3).

        u_i = J_Tg·(ĝ_g,iᵀ·ω̇ + γ̈_i) − (J_Ts − J_Tt)·ω_s,i·ω_t,i − J_Ws·Ω_i·ω_t,i.

        Args:
            gamma: Gimbal angles, rad, (N,).
            gamma_ddot: Gimbal accelerations, rad/s², (N,).
            Omega: Rotor speeds, rad/s, (N,).
            omega: Body rate, rad/s, (3,).
            omega_dot: Body angular acceleration ω̇, rad/s², (3,).

        Returns:
            u, N·m, (N,).
        """
        p = self.params
        fr = self.frames(gamma)
        w_s, w_t, _ = self.frame_rates(fr, omega)
        u: FloatArray = (
            p.J_Tg * (fr.g_g.T @ omega_dot + gamma_ddot)
            - (p.J_Ts - p.J_Tt) * w_s * w_t
            - p.J_Ws * Omega * w_t
        )
        return u

    @staticmethod
    def power(gamma_dot: FloatArray, u: FloatArray) -> FloatArray:
        """Return the gimbal motor powers p_i = γ̇_i·u_i (Sec. II), W, (N,)."""
        p: FloatArray = gamma_dot * u
        return p

    def rotor_momenta(self, gamma: FloatArray, Omega: FloatArray) -> FloatArray:
        """Return the rotor angular momenta h_i = J_Ws·Ω_i·ĝ_s,i as columns, N·m·s, (3, N)."""
        h: FloatArray = self.params.J_Ws * Omega * self.frames(gamma).g_s
        return h

    def momentum(self, gamma: FloatArray, Omega: FloatArray) -> FloatArray:
        """Return the net rotor momentum H = Σ h_i (Sec. III.A), N·m·s, (3,)."""
        H: FloatArray = self.rotor_momenta(gamma, Omega).sum(axis=1)
        return H
