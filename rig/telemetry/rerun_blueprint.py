"""How a run looks in rerun: application id, timelines, entity paths, series colours, blueprint.

Entities (one per telemetry column, ``t`` excepted): ``/<group>/<column>`` scalar series
(``Scalars``), groups from :mod:`rig.telemetry.channels`: ``moment``, ``gimbal_angle``,
``gimbal_rate``, ``torque``, ``power``, ``singularity``, ``rotor``, ``attitude``, ``timing``,
``other``. Every row pushed is one sample. The 3D scene under ``/cmg`` is
:mod:`rig.telemetry.rerun_scene`'s.

Two timelines: ``time`` (a duration, from the ``t`` column) and ``tick`` (the row number).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence

import rerun.blueprint as rrb

from rig.telemetry.channels import GROUPS, channel

APPLICATION_ID = "cmg-rig"
TIMELINE = "time"
TICK_TIMELINE = "tick"

#: The views of the paper's Fig. 6 and 7, top to bottom.
PAPER_GROUPS = ("moment", "gimbal_angle", "gimbal_rate", "torque", "power", "singularity")
SIDE_GROUPS = ("rotor", "timing", "attitude", "other")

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


def _grouped(columns: Sequence[str]) -> dict[str, list[str]]:
    groups: dict[str, list[str]] = defaultdict(list)
    for c in columns:
        if c != "t":
            groups[channel(c).group].append(entity_path(c))
    return groups


def make_blueprint(columns: Sequence[str], *, with_geometry: bool = True) -> rrb.Blueprint:
    """The layout of the paper's Fig. 6/7 plus the 3D scene and the housekeeping plots.

    Left column, top to bottom: M (estimate vs reference), γ, γ̇_ref vs γ̇, u (û, command,
    drive), p, δ (δ_O, δ_sat, δ_uns, ...). Right column: the 3D CMG scene, Ω, tick lateness and
    compute time, attitude (N = 2 sim) and any other channel. Views without data are left out.
    """
    groups = _grouped(columns)
    left: list[rrb.View] = [
        rrb.TimeSeriesView(name=GROUPS[g], origin="/", contents=groups[g])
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
        rrb.TimeSeriesView(name=GROUPS[g], origin="/", contents=groups[g])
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
