"""The closed loop of the paper's simulation (Sec. V.A): an allocation law at 500 Hz on the human.

Each tick k (t_k = k/rate_hz, virtual time, no sleeping): the law reads the exact state (γ, γ̇,
Ω, ω, and ω̇ from the plant under the command still held), gets M_ref(t_k), and its command is
held over [t_k, t_k+1) while the plant is integrated with RK4 sub-steps. One telemetry row is
taken per tick, at t_k, with the new command applied (M includes B·γ̈ of that command).

Initial state (Table I, PAPER-NOTES 6): the human leans θ(0) = [0, 5°, 0] from rest; the gimbals
sit at the anti-saturation singularity of a command along the fall axis (every h_i anti-parallel
to it; γ = (π, π) for the backpack geometry), perturbed by the explicit ``asymmetry_rad`` a:
γ(0) = γ_anti + a·α (α of Table I, (−1, +1): the scissor that DSR drives) or, with a ``seed``,
γ(0) = γ_anti + a·n with n a random normal vector drawn from that seed and scaled so that its
largest component is ±1 (a is then the largest distance of a gimbal from anti-saturation).
Moment reference: the paper's ramp (2800 N·m/s to 100 N·m) along the fall axis, the direction
of gravity's toppling moment at t = 0, so that −M opposes gravity
(:func:`rig.sim.human.fall_axis`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from rig.control.geometry import CmgGeometry, backpack_geometry
from rig.control.laws import make_law
from rig.control.params import TABLE_I_SIM, TABLE_I_SIM_HUMAN, ControlParams, HumanParams
from rig.control.reference import RampHoldSpec, make_reference, paper_ramp_sim
from rig.sim.human import (
    G_M_S2,
    INERTIA_ABOUT_DEFAULT,
    GimbalModel,
    InertiaAbout,
    PlantParams,
    dynamics,
    fall_axis,
    initial_state,
    make_plant_params,
    outputs,
)
from rig.sim.integrate import integrate_hold

__all__ = [
    "CONTROLLERS",
    "DEFAULT_ASYMMETRY_RAD",
    "Controller",
    "SimConfig",
    "SimResult",
    "SimSetup",
    "anti_saturation_angles",
    "columns_for",
    "setup",
    "simulate",
]

FloatArray = npt.NDArray[np.float64]

Controller = Literal["sw", "sw-wie", "dsr", "sr", "sda", "off"]

#: Controllers of the simulation: the allocation laws, and "off" (no command: γ̈ = 0, or zero
#: γ̇_ref / torque for the other gimbal models).
CONTROLLERS: tuple[Controller, ...] = ("sw-wie", "dsr", "sr", "sda", "sw", "off")

#: Default initial asymmetry of the gimbals, rad (PAPER-NOTES 6).
DEFAULT_ASYMMETRY_RAD = 1e-6


class SimConfig(BaseModel):
    """One simulated run: the controller, the timing, the initial state and every model choice.

    The defaults reproduce Sec. V.A with Table I's 'sim' column.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    controller: Controller = Field(description="Allocation law (rig.control.make_law) or 'off'.")
    duration_s: float = Field(default=0.6, gt=0.0, le=30.0, description="Simulated time, s.")
    rate_hz: float = Field(default=500.0, ge=10.0, le=20000.0, description="Control rate, Hz.")
    substeps: int = Field(default=10, ge=1, le=1000, description="RK4 steps per control tick.")
    asymmetry_rad: float = Field(
        default=DEFAULT_ASYMMETRY_RAD,
        ge=0.0,
        le=0.5,
        description="Initial distance of the gimbals from the anti-saturation singularity, rad.",
    )
    seed: int | None = Field(
        default=None,
        description="None: perturb along α; an int: along a random direction from this seed "
        "(largest component a).",
    )
    gamma0_rad: tuple[float, ...] | None = Field(
        default=None, description="Explicit initial gimbal angles (overrides the two above)."
    )
    gimbal_model: GimbalModel = Field(default="accel", description="See rig.sim.human.")
    inertia_about: InertiaAbout = Field(
        default=INERTIA_ABOUT_DEFAULT, description="Reference point of Table I's J_H."
    )
    g_m_s2: float = Field(default=G_M_S2, ge=0.0, le=100.0, description="Gravity, m/s².")
    Omega_rad_s: float | None = Field(
        default=None, ge=0.0, description="Rotor speed (default Table I's Ω; 0 stops the rotors)."
    )
    control: ControlParams = Field(default=TABLE_I_SIM, description="Table I 'sim' (laws, CMG).")
    human: HumanParams = Field(default=TABLE_I_SIM_HUMAN, description="Table I 'sim' (human).")
    reference: RampHoldSpec = Field(
        default_factory=paper_ramp_sim,
        description="The moment profile; its direction is replaced by the fall axis unless "
        "follow_fall_axis is False.",
    )
    follow_fall_axis: bool = Field(
        default=True, description="Point M_ref along gravity's toppling moment at t = 0."
    )


