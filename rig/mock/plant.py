"""The physics plant of the mock rig: one CMG on a one-degree-of-freedom (inverted) pendulum.

Geometry (docs/architecture.md): the pendulum turns about the inertial +x axis by θ (θ = 0
upright). On the pendulum the gimbal axis is ĝ_g = +z; the gimbal angle γ turns the spin axis
about it, ĝ_s(γ) = cos γ x̂ + sin γ ŷ, and ĝ_t = ĝ_g × ĝ_s = −sin γ x̂ + cos γ ŷ, so ĝ_s(0) = +x,
ĝ_t(0) = +y and γ = 0 is the saturation singularity of a positive M_x command. Ω is the rotor
speed relative to the gimbal frame, positive about +ĝ_s.

Generalised coordinates q = (θ, γ, φ) with φ̇ = Ω, plus the motor angle γ_m (gimbal-side units,
γ_m = motor angle / gear_ratio) when the gear has backlash. With J_T = diag(J_Ts, J_Tt, J_Tg) the
gimbal frame + rotor inertia in gimbal axes, the gimbal-fixed components of the pendulum rate
are ω_s = θ̇ cos γ, ω_t = −θ̇ sin γ, ω_g = 0, and the Lagrangian is

    T = ½ I(γ) θ̇² + ½ J_g γ̇² + J_Ws Ω θ̇ cos γ + ½ J_Ws Ω²  [+ ½ J_mr γ̇_m²]
    I(γ) = J_p + J_Ts cos²γ + J_Tt sin²γ,      V = m g l cos θ  [+ ½ k dz(γ_m − γ)²]

where J_p is the pendulum's inertia about the pivot (arm, CMG mass as a point, motor housings),
J_g = J_Tg + N² J_m for a rigid gear (N = gear_ratio, J_m the motor rotor) or J_g = J_Tg and
J_mr = N² J_m with backlash. Lagrange's equations give

    θ:  I θ̈ + I'(γ) γ̇ θ̇ + J_Ws(Ω̇ cos γ − Ω γ̇ sin γ) − m g l sin θ = Q_θ
    γ:  J_g γ̈ = Q_γ + (J_Tt − J_Ts) sin γ cos γ θ̇² − J_Ws Ω θ̇ sin γ
    φ:  J_Ws (Ω̇ + θ̈ cos γ − θ̇ γ̇ sin γ) = τ_r − f_r(Ω)

The γ equation is eq. (3) of the paper solved for γ̈ (u = Q_γ). The pendulum receives −M with
M = Aγ̇ + Bγ̈ + d of eq. (1)-(2); with the rotor speed changing it also receives the
reaction-wheel moment, so :attr:`Truth.moment_nm` is eq. (1) + J_Ws Ω̇ ĝ_s. With the pendulum
held (the paper's experiment) θ̇ = θ̈ = 0, the gimbal and rotor decouple and the holding torque
is M_x − m g l sin θ (see :attr:`Truth.holding_torque_nm`).

Non-conservative forces: gimbal viscous + Coulomb friction (gimbal side, tanh-smoothed sign
``tanh(γ̇ / v_s)`` so RK4 stays accurate through zero velocity), rotor viscous + Coulomb friction,
pivot viscous friction; the gimbal drive torque N·τ_m (rigid) or the gear contact torque
(backlash: a stiff spring k with damping c acting outside a dead band of total width
``backlash_rad``, ``dz``). The rotor and gimbal motor torques come from the device simulators and
pass through :func:`electrical` (supply sag, current limit, back-EMF headroom), which is
evaluated once per sub-step (zero-order hold, like the drives' own discrete current loops).

The plant is the pure function :func:`dynamics` ``(t, x, u, params) -> ẋ`` (python-control
style) and the stateful RK4 integrator :class:`Plant`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from rig.config.mock import PlantParams

TWO_PI = 2.0 * math.pi

# State vector indices.
THETA, THETA_DOT, GAMMA, GAMMA_DOT, GAMMA_M, GAMMA_M_DOT, PHI, OMEGA = range(8)
STATE_SIZE = 8

State = tuple[float, float, float, float, float, float, float, float]


class PlantConstants:
    """The plant parameters as plain floats, for the inner loop (attribute access is cheap).

    Build with :meth:`from_params`; :func:`dynamics` takes this.
    """

    __slots__ = (
        "J_Ws", "J_Ts", "J_Tt", "J_Tg", "N", "J_g", "J_mr", "backlash", "half_play", "k_gear",
        "c_gear", "b_g", "F_g", "v_g", "b_r", "F_r", "v_r", "held", "J_p", "mgl", "b_p",
        "kt_m", "R_m", "kt_r", "R_r", "pole_pairs", "supply", "V_s", "R_s", "I_lim", "duty",
        "P_allow", "theta0",
    )

    def __init__(self, p: PlantParams) -> None:
        c, g, r, pe, s = p.cmg, p.gimbal, p.rotor, p.pendulum, p.supply
        self.J_Ws, self.J_Ts, self.J_Tt, self.J_Tg = c.J_Ws, c.J_Ts, c.J_Tt, c.J_Tg
        self.N = g.gear_ratio
        self.backlash = g.backlash_rad > 0
        reflected = g.gear_ratio**2 * g.motor_inertia_kg_m2
        self.J_g = c.J_Tg if self.backlash else c.J_Tg + reflected
        self.J_mr = reflected
        self.half_play = 0.5 * g.backlash_rad
        self.k_gear, self.c_gear = g.gear_stiffness_nm_rad, g.gear_damping_nm_s_rad
        self.b_g, self.F_g, self.v_g = (g.viscous_nm_s_rad, g.coulomb_nm,
                                        g.friction_velocity_scale_rad_s)
        self.b_r, self.F_r, self.v_r = (r.viscous_nm_s_rad, r.coulomb_nm,
                                        r.friction_velocity_scale_rad_s)
        self.held = pe.held
        self.theta0 = pe.theta0_rad
        self.J_p = pe.inertia_kg_m2
        self.mgl = pe.mass_kg * pe.gravity_m_s2 * pe.com_m
        self.b_p = pe.viscous_nm_s_rad
        self.kt_m, self.R_m = g.motor_kt_nm_a, g.motor_resistance_ohm
        self.kt_r, self.R_r = r.kt_nm_a, r.resistance_ohm
        self.pole_pairs = r.pole_pairs
        self.supply = s.enabled
        self.V_s, self.R_s, self.I_lim, self.duty = (s.voltage_v, s.resistance_ohm,
                                                     s.current_limit_a, s.max_duty)
        # Largest power the supply delivers: at its current limit, or at the maximum-power
        # point V_s/2 if the limit lies beyond it.
        p_at_limit = (s.voltage_v - s.resistance_ohm * s.current_limit_a) * s.current_limit_a
        p_max = s.voltage_v**2 / (4 * s.resistance_ohm) if s.resistance_ohm > 0 else math.inf
        if s.resistance_ohm > 0 and s.current_limit_a > s.voltage_v / (2 * s.resistance_ohm):
            p_at_limit = p_max
        self.P_allow = min(p_at_limit, p_max)

    @classmethod
    def from_params(cls, p: PlantParams) -> PlantConstants:
        """Return the constants of ``p``."""
        return cls(p)


class PlantInput(NamedTuple):
    """Inputs of :func:`dynamics`, held constant over one sub-step.

    Attributes:
        motor_torque_nm: Gimbal motor torque actually produced, motor side.
        rotor_torque_nm: Rotor motor torque actually produced (about +ĝ_s).
        rotor_locked: The rotor is mechanically locked (fault injection): Ω ≡ 0.
        pendulum_torque_nm: External torque on the pendulum about +x (disturbance).
    """

    motor_torque_nm: float = 0.0
    rotor_torque_nm: float = 0.0
    rotor_locked: bool = False
    pendulum_torque_nm: float = 0.0


ZERO_INPUT = PlantInput()


def _gear_torque(k: PlantConstants, x: State) -> float:
    """Torque the gear transmits to the gimbal (backlash mode), gimbal side, N m."""
    d = x[GAMMA_M] - x[GAMMA]
    hp = k.half_play
    if d > hp:
        return k.k_gear * (d - hp) + k.c_gear * (x[GAMMA_M_DOT] - x[GAMMA_DOT])
    if d < -hp:
        return k.k_gear * (d + hp) + k.c_gear * (x[GAMMA_M_DOT] - x[GAMMA_DOT])
    return 0.0


def gimbal_friction(k: PlantConstants, gamma_dot: float) -> float:
    """Gimbal friction torque (opposes motion), gimbal side, N m."""
    return k.b_g * gamma_dot + k.F_g * math.tanh(gamma_dot / k.v_g)


def rotor_friction(k: PlantConstants, omega: float) -> float:
    """Rotor friction torque (opposes spin), N m."""
    return k.b_r * omega + k.F_r * math.tanh(omega / k.v_r)


def dynamics(t: float, x: State, u: PlantInput, params: PlantConstants) -> State:
    """The plant's state derivative ẋ = f(t, x, u) (see the module docstring for the equations).

    Args:
        t: Time, s (the plant is time-invariant; kept for the python-control signature).
        x: State (θ, θ̇, γ, γ̇, γ_m, γ̇_m, φ, Ω): rad and rad/s, γ_m gimbal-side units.
        u: Inputs, held over the step.
        params: Plant constants (:meth:`PlantConstants.from_params`).

    Returns:
        ẋ in the same order.
    """
    del t
    k = params
    gd = x[GAMMA_DOT]
    om = 0.0 if u.rotor_locked else x[OMEGA]
    # Drive torque on the gimbal and the motor-side acceleration.
    if k.backlash:
        tau_c = _gear_torque(k, x)
        gmdd = (k.N * u.motor_torque_nm - tau_c) / k.J_mr
        q_gamma = tau_c - gimbal_friction(k, gd)
    else:
        q_gamma = k.N * u.motor_torque_nm - gimbal_friction(k, gd)
        gmdd = 0.0  # replaced by γ̈ below
    q_phi = u.rotor_torque_nm - rotor_friction(k, om)

    if k.held:
        gdd = q_gamma / k.J_g
        thdd = 0.0
        omd = 0.0 if u.rotor_locked else q_phi / k.J_Ws
        thd = 0.0
    else:
        th, thd = x[THETA], x[THETA_DOT]
        s, c = math.sin(x[GAMMA]), math.cos(x[GAMMA])
        dJ = k.J_Tt - k.J_Ts
        inertia = k.J_p + k.J_Ts * c * c + k.J_Tt * s * s
        d_inertia = 2.0 * dJ * s * c
        gdd = (q_gamma + dJ * s * c * thd * thd - k.J_Ws * om * thd * s) / k.J_g
        q_theta = u.pendulum_torque_nm - k.b_p * thd + k.mgl * math.sin(th)
        if u.rotor_locked:
            thdd = (q_theta - d_inertia * gd * thd) / inertia
            omd = 0.0
        else:
            # θ and φ equations: [[I, J_Ws c], [J_Ws c, J_Ws]] [θ̈, Ω̇] = [r_θ, r_φ].
            r_theta = q_theta - d_inertia * gd * thd + k.J_Ws * om * gd * s
            r_phi = q_phi + k.J_Ws * thd * gd * s
            thdd = (r_theta - c * r_phi) / (inertia - k.J_Ws * c * c)
            omd = r_phi / k.J_Ws - thdd * c
    if not k.backlash:
        return (thd, thdd, gd, gdd, gd, gdd, om, omd)
    return (thd, thdd, gd, gdd, x[GAMMA_M_DOT], gmdd, om, omd)


def energy(x: State, params: PlantConstants) -> float:
    """Total mechanical energy of the plant (kinetic + gravity + gear spring), J.

    Conserved by :func:`dynamics` when no friction, no pendulum damping and no motor torques act.
    """
    k = params
    thd, gd, om = x[THETA_DOT], x[GAMMA_DOT], x[OMEGA]
    if k.held:
        thd = 0.0
    s, c = math.sin(x[GAMMA]), math.cos(x[GAMMA])
    inertia = k.J_p + k.J_Ts * c * c + k.J_Tt * s * s
    e = (0.5 * inertia * thd * thd + 0.5 * k.J_g * gd * gd + k.J_Ws * om * thd * c
         + 0.5 * k.J_Ws * om * om)
    if not k.held:
        e += k.mgl * math.cos(x[THETA])
    if k.backlash:
        e += 0.5 * k.J_mr * x[GAMMA_M_DOT] ** 2
        d = x[GAMMA_M] - x[GAMMA]
        dz = d - k.half_play if d > k.half_play else (d + k.half_play if d < -k.half_play else 0.0)
        e += 0.5 * k.k_gear * dz * dz
    return e


def pivot_momentum(x: State, params: PlantConstants) -> float:
    """Angular momentum of the whole pendulum + CMG about the pivot axis, N m s.

    Its rate equals the external torque on the pendulum (gravity, pivot friction, holding).
    """
    k = params
    s, c = math.sin(x[GAMMA]), math.cos(x[GAMMA])
    inertia = k.J_p + k.J_Ts * c * c + k.J_Tt * s * s
    return inertia * x[THETA_DOT] + k.J_Ws * x[OMEGA] * c


def cmg_moment(
    gamma: float, gamma_dot: float, gamma_ddot: float, omega: float, omega_dot: float,
    theta_dot: float, params: PlantConstants,
) -> tuple[float, float, float]:
    """Moment M on the CMG assembly, eq. (1)-(2) plus the reaction-wheel term, pendulum frame.

    ``M = A γ̇ + B γ̈ + d + J_Ws Ω̇ ĝ_s`` with the body rate ω = θ̇ x̂ (so ω_s = θ̇ cos γ,
    ω_t = −θ̇ sin γ, ω_g = 0). The pendulum receives −M.

    Returns:
        (M_x, M_y, M_z) in N m, in the pendulum frame (x = pivot axis, z = gimbal axis).
    """
    k = params
    s, c = math.sin(gamma), math.cos(gamma)
    gs = (c, s, 0.0)
    gt = (-s, c, 0.0)
    w_s, w_t = theta_dot * c, -theta_dot * s
    a_s = (k.J_Ts - k.J_Tt + k.J_Tg) * w_t
    a_t = (k.J_Ts - k.J_Tt - k.J_Tg) * w_s + k.J_Ws * omega
    # d = J_Ws Ω (ĝ_t ω_g − ĝ_g ω_t), ω_g = 0.
    d_g = -k.J_Ws * omega * w_t
    m_s = a_s * gamma_dot + k.J_Ws * omega_dot
    m_t = a_t * gamma_dot
    m_g = k.J_Tg * gamma_ddot + d_g
    return (m_s * gs[0] + m_t * gt[0], m_s * gs[1] + m_t * gt[1], m_g)


class Electrical(NamedTuple):
    """What :func:`electrical` returns: actual currents and bus state.

    Attributes:
        motor_current_a: Gimbal motor current actually flowing (torque = Kt × this).
        rotor_current_a: Rotor motor current actually flowing.
        bus_voltage_v: DC bus voltage.
        bus_current_a: Total supply current.
        odrive_bus_current_a: The ODrive's share of the bus current.
        vesc_input_current_a: The VESC's share of the bus current.
        limited: True when the supply or the voltage headroom reduced a current.
    """

    motor_current_a: float
    rotor_current_a: float
    bus_voltage_v: float
    bus_current_a: float
    odrive_bus_current_a: float
    vesc_input_current_a: float
    limited: bool


def electrical(
    x: State, motor_current_a: float, rotor_current_a: float, params: PlantConstants,
    rotor_locked: bool = False,
) -> Electrical:
    """Supply and motor electrics: from demanded currents to actual currents and the bus.

    Equivalent DC motors (v = R·i + Kt·ω) on one supply (V_s, R_s, I_lim). The demanded bus
    power P = Σ v·i is delivered at V = (V_s + √(V_s² − 4 R_s P)) / 2; if P exceeds what the
    supply can give (its current limit, or its maximum-power point) both currents are scaled by
    the same factor until it fits. Regenerated power (P < 0) is dumped (brake resistor): the bus
    stays at V_s. Then each motor's current is limited by the voltage headroom
    |R·i + Kt·ω| ≤ max_duty·V, reducing |i| only (never reversing it).

    Args:
        x: Plant state (uses γ̇_m and Ω).
        motor_current_a: Current the ODrive asks for (after its own limits).
        rotor_current_a: Current the VESC asks for (after its own limits).
        params: Plant constants.
        rotor_locked: The rotor is locked (no back-EMF).

    Returns:
        The actual currents and bus figures.
    """
    k = params
    i_m, i_r = motor_current_a, rotor_current_a
    if i_m == 0.0 and i_r == 0.0:
        return Electrical(0.0, 0.0, k.V_s, 0.0, 0.0, 0.0, False)
    emf_m = k.kt_m * k.N * x[GAMMA_M_DOT]
    emf_r = 0.0 if rotor_locked else k.kt_r * x[OMEGA]
    R_m, R_r = k.R_m, k.R_r
    limited = False
    v_bus = k.V_s
    if k.supply:
        a = R_m * i_m * i_m + R_r * i_r * i_r
        b = emf_m * i_m + emf_r * i_r
        p = a + b
        if p > k.P_allow:
            limited = True
            if a > 0:
                sc = (-b + math.sqrt(b * b + 4.0 * a * k.P_allow)) / (2.0 * a)
            else:
                sc = k.P_allow / b
            sc = 1.0 if sc > 1.0 else (0.0 if sc < 0.0 else sc)
            i_m *= sc
            i_r *= sc
            p = k.P_allow
        if p > 0 and k.R_s > 0:
            disc = k.V_s * k.V_s - 4.0 * k.R_s * p
            v_bus = 0.5 * (k.V_s + math.sqrt(disc if disc > 0 else 0.0))
    v_max = k.duty * v_bus
    # Voltage headroom, motor by motor.
    v_m = R_m * i_m + emf_m
    if v_m > v_max and i_m > 0:
        i_m = max(0.0, (v_max - emf_m) / R_m)
        v_m = R_m * i_m + emf_m
        limited = True
    elif v_m < -v_max and i_m < 0:
        i_m = min(0.0, (-v_max - emf_m) / R_m)
        v_m = R_m * i_m + emf_m
        limited = True
    v_r = R_r * i_r + emf_r
    if v_r > v_max and i_r > 0:
        i_r = max(0.0, (v_max - emf_r) / R_r)
        v_r = R_r * i_r + emf_r
        limited = True
    elif v_r < -v_max and i_r < 0:
        i_r = min(0.0, (-v_max - emf_r) / R_r)
        v_r = R_r * i_r + emf_r
        limited = True
    i_od = v_m * i_m / v_bus
    i_ve = v_r * i_r / v_bus
    i_bus = i_od + i_ve
    return Electrical(i_m, i_r, v_bus, i_bus if i_bus > 0 else 0.0, i_od, i_ve, limited)


@dataclass(slots=True)
class Truth:
    """A snapshot of the plant for logging and tests (SI units, gimbal side unless noted).

    Attributes:
        t: Plant time, s.
        theta: Pendulum angle (0 upright), rad.
        theta_dot: Pendulum rate, rad/s.
        theta_ddot: Pendulum acceleration, rad/s².
        gamma: Gimbal angle (continuous), rad.
        gamma_dot: Gimbal rate, rad/s.
        gamma_ddot: Gimbal acceleration, rad/s².
        gamma_motor: Motor angle / gear_ratio (differs from γ by the backlash), rad.
        gamma_motor_dot: Its rate, rad/s.
        rotor_angle: Rotor angle relative to the gimbal frame, rad.
        Omega: Rotor speed relative to the gimbal frame, rad/s.
        Omega_dot: Rotor acceleration, rad/s².
        motor_torque_nm: Gimbal motor torque actually produced, motor side.
        gimbal_torque_nm: Torque the drive puts on the gimbal (gear_ratio × motor torque, or
            the gear contact torque with backlash), gimbal side.
        gimbal_friction_nm: Friction torque on the gimbal (opposing motion).
        rotor_torque_nm: Rotor motor torque actually produced.
        rotor_friction_nm: Rotor friction torque.
        moment_nm: M on the CMG assembly, eq. (1) + J_Ws Ω̇ ĝ_s, pendulum frame (x, y, z).
        holding_torque_nm: Torque the clamp applies to the held pendulum about x (0 if free).
        motor_current_a: Gimbal motor current.
        rotor_current_a: Rotor motor current.
        bus_voltage_v: DC bus voltage.
        bus_current_a: Total supply current.
        supply_limited: True when the supply or headroom limited a current in the last step.
        energy_j: Mechanical energy (:func:`energy`).
        rotor_locked: The rotor-stall fault is active.
    """

    t: float
    theta: float
    theta_dot: float
    theta_ddot: float
    gamma: float
    gamma_dot: float
    gamma_ddot: float
    gamma_motor: float
    gamma_motor_dot: float
    rotor_angle: float
    Omega: float
    Omega_dot: float
    motor_torque_nm: float
    gimbal_torque_nm: float
    gimbal_friction_nm: float
    rotor_torque_nm: float
    rotor_friction_nm: float
    moment_nm: tuple[float, float, float]
    holding_torque_nm: float
    motor_current_a: float
    rotor_current_a: float
    bus_voltage_v: float
    bus_current_a: float
    supply_limited: bool
    energy_j: float
    rotor_locked: bool

    def as_dict(self) -> dict[str, float]:
        """Flatten to ``name -> float`` (moment as ``moment_x_nm`` ...), for logging."""
        out: dict[str, float] = {}
        for name in self.__slots__:
            v = getattr(self, name)
            if name == "moment_nm":
                out["moment_x_nm"], out["moment_y_nm"], out["moment_z_nm"] = v
            else:
                out[name] = float(v)
        return out


def initial_state(p: PlantParams) -> State:
    """The state vector at t = 0 from ``p.initial`` and ``p.pendulum``."""
    i = p.initial
    thd = 0.0 if p.pendulum.held else i.theta_dot_rad_s
    return (p.pendulum.theta0_rad, thd, i.gamma_rad, i.gamma_dot_rad_s, i.gamma_rad,
            i.gamma_dot_rad_s, 0.0, i.omega_rad_s)


def rk4_step(x: State, u: PlantInput, h: float, k: PlantConstants, t: float = 0.0) -> State:
    """One classical Runge-Kutta step of :func:`dynamics` with ``u`` held."""
    k1 = dynamics(t, x, u, k)
    hh = 0.5 * h
    x2 = tuple([a + hh * b for a, b in zip(x, k1, strict=True)])
    k2 = dynamics(t + hh, x2, u, k)  # type: ignore[arg-type]
    x3 = tuple([a + hh * b for a, b in zip(x, k2, strict=True)])
    k3 = dynamics(t + hh, x3, u, k)  # type: ignore[arg-type]
    x4 = tuple([a + h * b for a, b in zip(x, k3, strict=True)])
    k4 = dynamics(t + h, x4, u, k)  # type: ignore[arg-type]
    h6 = h / 6.0
    return tuple([  # type: ignore[return-value]
        a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
    ])


def _rk4_held_rigid(
    x: State, motor_torque_nm: float, rotor_torque_nm: float, rotor_locked: bool, h: float,
    k: PlantConstants,
) -> State:
    """:func:`rk4_step` specialised to a held pendulum and a rigid gear (the default rig).

    The gimbal and rotor then decouple into two independent velocity ODEs, so this does the
    same arithmetic as the general step on four numbers instead of eight (same result to
    rounding, about 5x faster).
    """
    hh = 0.5 * h
    h6 = h / 6.0
    # Gimbal: γ̈ = (N τ_m − b γ̇ − F tanh(γ̇/v)) / J_g.
    drive = k.N * motor_torque_nm
    b, F, v, J = k.b_g, k.F_g, k.v_g, k.J_g
    tanh = math.tanh
    w1 = x[GAMMA_DOT]
    a1 = (drive - b * w1 - F * tanh(w1 / v)) / J
    w2 = w1 + hh * a1
    a2 = (drive - b * w2 - F * tanh(w2 / v)) / J
    w3 = w1 + hh * a2
    a3 = (drive - b * w3 - F * tanh(w3 / v)) / J
    w4 = w1 + h * a3
    a4 = (drive - b * w4 - F * tanh(w4 / v)) / J
    g = x[GAMMA] + h6 * (w1 + 2.0 * w2 + 2.0 * w3 + w4)
    gd = w1 + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    # Rotor: Ω̇ = (τ_r − b Ω − F tanh(Ω/v)) / J_Ws.
    if rotor_locked:
        phi, om = x[PHI], 0.0
    else:
        tr = rotor_torque_nm
        b, F, v, J = k.b_r, k.F_r, k.v_r, k.J_Ws
        o1 = x[OMEGA]
        c1 = (tr - b * o1 - F * tanh(o1 / v)) / J
        o2 = o1 + hh * c1
        c2 = (tr - b * o2 - F * tanh(o2 / v)) / J
        o3 = o1 + hh * c2
        c3 = (tr - b * o3 - F * tanh(o3 / v)) / J
        o4 = o1 + h * c3
        c4 = (tr - b * o4 - F * tanh(o4 / v)) / J
        phi = x[PHI] + h6 * (o1 + 2.0 * o2 + 2.0 * o3 + o4)
        om = o1 + h6 * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
    return (x[THETA], 0.0, g, gd, g, gd, phi, om)


def _rk4_free_rigid(
    x: State, u: PlantInput, h: float, k: PlantConstants,
) -> State:
    """:func:`rk4_step` specialised to a free pendulum and a rigid gear.

    The same arithmetic as :func:`dynamics`, unrolled on scalars (about twice as fast).
    """
    sin, cos, tanh = math.sin, math.cos, math.tanh
    J_Ws, J_Ts, J_Tt, J_p, J_g = k.J_Ws, k.J_Ts, k.J_Tt, k.J_p, k.J_g
    dJ = J_Tt - J_Ts
    drive = k.N * u.motor_torque_nm
    tr, tp, locked = u.rotor_torque_nm, u.pendulum_torque_nm, u.rotor_locked
    b_g, F_g, v_g, b_r, F_r, v_r = k.b_g, k.F_g, k.v_g, k.b_r, k.F_r, k.v_r
    mgl, b_p = k.mgl, k.b_p

    def f(th: float, thd: float, g: float, gd: float, om: float) -> tuple[float, float, float]:
        s, c = sin(g), cos(g)
        sc = s * c
        gdd = (drive - b_g * gd - F_g * tanh(gd / v_g) + dJ * sc * thd * thd
               - J_Ws * om * thd * s) / J_g
        inertia = J_p + J_Ts * c * c + J_Tt * s * s
        q_theta = tp - b_p * thd + mgl * sin(th) - 2.0 * dJ * sc * gd * thd
        if locked:
            return q_theta / inertia, gdd, 0.0
        r_theta = q_theta + J_Ws * om * gd * s
        r_phi = tr - b_r * om - F_r * tanh(om / v_r) + J_Ws * thd * gd * s
        thdd = (r_theta - c * r_phi) / (inertia - J_Ws * c * c)
        return thdd, gdd, r_phi / J_Ws - thdd * c

    hh, h6 = 0.5 * h, h / 6.0
    th1, thd1, g1, gd1, om1 = x[THETA], x[THETA_DOT], x[GAMMA], x[GAMMA_DOT], x[OMEGA]
    if locked:
        om1 = 0.0
    a1, b1, c1 = f(th1, thd1, g1, gd1, om1)
    th2, thd2, g2, gd2, om2 = (th1 + hh * thd1, thd1 + hh * a1, g1 + hh * gd1, gd1 + hh * b1,
                               om1 + hh * c1)
    a2, b2, c2 = f(th2, thd2, g2, gd2, om2)
    th3, thd3, g3, gd3, om3 = (th1 + hh * thd2, thd1 + hh * a2, g1 + hh * gd2, gd1 + hh * b2,
                               om1 + hh * c2)
    a3, b3, c3 = f(th3, thd3, g3, gd3, om3)
    th4, thd4, g4, gd4, om4 = (th1 + h * thd3, thd1 + h * a3, g1 + h * gd3, gd1 + h * b3,
                               om1 + h * c3)
    a4, b4, c4 = f(th4, thd4, g4, gd4, om4)
    th = th1 + h6 * (thd1 + 2.0 * thd2 + 2.0 * thd3 + thd4)
    thd = thd1 + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    g = g1 + h6 * (gd1 + 2.0 * gd2 + 2.0 * gd3 + gd4)
    gd = gd1 + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
    phi = x[PHI] + h6 * (om1 + 2.0 * om2 + 2.0 * om3 + om4)
    om = om1 + h6 * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
    return (th, thd, g, gd, g, gd, phi, om)


class Plant:
    """Stateful RK4 integrator of :func:`dynamics` with the electrics in the loop.

    Each :meth:`step` evaluates :func:`electrical` once (zero-order hold over the sub-step), then
    takes one RK4 step. Not thread-safe: the mock rig guards it with its lock.

    Args:
        params: Plant parameters.
    """

    def __init__(self, params: PlantParams | None = None) -> None:
        self.params = params or PlantParams()
        self.k = PlantConstants.from_params(self.params)
        self.t = 0.0
        self.x: State = initial_state(self.params)
        self.rotor_locked = False
        self.pendulum_torque_nm = 0.0
        self._fast = self.k.held and not self.k.backlash
        self._free_rigid = not self.k.held and not self.k.backlash
        self._tau = (0.0, 0.0)
        self.elec = electrical(self.x, 0.0, 0.0, self.k)

    def step(self, h: float, motor_current_a: float, rotor_current_a: float) -> None:
        """Advance by ``h`` seconds with the drives asking for these currents.

        Args:
            h: Step, s (keep it ≤ 0.5 ms for accuracy with the default parameters).
            motor_current_a: Gimbal motor current demanded by the ODrive.
            rotor_current_a: Rotor motor current demanded by the VESC.
        """
        k = self.k
        locked = self.rotor_locked
        e = electrical(self.x, motor_current_a, rotor_current_a, k, locked)
        self.elec = e
        tau_m = k.kt_m * e.motor_current_a
        tau_r = k.kt_r * e.rotor_current_a
        self._tau = (tau_m, tau_r)
        if self._fast and self.pendulum_torque_nm == 0.0:
            self.x = _rk4_held_rigid(self.x, tau_m, tau_r, locked, h, k)
        else:
            u = PlantInput(tau_m, tau_r, locked, self.pendulum_torque_nm)
            if self._free_rigid:
                self.x = _rk4_free_rigid(self.x, u, h, k)
            else:
                self.x = rk4_step(self.x, u, h, k, self.t)
            if locked:
                x = list(self.x)
                x[OMEGA] = 0.0
                self.x = tuple(x)  # type: ignore[assignment]
        self.t += h

    @property
    def last_input(self) -> PlantInput:
        """The inputs of the last step (actual torques after the electrics)."""
        return PlantInput(self._tau[0], self._tau[1], self.rotor_locked, self.pendulum_torque_nm)

    def set_state(self, **values: float) -> None:
        """Overwrite named state entries (``theta``, ``gamma``, ``Omega`` ...), for tests.

        ``gamma`` and ``gamma_dot`` also set the motor side (no gear deflection).

        Raises:
            KeyError: For an unknown name.
        """
        names = {"theta": THETA, "theta_dot": THETA_DOT, "gamma": GAMMA, "gamma_dot": GAMMA_DOT,
                 "gamma_motor": GAMMA_M, "gamma_motor_dot": GAMMA_M_DOT, "rotor_angle": PHI,
                 "Omega": OMEGA}
        x = list(self.x)
        for name, v in values.items():
            if name not in names:
                raise KeyError(f"unknown state {name!r}; valid: {', '.join(names)}")
            x[names[name]] = float(v)
            if name == "gamma" and "gamma_motor" not in values:
                x[GAMMA_M] = float(v)
            if name == "gamma_dot" and "gamma_motor_dot" not in values:
                x[GAMMA_M_DOT] = float(v)
        self.x = tuple(x)  # type: ignore[assignment]

    def truth(self) -> Truth:
        """Snapshot of the plant (accelerations from :func:`dynamics` at the current state)."""
        k, x, e = self.k, self.x, self.elec
        u = self.last_input
        xd = dynamics(self.t, x, u, k)
        if k.backlash:
            tau_g = _gear_torque(k, x)
        else:
            tau_g = k.N * u.motor_torque_nm
        om = x[OMEGA]
        moment = cmg_moment(x[GAMMA], x[GAMMA_DOT], xd[GAMMA_DOT], om, xd[OMEGA], x[THETA_DOT], k)
        hold = moment[0] - k.mgl * math.sin(x[THETA]) if k.held else 0.0
        return Truth(
            t=self.t, theta=x[THETA], theta_dot=x[THETA_DOT], theta_ddot=xd[THETA_DOT],
            gamma=x[GAMMA], gamma_dot=x[GAMMA_DOT], gamma_ddot=xd[GAMMA_DOT],
            gamma_motor=x[GAMMA_M], gamma_motor_dot=x[GAMMA_M_DOT], rotor_angle=x[PHI],
            Omega=om, Omega_dot=xd[OMEGA], motor_torque_nm=u.motor_torque_nm,
            gimbal_torque_nm=tau_g, gimbal_friction_nm=gimbal_friction(k, x[GAMMA_DOT]),
            rotor_torque_nm=u.rotor_torque_nm,
            rotor_friction_nm=0.0 if self.rotor_locked else rotor_friction(k, om),
            moment_nm=moment, holding_torque_nm=hold, motor_current_a=e.motor_current_a,
            rotor_current_a=e.rotor_current_a, bus_voltage_v=e.bus_voltage_v,
            bus_current_a=e.bus_current_a, supply_limited=e.limited, energy_j=energy(x, k),
            rotor_locked=self.rotor_locked,
        )
