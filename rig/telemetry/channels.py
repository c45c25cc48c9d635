"""The well-known telemetry channels: units, labels and where they go in rerun and the report.

A run's columns are fixed at start (see :class:`rig.telemetry.ring.TelemetryRing`). Any name is
allowed; the names below get a unit, a readable label and a place in the blueprint and the report.
Per-CMG channels of an N-CMG system carry a ``_1`` .. ``_N`` suffix (``gamma_1``, ``Omega_2``); for
N = 1 they have no suffix (``gamma``, ``Omega``). Every value is in SI units.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from rig.telemetry import schema

__all__ = [
    "GROUPS",
    "Channel",
    "channel",
    "cmg_count",
    "per_cmg",
]


@dataclass(frozen=True, slots=True)
class Channel:
    """What a column means.

    Attributes:
        name: Column name (``gamma_2``).
        base: Name without the per-CMG suffix (``gamma``).
        cmg: CMG number 1..N for a suffixed per-CMG channel, else None.
        unit: SI unit (``"rad"``, ``"N m"``; ``"1"`` for dimensionless; ``""`` unknown).
        label: Short label for legends (``"γ₂"``).
        group: Where it lives in rerun (entity ``/<group>/<name>``) and which view shows it.
    """

    name: str
    base: str
    cmg: int | None
    unit: str
    label: str
    group: str


# base name -> (unit, label, group)
_KNOWN: dict[str, tuple[str, str, str]] = {
    "t": ("s", "t", "time"),
    "M_ref": ("N m", "M_ref", "moment"),
    "M_est": ("N m", "M̂", "moment"),
    "M_u": ("N m", "M_u", "moment"),
    "M_v": ("N m", "M_v", "moment"),
    "M_w": ("N m", "M_w", "moment"),
    "M_ref_u": ("N m", "M_ref,u", "moment"),
    "M_ref_v": ("N m", "M_ref,v", "moment"),
    "M_ref_w": ("N m", "M_ref,w", "moment"),
    "gamma": ("rad", "γ", "gimbal_angle"),
    "gamma_dot": ("rad/s", "γ̇", "gimbal_rate"),
    "gamma_dot_ref": ("rad/s", "γ̇_ref", "gimbal_rate"),
    "u_est": ("N m", "û", "torque"),
    "u_cmd": ("N m", "u_cmd", "torque"),
    "u_meas": ("N m", "u (drive)", "torque"),
    "u": ("N m", "u", "torque"),
    "p_est": ("W", "p̂", "power"),
    "p": ("W", "p", "power"),
    "Omega": ("rad/s", "Ω", "rotor"),
    "delta_O": ("1", "δ_O", "singularity"),
    "delta_sat": ("1", "δ_sat", "singularity"),
    "delta_uns": ("1", "δ_uns", "singularity"),
    "delta_SR": ("1", "δ_SR", "singularity"),
    "delta_SDA": ("1", "δ_SDA", "singularity"),
    "theta": ("rad", "θ", "attitude"),
    "tick_late_s": ("s", "tick lateness", "timing"),
    "tick_compute_s": ("s", "tick compute", "timing"),
}

#: Groups in display order, with the title of their time-series view.
GROUPS: dict[str, str] = {
    "moment": "Moment M [N m]",
    "gimbal_angle": "Gimbal angle γ [rad]",
    "gimbal_rate": "Gimbal rate γ̇_ref vs γ̇ [rad/s]",
    "torque": "Gimbal torque u [N m]",
    "power": "Gimbal power p [W]",
    "singularity": "Singularity measures δ [1]",
    "rotor": "Rotor speed Ω [rad/s]",
    "attitude": "Attitude θ [rad]",
    "timing": "Loop timing [s]",
    "other": "Other",
}

_SUFFIX = re.compile(r"^(?P<base>.+?)_(?P<k>[1-9][0-9]*)$")
_SUBSCRIPT = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")


def channel(name: str) -> Channel:
    """Describe column ``name`` (unknown names land in the ``other`` group, unit ``""``).

    The unit of a column of :mod:`rig.telemetry.schema` comes from there.
    """
    col = schema.by_name(name)
    if col is not None:
        unit, label, group = _KNOWN.get(name, (col.unit, name, "other"))
        return Channel(name, name, None, col.unit, label, group)
    if name in _KNOWN:
        unit, label, group = _KNOWN[name]
        return Channel(name, name, None, unit, label, group)
    m = _SUFFIX.match(name)
    if m is not None and m.group("base") in _KNOWN:
        base = m.group("base")
        k = int(m.group("k"))
        unit, label, group = _KNOWN[base]
        return Channel(name, base, k, unit, f"{label}{str(k).translate(_SUBSCRIPT)}", group)
    if name.endswith("_s"):
        return Channel(name, name, None, "s", name, "other")
    return Channel(name, name, None, "", name, "other")


def per_cmg(columns: tuple[str, ...] | list[str], base: str) -> list[str]:
    """The columns of per-CMG channel ``base``: ``[base]`` for N = 1, else ``base_1..base_N``."""
    if base in columns:
        return [base]
    found = [(c.cmg, c.name) for c in map(channel, columns) if c.base == base and c.cmg]
    return [name for _, name in sorted(found)]


def cmg_count(columns: tuple[str, ...] | list[str]) -> int:
    """N inferred from the ``gamma`` / ``gamma_1..N`` columns (0 when there is none)."""
    return len(per_cmg(columns, "gamma"))
