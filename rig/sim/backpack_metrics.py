"""Headline numbers of a simulated run (pure numpy on the per-tick columns).

Definitions (also in ``docs/reproduction.md``). r̂ is the unit direction of M_ref (the fall axis),
M the moment on the CMG assembly (eq. 1; the human receives −M), "peak" the profile's held value.

* ``escape_time_10_s`` / ``escape_time_50_s``: first time M·r̂ reaches 10 % / 50 % of the peak
  (linear interpolation between ticks); None if never. The same names as the rig's metrics.
* ``ideal_time_10_s`` / ``ideal_time_50_s``: when M_ref itself reaches those levels (the ramp).
* ``escape_delay_10_s`` / ``escape_delay_50_s``: escape time minus ideal time: the delay that
  the singularity at the start adds.
* ``t_saturation_s``: first time every gimbal is within ``sat_band_rad`` of its saturation angle
  (h_i ∥ r̂); ``overshoot_rad``: largest excursion of a gimbal past its saturation angle after that,
  in its direction of travel on arrival; ``t_overshoot_s``: when that excursion peaks;
  ``gamma_dot_sign_changes_after_sat``: sign changes of the gimbal rates after arrival (outside
  ±``rate_deadband_rad_s``), summed over the gimbals: oscillation at saturation.
* ``rms_error_nm``: RMS over the moment profile (from ``start_s``, the ramp's start, to the end)
  of the tracking error in the command direction, r̂·(M_ref − M): the rig's definition
  (:mod:`rig.experiments.metrics`), one name for one number (:mod:`rig.telemetry.metric_defs`);
  ``rms_error_to_sat_nm``: the same until ``t_saturation_s``; ``rms_error_axial_nm``: RMS over
  the profile of the axial-plane error ‖P·(M_ref − M)‖ (P the projection on the axial plane,
  span(û, v̂)), which adds the cross-axis part; ``cross_axis_rms_nm``: RMS over the run of the
  axial component of M normal to r̂ (the moment the human receives about the wrong axis).
* ``peak_u_nm``, ``peak_p_w``: largest |u_i| and |p_i| over the gimbals (u of eq. 3, p = γ̇·u).
* ``energy_j``: ∫ Σ|p_i| dt (no regeneration); ``net_work_j``: ∫ Σ p_i dt.
* ``active_time_s``: time during which some |γ̇_i| > ``active_rate_rad_s``; ``mean_power_w``:
  ``energy_j / active_time_s`` (the paper's "on average 16 W when the gimbals are active").
* ``theta2_max_deg``: largest lean θ₂; ``t_arrest_s``: first time θ̇₂ comes back to ≤ 0 after the
  fall started (θ̇₂ > 0): the fall is arrested; ``fall_arrested``: 1.0 if that happened, else 0.0;
  ``theta2_at_arrest_deg``; ``theta2_end_deg``, ``theta_dot2_end_rad_s``: the human at the end.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

__all__ = ["backpack_metrics", "crossing_time", "wrap_pi"]

FloatArray = npt.NDArray[np.float64]


def wrap_pi(x: FloatArray) -> FloatArray:
    """Wrap angles to (−π, π]."""
    out: FloatArray = -(np.mod(-np.asarray(x, dtype=float) + math.pi, 2.0 * math.pi) - math.pi)
    return out


def crossing_time(t: FloatArray, y: FloatArray, level: float) -> float | None:
    """Return the first time y reaches ``level`` from below, linearly interpolated.

    Args:
        t: Times, s, increasing.
        y: Samples.
        level: The level.

    Returns:
        The time, or None if y never reaches it.
    """
    hit = np.flatnonzero(y >= level)
    if hit.size == 0:
        return None
    i = int(hit[0])
    if i == 0:
        return float(t[0])
    y0, y1 = float(y[i - 1]), float(y[i])
    frac = (level - y0) / (y1 - y0) if y1 != y0 else 1.0
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def _per_gimbal(cols: Mapping[str, FloatArray], base: str) -> FloatArray:
    names = sorted(
        (c for c in cols if c.startswith(base + "_") and c[len(base) + 1 :].isdigit()),
        key=lambda c: int(c[len(base) + 1 :]),
    )
    return np.vstack([cols[c] for c in names])


def backpack_metrics(
    cols: Mapping[str, FloatArray],
    *,
    reference_dir: FloatArray,
    peak_nm: float,
    rate_nm_s: float,
    start_s: float,
    gamma_sat: FloatArray,
    gimbal_axis: Sequence[float] | FloatArray = (0.0, 0.0, 1.0),
    sat_band_rad: float = 0.15,
    rate_deadband_rad_s: float = 0.5,
    active_rate_rad_s: float = 1.0,
) -> dict[str, float | None]:
    """Compute the headline numbers of one simulated run (see the module docstring).

    Args:
        cols: The run's columns (:func:`rig.sim.simulate.columns_for`).
        reference_dir: Unit direction r̂ of M_ref, body axes, (3,).
        peak_nm: The profile's held value |M_ref|, N·m.
        rate_nm_s: The profile's ramp rate, N·m/s.
        start_s: When the ramp starts, s.
        gamma_sat: Saturation angles of the command, rad, (N,).
        gimbal_axis: The common gimbal axis (body axes); the axial plane is normal to it.
        sat_band_rad: Distance from the saturation angle that counts as arrived.
        rate_deadband_rad_s: |γ̇| below this is no sign.
        active_rate_rad_s: |γ̇| above this counts as the gimbals being active.

    Returns:
        The numbers by name; None where one does not apply (never escaped, never saturated).
    """
    t = cols["t"]
    out: dict[str, float | None] = {}
    M = np.vstack([cols["M_u"], cols["M_v"], cols["M_w"]])
    M_ref = np.vstack([cols["M_ref_u"], cols["M_ref_v"], cols["M_ref_w"]])
    r = np.asarray(reference_dir, dtype=float)
    peak = abs(peak_nm)
    m_along = r @ M
    for pct in (10, 50):
        level = pct / 100.0 * peak
        esc = crossing_time(t, m_along, level)
        ideal = start_s + level / rate_nm_s
        out[f"escape_time_{pct}_s"] = esc
        out[f"ideal_time_{pct}_s"] = ideal
        out[f"escape_delay_{pct}_s"] = None if esc is None else esc - ideal

    # axial plane: normal to the (common) gimbal axis, ŵ for the backpack
    n = np.asarray(gimbal_axis, dtype=float)
    n = n / float(np.linalg.norm(n))
    P = np.eye(3) - np.outer(n, n)
    err = P @ (M_ref - M)
    err_norm = np.sqrt(np.sum(err * err, axis=0))
    in_profile = t >= start_s - 1e-12
    err_cmd = r @ (M_ref - M)  # in the command direction
    out["rms_error_nm"] = float(np.sqrt(np.mean(err_cmd[in_profile] ** 2)))
    out["rms_error_axial_nm"] = float(np.sqrt(np.mean(err_norm[in_profile] ** 2)))
    r_ax = P @ r
    r_ax = r_ax / max(float(np.linalg.norm(r_ax)), 1e-12)
    cross = P @ M - np.outer(r_ax, r_ax @ (P @ M))
    out["cross_axis_rms_nm"] = float(np.sqrt(np.mean(np.sum(cross * cross, axis=0))))

    gamma = _per_gimbal(cols, "gamma")
    gamma_dot = _per_gimbal(cols, "gamma_dot")
    e = wrap_pi(gamma - np.asarray(gamma_sat, dtype=float)[:, None])
    arrived = np.all(np.abs(e) < sat_band_rad, axis=0)
    hit = np.flatnonzero(arrived)
    if hit.size:
        i0 = int(hit[0])
        out["t_saturation_s"] = float(t[i0])
        to_sat = in_profile[: i0 + 1]
        out["rms_error_to_sat_nm"] = (
            float(np.sqrt(np.mean(err_cmd[: i0 + 1][to_sat] ** 2))) if to_sat.any() else 0.0
        )
        best, t_best = 0.0, None
        for i in range(gamma.shape[0]):
            approach = -math.copysign(1.0, float(e[i, i0])) if e[i, i0] != 0.0 else 1.0
            past = approach * e[i, i0:]
            j = int(np.argmax(past))
            if past[j] > best:
                best, t_best = float(past[j]), float(t[i0 + j])
        out["overshoot_rad"] = best
        out["t_overshoot_s"] = t_best
        changes = 0
        for i in range(gamma_dot.shape[0]):
            gd = gamma_dot[i, i0:]
            s = np.sign(gd[np.abs(gd) > rate_deadband_rad_s])
            changes += int(np.count_nonzero(np.diff(s)))
        out["gamma_dot_sign_changes_after_sat"] = float(changes)
    else:
        out["t_saturation_s"] = None
        out["rms_error_to_sat_nm"] = None
        out["overshoot_rad"] = None
        out["t_overshoot_s"] = None
        out["gamma_dot_sign_changes_after_sat"] = None

    u = _per_gimbal(cols, "u")
    p = _per_gimbal(cols, "p")
    out["peak_u_nm"] = float(np.max(np.abs(u)))
    out["peak_p_w"] = float(np.max(np.abs(p)))
    dt = np.diff(t, append=t[-1])  # rectangle rule: each tick's value held until the next
    out["energy_j"] = float(np.sum(np.sum(np.abs(p), axis=0) * dt))
    out["net_work_j"] = float(np.sum(np.sum(p, axis=0) * dt))
    active = np.any(np.abs(gamma_dot) > active_rate_rad_s, axis=0)
    active_time = float(np.sum(dt[active]))
    out["active_time_s"] = active_time
    energy = float(np.sum(np.sum(np.abs(p), axis=0) * dt))
    out["mean_power_w"] = energy / active_time if active_time > 0 else None

    th2 = cols["theta_2"]
    th2_dot = cols["theta_dot_2"]
    out["theta2_max_deg"] = math.degrees(float(np.max(th2)))
    falling = np.flatnonzero(th2_dot > 0.0)
    t_arrest = None
    if falling.size:
        later = np.flatnonzero(th2_dot[falling[0] :] <= 0.0)
        if later.size:
            k = int(falling[0] + later[0])
            t_arrest = float(t[k])
            out["theta2_at_arrest_deg"] = math.degrees(float(th2[k]))
    out["t_arrest_s"] = t_arrest
    out.setdefault("theta2_at_arrest_deg", None)
    out["fall_arrested"] = 1.0 if t_arrest is not None else 0.0
    out["theta2_end_deg"] = math.degrees(float(th2[-1]))
    out["theta_dot2_end_rad_s"] = float(th2_dot[-1])
    return out
