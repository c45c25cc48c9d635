"""Parameters of the CMG array and of the allocation laws (Table I), with every open choice named.

:class:`ControlParams` holds the physical parameters of one CMG (all CMGs of an array are taken to
be identical, as in the paper), the gimbal limits, the weights and gains of the allocation laws
(eq. 9-27) and every choice the paper leaves open (``/work/shared/PAPER-NOTES.md``; the table in
``docs/control.md`` gives the value and the reason for each). Both columns of Table I are
available as presets: :data:`TABLE_I_EXP` (the rig, N = 1) and :data:`TABLE_I_SIM` (the paper's
simulation, N = 2). :class:`HumanParams` and :data:`TABLE_I_SIM_HUMAN` carry the rest of the 'sim'
column (the human model); the control core does not use them.

Units follow Table I; the cost of eq. (11) mixes N·m and W, so the weights' units are nominal.

Every number must be finite and none may be a boolean (``w_M = inf`` or ``k_uns_tau = true`` in a
profile is an error, not a law that returns NaN or a gain of 1). Every gain and weight has an
upper bound, 1e6 unless its description says otherwise: at least three orders of magnitude above
Table I's values (10-500), below where the laws' arithmetic loses meaning (the cost of eq. (11)
squares w·(N·J_Ws·Ω)², about 70 for the rig, so 1e6² · 70² stays far from overflow), so that the
bound catches a slip of the exponent (``k_uns_delta = 1e308``) without constraining a study.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from rig.errors import FieldError

__all__ = [
    "ControlParams",
    "HumanParams",
    "TABLE_I_EXP",
    "TABLE_I_SIM",
    "TABLE_I_SIM_HUMAN",
    "WIE_EPS0_PD_BOUND",
    "k_uns_tau_from_delta_gamma",
]

#: Upper bound of the gains and weights (see the module's docstring).
GAIN_MAX = 1e6

#: Fields that are booleans; every other field is a number, a tuple of numbers or a string.
_BOOL_FIELDS = frozenset({"enforce_limits"})

#: Largest ε₀ for which Wie's matrix in eq. (20) is positive definite at every phase:
#: 2 / (1 + √3) ≈ 0.732 (its off-diagonal part has smallest eigenvalue −(1 + √3)/2 over a cycle).
WIE_EPS0_PD_BOUND: float = 2.0 / (1.0 + math.sqrt(3.0))


class ControlParams(BaseModel):
    """Physical parameters, limits, gains and open choices of the control core (Table I).

    The array is ``N`` identical single-gimbal CMGs. Field names keep the paper's symbols.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    # --- the CMG (Table I) ---------------------------------------------------------------
    N: int = Field(
        ge=1,
        le=8,
        description="Number of CMGs in the array (Table I: N), at most 8: the exact constrained "
        "solve of eq. (19) in the reference implementation tries 3^N active sets (6561 at 8).",
    )
    Omega_rad_s: float = Field(
        gt=0.0,
        le=1e4,
        description="Nominal rotor speed Ω in rad/s (Table I), at most 1e4 (95 000 rpm). The laws "
        "use the measured Ω of each step; this is the set-point for the rotor ESC and for "
        "simulations.",
    )
    J_Ws: float = Field(
        gt=0.0,
        le=10.0,
        description="Flywheel inertia about ĝ_s, kg·m² (J_W,s). At most 10.",
    )
    J_Ts: float = Field(
        gt=0.0,
        le=10.0,
        description="Gimbal + flywheel inertia about ĝ_s, kg·m² (J_T,s). At most 10.",
    )
    J_Tt: float = Field(
        gt=0.0,
        le=10.0,
        description="Gimbal + flywheel inertia about ĝ_t, kg·m² (J_T,t). At most 10.",
    )
    J_Tg: float = Field(
        gt=0.0,
        le=10.0,
        description="Gimbal + flywheel inertia about ĝ_g, kg·m² (J_T,g). At most 10.",
    )
    u_max_nm: float = Field(gt=0.0, le=1e3, description="Gimbal motor torque limit u_max, N·m "
                            "(at most 1000).")
    p_max_w: float = Field(gt=0.0, le=1e5, description="Gimbal motor power limit p_max, W "
                           "(at most 1e5).")

    # --- nominal controller (eq. 9-19) -----------------------------------------------------
    k_gamma_dot: float = Field(
        gt=0.0,
        le=1e5,
        description="Rate-tracking gain k_γ̇ of eq. (9), 1/s (Table I: k_γ), at most 1e5: a "
        "time constant of 10 µs, far below the shortest loop period (100 µs at 10 kHz).",
    )
    w_M: float = Field(ge=0.0, le=GAIN_MAX,
                       description="Moment-tracking weight w_M of eq. (11), 1/(N·m).")
    w_u: float = Field(
        gt=0.0,
        le=GAIN_MAX,
        description="Torque weight w_u of eq. (11), 1/(N·m). Must be > 0: it keeps EᵀWE positive "
        "definite at every singularity (eq. 18 needs the inverse).",
    )
    w_p: float = Field(ge=0.0, le=GAIN_MAX, description="Power weight w_p of eq. (11), 1/W.")

    # --- DSR (eq. 21-27) -------------------------------------------------------------------
    k_sat_1: float = Field(gt=0.0, le=GAIN_MAX,
                           description="k_sat,1 of eq. (21) (Table I: s/rad).")
    k_sat_2: float = Field(gt=0.0, le=100.0, description="Exponent k_sat,2 of eq. (21), at most "
                           "100 (δ_sat ≤ 1, so δ_sat^100 is already below the floor "
                           "w_sat_inv_floor for any δ_sat < 0.76).")
    alpha: tuple[float, ...] = Field(
        description="Escape directions α_i ∈ {-1, 0, 1} of eq. (22)-(23), one per CMG: the sign "
        "of the gimbal rate γ̇_uns,i (gimbal direction, independent of the sign of Ω_i)."
    )
    k_uns_tau: float = Field(
        ge=0.0,
        le=1e4,
        description="k_uns,τ of eq. (23) in rad/(N·m·s) (Table I prints s/rad, which cannot be "
        "right: γ̇_uns = α·k_uns,τ·‖τ_ref‖; PAPER-NOTES 7). See k_uns_tau_from_delta_gamma(). "
        "At most 1e4: with 10 N·m that asks for 1e5 rad/s.",
    )
    k_uns_delta: float = Field(ge=0.0, le=1e8, description="k_uns,δ of eq. (24) (Table I: 1e4), "
                               "at most 1e8: exp(−1e8·δ) is 0 for any δ above 1e-5 already.")
    k_uns_gamma_dot: float = Field(
        ge=0.0,
        le=GAIN_MAX,
        description="k_uns,γ̇ of eq. (24) in (s/rad)²; eq. (24) prints it as k_uns,γ (the same "
        "parameter, PAPER-NOTES 8).",
    )

    # --- open choices (PAPER-NOTES; docs/control.md has the reasons) -----------------------
    k_O: float = Field(
        default=1e-9,
        gt=0.0,
        le=1.0,
        description="Regularisation k_O of eq. (6), N²·m². Only guards τ_ref = 0 (PAPER-NOTES 3); "
        "the small-command behaviour is set by small_command_nm, so k_O is kept "
        "negligible (at most 1).",
    )
    small_command_nm: float = Field(
        default=1e-2,
        ge=0.0,
        le=1e3,
        description="Small-command gate, N·m (PAPER-NOTES 3). When ‖P·τ_ref‖ < this, the measures "
        "are evaluated as for zero command (p = 1, δ_O = 0, so δ_sat = 0 and δ_uns = 1): DSR holds "
        "(brings the gimbals to rest within the limits) instead of reacting to noise. 0 disables "
        "the gate (the paper's raw behaviour, which is the same at exactly τ_ref = 0).",
    )
    w_sat_inv_floor: float = Field(
        default=1e-12,
        gt=0.0,
        le=1.0,
        description="Floor of w_sat^# = k_sat,1⁻¹·δ_sat^k_sat,2 (PAPER-NOTES 4), so w_sat stays "
        "finite in eq. (21) and Λ of eq. (27) and eq. (19) stay non-singular. The fast solver uses "
        "the scaled form w_sat^#·H̄ (well conditioned even at 0); the floor keeps both the same.",
    )
    Omega_norm_min_rad_s: float = Field(
        default=1.0,
        gt=0.0,
        le=1e4,
        description="Lower bound on |Ω_i| in the normalisation √N·J_Ws·|Ω_i| of the measures "
        "(PAPER-NOTES 2), rad/s: a stopped rotor then reads as 'no authority' (δ → 0) instead of "
        "dividing by zero.",
    )
    moment_cost: Literal["tracked", "full"] = Field(
        default="tracked",
        description="Subspace of the moment error in eq. (11): 'tracked' uses W_M projected on the "
        "tracked subspace of the geometry (P·W_M·P; the rig tracks one axis only, Sec. V.B); "
        "'full' uses W_M on all of R³ as eq. (11)-(13) print it (the paper's N = 2 simulation).",
    )
    enforce_limits: bool = Field(
        default=True,
        description="Enforce |u_i| ≤ u_max and the power limits as hard constraints (eq. 19).",
    )
    power_horizon_s: float = Field(
        default=0.002,
        ge=0.0,
        le=1.0,
        description="Horizon h of the true-power bound, s (PAPER-NOTES 9): besides the power at "
        "the measured rate, bound the power (γ̇ + k_γ̇·h·(γ̇_ref − γ̇))·u at the end of a tick of "
        "length h, as eq. (9) predicts the rate there (the power is linear in time over a tick "
        "with a held torque, so both ends bound the whole tick). Default: the loop period at "
        "500 Hz. 0 bounds only the power at the measured rate.",
    )
    power_limit: Literal["both", "true", "linearised"] = Field(
        default="both",
        description="Which power bounds to enforce (PAPER-NOTES 9): 'linearised' is eq. (16)-(17) "
        "|E_p·γ̇_ref − f_p| ≤ p_max; 'true' is |γ̇_i·u_i| ≤ p_max with the measured γ̇ (the power "
        "the motor draws at this sample) and, if power_horizon_s > 0, at the end of the tick; "
        "'both' intersects them (the linearised one is dropped "
        "for a gimbal when the intersection is empty, and the step reports it).",
    )

    # --- Wie's perturbation (eq. 20), law "sw-wie" -----------------------------------------
    wie_eps0_max: float = Field(
        default=0.5,
        ge=0.0,
        lt=WIE_EPS0_PD_BOUND,
        description="Cap on ε₀ of eq. (20): ε₀ = wie_eps0_max·exp(−wie_k_delta·δ_uns). Below "
        "2/(1 + √3) ≈ 0.732 the matrix of eq. (20) is positive definite at every phase "
        "(PAPER-NOTES 5; the paper's ε₀ = exp(−1e4·δ_uns) reaches 1, where it is not).",
    )
    wie_k_delta: float = Field(
        default=1e4, ge=0.0, le=1e8,
        description="Decay of ε₀ with δ_uns (Sec. V.A: ε₀ = e^(−1e4·δ_uns)), at most 1e8.",
    )
    wie_omega_eps_rad_s: float = Field(
        default=2.0 * math.pi * 100.0,
        ge=0.0,
        le=GAIN_MAX,
        description="Modulation frequency ω_ε of eq. (20) in rad/s; Sec. V.A's 'ω_c = 100 Hz' read "
        "as 2π·100 rad/s (PAPER-NOTES 5).",
    )
    wie_phi_rad: tuple[float, float, float] = Field(
        default=(2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0, 2.0 * math.pi),
        description="Phases φ_i = i·2π/3, i = 1..3, of eq. (20), rad (Sec. V.A).",
    )

    # --- baselines "sr" (Bedrossian) and "sda" (Ford & Hall) -------------------------------
    sr_lambda0: float = Field(
        default=0.01,
        ge=0.0,
        le=GAIN_MAX,
        description="SR damping λ = λ₀·exp(−μ·δ_SR²) (Bedrossian: λ₀ exp(−μ det(AAᵀ))), relative "
        "to w_M·N·(J_Ws·Ω)², added as λ·I to EᵀWE.",
    )
    sr_mu: float = Field(default=10.0, ge=0.0, le=GAIN_MAX, description="SR damping decay μ.")
    sda_lambda0: float = Field(
        default=0.01,
        ge=0.0,
        le=GAIN_MAX,
        description="SDA damping λ = λ₀·exp(−μ·δ_SDA), relative to w_M·N·(J_Ws·Ω)², added only "
        "along the weakest right singular vector v of the normalised A (λ·v·vᵀ; Ford & Hall).",
    )
    sda_mu: float = Field(default=10.0, ge=0.0, le=GAIN_MAX,
                          description="SDA damping decay μ.")

    # --- numerics --------------------------------------------------------------------------
    kkt_tol: float = Field(
        default=1e-9,
        gt=0.0,
        le=1e-2,
        description="Relative tolerance of the KKT check of the constrained solution (eq. 19).",
    )

    def with_changes(self, changes: Mapping[str, object]) -> ControlParams:
        """Return a validated copy with some fields changed (e.g. a profile's per-law overrides).

        Args:
            changes: Field name → new value.

        Returns:
            The new parameters.

        Raises:
            pydantic.ValidationError: If a name is unknown or a value invalid (a ValueError).
        """
        return ControlParams.model_validate({**self.model_dump(), **changes})

    @model_validator(mode="before")
    @classmethod
    def _no_bools(cls, data: Any) -> Any:
        # pydantic reads true as 1 or 1.0 where a number is meant; a profile's `w_M = true` is a
        # slip, not a weight of 1.
        if isinstance(data, dict):
            for key, v in data.items():
                items = v if isinstance(v, list | tuple) else (v,)
                if key not in _BOOL_FIELDS and any(isinstance(x, bool) for x in items):
                    raise FieldError(key, v, "a number is needed, not a boolean (true/false)")
        return data

    @model_validator(mode="after")
    def _check_alpha(self) -> ControlParams:
        if len(self.alpha) != self.N:
            raise FieldError("alpha", list(self.alpha),
                             f"alpha has {len(self.alpha)} entries, expected N = {self.N}")
        for a in self.alpha:
            if a not in (-1.0, 0.0, 1.0):
                raise FieldError("alpha", list(self.alpha),
                                 f"alpha entries must be -1, 0 or 1, got {a}")
        return self


