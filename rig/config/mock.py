"""The mock backend's parameters: the ``[mock]`` table of a rig profile, as typed models.

:class:`MockRigParams` and every model it nests: the plant (Table I inertias, the gimbal drive,
the rotor, the pendulum, the supply, the initial state), the simulated ODrive, VESC and AMT21
encoders, and the injected faults (:class:`FaultSpec`, with the parser of their command-line
form). They are data only: the simulators that use them are in :mod:`rig.mock`, which this
module does not import, so a rig profile can be validated without loading the mock.

Every model forbids unknown keys, refuses booleans where a number is meant and non-finite floats
(:class:`~rig.config.fields.ProfileModel`); the defaults represent the paper's rig.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Self

from pydantic import Field, ValidationError, field_validator, model_validator

from drivers.amt21 import DEFAULT_ADDRESS
from rig.config.faults import FaultSpec, parse_faults
from rig.config.fields import FieldError, ProfileModel, first_error
from rig.errors import ConfigError

_TWO_PI = 2.0 * math.pi

#: A byte of a version number (ODrive Get_Version, VESC FW_VERSION send u8).
_U8 = Annotated[int, Field(ge=0, le=255)]

#: Most faults one profile or command line may inject.
MAX_FAULTS = 1000

#: The smallest DC link capacitance [F] and supply time constant [s] of a dynamic supply: they
#: bound the sub-steps :mod:`rig.mock.supply` takes (0.5 µs: 1000 per 0.5 ms plant step at most).
MIN_CAPACITANCE_F = 1e-6
MIN_SUPPLY_TIME_S = 2e-6

class _Model(ProfileModel):
    """Base of this module's models (:class:`~rig.config.fields.ProfileModel`)."""


# ---------------------------------------------------------------------------------------------
# The plant (rig.mock.plant)


class CmgParams(_Model):
    """Table I, 'exp' column: the CMG's inertias (names as in the paper and ``rig.config``).

    Attributes:
        J_Ws: Rotor (flywheel) inertia about its spin axis, kg m².
        J_Ts: Gimbal frame + rotor inertia about ĝ_s, kg m².
        J_Tt: Gimbal frame + rotor inertia about ĝ_t, kg m².
        J_Tg: Gimbal frame + rotor inertia about ĝ_g, kg m² (without the gimbal motor's rotor).
    """

    J_Ws: float = Field(2.00e-2, gt=0, le=10)
    J_Ts: float = Field(4.00e-2, gt=0, le=10)
    J_Tt: float = Field(2.24e-2, gt=0, le=10)
    J_Tg: float = Field(3.97e-2, gt=0, le=10)

    @model_validator(mode="after")
    def _combined(self) -> Self:
        if self.J_Ts < self.J_Ws:
            raise FieldError("J_Ts", self.J_Ts, f"must be at least J_Ws = {self.J_Ws} (J_Ts is "
                             "the gimbal frame plus the rotor about the spin axis)")
        return self


class GimbalDriveParams(_Model):
    """The gimbal motor, its gear and the gimbal bearing friction.

    Attributes:
        gear_ratio: Motor turns per gimbal turn; gimbal torque = gear_ratio × motor torque.
        motor_inertia_kg_m2: Gimbal motor rotor inertia about its own axis (reflected to the
            gimbal as gear_ratio² × this). Needed (> 0) when ``backlash_rad`` > 0.
        motor_kt_nm_a: Motor torque constant (equivalent DC motor: back-EMF = Kt·ω).
        motor_resistance_ohm: Motor winding resistance (copper loss, voltage headroom).
        viscous_nm_s_rad: Viscous friction of gimbal bearing + gear, gimbal side.
        coulomb_nm: Coulomb friction of gimbal bearing + gear, gimbal side.
        friction_velocity_scale_rad_s: Velocity scale of the tanh that smooths sign(γ̇).
        backlash_rad: Total play of the gear, gimbal side (0 = rigid gear).
        gear_stiffness_nm_rad: Gear stiffness outside the dead band, gimbal side.
        gear_damping_nm_s_rad: Gear contact damping (acts only while the teeth touch).
    """

    gear_ratio: float = Field(10.0, gt=0, le=200)
    motor_inertia_kg_m2: float = Field(2.0e-5, ge=0, le=1e-2)
    motor_kt_nm_a: float = Field(0.08, gt=0, le=10)
    motor_resistance_ohm: float = Field(0.05, gt=0, le=100)
    viscous_nm_s_rad: float = Field(0.01, ge=0, le=100)
    coulomb_nm: float = Field(0.05, ge=0, le=100)
    friction_velocity_scale_rad_s: float = Field(0.005, gt=0, le=10)
    backlash_rad: float = Field(0.0, ge=0, le=0.2)
    gear_stiffness_nm_rad: float = Field(2000.0, gt=0, le=1e6)
    gear_damping_nm_s_rad: float = Field(1.0, ge=0, le=1e4)

    @model_validator(mode="after")
    def _backlash_needs_inertia(self) -> Self:
        if self.backlash_rad > 0 and self.motor_inertia_kg_m2 <= 0:
            raise FieldError("motor_inertia_kg_m2", self.motor_inertia_kg_m2,
                             "must be above 0 when backlash_rad > 0 (the motor side moves on "
                             "its own inside the dead band)")
        return self