@dataclass
class SimResult:
    """A finished simulation.

    Attributes:
        config: What was run.
        plant: The resolved plant parameters.
        columns: One float64 array per telemetry column (:func:`columns_for`), one sample a tick.
        reference_dir: Unit direction of M_ref (body axes).
        gamma0: Initial gimbal angles, rad.
        gamma_anti: The anti-saturation angles the run starts near, rad.
        gamma_sat: The saturation angles of the command, rad.
        x_final: State at the end.
    """

    config: SimConfig
    plant: PlantParams
    columns: dict[str, FloatArray]
    reference_dir: FloatArray
    gamma0: FloatArray
    gamma_anti: FloatArray
    gamma_sat: FloatArray
    x_final: FloatArray

    def __getitem__(self, name: str) -> FloatArray:
        """Return column ``name``."""
        return self.columns[name]


def columns_for(N: int) -> tuple[str, ...]:
    """Return the telemetry columns of a simulated run with N CMGs (names of rig.telemetry)."""
    per = ("gamma", "gamma_dot", "gamma_dot_ref", "u", "p", "Omega")
    return (
        "t",
        "M_u", "M_v", "M_w",
        "M_ref_u", "M_ref_v", "M_ref_w",
        "theta_1", "theta_2", "theta_3",
        "theta_dot_2", "lean_rad",
        "omega_u", "omega_v", "omega_w",
        *(f"{b}_{i}" for b in per for i in range(1, N + 1)),
        "delta_O", "delta_sat", "delta_uns", "delta_SR", "delta_SDA",
        "eps0", "w_uns", "w_sat_inv",
        "L_x", "L_y", "L_z", "q_norm",
    )  # fmt: skip


