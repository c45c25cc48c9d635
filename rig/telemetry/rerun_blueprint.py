"""How a run looks in rerun: application id, timelines, entity paths, series colours, blueprint.

Entities (one per telemetry column, ``t`` excepted): ``/<group>/<column>`` scalar series
(``Scalars``), groups from :mod:`rig.telemetry.channels`: ``moment``, ``gimbal_angle``,
``gimbal_rate``, ``torque``, ``power``, ``singularity``, ``rotor``, ``attitude``, ``timing``,
``other``. Every row pushed is one sample. The 3D scene under ``/cmg`` is
:mod:`rig.telemetry.rerun_scene`'s.

Two timelines: ``time`` (a duration, from the ``t`` column) and ``tick`` (the row number).

The plots open on the moment profile's window (:class:`ProfileWindow`: the ``PROFILE`` phase's
rows, padded), not on the whole run (arm, move, spin-up, ... take most of a run's 25 s): the
window is found in the ``phase`` column (:func:`profile_window`, :class:`WindowTracker`) and set
as every plot's time axis range; zooming out shows the rest. A live run follows the time cursor
until its profile is known. The ``tick`` column is the ``tick`` timeline and is left out of the
plots (its thousands would set the scale of the seconds-sized signals beside it), and the
"other" group is plotted in two views, its seconds (sensor ages, ``t_profile``) apart from the
rest (:func:`view_group`).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun.blueprint as rrb

from rig.telemetry.channels import GROUPS, channel

APPLICATION_ID = "cmg-rig"
TIMELINE = "time"
TICK_TIMELINE = "tick"

#: The views of the paper's Fig. 6 and 7, top to bottom.
PAPER_GROUPS = ("moment", "gimbal_angle", "gimbal_rate", "torque", "power", "singularity")
SIDE_GROUPS = ("rotor", "timing", "attitude", "other_s", "other")
#: View titles: the groups', and "other" split by scale (its seconds apart from the rest).
TITLES: dict[str, str] = {**GROUPS, "other_s": "Other: ages and clocks [s]"}

#: matplotlib's tab10 palette (RGB), for the series and the 3D scene.
TAB10 = [
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
]  # fmt: skip
_COLORS: dict[str, tuple[int, int, int]] = {
    "M_ref": (110, 110, 110), "M_est": TAB10[0], "M_u": TAB10[0], "M_v": TAB10[1],
    "M_w": TAB10[2], "M_ref_u": (90, 90, 90), "M_ref_v": (150, 150, 150),
    "M_ref_w": (200, 200, 200), "gamma": TAB10[0], "gamma_dot": TAB10[1],
    "gamma_dot_ref": (110, 110, 110), "u_est": TAB10[0], "u_cmd": (110, 110, 110),
    "u_meas": TAB10[3], "u": TAB10[0], "p_est": TAB10[4], "p": TAB10[4],
    "Omega": TAB10[9], "delta_O": TAB10[2], "delta_sat": TAB10[3], "delta_uns": TAB10[4],
    "delta_SR": TAB10[5], "delta_SDA": TAB10[6], "theta": TAB10[0],
    "tick_late_s": TAB10[1], "tick_compute_s": TAB10[0],
}  # fmt: skip


def entity_path(column: str) -> str:
    """Entity of a telemetry column: ``/<group>/<column>``."""
    return f"/{channel(column).group}/{column}"


def series_color(column: str) -> tuple[int, int, int]:
    """A stable colour for a column (per-CMG channels cycle through tab10)."""
    ch = channel(column)
    base = _COLORS.get(ch.base, TAB10[hash(ch.base) % len(TAB10)])
    if ch.cmg is None or ch.cmg == 1:
        return base
    if ch.base in ("M_ref", "gamma_dot_ref", "u_cmd"):
        shade = min(220, 90 + 40 * ch.cmg)
        return (shade, shade, shade)
    return TAB10[(TAB10.index(base) + ch.cmg - 1) % len(TAB10)] if base in TAB10 else base


#: Columns logged but never plotted: ``t`` and ``tick`` are the two timelines.
NOT_PLOTTED = frozenset({"t", "tick"})
#: Name of the profile phase in the run meta's ``phases`` (code -> name).
PROFILE_PHASE = "PROFILE"
#: Padding of the profile window on each side, s.
WINDOW_PAD_S = 0.5
#: A live run's plots show this much before the time cursor until the profile is known, s.
LIVE_SPAN_S = 10.0


@dataclass(frozen=True)
class ProfileWindow:
    """The moment profile's span on the ``time`` timeline.

    Attributes:
        start_s: Run time of the profile's first tick, s.
        end_s: Run time of its last tick (or where it is due to end), s.
    """

    start_s: float
    end_s: float

    def union(self, other: ProfileWindow | None) -> ProfileWindow:
        """The span covering both."""
        if other is None:
            return self
        return ProfileWindow(min(self.start_s, other.start_s), max(self.end_s, other.end_s))

    def time_axis(self, pad_s: float = WINDOW_PAD_S) -> rrb.TimeAxis:
        """A plot's time axis showing the window, ``pad_s`` on each side."""
        return rrb.TimeAxis(view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seconds=self.start_s - pad_s),
            end=rrb.TimeRangeBoundary.absolute(seconds=self.end_s + pad_s)))


def profile_code(meta: Mapping[str, Any]) -> int | None:
    """The ``phase`` code of the moment profile in a run's meta (``phases``), or None."""
    phases = meta.get("phases")
    if not isinstance(phases, Mapping):
        return None
    for code, name in phases.items():
        if name == PROFILE_PHASE:
            try:
                return int(code)
            except ValueError:
                return None
    return None