class RotorParams(_Model):
    """The rotor motor (driven by the VESC) and the rotor bearing friction.

    Attributes:
        pole_pairs: Rotor motor pole pairs (ERPM = mechanical rpm × pole_pairs).
        kt_nm_a: Rotor motor torque constant (equivalent DC motor).
        resistance_ohm: Rotor motor winding resistance.
        viscous_nm_s_rad: Rotor viscous friction (bearings, air drag linearised).
        coulomb_nm: Rotor Coulomb friction.
        friction_velocity_scale_rad_s: Velocity scale of the tanh that smooths sign(Ω).
    """

    pole_pairs: int = Field(7, ge=1, le=50)
    kt_nm_a: float = Field(0.035, gt=0, le=10)
    resistance_ohm: float = Field(0.04, gt=0, le=100)
    viscous_nm_s_rad: float = Field(5.0e-5, ge=0, le=10)
    coulomb_nm: float = Field(0.005, ge=0, le=10)
    friction_velocity_scale_rad_s: float = Field(0.5, gt=0, le=100)


class Push(_Model):
    """A push on the pendulum: a torque about +x held for a while (a rectangular impulse).

    Attributes:
        at_s: When it begins, s after the pendulum's release (the start of the profile).
        torque_nm: Its torque about +x (positive tips the pendulum towards +θ).
        duration_s: How long it lasts; the impulse is ``torque_nm × duration_s``.
    """

    at_s: float = Field(ge=0, le=3600)
    torque_nm: float = Field(ge=-1000, le=1000)
    duration_s: float = Field(gt=0, le=10)

    @property
    def impulse_nms(self) -> float:
        """The push's angular impulse, N m s."""
        return self.torque_nm * self.duration_s


class PendulumParams(_Model):
    """The one-degree-of-freedom pendulum that carries the CMG (pivot axis +x).

    Attributes:
        held: True: the pendulum is clamped at ``theta0_rad`` (the paper's experiment).
            False: it swings freely under gravity and the CMG's reaction.
        latched: A free pendulum waits on its release latch at ``theta0_rad`` (at rest) until
            the run releases it (:meth:`rig.mock.plant.Plant.release_pendulum`); False: free
            from the start.
        theta0_rad: Initial (or clamped) angle, 0 = upright.
        mass_kg: Total moving mass (pendulum + CMG), for gravity.
        com_m: Pivot to centre of mass; gravity torque m g l sin θ tips it over.
        inertia_kg_m2: Inertia about the pivot axis of everything except the gimbal frame and
            rotor's own rotational inertia (which the plant adds through J_T(γ)).
        viscous_nm_s_rad: Pivot viscous friction.
        gravity_m_s2: Gravitational acceleration.
        stop_rad: Mechanical end stops at ±stop_rad (π: none).
        stop_stiffness_nm_rad: The stops' contact stiffness.
        stop_damping_nm_s_rad: The stops' contact damping (a unilateral contact: it only
            pushes).
        pushes: Disturbances, timed from the release (or from t = 0 when not latched).
    """

    held: bool = True
    latched: bool = False
    theta0_rad: float = Field(0.0, ge=-math.pi, le=math.pi)
    mass_kg: float = Field(6.0, ge=0, le=1000)
    com_m: float = Field(0.3, ge=-5, le=5)
    inertia_kg_m2: float = Field(0.8, ge=0, le=1000)
    viscous_nm_s_rad: float = Field(0.0, ge=0, le=1000)
    gravity_m_s2: float = Field(9.81, ge=0, le=100)
    stop_rad: float = Field(math.pi, gt=0, le=math.pi)
    stop_stiffness_nm_rad: float = Field(2000.0, ge=0, le=1e6)
    stop_damping_nm_s_rad: float = Field(40.0, ge=0, le=1e4)
    pushes: tuple[Push, ...] = Field((), max_length=100)