class HumanParams(BaseModel):
    """The human model of Table I ('sim' column), for the N = 2 simulation (not the control core).

    Whether J_H is about the pivot or the centre of mass is not said in the paper (PAPER-NOTES 13);
    the simulation that uses this states its choice.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    J_H_u: float = Field(gt=0.0, description="Human inertia about u (anterior), kg·m².")
    J_H_v: float = Field(gt=0.0, description="Human inertia about v (left), kg·m².")
    J_H_w: float = Field(gt=0.0, description="Human inertia about w (longitudinal), kg·m².")
    m_H: float = Field(gt=0.0, description="Human mass, kg.")
    h_H: float = Field(gt=0.0, description="Height of the centre of mass above the pivot, m.")
    theta0_deg: tuple[float, float, float] = Field(
        description="Initial Euler 3-2-3 attitude θ(t₀), deg."
    )
    omega0_rad_s: tuple[float, float, float] = Field(description="Initial body rate ω(t₀), rad/s.")


def k_uns_tau_from_delta_gamma(
    N: int, J_Ws: float, Omega_rad_s: float, delta_gamma_rad: float
) -> float:
    """Return the k_uns,τ of eq. (23) that matches eq. (22) for a perturbation angle Δγ.

    Eq. (22) gives γ̇_uns = α·‖τ_ref‖ / (N·J_Ws·Ω·sin Δγ), so k_uns,τ = 1 / (N·J_Ws·Ω·sin Δγ).

    Args:
        N: Number of CMGs.
        J_Ws: Flywheel inertia, kg·m².
        Omega_rad_s: Rotor speed, rad/s.
        delta_gamma_rad: Assumed angle from the singularity Δγ, rad (0 < Δγ < π).

    Returns:
        k_uns,τ in rad/(N·m·s).

    Raises:
        ValueError: If the arguments are not positive or sin Δγ is not positive.
    """
    s = math.sin(delta_gamma_rad)
    if N < 1 or J_Ws <= 0.0 or Omega_rad_s <= 0.0 or s <= 0.0:
        raise ValueError(
            f"need N >= 1, J_Ws > 0, Omega > 0, 0 < delta_gamma < pi; got N={N}, J_Ws={J_Ws}, "
            f"Omega={Omega_rad_s}, delta_gamma={delta_gamma_rad}"
        )
    return 1.0 / (N * J_Ws * Omega_rad_s * s)


#: Table I, 'exp' column: the rig (one CMG on a held pendulum, one tracked axis).
TABLE_I_EXP = ControlParams(
    N=1,
    Omega_rad_s=419.0,
    J_Ws=2.00e-2,
    J_Ts=4.00e-2,
    J_Tt=2.24e-2,
    J_Tg=3.97e-2,
    u_max_nm=10.0,
    p_max_w=150.0,
    k_gamma_dot=378.0,
    w_M=100.0,
    w_u=10.0,
    w_p=1.0,
    k_sat_1=1.0,
    k_sat_2=2.0,
    alpha=(1.0,),
    k_uns_tau=5.0,
    k_uns_delta=1e4,
    k_uns_gamma_dot=0.0,
    moment_cost="tracked",
)

#: Table I, 'sim' column: the paper's simulation (two parallel-gimbal CMGs on a falling human).
TABLE_I_SIM = ControlParams(
    N=2,
    Omega_rad_s=1650.0,
    J_Ws=3.60e-3,
    J_Ts=3.60e-3,
    J_Tt=1.80e-3,
    J_Tg=1.80e-3,
    u_max_nm=10.0,
    p_max_w=80.0,
    k_gamma_dot=500.0,
    w_M=100.0,
    w_u=10.0,
    w_p=1.0,
    k_sat_1=1.0,
    k_sat_2=2.0,
    alpha=(-1.0, 1.0),
    k_uns_tau=5.0,
    k_uns_delta=1e4,
    k_uns_gamma_dot=0.0,
    moment_cost="full",
)

#: Table I, 'sim' column, the human rows.
TABLE_I_SIM_HUMAN = HumanParams(
    J_H_u=69.0,
    J_H_v=69.0,
    J_H_w=3.15,
    m_H=70.0,
    h_H=0.85,
    theta0_deg=(0.0, 5.0, 0.0),
    omega0_rad_s=(0.0, 0.0, 0.0),
)