def anti_saturation_angles(
    geometry: CmgGeometry, direction: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Return the gimbal angles of the saturation and anti-saturation singularities.

    At saturation every spin axis points along the (axial part of the) command direction r̂, at
    anti-saturation against it: ĝ_s(γ) = cos γ·ĝ_s0 + sin γ·ĝ_t0 = ±r̂.

    Args:
        geometry: The CMG geometry.
        direction: Command direction, body axes, (3,).

    Returns:
        (γ_sat, γ_anti), rad, each (N,), γ_anti in [0, 2π).

    Raises:
        ValueError: If the direction has no component normal to some gimbal axis.
    """
    s0 = geometry.g_s0()
    t0 = geometry.g_t0()
    sat = np.empty(geometry.N)
    for i in range(geometry.N):
        a, b = float(direction @ s0[:, i]), float(direction @ t0[:, i])
        if math.hypot(a, b) < 1e-9:
            raise ValueError(f"CMG {i + 1}: command {direction} is along its gimbal axis")
        sat[i] = math.atan2(b, a)
    anti = np.mod(sat + math.pi, 2.0 * math.pi)
    return sat, anti


def _initial_gammas(config: SimConfig, gamma_anti: FloatArray) -> FloatArray:
    if config.gamma0_rad is not None:
        g0 = np.asarray(config.gamma0_rad, dtype=float)
        if g0.shape != gamma_anti.shape:
            raise ValueError(f"gamma0_rad has {g0.size} angles, expected N = {gamma_anti.size}")
        return g0
    if config.seed is None:
        n = np.asarray(config.control.alpha, dtype=float)
    else:
        n = np.random.default_rng(config.seed).standard_normal(gamma_anti.size)
    norm = float(np.max(np.abs(n)))
    n = n / norm if norm > 0 else n
    out: FloatArray = gamma_anti + config.asymmetry_rad * n
    return out


@dataclass(frozen=True)
class SimSetup:
    """A run resolved before it starts: plant, reference and initial state.

    Attributes:
        config: What is run.
        geometry: The CMG geometry.
        plant: The resolved plant parameters.
        reference: The moment profile, pointed along the fall axis.
        reference_dir: Unit direction of M_ref (body axes; the sign of its peak included).
        gamma_sat: Saturation angles of that command, rad, (N,).
        gamma_anti: Anti-saturation angles, rad, (N,).
        gamma0: Initial gimbal angles, rad, (N,).
        x0: Initial state.
    """

    config: SimConfig
    geometry: CmgGeometry
    plant: PlantParams
    reference: RampHoldSpec
    reference_dir: FloatArray
    gamma_sat: FloatArray
    gamma_anti: FloatArray
    gamma0: FloatArray
    x0: FloatArray


def setup(config: SimConfig, geometry: CmgGeometry | None = None) -> SimSetup:
    """Resolve a run: plant parameters, the reference along the fall axis, the initial state.

    Args:
        config: The run.
        geometry: CMG geometry (default: the paper's backpack, :func:`backpack_geometry`).

    Returns:
        The setup.

    Raises:
        ValueError: If the initial gimbal angles do not fit N, or the human starts upright
            while the reference should follow the fall axis.
    """
    geo = geometry or backpack_geometry()
    P = make_plant_params(
        config.control,
        config.human,
        geo,
        inertia_about=config.inertia_about,
        g_m_s2=config.g_m_s2,
        Omega_rad_s=config.Omega_rad_s,
        gimbal_model=config.gimbal_model,
    )
    N = P.N
    theta0 = np.radians(np.asarray(config.human.theta0_deg, dtype=float))
    omega0 = np.asarray(config.human.omega0_rad_s, dtype=float)
    spec = config.reference
    if config.follow_fall_axis:
        axis = fall_axis(initial_state(theta0, omega0, np.zeros(N), np.zeros(N)), P)
        spec = spec.model_copy(
            update={"direction": (float(axis[0]), float(axis[1]), float(axis[2]))}
        )
    sign = -1.0 if spec.peak_nm < 0 else 1.0
    r_hat = sign * np.asarray(spec.direction, dtype=float)
    gamma_sat, gamma_anti = anti_saturation_angles(geo, r_hat)
    gamma0 = _initial_gammas(config, gamma_anti)
    return SimSetup(
        config=config,
        geometry=geo,
        plant=P,
        reference=spec,
        reference_dir=r_hat,
        gamma_sat=gamma_sat,
        gamma_anti=gamma_anti,
        gamma0=gamma0,
        x0=initial_state(theta0, omega0, gamma0, np.zeros(N)),
    )


def simulate(
    config: SimConfig | SimSetup,
    *,
    geometry: CmgGeometry | None = None,
    on_row: Callable[[FloatArray], object] | None = None,
) -> SimResult:
    """Run one simulation.

    Args:
        config: The run, or its resolved :class:`SimSetup`.
        geometry: CMG geometry (default: the paper's backpack; ignored for a setup).
        on_row: Called with every telemetry row as it is made (e.g. ``TelemetryRing.push``);
            the row array belongs to the result, do not modify it.

    Returns:
        The result with all columns.

    Raises:
        ControlInputError: If the state became non-finite (the law refuses it).
    """
    su = config if isinstance(config, SimSetup) else setup(config, geometry)
    config = su.config
    geo = su.geometry
    cp = config.control
    P = su.plant
    N = P.N
    spec = su.reference
    x = su.x0.copy()

    law = None if config.controller == "off" else make_law(config.controller, cp, geo)
    state = law.new_state() if law is not None else None
    ref = make_reference(spec)
    M_ref = np.zeros(3)
    cols = columns_for(N)
    n_ticks = int(round(config.duration_s * config.rate_hz))
    dt = 1.0 / config.rate_hz
    data = np.full((n_ticks + 1, len(cols)), np.nan)
    idx = {c: j for j, c in enumerate(cols)}
    j_gamma = idx["gamma_1"]
    j_delta = idx["delta_O"]
    u_cmd = np.zeros(N)
    for k in range(n_ticks + 1):
        t = k * dt
        ref.evaluate(t, M_ref)
        if law is not None and state is not None:
            omega_dot = dynamics(t, x, u_cmd, P)[4:7]  # ω̇ under the command still held
            state.t = t
            state.gamma = x[7 : 7 + N]
            state.gamma_dot = x[7 + N : 7 + 2 * N]
            state.Omega = P.Omega
            state.omega = x[4:7]
            state.omega_dot = omega_dot
            res = law.step(state, M_ref)
            if P.gimbal_model == "accel":
                u_cmd = res.gamma_ddot.copy()
            elif P.gimbal_model == "rate":
                u_cmd = res.gamma_dot_ref.copy()
            else:
                u_cmd = res.u.copy()
            gdr = res.gamma_dot_ref
            deltas = (
                res.delta_O, res.delta_sat, res.delta_uns, res.delta_SR, res.delta_SDA,
                res.eps0, res.w_uns, res.w_sat_inv,
            )  # fmt: skip
        else:
            gdr = np.full(N, np.nan)
            deltas = (math.nan,) * 8
        out = outputs(t, x, u_cmd, P)
        row = data[k]
        row[0] = t
        row[1:4] = out.M
        row[4:7] = M_ref
        row[7:10] = out.theta
        if k > 0:  # θ₁, θ₃ jump by 2π where atan2 wraps: keep them continuous
            prev = data[k - 1]
            for jj in (7, 9):
                row[jj] += 2.0 * math.pi * round((prev[jj] - row[jj]) / (2.0 * math.pi))
        row[10] = out.theta_dot_2
        row[11] = out.lean_rad
        row[12:15] = x[4:7]
        j = j_gamma
        for block in (x[7 : 7 + N], x[7 + N : 7 + 2 * N], gdr, out.u, out.p, P.Omega):
            row[j : j + N] = block
            j += N
        row[j_delta : j_delta + 8] = deltas
        row[j_delta + 8 : j_delta + 11] = out.L
        row[j_delta + 11] = out.q_norm
        if on_row is not None:
            on_row(row)
        if k == n_ticks:
            break
        x = integrate_hold(dynamics, t, x, u_cmd, P, dt, config.substeps)
    columns = {c: data[:, j].copy() for c, j in idx.items()}
    return SimResult(
        config=config,
        plant=P,
        columns=columns,
        reference_dir=su.reference_dir,
        gamma0=su.gamma0,
        gamma_anti=su.gamma_anti,
        gamma_sat=su.gamma_sat,
        x_final=x,
    )
