"""Moment references M_ref(t): the paper's ramp-and-hold, a step and a sine.

A reference is configured by a typed spec (:class:`RampHoldSpec`, :class:`StepSpec`,
:class:`SineSpec`, told apart by ``kind``) and built by :func:`make_reference`. Evaluating writes
M_ref(t) into a preallocated (3,) array, with no allocation, so it can run every tick.

M_ref is the moment on the CMG assembly, with the sign of eq. (1); the body receives −M_ref.
The field names match the experiment profiles' ``[moment]`` table (``rate_nm_s``, ``peak_nm``,
``start_s``, ``frequency_hz``, ``direction``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Annotated, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, field_validator

__all__ = [
    "MomentReference",
    "RampHold",
    "RampHoldSpec",
    "ReferenceSpec",
    "Sine",
    "SineSpec",
    "Step",
    "StepSpec",
    "make_reference",
    "paper_ramp_exp",
    "paper_ramp_sim",
]

FloatArray = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]


def _unit(v: Vec3) -> Vec3:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"direction {v} must be a finite non-zero vector")
    return (v[0] / n, v[1] / n, v[2] / n)


class _Spec(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    direction: Vec3 = Field(
        default=(1.0, 0.0, 0.0),
        description="Direction of M_ref in the body frame; normalised (the rig tracks +x).",
    )
    start_s: float = Field(default=0.0, ge=0.0, description="Time before which M_ref = 0, s.")

    @field_validator("direction")
    @classmethod
    def _normalise(cls, v: Vec3) -> Vec3:
        return _unit(v)


class RampHoldSpec(_Spec):
    """Ramp at ``rate_nm_s`` from ``start_s`` until ``peak_nm``, then hold (Sec. V)."""

    kind: Literal["ramp"] = "ramp"
    rate_nm_s: float = Field(gt=0.0, description="Ramp rate, N·m/s (paper: 2800 sim, 280 rig).")
    peak_nm: float = Field(
        description="Held value, N·m (paper: 100 sim, 10 rig); its sign flips the direction."
    )


class StepSpec(_Spec):
    """M_ref = ``peak_nm``·direction from ``start_s`` on."""

    kind: Literal["step"] = "step"
    peak_nm: float = Field(description="Step height, N·m.")


class SineSpec(_Spec):
    """M_ref = (``offset_nm`` + ``peak_nm``·sin(2π·f·(t − start) + phase))·direction after start."""

    kind: Literal["sine"] = "sine"
    peak_nm: float = Field(description="Amplitude, N·m.")
    frequency_hz: float = Field(gt=0.0, description="Frequency, Hz.")
    phase_rad: float = Field(default=0.0, description="Phase at start_s, rad.")
    offset_nm: float = Field(default=0.0, description="Constant offset, N·m.")


#: Any reference spec; ``kind`` selects the type.
ReferenceSpec = Annotated[RampHoldSpec | StepSpec | SineSpec, Field(discriminator="kind")]


class MomentReference(ABC):
    """A moment reference M_ref(t) along a fixed direction."""

    def __init__(self, direction: Vec3, start_s: float) -> None:
        self._dx, self._dy, self._dz = _unit(direction)
        self._t0 = start_s

    @abstractmethod
    def magnitude(self, t: float) -> float:
        """Return the signed magnitude of M_ref along the direction at time ``t`` (s), N·m."""

    def evaluate(self, t: float, out: FloatArray) -> FloatArray:
        """Write M_ref(t) into ``out`` and return it.

        Args:
            t: Time, s.
            out: Preallocated float64 array of shape (3,), overwritten.

        Returns:
            ``out``, M_ref in N·m.
        """
        m = self.magnitude(t)
        out[0] = m * self._dx
        out[1] = m * self._dy
        out[2] = m * self._dz
        return out


class RampHold(MomentReference):
    """The paper's profile: ramp from ``start_s`` at ``rate_nm_s`` to ``peak_nm``, then hold.

    Args:
        spec: The ramp spec.
    """

    def __init__(self, spec: RampHoldSpec) -> None:
        super().__init__(spec.direction, spec.start_s)
        self._rate = spec.rate_nm_s
        self._peak = abs(spec.peak_nm)
        self._sign = -1.0 if spec.peak_nm < 0.0 else 1.0

    def magnitude(self, t: float) -> float:
        """Return sign(peak)·min(rate·(t − start), |peak|) for t ≥ start, else 0 (N·m)."""
        dt = t - self._t0
        if dt <= 0.0:
            return 0.0
        m = self._rate * dt
        return self._sign * (m if m < self._peak else self._peak)


class Step(MomentReference):
    """A step of ``peak_nm`` at ``start_s``.

    Args:
        spec: The step spec.
    """

    def __init__(self, spec: StepSpec) -> None:
        super().__init__(spec.direction, spec.start_s)
        self._peak = spec.peak_nm

    def magnitude(self, t: float) -> float:
        """Return ``peak_nm`` for t ≥ start, else 0 (N·m)."""
        return self._peak if t >= self._t0 else 0.0


class Sine(MomentReference):
    """A sine from ``start_s`` on.

    Args:
        spec: The sine spec.
    """

    def __init__(self, spec: SineSpec) -> None:
        super().__init__(spec.direction, spec.start_s)
        self._amp = spec.peak_nm
        self._w = 2.0 * math.pi * spec.frequency_hz
        self._phase = spec.phase_rad
        self._offset = spec.offset_nm

    def magnitude(self, t: float) -> float:
        """Return offset + amplitude·sin(ω·(t − start) + phase) for t ≥ start, else 0 (N·m)."""
        dt = t - self._t0
        if dt < 0.0:
            return 0.0
        return self._offset + self._amp * math.sin(self._w * dt + self._phase)


def make_reference(spec: RampHoldSpec | StepSpec | SineSpec) -> MomentReference:
    """Build the reference a spec describes.

    Args:
        spec: A ramp, step or sine spec.

    Returns:
        The reference.
    """
    if isinstance(spec, RampHoldSpec):
        return RampHold(spec)
    if isinstance(spec, StepSpec):
        return Step(spec)
    return Sine(spec)


def paper_ramp_exp() -> RampHoldSpec:
    """Return the rig's profile (Sec. V.B): 280 N·m/s to 10 N·m about +x, from t = 0."""
    return RampHoldSpec(rate_nm_s=280.0, peak_nm=10.0, direction=(1.0, 0.0, 0.0))


def paper_ramp_sim() -> RampHoldSpec:
    """Return the simulation's profile (Sec. V.A): 2800 N·m/s to 100 N·m about the fall axis +v.

    The sign that arrests a given fall is the simulation's business (the body receives −M_ref).
    """
    return RampHoldSpec(rate_nm_s=2800.0, peak_nm=100.0, direction=(0.0, 1.0, 0.0))