def profile_window(
    t: np.ndarray | None, phase: np.ndarray | None, meta: Mapping[str, Any]
) -> ProfileWindow | None:
    """The profile's window in a run's ``t`` and ``phase`` columns, or None (no profile ran)."""
    code = profile_code(meta)
    if t is None or phase is None or code is None or not len(t):
        return None
    sel = np.flatnonzero(phase == code)
    if not sel.size:
        return None
    return ProfileWindow(float(t[sel[0]]), float(t[sel[-1]]))


class WindowTracker:
    """Finds the profile's window in a run's batches as they are written (file and live sinks).

    Args:
        columns: The run's columns.
        meta: The run's meta (``phases``; ``profile_duration_s``, when set, gives the window's
            end as soon as the profile begins).
    """

    def __init__(self, columns: Sequence[str], meta: Mapping[str, Any]) -> None:
        idx = {c: j for j, c in enumerate(columns)}
        self._t = idx.get("t")
        self._phase = idx.get("phase")
        self._code = profile_code(meta)
        dur = meta.get("profile_duration_s")
        self._duration = float(dur) if isinstance(dur, int | float) and math.isfinite(dur) else None
        self.start_s: float | None = None
        self.end_s: float | None = None

    @property
    def active(self) -> bool:
        """True when the run's columns can show a profile at all."""
        return self._t is not None and self._phase is not None and self._code is not None

    def update(self, rows: np.ndarray) -> bool:
        """Look at one batch; True when it held the profile's first tick."""
        if not self.active or rows.shape[0] == 0:
            return False
        assert self._t is not None and self._phase is not None
        sel = np.flatnonzero(rows[:, self._phase] == self._code)
        if not sel.size:
            return False
        began = self.start_s is None
        if began:
            self.start_s = float(rows[sel[0], self._t])
        self.end_s = float(rows[sel[-1], self._t])
        return began

    def window(self, *, planned: bool = False) -> ProfileWindow | None:
        """The window seen so far (``planned``: to the profile's planned end, when known)."""
        if self.start_s is None or self.end_s is None:
            return None
        end = self.end_s
        if planned and self._duration is not None:
            end = max(end, self.start_s + self._duration)
        return ProfileWindow(self.start_s, end)


def live_time_axis(span_s: float = LIVE_SPAN_S) -> rrb.TimeAxis:
    """A live plot's time axis: the last ``span_s`` before the time cursor."""
    return rrb.TimeAxis(view_range=rrb.TimeRange(
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-span_s),
        end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.5)))


def view_group(column: str) -> str:
    """The view a column is plotted in: its group, with "other" split into seconds and the rest.

    The entity path stays ``/<group>/<column>``; only the blueprint splits "other", so that
    sensor ages of a few ms and clocks are not drawn on the scale of a bus voltage or a weight.
    """
    ch = channel(column)
    return "other_s" if ch.group == "other" and ch.unit == "s" else ch.group


def _grouped(columns: Sequence[str]) -> dict[str, list[str]]:
    groups: dict[str, list[str]] = defaultdict(list)
    for c in columns:
        if c not in NOT_PLOTTED:
            groups[view_group(c)].append(entity_path(c))
    return groups


def make_blueprint(
    columns: Sequence[str],
    *,
    with_geometry: bool = True,
    window: ProfileWindow | None = None,
    time_axis: rrb.TimeAxis | None = None,
) -> rrb.Blueprint:
    """The layout of the paper's Fig. 6/7 plus the 3D scene and the housekeeping plots.

    Left column, top to bottom: M (estimate vs reference), γ, γ̇_ref vs γ̇, u (û, command,
    drive), p, δ (δ_O, δ_sat, δ_uns, ...). Right column: the 3D CMG scene, Ω, tick lateness and
    compute time, attitude (N = 2 sim) and any other channel (``tick`` never: it is a timeline).
    Views without data are left out.

    Args:
        columns: The run's columns.
        with_geometry: Show the 3D scene.
        window: The profile's window: every plot opens on it (see :class:`ProfileWindow`).
        time_axis: Every plot's time axis instead (e.g. :func:`live_time_axis`); ``window``
            wins when both are given. Neither: the whole run.
    """
    groups = _grouped(columns)
    axis = window.time_axis() if window is not None else time_axis
    left: list[rrb.View] = [
        rrb.TimeSeriesView(name=TITLES[g], origin="/", contents=groups[g], axis_x=axis)
        for g in PAPER_GROUPS
        if groups.get(g)
    ]
    right: list[rrb.View] = []
    if with_geometry:
        right.append(
            rrb.Spatial3DView(
                name="CMG geometry (h, ĝ_t, M, τ_ref)",
                origin="/cmg",
                eye_controls=rrb.EyeControls3D(
                    position=[2.4, -2.9, 1.7], look_target=[0.0, 0.0, -0.2], eye_up=[0.0, 0.0, 1.0]
                ),
            )
        )
    right += [
        rrb.TimeSeriesView(name=TITLES[g], origin="/", contents=groups[g], axis_x=axis)
        for g in SIDE_GROUPS
        if groups.get(g)
    ]
    right_shares = [3.0 if with_geometry and i == 0 else 1.0 for i in range(len(right))]
    if left and right:
        root: rrb.Container = rrb.Horizontal(
            rrb.Vertical(*left), rrb.Vertical(*right, row_shares=right_shares), column_shares=[3, 2]
        )
    else:
        root = rrb.Vertical(*(left or right))
    return rrb.Blueprint(
        root,
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
