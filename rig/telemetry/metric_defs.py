"""Every headline metric's unit and one-line meaning (the report's table; docs quote them).

Two producers write metrics into a manifest's ``metrics``: the rig's runs
(:mod:`rig.experiments.metrics`, :data:`METRICS`) and the paper's simulation
(:mod:`rig.sim.backpack_metrics`, :data:`SIM_METRICS`). A name means one thing in both: where
the two compute something different, the names differ. ``rms_error_nm`` in particular is, in
both, the RMS over the moment profile of the tracking error in the command direction; the
simulation's error in the whole axial plane is ``rms_error_axial_nm``.
"""

from __future__ import annotations

__all__ = ["LOCKSTEP_NA", "METRICS", "METRIC_KEYS", "SIM_METRICS", "metric_info"]

#: (key, unit, meaning) of a rig run's headline metrics, in the order reports show them.
METRICS: tuple[tuple[str, str, str], ...] = (
    ("escape_time_10_s", "s", "M̂ first reaches 10 % of the peak reference"),
    ("escape_time_50_s", "s", "M̂ first reaches 50 % of the peak reference"),
    ("rms_error_nm", "N m", "RMS of M_ref − M̂ in the command direction over the profile"),
    ("peak_u_nm", "N m", "largest abs(û), the estimated gimbal torque"),
    ("peak_p_w", "W", "largest abs(p̂), the estimated gimbal power"),
    ("energy_j", "J", "∫ abs(p̂) dt over the profile"),
    ("t_saturation_s", "s", "γ first within 0.15 rad of the saturation singularity"),
    ("overshoot_rad", "rad", "largest excursion past saturation, in the direction of travel"),
    ("gamma_dot_sign_changes_last_s", "1", "sign changes of γ̇ in the profile's last second"),
    ("m_est_p2p_last_s", "N m", "peak-to-peak M̂ in the profile's last second"),
    ("late_p50_s", "s", "tick lateness, median (0 in lockstep: virtual time)"),
    ("late_p99_s", "s", "tick lateness, 99th percentile"),
    ("late_max_s", "s", "tick lateness, maximum"),
    ("overruns", "1", "ticks that overran their period"),
    ("peak_u_cmd_nm", "N m", "largest abs(u_cmd), the commanded gimbal torque"),
    ("peak_p_true_w", "W", "largest abs(γ̇ u_cmd), the commanded power"),
    ("compute_p50_s", "s", "compute time per tick, median (0 in lockstep)"),
    ("compute_p99_s", "s", "compute time per tick, 99th percentile"),
    ("compute_max_s", "s", "compute time per tick, maximum"),
    ("limit_active_ticks", "1", "profile ticks in which a hard limit (u_max, p_max) bound the law"),
    ("rate_clipped_ticks", "1", "velocity setpoints clipped to the gimbal's rate limit"),
    ("guard_clipped_ticks", "1", "setpoints the last guard clipped (or replaced: not finite)"),
    # The free pendulum (fall, balance): rig.experiments.metrics.pendulum_metrics
    ("tilt_start_rad", "rad", "θ when the pendulum was released"),
    ("peak_tilt_rad", "rad", "largest abs(θ) over the profile"),
    ("arrest_time_s", "s", "from when on abs(θ̇) stays below the arrest rate"),
    ("tilt_end_rad", "rad", "θ at the profile's last tick"),
    ("tilt_rms_rad", "rad", "RMS of θ over the profile"),
    ("escape_time_s", "s", "M̂ first reaches half the balance loop's M_ref"),
    ("unmet_time_s", "s", "time the balance loop asked for more than the CMG could give"),
    ("saturation_encounters", "1", "entries of γ into the band about saturation"),
    ("swings_at_saturation", "1", "γ̇ sign changes at saturation"),
    ("pushes_survived", "1", "pushes whose recovery time the profile outlived"),
    ("largest_push_survived_nms", "N m s", "the largest of those pushes' impulse"),
)

#: The first fourteen: the metrics every rig run has (``rig logs``, the console summary).
METRIC_KEYS: tuple[str, ...] = tuple(k for k, _, _ in METRICS[:14])

#: (key, unit, meaning) of the simulation's numbers (``rig sim backpack``).
SIM_METRICS: tuple[tuple[str, str, str], ...] = (
    ("ideal_time_10_s", "s", "M_ref itself reaches 10 % of the peak (the ramp)"),
    ("ideal_time_50_s", "s", "M_ref itself reaches 50 % of the peak"),
    ("escape_delay_10_s", "s", "escape time 10 % minus the ramp's own time"),
    ("escape_delay_50_s", "s", "escape time 50 % minus the ramp's own time"),
    ("rms_error_to_sat_nm", "N m", "rms_error_nm from the profile's start until saturation"),
    ("rms_error_axial_nm", "N m", "RMS of abs(P (M_ref − M)) over the profile, P the axial plane"),
    ("cross_axis_rms_nm", "N m", "RMS of the axial moment normal to the command direction"),
    ("t_overshoot_s", "s", "when the overshoot past saturation peaks"),
    ("gamma_dot_sign_changes_after_sat", "1", "sign changes of the gimbal rates after saturation"),
    ("net_work_j", "J", "∫ Σ p dt (regeneration counted)"),
    ("active_time_s", "s", "time with some abs(γ̇) > 1 rad/s"),
    ("mean_power_w", "W", "energy_j / active_time_s"),
    ("theta2_max_deg", "deg", "largest lean θ₂ of the human"),
    ("theta2_at_arrest_deg", "deg", "θ₂ when the fall is arrested"),
    ("t_arrest_s", "s", "θ̇₂ first back to ≤ 0: the fall arrested"),
    ("fall_arrested", "1", "1 if the fall was arrested, else 0"),
    ("theta2_end_deg", "deg", "θ₂ at the end of the run"),
    ("theta_dot2_end_rad_s", "rad/s", "θ̇₂ at the end of the run"),
)

#: What a lateness cell says for a lockstep run (virtual time: lateness is zero by design).
LOCKSTEP_NA = "n/a (lockstep)"

_INFO: dict[str, tuple[str, str]] = {k: (u, d) for k, u, d in (*METRICS, *SIM_METRICS)}
_SUFFIX_UNITS = (("_rad_s", "rad/s"), ("_nm", "N m"), ("_s", "s"), ("_w", "W"), ("_j", "J"),
                 ("_rad", "rad"), ("_deg", "deg"), ("_ticks", "1"))  # fmt: skip


def metric_info(key: str) -> tuple[str, str]:
    """(unit, meaning) of a metric; a key not listed gets the unit its suffix names and no meaning.

    Args:
        key: A key of ``manifest["metrics"]``.

    Returns:
        The unit (``""`` when unknown) and the one-line meaning (``""`` when unknown).
    """
    if key in _INFO:
        return _INFO[key]
    for suffix, unit in _SUFFIX_UNITS:
        if key.endswith(suffix):
            return unit, ""
    return "", ""
