"""The mock's physics, one CMG on a 1-DOF (inverted) pendulum, as pure functions of the state.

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
reaction-wheel moment, so :attr:`~rig.mock.plant.Truth.moment_nm` is eq. (1) + J_Ws Ω̇ ĝ_s. With
the pendulum held (the paper's experiment) θ̇ = θ̈ = 0, the gimbal and rotor decouple and the
holding torque is M_x − m g l sin θ (see :attr:`~rig.mock.plant.Truth.holding_torque_nm`).

Non-conservative forces: gimbal viscous + Coulomb friction (gimbal side, tanh-smoothed sign
``tanh(γ̇ / v_s)`` so RK4 stays accurate through zero velocity), rotor viscous + Coulomb friction,
pivot viscous friction; the gimbal drive torque N·τ_m (rigid) or the gear contact torque
(backlash: a stiff spring k with damping c acting outside a dead band of total width
``backlash_rad``, ``dz``). The rotor and gimbal motor torques come from the device simulators and
pass through :func:`electrical` (supply sag, current limit, back-EMF headroom), which is
evaluated once per sub-step (zero-order hold, like the drives' own discrete current loops).

This module holds the state layout (the indices :data:`THETA` … :data:`OMEGA`,
:func:`initial_state`), the parameters as floats (:class:`PlantConstants`), the pure function
:func:`dynamics` ``(t, x, u, params) -> ẋ`` (python-control style), the electrics
(:func:`electrical`), and the energy, pivot momentum and CMG moment (for
:class:`~rig.mock.plant.Truth` and the tests). :class:`rig.mock.plant.Plant` integrates
:func:`dynamics` by RK4.
"""

from __future__ import annotations

import math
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
        "P_allow", "theta0", "stop", "k_stop", "c_stop",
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
        # A latched free pendulum is held until :meth:`rig.mock.plant.Plant.release_pendulum`.
        self.held = pe.held or pe.latched
        self.theta0 = pe.theta0_rad
        self.stop = pe.stop_rad if pe.stop_rad < math.pi else math.inf  # π: no stops
        self.k_stop = pe.stop_stiffness_nm_rad
        self.c_stop = pe.stop_damping_nm_s_rad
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


def gear_torque(k: PlantConstants, x: State) -> float:
    """Torque the gear transmits to the gimbal (backlash mode), gimbal side, N m."""
    d = x[GAMMA_M] - x[GAMMA]
    hp = k.half_play
    if d > hp:
        return k.k_gear * (d - hp) + k.c_gear * (x[GAMMA_M_DOT] - x[GAMMA_DOT])
    if d < -hp:
        return k.k_gear * (d + hp) + k.c_gear * (x[GAMMA_M_DOT] - x[GAMMA_DOT])
    return 0.0


def stop_torque(k: PlantConstants, theta: float, theta_dot: float) -> float:
    """Torque of the end stops at ±``stop``: a stiff, damped, unilateral contact (it only pushes).

    Zero inside the stops; beyond one, ``k_stop`` times the penetration plus ``c_stop`` times
    the rate into it, never pulling the pendulum back onto the stop.
    """
    if theta > k.stop:
        f = k.k_stop * (theta - k.stop) + k.c_stop * theta_dot
        return -f if f > 0.0 else 0.0
    if theta < -k.stop:
        f = k.k_stop * (-k.stop - theta) - k.c_stop * theta_dot
        return f if f > 0.0 else 0.0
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
        tau_c = gear_torque(k, x)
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
        if th > k.stop or th < -k.stop:
            q_theta += stop_torque(k, th, thd)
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
        pen = abs(x[THETA]) - k.stop
        if pen > 0 and math.isfinite(pen):
            e += 0.5 * k.k_stop * pen * pen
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


#: Builds an :class:`Electrical` from a tuple of its fields without the generated ``__new__``'s
#: Python frame (the same object; :func:`electrical` runs once per plant sub-step).
_new_electrical = tuple.__new__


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
    V_s = k.V_s
    if i_m == 0.0 and i_r == 0.0:
        return Electrical(0.0, 0.0, V_s, 0.0, 0.0, 0.0, False)
    emf_m = k.kt_m * k.N * x[GAMMA_M_DOT]
    emf_r = 0.0 if rotor_locked else k.kt_r * x[OMEGA]
    R_m, R_r = k.R_m, k.R_r
    limited = False
    v_bus = V_s
    if k.supply:
        a = R_m * i_m * i_m + R_r * i_r * i_r
        b = emf_m * i_m + emf_r * i_r
        p = a + b
        P_allow = k.P_allow
        if p > P_allow:
            limited = True
            if a > 0:
                sc = (-b + math.sqrt(b * b + 4.0 * a * P_allow)) / (2.0 * a)
            else:
                sc = P_allow / b
            sc = 1.0 if sc > 1.0 else (0.0 if sc < 0.0 else sc)
            i_m *= sc
            i_r *= sc
            p = P_allow
        R_s = k.R_s
        if p > 0 and R_s > 0:
            disc = V_s * V_s - 4.0 * R_s * p
            v_bus = 0.5 * (V_s + math.sqrt(disc if disc > 0 else 0.0))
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
    return _new_electrical(Electrical, (i_m, i_r, v_bus, i_bus if i_bus > 0 else 0.0, i_od, i_ve,
                                        limited))


def initial_state(p: PlantParams) -> State:
    """The state vector at t = 0 from ``p.initial`` and ``p.pendulum``."""
    i = p.initial
    thd = 0.0 if p.pendulum.held or p.pendulum.latched else i.theta_dot_rad_s
    return (p.pendulum.theta0_rad, thd, i.gamma_rad, i.gamma_dot_rad_s, i.gamma_rad,
            i.gamma_dot_rad_s, 0.0, i.omega_rad_s)
