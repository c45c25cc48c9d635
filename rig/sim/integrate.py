"""Fixed-step fourth-order Runge-Kutta for plants written as ``f(t, x, u, params) -> ẋ``.

No scipy here: the control loop holds the input over each tick (zero-order hold) and the plant
is smooth in between, so classic RK4 with a few sub-steps per tick is accurate (its error per
tick scales with the fifth power of the sub-step) and deterministic.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import numpy as np
import numpy.typing as npt

__all__ = ["Dynamics", "integrate_hold", "rk4_step"]

FloatArray = npt.NDArray[np.float64]
P = TypeVar("P")

#: A plant: ẋ = f(t, x, u, params).
Dynamics = Callable[[float, FloatArray, FloatArray, P], FloatArray]


def rk4_step(
    f: Dynamics[P], t: float, x: FloatArray, u: FloatArray, params: P, dt: float
) -> FloatArray:
    """Advance x by one RK4 step of length dt with the input u held.

    Args:
        f: The plant.
        t: Time at the start of the step, s.
        x: State at t.
        u: Input, held over the step.
        params: Plant parameters.
        dt: Step, s.

    Returns:
        The state at t + dt (a new array).
    """
    h = 0.5 * dt
    k1 = f(t, x, u, params)
    k2 = f(t + h, x + h * k1, u, params)
    k3 = f(t + h, x + h * k2, u, params)
    k4 = f(t + dt, x + dt * k3, u, params)
    out: FloatArray = x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    return out


def integrate_hold(
    f: Dynamics[P],
    t0: float,
    x0: FloatArray,
    u: FloatArray,
    params: P,
    dt: float,
    substeps: int,
) -> FloatArray:
    """Integrate over [t0, t0 + dt] with u held, in ``substeps`` equal RK4 steps.

    Args:
        f: The plant.
        t0: Start time, s.
        x0: State at t0.
        u: Input, held.
        params: Plant parameters.
        dt: Interval, s (> 0).
        substeps: Number of RK4 steps (≥ 1).

    Returns:
        The state at t0 + dt.

    Raises:
        ValueError: If dt ≤ 0 or substeps < 1.
    """
    if not dt > 0.0 or substeps < 1:
        raise ValueError(f"need dt > 0 and substeps >= 1, got dt={dt}, substeps={substeps}")
    h = dt / substeps
    x = x0
    for i in range(substeps):
        x = rk4_step(f, t0 + i * h, x, u, params, h)
    return x
