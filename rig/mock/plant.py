"""The mock's plant integrator: :class:`Plant` steps :mod:`rig.mock.dynamics` by RK4.

Each :meth:`Plant.step` evaluates :func:`~rig.mock.dynamics.electrical` once (zero-order hold over
the sub-step, like the drives' own discrete current loops), then takes one classical RK4 step with
the resulting torques held: :func:`rk4_step` in general, or, with a rigid gear, a step specialised
on scalars to the held pendulum (the default rig) or to the free one. :class:`Truth` is the plant's
snapshot for logging and tests. A supply with dynamics (:mod:`rig.mock.supply`) is integrated
after the mechanical step, over the same sub-step, with the drives' power held.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from rig.config.mock import PlantParams
from rig.mock.dynamics import (
    GAMMA,
    GAMMA_DOT,
    GAMMA_M,
    GAMMA_M_DOT,
    OMEGA,
    PHI,
    THETA,
    THETA_DOT,
    PlantConstants,
    PlantInput,
    State,
    cmg_moment,
    dynamics,
    electrical,
    energy,
    gear_torque,
    gimbal_friction,
    initial_state,
    rotor_friction,
    stop_torque,
)
from rig.mock.supply import SupplyDynamics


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
        energy_j: Mechanical energy (:func:`~rig.mock.dynamics.energy`).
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


def rk4_step(x: State, u: PlantInput, h: float, k: PlantConstants, t: float = 0.0) -> State:
    """One classical Runge-Kutta step of :func:`~rig.mock.dynamics.dynamics` with ``u`` held."""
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
    theta, _, gamma, w1, _, _, phi, o1 = x  # (θ, θ̇, γ, γ̇, γ_m, γ̇_m, φ, Ω)
    # Gimbal: γ̈ = (N τ_m − b γ̇ − F tanh(γ̇/v)) / J_g.
    drive = k.N * motor_torque_nm
    b, F, v, J = k.b_g, k.F_g, k.v_g, k.J_g
    tanh = math.tanh
    a1 = (drive - b * w1 - F * tanh(w1 / v)) / J
    w2 = w1 + hh * a1
    a2 = (drive - b * w2 - F * tanh(w2 / v)) / J
    w3 = w1 + hh * a2
    a3 = (drive - b * w3 - F * tanh(w3 / v)) / J
    w4 = w1 + h * a3
    a4 = (drive - b * w4 - F * tanh(w4 / v)) / J
    g = gamma + h6 * (w1 + 2.0 * w2 + 2.0 * w3 + w4)
    gd = w1 + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    # Rotor: Ω̇ = (τ_r − b Ω − F tanh(Ω/v)) / J_Ws.
    if rotor_locked:
        om = 0.0
    else:
        tr = rotor_torque_nm
        b, F, v, J = k.b_r, k.F_r, k.v_r, k.J_Ws
        c1 = (tr - b * o1 - F * tanh(o1 / v)) / J
        o2 = o1 + hh * c1
        c2 = (tr - b * o2 - F * tanh(o2 / v)) / J
        o3 = o1 + hh * c2
        c3 = (tr - b * o3 - F * tanh(o3 / v)) / J
        o4 = o1 + h * c3
        c4 = (tr - b * o4 - F * tanh(o4 / v)) / J
        phi = phi + h6 * (o1 + 2.0 * o2 + 2.0 * o3 + o4)
        om = o1 + h6 * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
    return (theta, 0.0, g, gd, g, gd, phi, om)


def _rk4_free_rigid(
    x: State, u: PlantInput, h: float, k: PlantConstants,
) -> State:
    """:func:`rk4_step` specialised to a free pendulum and a rigid gear.

    The same arithmetic as :func:`~rig.mock.dynamics.dynamics`, unrolled on scalars (about twice
    as fast).
    """
    sin, cos, tanh = math.sin, math.cos, math.tanh
    J_Ws, J_Ts, J_Tt, J_p, J_g = k.J_Ws, k.J_Ts, k.J_Tt, k.J_p, k.J_g
    dJ = J_Tt - J_Ts
    drive = k.N * u.motor_torque_nm
    tr, tp, locked = u.rotor_torque_nm, u.pendulum_torque_nm, u.rotor_locked
    b_g, F_g, v_g, b_r, F_r, v_r = k.b_g, k.F_g, k.v_g, k.b_r, k.F_r, k.v_r
    mgl, b_p, stop = k.mgl, k.b_p, k.stop

    def f(th: float, thd: float, g: float, gd: float, om: float) -> tuple[float, float, float]:
        s, c = sin(g), cos(g)
        sc = s * c
        gdd = (drive - b_g * gd - F_g * tanh(gd / v_g) + dJ * sc * thd * thd
               - J_Ws * om * thd * s) / J_g
        inertia = J_p + J_Ts * c * c + J_Tt * s * s
        q_theta = tp - b_p * thd + mgl * sin(th) - 2.0 * dJ * sc * gd * thd
        if th > stop or th < -stop:
            q_theta += stop_torque(k, th, thd)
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


def _moment_x_held_rigid(x: State, tau: tuple[float, float], rotor_locked: bool,
                         k: PlantConstants) -> float:
    """M_x of :func:`~rig.mock.dynamics.cmg_moment` for a held pendulum and a rigid gear.

    The same arithmetic, operation for operation, as :func:`~rig.mock.dynamics.dynamics` (its
    held, rigid branch: Ω̇) followed by ``cmg_moment(...)[0]``, without the general derivative,
    the input record or the y and z components (what every telemetry row needs).
    """
    gd, om, thd = x[GAMMA_DOT], x[OMEGA], x[THETA_DOT]
    # dynamics(): Ω̇ = (τ_r − rotor_friction(Ω)) / J_Ws, 0 when locked (γ̈ enters only M_z).
    if rotor_locked:
        omd = 0.0
    else:
        omd = (tau[1] - (k.b_r * om + k.F_r * math.tanh(om / k.v_r))) / k.J_Ws
    # cmg_moment(): M_x = m_s ĝ_s,x + m_t ĝ_t,x with ĝ_s = (c, s, 0), ĝ_t = (−s, c, 0).
    gamma = x[GAMMA]
    s, c = math.sin(gamma), math.cos(gamma)
    w_s, w_t = thd * c, -thd * s
    a_s = (k.J_Ts - k.J_Tt + k.J_Tg) * w_t
    a_t = (k.J_Ts - k.J_Tt - k.J_Tg) * w_s + k.J_Ws * om
    m_s = a_s * gd + k.J_Ws * omd
    m_t = a_t * gd
    return m_s * c + m_t * -s


class Plant:
    """Stateful RK4 integrator of :func:`~rig.mock.dynamics.dynamics`, electrics in the loop.

    Each :meth:`step` evaluates :func:`~rig.mock.dynamics.electrical` once (zero-order hold over
    the sub-step), then takes one RK4 step. Not thread-safe: the mock rig guards it with its lock.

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
        self._tau = (0.0, 0.0)
        self.elec = electrical(self.x, 0.0, 0.0, self.k)
        #: The supply's dynamics (None: the static supply of :func:`electrical`).
        self.supply: SupplyDynamics | None = (SupplyDynamics(self.params.supply)
                                              if self.params.supply.dynamic else None)
        pe = self.params.pendulum
        #: When the latch let the pendulum go (None: latched, clamped or never latched).
        self.released_at: float | None = None
        #: The pushes as (start, end, torque) on the plant's clock, once they are timed.
        self._pushes: list[tuple[float, float, float]] = []
        self._set_paths()
        if not pe.held and not pe.latched:
            self._time_pushes(0.0)

    def _set_paths(self) -> None:
        self._fast = self.k.held and not self.k.backlash
        self._free_rigid = not self.k.held and not self.k.backlash

    def _time_pushes(self, t0: float) -> None:
        self._pushes = [(t0 + p.at_s, t0 + p.at_s + p.duration_s, p.torque_nm)
                        for p in self.params.pendulum.pushes]

    @property
    def latched(self) -> bool:
        """A free pendulum still held by its release latch."""
        pe = self.params.pendulum
        return not pe.held and pe.latched and self.released_at is None

    def release_pendulum(self) -> bool:
        """Open the release latch: the pendulum falls from rest at its present angle.

        The pushes are timed from now. Returns True when it was latched (a clamped pendulum, or
        one already free, stays as it is).
        """
        if not self.latched:
            return False
        self.released_at = self.t
        self.k.held = False
        self._set_paths()
        self._time_pushes(self.t)
        return True

    def _push_torque(self, t: float) -> float:
        tau = 0.0
        for t0, t1, torque in self._pushes:
            if t0 <= t < t1:
                tau += torque
        return tau

    def step(self, h: float, motor_current_a: float, rotor_current_a: float) -> None:
        """Advance by ``h`` seconds with the drives asking for these currents.

        Args:
            h: Step, s (keep it ≤ 0.5 ms for accuracy with the default parameters).
            motor_current_a: Gimbal motor current demanded by the ODrive.
            rotor_current_a: Rotor motor current demanded by the VESC.
        """
        k = self.k
        locked = self.rotor_locked
        sup = self.supply
        x = self.x
        if sup is None:
            e = electrical(x, motor_current_a, rotor_current_a, k, locked)
        else:  # the bus as the supply's states left it; their power held over the step
            e = sup.electrical(x, motor_current_a, rotor_current_a, k, locked)
        self.elec = e
        tau_m = k.kt_m * e[0]  # e.motor_current_a
        tau_r = k.kt_r * e[1]  # e.rotor_current_a
        self._tau = (tau_m, tau_r)
        if self._pushes:
            self.pendulum_torque_nm = self._push_torque(self.t)
        if self._fast and self.pendulum_torque_nm == 0.0:
            self.x = _rk4_held_rigid(x, tau_m, tau_r, locked, h, k)
        else:
            u = PlantInput(tau_m, tau_r, locked, self.pendulum_torque_nm)
            if self._free_rigid:
                self.x = _rk4_free_rigid(self.x, u, h, k)
            else:
                self.x = rk4_step(self.x, u, h, k, self.t)
            if locked:
                xs = list(self.x)
                xs[OMEGA] = 0.0
                self.x = tuple(xs)  # type: ignore[assignment]
        if sup is not None:
            sup.advance(h)
        self.t += h

    def steps(self, n: int, h: float, motor_current: Callable[[float], float],
              rotor_current: Callable[[float], float]) -> None:
        """``n`` :meth:`step` calls of ``h``, the currents asked for just before each.

        ``motor_current(h)`` and ``rotor_current(h)`` are the drives' controllers (they read
        the plant as the last sub-step left it). The same result as the calls one by one, bit
        for bit; the held pendulum on a rigid gear with the static supply (the default rig)
        takes them without :meth:`step`'s dispatch at every sub-step (unless :meth:`step` was
        replaced, by a subclass or a test).
        """
        step = self.step
        if (self.supply is not None or self._pushes or not self._fast
                or self.pendulum_torque_nm != 0.0
                or getattr(step, "__func__", None) is not Plant.step):  # replaced: call it
            for _ in range(n):
                step(h, motor_current(h), rotor_current(h))
            return
        k = self.k
        locked = self.rotor_locked
        kt_m, kt_r = k.kt_m, k.kt_r
        t = self.t
        tau_m, tau_r = self._tau
        for _ in range(n):
            x = self.x
            e = electrical(x, motor_current(h), rotor_current(h), k, locked)
            self.elec = e
            tau_m = kt_m * e[0]  # e.motor_current_a
            tau_r = kt_r * e[1]  # e.rotor_current_a
            self.x = _rk4_held_rigid(x, tau_m, tau_r, locked, h, k)
            t += h
        self._tau = (tau_m, tau_r)
        self.t = t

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

    def row_truth(self) -> tuple[float, float, float, float, float, float]:
        """(θ, θ̇, γ, γ̇, Ω, M_x) of :meth:`truth`, the same numbers, without the rest of it.

        What the mock backend puts in every telemetry row: no energy, frictions or
        :class:`Truth` to build for it.
        """
        k, x = self.k, self.x
        om = x[OMEGA]
        if self._fast:
            m_x = _moment_x_held_rigid(x, self._tau, self.rotor_locked, k)
        else:
            xd = dynamics(self.t, x, self.last_input, k)
            m_x = cmg_moment(x[GAMMA], x[GAMMA_DOT], xd[GAMMA_DOT], om, xd[OMEGA], x[THETA_DOT],
                             k)[0]
        return x[THETA], x[THETA_DOT], x[GAMMA], x[GAMMA_DOT], om, m_x

    def truth(self) -> Truth:
        """Snapshot of the plant (accelerations from :func:`~rig.mock.dynamics.dynamics` here)."""
        k, x, e = self.k, self.x, self.elec
        u = self.last_input
        xd = dynamics(self.t, x, u, k)
        if k.backlash:
            tau_g = gear_torque(k, x)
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