class SupplyParams(_Model):
    """The bench power supply shared by the ODrive and the VESC.

    A voltage source with series resistance and a current limit (constant-current mode). The
    paper blames poor gimbal rate tracking on power-supply dynamics; a weak supply (low
    ``current_limit_a``, high ``resistance_ohm``) reproduces the sag and the torque limiting.

    Attributes:
        enabled: False: an ideal source at ``voltage_v`` (still with back-EMF headroom).
        voltage_v: Open-circuit voltage.
        resistance_ohm: Series resistance (wires, connectors, source).
        current_limit_a: Current limit; above it both drives are scaled back together.
        max_duty: Largest modulation the drives reach: |R·i + Kt·ω| ≤ max_duty × V_bus.
        response_s: Time constant of the supply's regulation loop (its load-transient recovery);
            0: no dynamics, the static source above, as before bit for bit. Above 0 the
            supply and the drives' DC link capacitance are integrated with the plant
            (:mod:`rig.mock.supply`, docs/hardware.md "The bench supply's dynamics").
        transient_resistance_ohm: The supply's output impedance before its loop reacts: a load
            step ΔI sags its terminals by this × ΔI, recovered within ``response_s``.
        capacitance_f: The DC link capacitance at the drives (both boards' bulk capacitors).
    """

    enabled: bool = True
    voltage_v: float = Field(24.0, gt=0, le=100)
    resistance_ohm: float = Field(0.02, ge=0, le=100)
    current_limit_a: float = Field(20.0, gt=0, le=1000)
    max_duty: float = Field(0.95, gt=0, le=1.0)
    response_s: float = Field(0.0, ge=0, le=1.0)
    transient_resistance_ohm: float = Field(0.0, ge=0, le=100)
    capacitance_f: float = Field(0.0, ge=0, le=1.0)

    @property
    def dynamic(self) -> bool:
        """True when the supply has dynamics (:mod:`rig.mock.supply` integrates it)."""
        return self.enabled and self.response_s > 0

    @model_validator(mode="after")
    def _dynamics(self) -> Self:
        if not self.dynamic:
            return self
        if self.capacitance_f < MIN_CAPACITANCE_F:
            raise FieldError("capacitance_f", self.capacitance_f,
                             f"allowed: {MIN_CAPACITANCE_F:g} to 1 F when response_s > 0 (the "
                             "drives' DC link holds the bus between the supply's reactions)")
        r_out = self.resistance_ohm + self.transient_resistance_ohm
        if r_out * self.capacitance_f < MIN_SUPPLY_TIME_S:
            raise FieldError("capacitance_f", self.capacitance_f,
                             f"allowed: at least {MIN_SUPPLY_TIME_S / max(r_out, 1e-12):.3g} F "
                             f"with resistance_ohm + transient_resistance_ohm = {r_out:g} ohm "
                             f"(the time constant (R + R_t)·C must be at least "
                             f"{MIN_SUPPLY_TIME_S * 1e6:g} µs when response_s > 0)")
        if self.response_s < MIN_SUPPLY_TIME_S:
            raise FieldError("response_s", self.response_s,
                             f"allowed: 0 (no dynamics) or {MIN_SUPPLY_TIME_S:g} to 1 s")
        return self


class InitialState(_Model):
    """Where the plant starts (the pendulum angle is ``PendulumParams.theta0_rad``).

    Attributes:
        gamma_rad: Gimbal angle γ(0).
        gamma_dot_rad_s: Gimbal rate.
        omega_rad_s: Rotor speed Ω (0: the rotor must be spun up through the VESC).
        theta_dot_rad_s: Pendulum rate (ignored when held).
    """

    gamma_rad: float = Field(0.0, ge=-100, le=100)
    gamma_dot_rad_s: float = Field(0.0, ge=-100, le=100)
    omega_rad_s: float = Field(0.0, ge=-3000, le=3000)
    theta_dot_rad_s: float = Field(0.0, ge=-100, le=100)


