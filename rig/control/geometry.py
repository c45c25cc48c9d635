"""Geometry of a CMG array: gimbal axes, spin axes at γ = 0, and the tracked moment subspace.

Sign convention (Schaub; ``docs/architecture.md``): ĝ_t = ĝ_g × ĝ_s and γ is right-handed about
ĝ_g, so with ĝ_t0 := ĝ_g × ĝ_s0

    ĝ_s(γ) = cos γ·ĝ_s0 + sin γ·ĝ_t0,    ĝ_t(γ) = −sin γ·ĝ_s0 + cos γ·ĝ_t0.

All vectors are in the body frame (the pendulum or the wearer's torso).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

__all__ = ["CmgGeometry", "Vec3", "backpack_geometry", "rig_geometry"]

Vec3 = tuple[float, float, float]
FloatArray = npt.NDArray[np.float64]

_ORTHO_TOL = 1e-9


def _unit(v: Vec3, what: str) -> Vec3:
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"{what} {v} has no direction")
    return (v[0] / n, v[1] / n, v[2] / n)


class CmgGeometry(BaseModel):
    """Axes of N single-gimbal CMGs and the subspace in which the moment is tracked.

    Vectors are normalised on construction. The tracked axes are orthonormalised (Gram-Schmidt).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    gimbal_axes: tuple[Vec3, ...] = Field(description="ĝ_g,i, one per CMG (body frame).")
    spin_axes_0: tuple[Vec3, ...] = Field(
        description="ĝ_s,i at γ_i = 0, one per CMG, each normal to its gimbal axis."
    )
    tracked_axes: tuple[Vec3, ...] = Field(
        description="One to three independent vectors spanning the tracked moment subspace; the "
        "measures (eq. 4-8) and, with moment_cost='tracked', eq. (11) use the projection on it."
    )

    @field_validator("gimbal_axes", "spin_axes_0")
    @classmethod
    def _unit_axes(cls, v: tuple[Vec3, ...]) -> tuple[Vec3, ...]:
        return tuple(_unit(a, "axis") for a in v)

    @field_validator("tracked_axes")
    @classmethod
    def _orthonormal(cls, v: tuple[Vec3, ...]) -> tuple[Vec3, ...]:
        if not 1 <= len(v) <= 3:
            raise ValueError(f"need 1 to 3 tracked axes, got {len(v)}")
        basis: list[Vec3] = []
        for a in v:
            w = np.asarray(a, dtype=float)
            for b in basis:
                w = w - float(np.dot(w, b)) * np.asarray(b)
            if float(np.linalg.norm(w)) < 1e-9 * max(1.0, float(np.linalg.norm(a))):
                raise ValueError(f"tracked axes {v} are not independent")
            basis.append(_unit((float(w[0]), float(w[1]), float(w[2])), "tracked axis"))
        return tuple(basis)

    @model_validator(mode="after")
    def _check_pairs(self) -> CmgGeometry:
        if len(self.gimbal_axes) == 0 or len(self.gimbal_axes) != len(self.spin_axes_0):
            raise ValueError(
                f"need one spin axis per gimbal axis and at least one CMG; got "
                f"{len(self.gimbal_axes)} gimbal axes and {len(self.spin_axes_0)} spin axes"
            )
        for i, (a, b) in enumerate(zip(self.gimbal_axes, self.spin_axes_0, strict=True)):
            if abs(float(np.dot(a, b))) > _ORTHO_TOL:
                raise ValueError(f"CMG {i}: spin axis {b} is not normal to gimbal axis {a}")
        return self

    @property
    def N(self) -> int:
        """Number of CMGs."""
        return len(self.gimbal_axes)

    @property
    def tracked_rank(self) -> int:
        """Dimension m of the tracked subspace (1 to 3)."""
        return len(self.tracked_axes)

    def g_g(self) -> FloatArray:
        """Return the gimbal axes ĝ_g as columns, shape (3, N)."""
        return np.array(self.gimbal_axes, dtype=float).T

    def g_s0(self) -> FloatArray:
        """Return the spin axes at γ = 0, ĝ_s0, as columns, shape (3, N)."""
        return np.array(self.spin_axes_0, dtype=float).T

    def g_t0(self) -> FloatArray:
        """Return the transverse axes at γ = 0, ĝ_t0 = ĝ_g × ĝ_s0, as columns, shape (3, N)."""
        return np.cross(self.g_g().T, self.g_s0().T).T

    def tracked_basis(self) -> FloatArray:
        """Return an orthonormal basis Q of the tracked subspace as columns, shape (3, m)."""
        return np.array(self.tracked_axes, dtype=float).T

    def tracked_projection(self) -> FloatArray:
        """Return the projection P = Q·Qᵀ on the tracked subspace, shape (3, 3)."""
        Q = self.tracked_basis()
        P: FloatArray = Q @ Q.T
        return P


def rig_geometry() -> CmgGeometry:
    """Return the rig's geometry (N = 1; ``docs/architecture.md``).

    ĝ_g = +z (vertical, pendulum upright), ĝ_s(0) = +x, so ĝ_t(0) = +y; the tracked axis is +x,
    the pendulum's pivot axis. γ = 0 is the saturation singularity of a positive command, γ = π the
    anti-saturation one; α = +1 drives the gimbal from π through 3π/2 (ĝ_t = +x) to 2π.

    Returns:
        The geometry.
    """
    return CmgGeometry(
        gimbal_axes=((0.0, 0.0, 1.0),),
        spin_axes_0=((1.0, 0.0, 0.0),),
        tracked_axes=((1.0, 0.0, 0.0),),
    )


def backpack_geometry() -> CmgGeometry:
    """Return the paper's N = 2 backpack geometry (body axes x = u anterior, y = v left, z = w up).

    Both gimbal axes are along the wearer's longitudinal axis w = +z, so both spin axes stay in the
    axial (u, v) plane and every alignment with a fall-axis (v) command can be reached. Both spin
    axes are +v at γ = 0: γ = (0, 0) is the saturation singularity of a +v command (h_i ∥ +v, as on
    the rig) and γ = (π, π) the anti-saturation one (Fig. 2b), from which α = (−1, +1) scissors the
    gimbals apart, both halves then adding moment along +v. Tracked subspace: the axial plane.

    Returns:
        The geometry.
    """
    return CmgGeometry(
        gimbal_axes=((0.0, 0.0, 1.0), (0.0, 0.0, 1.0)),
        spin_axes_0=((0.0, 1.0, 0.0), (0.0, 1.0, 0.0)),
        tracked_axes=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    )
