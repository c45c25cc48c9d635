"""What the identified models predict, for the logged inputs of a run (pure numpy).

``rig report`` draws these against the measured response of an identification run, and the
mock's tests use them: the gimbal's rate under the logged torque, the rotor's speed under the
logged current.
"""

from __future__ import annotations

import numpy as np

from rig.identify.fit import FloatArray


def simulate_gimbal(u: FloatArray, gamma_dot0: float, dt: float, J: float, b: float, c: float,
                    latency: int = 0) -> FloatArray:
    """γ̇ of ``J γ̈ + b γ̇ + c sign γ̇ = u`` under the tick-by-tick torque ``u`` (held per tick).

    ``u`` acts ``latency`` ticks late; the rate sticks at zero where the torque cannot overcome
    the Coulomb friction (semi-implicit Euler; one value per tick, the first ``gamma_dot0``).
    """
    n = u.size
    uu = np.zeros(n)
    uu[latency:] = u[:n - latency] if latency else u
    out = np.empty(n)
    v = float(gamma_dot0)
    for k in range(n):
        out[k] = v
        a = uu[k]
        new = v + (a - b * v - c * np.sign(v)) / J * dt
        if v == 0.0:
            if abs(a) <= c:
                new = 0.0
            else:
                new = (a - np.sign(a) * c) / J * dt
        elif new * v < 0.0 and abs(a) <= c:
            new = 0.0
        v = new
    return out


def simulate_rotor(t: FloatArray, current: FloatArray, omega0: float, kt: float, J: float,
                   b: float, c: float) -> FloatArray:
    """Ω of ``J Ω̇ + b Ω + c sign Ω = K_t I`` at the sample times ``t`` (the current held)."""
    out = np.empty(t.size)
    om = float(omega0)
    for k in range(t.size):
        out[k] = om
        if k + 1 < t.size:
            h = float(t[k + 1] - t[k])
            om += (kt * current[k] - b * om - c * np.sign(om)) / J * h
    return out


def rms(a: FloatArray, b: FloatArray) -> float:
    """RMS of ``a − b`` over the samples where both are finite."""
    ok = np.isfinite(a) & np.isfinite(b)
    return float(np.sqrt(np.mean((a[ok] - b[ok]) ** 2))) if ok.any() else float("nan")