class PlantParams(_Model):
    """All parameters of the plant; defaults represent the paper's rig (Table I 'exp').

    Attributes:
        cmg: Inertias (Table I).
        gimbal: Gimbal motor, gear, friction, backlash.
        rotor: Rotor motor and friction.
        pendulum: The pendulum (held by default).
        supply: The power supply.
        initial: Initial state.
    """

    cmg: CmgParams = CmgParams()
    gimbal: GimbalDriveParams = GimbalDriveParams()
    rotor: RotorParams = RotorParams()
    pendulum: PendulumParams = PendulumParams()
    supply: SupplyParams = SupplyParams()
    initial: InitialState = InitialState()


# ---------------------------------------------------------------------------------------------
# The simulated ODrive (rig.mock.odrive_sim)


class CyclicRates(_Model):
    """Cyclic message periods, ``axis.config.can.*_msg_rate_ms``; 0 turns a message off.

    Messages that the firmware line lacks (torques, temperature, error, powers in 0.5) are not
    sent whatever their rate.
    """

    heartbeat_ms: int = Field(100, ge=0, le=60_000)
    encoder_ms: int = Field(2, ge=0, le=60_000)
    torques_ms: int = Field(2, ge=0, le=60_000)
    iq_ms: int = Field(10, ge=0, le=60_000)
    bus_voltage_ms: int = Field(10, ge=0, le=60_000)
    temperature_ms: int = Field(100, ge=0, le=60_000)
    error_ms: int = Field(100, ge=0, le=60_000)
    powers_ms: int = Field(0, ge=0, le=60_000)


class OdriveSimParams(_Model):
    """The simulated ODrive's configuration (as saved on the device).

    Attributes:
        node_id: ``axis.config.can.node_id``.
        firmware: CAN Simple layout, ``"0.6"`` or ``"0.5"``.
        arm_delay_s: Time from Set_Axis_State(CLOSED_LOOP_CONTROL) to the axis being armed.
        vel_gain: Velocity loop gain, N m / (rev/s), motor side.
        vel_integrator_gain: Velocity loop integrator gain, N m / rev, motor side.
        torque_limit_nm: ``motor.config.torque_lim``, motor side.
        current_limit_a: ``motor.config.current_lim`` (also set by Set_Limits).
        vel_limit_rev_s: ``controller.config.vel_limit`` (also set by Set_Limits).
        enable_torque_mode_vel_limit: Torque mode reduces torque near ``vel_limit``.
        watchdog_timeout_s: ``axis.config.watchdog_timeout``; 0 disables the watchdog.
        pos_offset_rev: Motor position at γ_m = 0 [rev].
        encoder_cpr: Motor encoder counts per turn for the position estimate (0: exact).
        vel_noise_rev_s: Standard deviation of the velocity estimate's noise [rev/s].
        iq_noise_a: Standard deviation of the measured Iq's noise [A].
        undervoltage_trip_v: DC bus under-voltage trip level (0.6).
        fet_temperature_c: Reported FET temperature (-50 to 200 °C).
        motor_temperature_c: Reported motor temperature (-50 to 200 °C, or NaN: no thermistor;
            the only float of the profiles that may be non-finite).
        hw_version: (major, minor, variant) reported by Get_Version, bytes (0-255).
        fw_version: (major, minor, revision, unreleased) reported by Get_Version, bytes.
        rates: Cyclic message periods.
    """

    node_id: int = Field(0, ge=0, le=63)
    firmware: Literal["0.5", "0.6"] = "0.6"
    arm_delay_s: float = Field(0.01, ge=0, le=10)
    vel_gain: float = Field(1.0, ge=0, le=1000)
    vel_integrator_gain: float = Field(2.0, ge=0, le=1e5)
    torque_limit_nm: float = Field(1.2, gt=0, le=100)
    current_limit_a: float = Field(20.0, gt=0, le=500)
    vel_limit_rev_s: float = Field(20.0, gt=0, le=1000)
    enable_torque_mode_vel_limit: bool = True
    watchdog_timeout_s: float = Field(0.1, ge=0, le=60)
    pos_offset_rev: float = Field(0.0, ge=-1e6, le=1e6)
    encoder_cpr: int = Field(16384, ge=0, le=1 << 24)
    vel_noise_rev_s: float = Field(0.002, ge=0, le=10)
    iq_noise_a: float = Field(0.02, ge=0, le=10)
    undervoltage_trip_v: float = Field(10.0, ge=0, le=100)
    fet_temperature_c: float = Field(35.0, ge=-50, le=200)
    motor_temperature_c: float = Field(30.0, allow_inf_nan=True)
    hw_version: tuple[_U8, _U8, _U8] = (5, 2, 0)
    fw_version: tuple[_U8, _U8, _U8, _U8] = (0, 6, 10, 0)

    @field_validator("motor_temperature_c")
    @classmethod
    def _temperature(cls, v: float) -> float:
        if not math.isnan(v) and not -50 <= v <= 200:
            raise ValueError("allowed: -50 to 200 °C, or nan (no thermistor)")
        return v
    rates: CyclicRates = CyclicRates()


