"""The row of one tick of an experiment run: the one owner of the telemetry columns.

Every column has a name, an SI unit (``"1"`` for a dimensionless number, ``"enum"`` for the
phase, whose names travel in the file's metadata), a dtype and a one-line description. The
runner fills one row per tick (:func:`rig.experiments.row.fill_row`), the ring and the writers
move it as float64, and the files store ``tick`` and ``phase`` as integers
(:func:`rig.telemetry.ipc.make_schema`); readers get float64 columns back
(:func:`rig.telemetry.run_folder.load_run`). ``docs/telemetry.md`` lists this table.

Columns outside this schema (the N-CMG simulation's ``gamma_1``, ``M_u`` ...) are described by
:mod:`rig.telemetry.channels`; a column named here takes its unit from here everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = ["COL", "COLUMNS", "NAMES", "Column", "by_name", "markdown_table"]

Dtype = Literal["float64", "int64"]


@dataclass(frozen=True, slots=True)
class Column:
    """One telemetry column.

    Attributes:
        name: Column name.
        unit: SI unit; ``"1"`` for dimensionless, ``"enum"`` for a coded value.
        dtype: How the files store it (the ring holds every column as float64).
        description: One line: what the value is and when it is NaN.
    """

    name: str
    unit: str
    dtype: Dtype
    description: str


def _c(name: str, unit: str, description: str, dtype: Dtype = "float64") -> Column:
    return Column(name, unit, dtype, description)


#: Every column of an experiment run, in file order. Angles: γ = 0 at the saturation
#: singularity of a positive command; moments about the tracked axis.
COLUMNS: tuple[Column, ...] = (
    _c("t", "s", "run clock at the tick's deadline (0 when the run began)"),
    _c("t_profile", "s", "time since the moment profile began (NaN before it)"),
    _c("phase", "enum", "phase whose logic ran this tick (names in the file's metadata)",
       "int64"),
    _c("tick", "1", "tick number, 0 at the loop's first tick", "int64"),
    _c("M_ref", "N m", "reference moment along the tracked axis (while a law runs)"),
    _c("M_est", "N m", "estimated moment on the CMG, eq. (1) (while the estimator runs)"),
    _c("gamma", "rad", "gimbal angle from the absolute encoder, unwrapped"),
    _c("gamma_dot", "rad/s", "gimbal rate from the drive's velocity estimate"),
    _c("gamma_dot_ref", "rad/s", "the law's gimbal rate reference γ̇_ref (while a law runs)"),
    _c("gamma_ddot_f", "rad/s²", "filtered gimbal acceleration the estimate uses (while a law "
       "runs)"),
    _c("u_est", "N m", "estimated gimbal torque, eq. (3) (while the estimator runs)"),
    _c("u_cmd", "N m", "gimbal torque setpoint sent to the drive (after the guard)"),
    _c("u_meas", "N m", "the drive's own torque estimate, gimbal side (NaN on firmware 0.5)"),
    _c("p_est", "W", "estimated gimbal power γ̇·û (while the estimator runs)"),
    _c("p_cmd", "W", "commanded gimbal power γ̇·u_cmd"),
    _c("Omega", "rad/s", "rotor speed from the ESC (mechanical)"),
    _c("Omega_ref", "rad/s", "rotor speed reference of the spin-up and spin-down ramps"),
    _c("delta_O", "1", "directional measure δ_O, eq. (6), in [0, 1] (while a law runs)"),
    _c("delta_sat", "1", "saturation singularity measure δ_sat, eq. (7) (while a law runs)"),
    _c("delta_uns", "1", "unsaturated singularity measure δ_uns, eq. (8) (while a law runs)"),
    _c("delta_SR", "1", "singularity measure δ_SR = √det(ÂÂᵀ), eq. (4), of the normalised "
       "Jacobian (while a law runs)"),
    _c("w_sat_inv", "1", "DSR saturation weight w_sat^#, eq. (27) (while a law runs)"),
    _c("W_uns", "1", "DSR escape weight w_uns of W_uns = w_uns·I, eq. (24) (while a law runs)"),
    _c("limit_active", "1", "1 when the law's torque or power limit bound this tick, else 0 "
       "(while a law runs)"),
    _c("bus_v", "V", "the drive's DC bus voltage"),
    _c("iq_a", "A", "the drive's measured motor current Iq"),
    _c("tick_late_s", "s", "how late the tick started after its deadline (0 in lockstep)"),
    _c("tick_compute_s", "s", "time the tick took, read to push, on the run clock (0 in "
       "lockstep, where that clock is virtual)"),
    _c("age_encoder_s", "s", "age of the encoder's γ at the read, counted from its request"),
    _c("age_drive_s", "s", "age of the drive's rate estimate at the read"),
    _c("age_esc_s", "s", "age of the ESC's Ω at the read, counted from its poll"),
    _c("gamma_true", "rad", "mock only: the plant's true γ (NaN on hardware)"),
    _c("gamma_dot_true", "rad/s", "mock only: the plant's true γ̇ (NaN on hardware)"),
    _c("Omega_true", "rad/s", "mock only: the plant's true Ω (NaN on hardware)"),
    _c("M_true", "N m", "mock only: the plant's true moment along x (NaN on hardware)"),
    _c("theta", "rad", "pendulum tilt from the pendulum encoder, 0 upright (0 when clamped "
       "without one)"),
    _c("theta_dot", "rad/s", "pendulum rate: the encoder's angle differentiated, low-passed "
       "(0 when clamped)"),
    _c("age_theta_s", "s", "age of the pendulum encoder's θ at the read, counted from its "
       "request (inf: none fitted)"),
    _c("theta_true", "rad", "mock only: the plant's true θ (NaN on hardware)"),
    _c("theta_dot_true", "rad/s", "mock only: the plant's true θ̇ (NaN on hardware)"),
    _c("M_demand", "N m", "the balance loop's moment before its clip to M_max (while it runs)"),
    _c("M_avail", "N m", "the moment the CMG can deliver now, J_Ws·Ω·|sin γ|·γ̇_max (while "
       "the balance loop runs)"),
    _c("h_x", "N m s", "the CMG's momentum along the pivot axis, J_Ws·Ω·cos γ (while the "
       "balance loop runs)"),
    _c("unmet", "1", "1 when the balance loop asked for more than the CMG can deliver, else 0 "
       "(while it runs)"),
    _c("gamma_drive", "rad", "gimbal angle from the drive's motor encoder through the gear "
       "(relative; rig identify's backlash)"),
    _c("esc_current_a", "A", "the ESC's measured rotor motor current (at its poll rate)"),
)

#: Columns added with the free pendulum (after the same-values reference was recorded); on a
#: clamped pendulum their values are fixed (tests/app/test_same_values.py checks them).
PENDULUM_COLUMNS: tuple[str, ...] = ("theta", "theta_dot", "age_theta_s", "theta_true",
                                     "theta_dot_true", "M_demand", "M_avail", "h_x", "unmet")

#: Columns added for ``rig identify`` (after the same-values reference was recorded).
IDENTIFY_COLUMNS: tuple[str, ...] = ("gamma_drive", "esc_current_a")

#: The column names, in order.
NAMES: tuple[str, ...] = tuple(c.name for c in COLUMNS)
#: Column name → index in the row.
COL: dict[str, int] = {c.name: i for i, c in enumerate(COLUMNS)}
_BY_NAME: dict[str, Column] = {c.name: c for c in COLUMNS}


def by_name(name: str) -> Column | None:
    """The schema's column ``name``, or None when the schema does not have it."""
    return _BY_NAME.get(name)


def markdown_table() -> str:
    """The columns as a Markdown table (``docs/telemetry.md`` holds its output; a test checks)."""
    lines = ["| column | unit | stored as | what it is |", "|---|---|---|---|"]
    for c in COLUMNS:
        lines.append(f"| `{c.name}` | {c.unit} | {c.dtype} | {c.description} |")
    return "\n".join(lines) + "\n"
