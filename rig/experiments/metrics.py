"""Headline metrics of a run, computed from its telemetry columns (pure numpy).

The definitions (also in docs/experiments.md):

* ``escape_time_10_s`` / ``escape_time_50_s``: first time after the profile starts at which the
  estimated moment along the tracked axis reaches 10 % / 50 % of the profile's peak reference;
  None if never.
* ``rms_error_nm``: RMS of M_ref − M_est over the profile: the tracking error in the command
  direction (the tracked axis). The simulation's ``rms_error_nm`` is the same quantity
  (:mod:`rig.sim.backpack_metrics`); its error in the whole axial plane has another name.
* ``peak_u_nm``, ``peak_p_w``: largest |û| and |p̂|; ``peak_p_true_w`` the largest |γ̇·u_cmd|.
* ``energy_j``: ∫|p̂| dt over the profile.
* ``t_saturation_s``: first time γ comes within ``sat_band_rad`` of the saturation singularity
  (γ ≡ 0 mod 2π); ``overshoot_rad``: the largest excursion past it afterwards, in the direction of
  travel at arrival (0 if it never passes).
* ``gamma_dot_sign_changes_last_s``: sign changes of γ̇ (outside a ±``rate_deadband`` band) in
  the profile's last second; ``m_est_p2p_last_s``: peak-to-peak M_est in the last second.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def wrap_pi(x: Array) -> Array:
    """Wrap angles to (−π, π]."""
    return np.asarray(-(np.mod(-x + math.pi, 2 * math.pi) - math.pi), dtype=np.float64)


def _first_time(t: Array, mask: NDArray[np.bool_]) -> float | None:
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if idx.size else None


def run_metrics(
    cols: Mapping[str, Array],
    peak_ref_nm: float,
    *,
    sat_band_rad: float = 0.15,
    rate_deadband: float = 0.05,
) -> dict[str, float | None]:
    """Compute the headline metrics of one profile.

    Args:
        cols: Telemetry columns of the profile phase only (``t`` from 0), at least ``t``,
            ``M_ref``, ``M_est``, ``gamma``, ``gamma_dot``, ``u_est``, ``p_est``.
        peak_ref_nm: The profile's peak reference moment (the escape thresholds are fractions
            of it).
        sat_band_rad: Distance from γ ≡ 0 that counts as "arrived at saturation".
        rate_deadband: |γ̇| below this does not count as a sign.

    Returns:
        The metrics by name; None where a metric does not apply (e.g. never escaped).
    """
    t = cols["t"]
    out: dict[str, float | None] = {}
    if t.size == 0:
        return out
    m_est = cols["M_est"]
    m_ref = cols["M_ref"]
    peak = abs(peak_ref_nm) if peak_ref_nm else float(np.nanmax(np.abs(m_ref)))
    sign = 1.0 if peak_ref_nm >= 0 else -1.0
    out["escape_time_10_s"] = _first_time(t, sign * m_est >= 0.1 * peak)
    out["escape_time_50_s"] = _first_time(t, sign * m_est >= 0.5 * peak)
    # nan-aware: the tick a fault was seen has no estimate (an aborted run's last row).
    err = m_ref - m_est
    out["rms_error_nm"] = float(np.sqrt(np.nanmean(err * err)))
    out["peak_u_nm"] = float(np.nanmax(np.abs(cols["u_est"])))
    out["peak_p_w"] = float(np.nanmax(np.abs(cols["p_est"])))
    if "u_cmd" in cols:
        out["peak_u_cmd_nm"] = float(np.nanmax(np.abs(cols["u_cmd"])))
        out["peak_p_true_w"] = float(np.nanmax(np.abs(cols["u_cmd"] * cols["gamma_dot"])))
    dt = np.diff(t, prepend=t[0])
    out["energy_j"] = float(np.nansum(np.abs(cols["p_est"]) * dt))

    gamma_w = wrap_pi(cols["gamma"])
    near = np.abs(gamma_w) < sat_band_rad
    t_sat = _first_time(t, near)
    out["t_saturation_s"] = t_sat
    if t_sat is not None:
        i0 = int(np.flatnonzero(near)[0])
        approach = -math.copysign(1.0, float(gamma_w[i0])) if gamma_w[i0] != 0 else 1.0
        # Travelling towards 0 from the side opposite to `approach`: passing it means going to
        # the other side.
        past = approach * gamma_w[i0:]
        out["overshoot_rad"] = float(max(0.0, float(np.max(past))))
    else:
        out["overshoot_rad"] = None

    last = t >= (t[-1] - 1.0)
    gd = cols["gamma_dot"][last]
    signs = np.sign(gd[np.abs(gd) > rate_deadband])
    out["gamma_dot_sign_changes_last_s"] = float(np.count_nonzero(np.diff(signs)))
    m_last = m_est[last]
    out["m_est_p2p_last_s"] = float(np.nanmax(m_last) - np.nanmin(m_last))
    return out


def pendulum_metrics(
    cols: Mapping[str, Array],
    *,
    arrest_rate_rad_s: float,
    pushes: tuple[tuple[float, float], ...] = (),
    recovery_s: float = 1.0,
    sat_band_rad: float = 0.15,
    swing_band_rad: float = 0.3,
    rate_deadband: float = 0.05,
) -> dict[str, float | None]:
    """The headline metrics of a run on the free pendulum (``fall``, ``balance``).

    The definitions (also in docs/experiments.md):

    * ``tilt_start_rad``: θ at the release; ``peak_tilt_rad``: the largest |θ| of the profile;
      ``tilt_end_rad``: θ at its last tick; ``tilt_rms_rad``: RMS of θ over it.
    * ``arrest_time_s``: the time after which |θ̇| stays below ``arrest_rate_rad_s`` to the end
      of the profile, once it had been above it; None if the fall was never arrested (or the
      pendulum never moved).
    * ``escape_time_s``: the first time the estimated moment M̂ reaches half the balance loop's
      M_ref (with |M_ref| above 0.5 N m): the CMG produces a moment; None if never.
    * ``unmet_time_s``: time the loop asked for more than the CMG could deliver.
    * ``saturation_encounters``: entries of γ into ±``sat_band_rad`` of the saturation
      singularity; ``swings_at_saturation``: sign changes of γ̇ (outside ±``rate_deadband``)
      within ±``swing_band_rad`` of it.
    * With pushes (``(start s, impulse N m s)`` after the release): ``pushes_survived``, those
      whose start plus ``recovery_s`` the profile outlived, and ``largest_push_survived_nms``
      (None when none was).

    Args:
        cols: Telemetry columns of the profile phase only (``t`` from 0): ``t``, ``theta``,
            ``theta_dot``, ``gamma``, ``gamma_dot``, ``M_ref``, ``M_est``, ``unmet``.
        arrest_rate_rad_s: The arrest threshold on |θ̇|.
        pushes: The pushes, (start, impulse).
        recovery_s: A push counts as survived when the profile went on this long after it.
        sat_band_rad: Distance from γ ≡ 0 that counts as being at saturation.
        swing_band_rad: The band about saturation in which the gimbal's swings are counted.
        rate_deadband: |γ̇| below this does not count as a sign.
    """
    t = cols["t"]
    out: dict[str, float | None] = {}
    if t.size == 0:
        return out
    th = cols["theta"]
    thd = cols["theta_dot"]
    out["tilt_start_rad"] = float(th[0])
    out["peak_tilt_rad"] = float(np.nanmax(np.abs(th)))
    out["tilt_end_rad"] = float(th[-1])
    out["tilt_rms_rad"] = float(np.sqrt(np.nanmean(th * th)))
    fast = np.abs(thd) >= arrest_rate_rad_s
    if fast.any() and not fast[-1]:
        out["arrest_time_s"] = float(t[int(np.flatnonzero(fast)[-1]) + 1])
    else:
        out["arrest_time_s"] = None
    m_ref, m_est = cols["M_ref"], cols["M_est"]
    with np.errstate(invalid="ignore"):
        produced = (np.abs(m_ref) > 0.5) & (np.sign(m_est) == np.sign(m_ref)) & (
            np.abs(m_est) >= 0.5 * np.abs(m_ref))
        unmet = cols["unmet"] > 0.5
    out["escape_time_s"] = _first_time(t, produced)
    dt = np.diff(t, prepend=t[0])
    out["unmet_time_s"] = float(np.sum(dt[unmet]))
    gw = wrap_pi(cols["gamma"])
    near = np.abs(gw) < sat_band_rad
    out["saturation_encounters"] = float(np.count_nonzero(np.diff(near.astype(np.int8)) > 0)
                                         + int(near[0]))
    band = np.abs(gw) < swing_band_rad
    gd = cols["gamma_dot"][band]
    signs = np.sign(gd[np.abs(gd) > rate_deadband])
    out["swings_at_saturation"] = float(np.count_nonzero(np.diff(signs)))
    if pushes:
        survived = [imp for start, imp in pushes if t[-1] >= start + recovery_s]
        out["pushes_survived"] = float(len(survived))
        out["largest_push_survived_nms"] = (float(max(survived, key=abs)) if survived
                                            else None)
    return out