# ---------------------------------------------------------------------------------------------
# The simulated VESC (rig.mock.vesc_sim)


class VescSimParams(_Model):
    """The simulated VESC's configuration (motor and app configuration).

    Attributes:
        controller_id: The ESC's CAN id, reported in GET_VALUES.
        current_max_a: ``l_current_max``: largest motor current.
        current_min_a: ``l_current_min``: largest braking (negative) motor current.
        in_current_max_a: ``l_in_current_max``: largest input (battery) current.
        erpm_max: ``l_max_erpm``: SET_RPM targets are clamped to ±this.
        speed_kp: ``s_pid_kp``. The defaults (0.02, 0.01, 0) are tuned for the rig's flywheel
            (J_Ws = 0.02 kg m², 50 A, Kt = 0.035 N m/A: no overshoot from a step); the VESC Tool
            defaults (0.004, 0.004, 0.0001) overshoot by about 25 % on it.
        speed_ki: ``s_pid_ki``.
        speed_kd: ``s_pid_kd``.
        speed_min_erpm: ``s_pid_min_erpm``: below this target the motor is released.
        speed_ramp_erpm_s: ``s_pid_ramp_erpms_s``: the speed set point ramps towards the
            SET_RPM target at this rate (0: steps).
        timeout_ms: ``app_conf.timeout_msec``; 0 disables the timeout.
        timeout_brake_current_a: ``app_conf.timeout_brake_current``.
        temp_fet_c: Reported MOSFET temperature (-50 to 200 °C).
        temp_motor_c: Reported motor temperature (-50 to 200 °C).
        erpm_noise: Standard deviation of the reported ERPM's noise.
        current_noise_a: Standard deviation of the reported motor current's noise.
        fw_version: (major, minor) reported by FW_VERSION, bytes (0-255).
        hw_name: Hardware name reported by FW_VERSION.
    """

    controller_id: int = Field(0, ge=0, le=255)
    current_max_a: float = Field(50.0, gt=0, le=500)
    current_min_a: float = Field(-50.0, ge=-500, lt=0)
    in_current_max_a: float = Field(30.0, gt=0, le=500)
    erpm_max: float = Field(100_000.0, gt=0, le=1e6)
    speed_kp: float = Field(0.02, ge=0, le=10)
    speed_ki: float = Field(0.01, ge=0, le=10)
    speed_kd: float = Field(0.0, ge=0, le=10)
    speed_min_erpm: float = Field(900.0, ge=0, le=1e5)
    speed_ramp_erpm_s: float = Field(25_000.0, ge=0, le=1e7)
    timeout_ms: int = Field(1000, ge=0, le=600_000)
    timeout_brake_current_a: float = Field(0.0, ge=0, le=500)
    temp_fet_c: float = Field(32.0, ge=-50, le=200)
    temp_motor_c: float = Field(28.0, ge=-50, le=200)
    erpm_noise: float = Field(5.0, ge=0, le=1e4)
    current_noise_a: float = Field(0.05, ge=0, le=100)
    fw_version: tuple[_U8, _U8] = (6, 2)
    hw_name: str = Field("60", min_length=1, max_length=32)


# ---------------------------------------------------------------------------------------------
# The simulated AMT21 encoders (rig.mock.amt21_sim)


