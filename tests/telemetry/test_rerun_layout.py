from __future__ import annotations

import numpy as np
import pytest
import rerun.blueprint as rrb

from rig.telemetry.channels import channel, cmg_count, per_cmg
from rig.telemetry.rerun_blueprint import entity_path, make_blueprint, series_color
from rig.telemetry.rerun_scene import SceneGeometry

from ._support import COLUMNS_N1

COLUMNS_N2 = ("t", "M_u", "M_v", "M_w", "M_ref_u", "M_ref_v", "theta_1", "theta_2", "theta_3",
              "gamma_1", "gamma_2", "gamma_dot_1", "gamma_dot_2", "u_1", "u_2", "p_1", "p_2",
              "delta_O", "delta_sat", "delta_uns", "Omega_1", "Omega_2")  # fmt: skip


@pytest.mark.parametrize(
    ("name", "unit", "group", "label"),
    [("gamma", "rad", "gimbal_angle", "γ"), ("gamma_2", "rad", "gimbal_angle", "γ₂"),
     ("gamma_dot_ref", "rad/s", "gimbal_rate", "γ̇_ref"), ("u_meas", "N m", "torque", "u (drive)"),
     ("p_1", "W", "power", "p₁"), ("delta_uns", "1", "singularity", "δ_uns"),
     ("Omega", "rad/s", "rotor", "Ω"), ("tick_late_s", "s", "timing", "tick lateness"),
     ("theta_3", "rad", "attitude", "θ₃"), ("enc_age_s", "s", "other", "enc_age_s"),
     ("foo_1", "", "other", "foo_1")],
)  # fmt: skip
def test_channels(name, unit, group, label):
    ch = channel(name)
    assert (ch.unit, ch.group, ch.label) == (unit, group, label)
    assert entity_path(name) == f"/{group}/{name}"


def test_per_cmg_and_count():
    assert per_cmg(COLUMNS_N1, "gamma") == ["gamma"] and cmg_count(COLUMNS_N1) == 1
    assert per_cmg(COLUMNS_N2, "Omega") == ["Omega_1", "Omega_2"] and cmg_count(COLUMNS_N2) == 2
    assert cmg_count(("t", "x")) == 0


@pytest.mark.parametrize("columns", [COLUMNS_N1, COLUMNS_N2, ("t", "gamma")])
def test_blueprint_builds(columns):
    bp = make_blueprint(columns)
    assert isinstance(bp, rrb.Blueprint)
    assert isinstance(make_blueprint(columns, with_geometry=False), rrb.Blueprint)


def test_geometry_follows_the_sign_convention():
    geo = SceneGeometry.from_meta({}, 1)  # the rig's geometry of docs/architecture.md
    assert geo is not None
    np.testing.assert_allclose(geo.transverse0[0], [0, 1, 0])  # ĝ_t = ĝ_g × ĝ_s
    meta = {"gimbal_axes": [[0, 0, 2], [0, 0, 1]], "spin_axes0": [[1, 0, 0.3], [0, 1, 0]]}
    geo2 = SceneGeometry.from_meta(meta, 2)
    assert geo2 is not None
    np.testing.assert_allclose(geo2.gimbal_axes[0], [0, 0, 1])
    np.testing.assert_allclose(geo2.spin_axes0[0], [1, 0, 0])  # made normal to ĝ_g
    np.testing.assert_allclose(geo2.transverse0[1], [-1, 0, 0])
    assert SceneGeometry.from_meta({}, 2) is None
    assert SceneGeometry.from_meta({}, 0) is None
    with pytest.raises(ValueError, match="zero vector"):
        SceneGeometry.from_meta({"gimbal_axes": [[0, 0, 0]], "spin_axes0": [[1, 0, 0]]}, 1)


def test_series_colors_are_stable_and_distinct_per_cmg():
    assert series_color("gamma") == series_color("gamma")
    assert series_color("gamma_1") != series_color("gamma_2")
    assert series_color("M_ref") != series_color("M_est")