class Amt21EncoderParams(_Model):
    """One simulated encoder.

    Attributes:
        address: Node address (default 0x54, two low bits clear).
        bits: Resolution, 12 or 14.
        multi_turn: Answers the turns command.
        measures: ``gimbal`` (γ, gimbal side) or ``pendulum`` (θ).
        offset_rad: The reading at angle 0 (mounting offset).
        direction: +1 or −1: sign of counts per angle.
        noise_counts: Standard deviation of the reading's noise, in counts.
    """

    address: int = Field(DEFAULT_ADDRESS, ge=0, le=0xFC)
    bits: Literal[12, 14] = 14
    multi_turn: bool = False
    measures: Literal["gimbal", "pendulum"] = "gimbal"
    offset_rad: float = Field(0.0, ge=-_TWO_PI, le=_TWO_PI)
    direction: Literal[-1, 1] = 1
    noise_counts: float = Field(0.3, ge=0, le=1000)

    @field_validator("address")
    @classmethod
    def _aligned(cls, v: int) -> int:
        if v & 0x03:
            raise ValueError(f"0x{v:02x} must have its two low bits clear (a multiple of 4)")
        return v


class EncoderMount(_Model):
    """How the mock's gimbal encoder is really mounted (``[backend.encoder_mount]``).

    The rig profile's ``[encoder] angle_offset_rad`` and ``direction`` are what the rig *believes*;
    this is what the simulated part does, unknown to the rig profile under test, so that
    ``rig calibrate encoder`` has something to find. The encoder reads
    ``direction·γ + offset_rad`` (γ the plant's angle, 0 at the saturation singularity of a
    positive command). The defaults (0, +1) are what the default rig profile believes, so a
    profile that keeps its encoder's defaults reads the plant's γ.

    Attributes:
        offset_rad: What the encoder reads at the plant's γ = 0, rad.
        direction: +1 or −1: the sign of the encoder's counts per γ.
    """

    offset_rad: float = Field(0.0, ge=-_TWO_PI, le=_TWO_PI)
    direction: Literal[-1, 1] = 1


class Amt21SimParams(_Model):
    """The encoder bus.

    Attributes:
        encoders: The encoders on the bus (the gimbal encoder at 0x54 by default).
        echo: The adapter echoes every request byte (tied RS-485 lines).
        restart_s: Silence after set-zero or reset.
    """

    encoders: tuple[Amt21EncoderParams, ...] = (Amt21EncoderParams(),)
    echo: bool = False
    restart_s: float = Field(0.25, ge=0, le=10)

    @model_validator(mode="after")
    def _unique(self) -> Amt21SimParams:
        seen = [e.address for e in self.encoders]
        if len(set(seen)) != len(seen):
            raise FieldError("encoders", [hex(a) for a in seen], "the addresses must differ")
        return self


# ---------------------------------------------------------------------------------------------
# The timing of the links (rig.mock.timing)

#: The named timing presets (``[backend] timing = "typical"``); docs/hardware.md argues them.
TIMING_PRESETS = ("ideal", "typical", "worst")


class LinkTiming(_Model):
    """The delivery time of one direction of one link (see :mod:`rig.mock.timing`).

    A frame (or a serial reply) sent at ``t`` is delivered at ``t + latency_s + U(0, jitter_s)``,
    then rounded up to the next boundary of the adapter's USB frames (``usb_frame_s``, at a phase
    drawn once per run), or lost with probability ``loss``. All zero: delivered at once.

    Attributes:
        latency_s: The fixed part: wire time, the device's turnaround, the host stack.
        jitter_s: The width of the uniformly distributed part (an FTDI latency timer's phase,
            a loaded hub's scheduling).
        usb_frame_s: The USB frame period the adapter delivers in (full speed: 0.001 s;
            0: not quantised).
        loss: Probability that one frame (one serial reply) is lost.
    """

    latency_s: float = Field(0.0, ge=0, le=1.0)
    jitter_s: float = Field(0.0, ge=0, le=1.0)
    usb_frame_s: float = Field(0.0, ge=0, le=0.1)
    loss: float = Field(0.0, ge=0, le=0.5)

    @property
    def ideal(self) -> bool:
        """True when the link delivers at once and never loses anything."""
        return not (self.latency_s or self.jitter_s or self.usb_frame_s or self.loss)


_CAN_WIRE_S = 130e-6  # one 8-byte frame at 1 Mbit/s with bit stuffing (111-135 bits)
_VESC_REPLY_S = 0.5e-3 + 21 * 10 / 115200  # the VESC's turnaround + a 21-byte reply at 115200
_AMT21_REPLY_S = 3e-6 + 3 * 10 / 2e6  # the AMT21's turnaround + request and 2-byte reply, 2 Mbd

#: The presets' values (docs/hardware.md, "Timing of the links", argues each number).
_PRESETS: dict[str, dict[str, Any]] = {
    "ideal": {},
    "typical": {  # a candleLight adapter, an FTDI at latency_timer 1 ms, a quiet USB port
        "can_to_host": {"latency_s": _CAN_WIRE_S, "jitter_s": 100e-6, "usb_frame_s": 0.001,
                        "loss": 1e-4},
        "can_to_device": {"latency_s": _CAN_WIRE_S, "jitter_s": 50e-6, "usb_frame_s": 0.001},
        "vesc_reply": {"latency_s": _VESC_REPLY_S, "jitter_s": 0.002, "usb_frame_s": 0.001},
        "encoder_reply": {"latency_s": _AMT21_REPLY_S, "jitter_s": 0.001,
                          "usb_frame_s": 0.001},
        "odrive_clock_ppm": 20.0,
    },
    "worst": {  # FTDI latency_timer left at 16 ms, both adapters behind a loaded USB hub
        "can_to_host": {"latency_s": _CAN_WIRE_S, "jitter_s": 0.003, "usb_frame_s": 0.001,
                        "loss": 1e-3},
        "can_to_device": {"latency_s": _CAN_WIRE_S, "jitter_s": 0.002, "usb_frame_s": 0.001,
                          "loss": 1e-3},
        "vesc_reply": {"latency_s": _VESC_REPLY_S, "jitter_s": 0.016, "usb_frame_s": 0.001,
                       "loss": 1e-3},
        "encoder_reply": {"latency_s": _AMT21_REPLY_S, "jitter_s": 0.016,
                          "usb_frame_s": 0.001, "loss": 1e-3},
        "odrive_clock_ppm": 50.0,
    },
}


class TimingParams(_Model):
    """The timing of the mock's links (``[backend] timing``: a preset's name, or a table).

    ``timing = "typical"`` takes a preset; a ``[backend.timing]`` table starts from its
    ``preset`` (default ``ideal``) and overrides what it names, link by link and field by field
    (``can_to_host = { latency_s = 0.005 }`` keeps the preset's other fields of that link).
    ``ideal`` (every link zero, no drift) is the mock as it was: every frame and reply delivered
    at once, the ODrive's cyclic messages on the loop's clock, bit for bit.

    Attributes:
        preset: The preset the table starts from.
        can_to_host: The ODrive's frames to the host (cyclic messages, RTR replies) through the
            USB-CAN adapter.
        can_to_device: The host's frames to the ODrive (setpoints, requests).
        vesc_reply: From the host's write to the VESC's reply being readable (its turnaround,
            the reply's wire time, the USB-serial adapter).
        encoder_reply: From the host's request to the AMT21's reply being readable (the
            turnaround, the wire, the RS-485 adapter's latency timer).
        odrive_clock_ppm: How much faster the ODrive's crystal runs than the loop's clock
            (parts per million; its cyclic messages are scheduled on its own clock).
    """

    preset: Literal["ideal", "typical", "worst"] = "ideal"
    can_to_host: LinkTiming = LinkTiming()
    can_to_device: LinkTiming = LinkTiming()
    vesc_reply: LinkTiming = LinkTiming()
    encoder_reply: LinkTiming = LinkTiming()
    odrive_clock_ppm: float = Field(0.0, ge=-1000, le=1000)

    @model_validator(mode="before")
    @classmethod
    def _from_preset(cls, data: Any) -> Any:
        if isinstance(data, str):
            if data not in TIMING_PRESETS:
                raise ValueError(f"allowed: {', '.join(TIMING_PRESETS)}, or a table")
            data = {"preset": data}
        if not isinstance(data, dict):
            return data
        name = data.get("preset", "ideal")
        if name not in TIMING_PRESETS:
            return data  # the Literal names the allowed values
        base = _PRESETS[name]
        merged: dict[str, Any] = {**base}
        for key, value in data.items():
            if isinstance(value, dict) and isinstance(base.get(key), dict):
                merged[key] = {**base[key], **value}
            else:
                merged[key] = value
        merged["preset"] = name
        return merged

    @property
    def ideal(self) -> bool:
        """True when no link delays or loses anything and the ODrive's clock does not drift."""
        return (self.odrive_clock_ppm == 0.0 and self.can_to_host.ideal
                and self.can_to_device.ideal and self.vesc_reply.ideal
                and self.encoder_reply.ideal)


# ---------------------------------------------------------------------------------------------
# The mock rig (rig.mock.rig)


class MockRigParams(_Model):
    """Everything about the mock rig (the ``[mock]`` table of a rig profile).

    Attributes:
        plant: The physics.
        odrive: The simulated ODrive.
        vesc: The simulated VESC.
        encoders: The simulated AMT21 bus.
        tick_s: The loop period (the ODrive simulator's ``can-delay`` counts in it, and
            ``substeps`` when given).
        max_step_s: The largest RK4 sub-step: each advance is split into as many equal steps
            as it takes (4 per 2 ms tick at 500 Hz, 1 per tick at 2 kHz). The drives'
            controllers run once per sub-step. 0.5 ms keeps the gimbal angle within 0.011
            encoder counts (14 bits) of 62.5 µs steps over 3 s with both drives' loops running,
            and every logged gimbal angle of the pi and pi/2 experiments within two counts of a
            32-sub-step run.
        substeps: Instead of ``max_step_s``: this many sub-steps per ``tick_s`` (the largest
            step is then ``tick_s / substeps``).
        realtime_rate_hz: Rate of the background advance thread with a real-time clock.
        settle_timeout_s: Default wall-clock limit of :meth:`MockRig.settle`.
        serial_link: How the serial simulators are connected to the drivers' ports: ``pty``
            (a raw pty pair each), ``socket`` (an ``AF_UNIX`` socket pair each: the same bytes
            without the kernel's tty worker, see :mod:`rig.mock.serial_sim`), ``memory`` (two
            in-process buffers each: the same bytes without the kernel, thread-free mode
            only), or ``auto``: ``pty`` for a :class:`~rig.mock.rig.MockRig` of its own; the
            mock backend uses ``memory`` in lockstep and ``socket`` in real time.
        faults: Injected faults (CLI strings or tables, see :mod:`rig.mock.faults`), at most
            :data:`MAX_FAULTS`.
        timing: The timing of the links (:class:`TimingParams`: ``ideal``, ``typical``,
            ``worst`` or a table; :mod:`rig.mock.timing`).
    """

    plant: PlantParams = PlantParams()
    odrive: OdriveSimParams = OdriveSimParams()
    vesc: VescSimParams = VescSimParams()
    encoders: Amt21SimParams = Amt21SimParams()
    tick_s: float = Field(0.002, gt=0, le=1.0)
    max_step_s: float = Field(0.0005, gt=0, le=0.1)
    substeps: int | None = Field(None, ge=1, le=1000)
    realtime_rate_hz: float = Field(2000.0, gt=0, le=20_000)
    settle_timeout_s: float = Field(1.0, gt=0, le=60)
    serial_link: Literal["auto", "pty", "socket", "memory"] = "auto"
    faults: tuple[FaultSpec, ...] = Field((), max_length=MAX_FAULTS)
    timing: TimingParams = TimingParams()

    @model_validator(mode="before")
    @classmethod
    def _fault_strings(cls, data: Any) -> Any:
        if isinstance(data, dict) and isinstance(data.get("faults"), list | tuple):
            items = data["faults"]
            if len(items) > MAX_FAULTS:
                raise FieldError("faults", f"[{len(items)} faults]",
                                 f"allowed: at most {MAX_FAULTS}")
            specs: list[FaultSpec] = []
            for i, item in enumerate(items):
                if isinstance(item, dict):  # a table: name its key
                    try:
                        specs.append(FaultSpec.model_validate(item))
                    except ValidationError as err:
                        loc, value, msg = first_error(err)
                        raise (FieldError(f"faults.{i}.{loc}", value, msg) if loc
                               else FieldError(f"faults.{i}", item, msg)) from None
                    continue
                try:
                    specs.extend(parse_faults([item]))
                except ConfigError as err:
                    reason = str(err).removeprefix(f"fault {item!r}: ")
                    raise FieldError(f"faults.{i}", item, reason) from err
            data = {**data, "faults": tuple(specs)}
        return data
