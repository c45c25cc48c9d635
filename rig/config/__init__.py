"""Typed models of the profiles under ``profiles/`` and their loading.

Two kinds of profile:

* a **rig profile** (``rig-mock.toml``, ``rig.toml``): the hardware, Table I's physical
  parameters, limits, links, the loop rate, the time limits of a run's phases, and the backend
  (``[backend]``, a table whose ``kind`` says which: ``hardware`` or ``mock``, the mock's
  plant, simulators, faults, serial links and seed typed in :mod:`rig.config.mock`);
* an **experiment profile** (``pi.toml``, ``pi-half.toml``): the start angle, the moment profile,
  the duration and the controllers with their gains.

Every model forbids unknown keys, refuses a boolean where a number is meant and a non-finite
float (:class:`~rig.config.fields.ProfileModel`), and bounds every number, counts and gains
included. A bad value becomes one :class:`~rig.errors.ConfigError` line that names the file, the
key, the value and what is allowed, before anything runs: the mock's parameters as the backend
will use them (:meth:`RigProfile.mock_rig_params`) when the rig profile is loaded, and a file
too large or nested too deeply (:data:`MAX_PROFILE_BYTES`, :data:`MAX_PROFILE_DEPTH`,
:data:`MAX_PROFILE_VALUES`) before it is validated.

An empty rig profile is the shipped mock: every default of :class:`RigProfile` is the value of
``profiles/rig-mock.toml`` (a test holds them equal), so a profile needs to say only where it
differs. Requiring every key was the alternative; it would make a three-line profile that changes
one limit impossible and gains nothing over a file that says what it changes.
"""

from __future__ import annotations

import copy
import difflib
import math
import re
import tomllib
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar, Union, get_args, get_origin

from pydantic import BaseModel, Field, ValidationError, model_validator

from rig.config.fields import FieldError, ProfileModel

# Where profiles are found (a path, ./profiles, the user's folder, the shipped ones): finding.py.
from rig.config.finding import PROFILES_DIR as PROFILES_DIR
from rig.config.finding import list_profiles as list_profiles
from rig.config.finding import resolve_profile as resolve_profile
from rig.config.mock import MockRigParams, Push
from rig.errors import ConfigError

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Model(ProfileModel):
    """Base of this module's models (:class:`~rig.config.fields.ProfileModel`)."""


class CmgSection(_Model):
    """Table I, the physical parameters of the rig's CMG ('exp' column by default).

    Attributes:
        Omega_rad_s: Nominal rotor speed Ω.
        J_Ws: Rotor (flywheel) inertia about its spin axis, kg m².
        J_Ts: Gimbal + rotor inertia about ĝ_s, kg m².
        J_Tt: Gimbal + rotor inertia about ĝ_t, kg m².
        J_Tg: Gimbal + rotor inertia about ĝ_g, kg m².
        rotor_coulomb_nm: The rotor's dry friction (bearings), N m: with the viscous term it
            says how long a rotor the ESC no longer brakes coasts (reported when a run ends
            with it spinning); the mock's rotor has this friction.
        rotor_viscous_nm_s_rad: The rotor's viscous friction (bearings, air), N m s/rad.
    """

    Omega_rad_s: float = Field(419.0, gt=0, le=2000)
    J_Ws: float = Field(2.00e-2, gt=0, le=10)
    J_Ts: float = Field(4.00e-2, gt=0, le=10)
    J_Tt: float = Field(2.24e-2, gt=0, le=10)
    J_Tg: float = Field(3.97e-2, gt=0, le=10)
    rotor_coulomb_nm: float = Field(0.005, ge=0, le=10)
    rotor_viscous_nm_s_rad: float = Field(5.0e-5, ge=0, le=10)

    @model_validator(mode="after")
    def _combined(self) -> CmgSection:
        # The same check as the mock's plant (rig.config.mock.CmgParams), for hardware too.
        if self.J_Ts < self.J_Ws:
            raise _field_error("J_Ts", self.J_Ts, f"must be at least J_Ws = {self.J_Ws} (J_Ts "
                               "is the gimbal frame plus the rotor about the spin axis)")
        return self


class LimitsSection(_Model):
    """Hard limits enforced by the allocation law and checked by the safety layer.

    Attributes:
        u_max_nm: Gimbal torque limit (gimbal side), |u| ≤ u_max.
        p_max_w: Gimbal mechanical power limit, |γ̇·u| ≤ p_max.
        gimbal_rate_max_rad_s: Largest gimbal rate ever commanded; above 1.25× this the run stops.
        rotor_speed_min_rad_s: Lower end of the rotor speed window while the profile runs.
        rotor_speed_max_rad_s: Upper end of the rotor speed window (overspeed stops the run).
        bus_voltage_min_v: Lowest acceptable drive bus voltage.
        bus_voltage_max_v: Highest acceptable drive bus voltage.
    """

    u_max_nm: float = Field(10.0, gt=0, le=100)
    p_max_w: float = Field(150.0, gt=0, le=5000)
    gimbal_rate_max_rad_s: float = Field(12.0, gt=0, le=100)
    rotor_speed_min_rad_s: float = Field(380.0, ge=0)
    rotor_speed_max_rad_s: float = Field(460.0, gt=0, le=3000)
    bus_voltage_min_v: float = Field(20.0, ge=0)
    bus_voltage_max_v: float = Field(56.0, gt=0, le=100)

    @model_validator(mode="after")
    def _windows(self) -> LimitsSection:
        if self.rotor_speed_min_rad_s >= self.rotor_speed_max_rad_s:
            raise _field_error(
                "rotor_speed_min_rad_s",
                self.rotor_speed_min_rad_s,
                f"must be below rotor_speed_max_rad_s = {self.rotor_speed_max_rad_s}",
            )
        if self.bus_voltage_min_v >= self.bus_voltage_max_v:
            raise _field_error(
                "bus_voltage_min_v",
                self.bus_voltage_min_v,
                f"must be below bus_voltage_max_v = {self.bus_voltage_max_v}",
            )
        return self


class DriveSection(_Model):
    """The gimbal motor: an ODrive on CAN (CAN Simple protocol).

    Attributes:
        interface: Any python-can interface (``socketcan``, ``pcan``, ``kvaser``, ``slcan``,
            ``virtual`` ...). The mock backend always uses ``virtual``.
        channel: The interface's channel (``can0``, ``PCAN_USBBUS1``, a serial port for slcan).
        bitrate: CAN bit rate; 1 Mbit/s keeps the 500 Hz traffic near 20 % bus load.
        node_id: ODrive axis node id.
        firmware: CAN Simple layout, ``"0.6"`` (Pro, S1, Micro) or ``"0.5"`` (v3).
        gear_ratio: Gimbal turns per motor turn inverted: motor turns = gear_ratio × gimbal turns.
        motor_torque_max_nm: The drive's own motor-side torque limit.
        control_mode: ``torque`` sends u/gear_ratio each tick (eq. 9 and 3); ``velocity`` sends
            γ̇_ref to the drive's velocity loop (PAPER-NOTES point 11).
        current_limit_a: The motor current limit the run sets on the drive (Set_Limits).
        watchdog_timeout_s: The ODrive watchdog timeout the rig expects to be configured.
        stale_after_s: A drive sample older than this is a fault, never silently reused.
        heartbeat_lost_s: No heartbeat for this long is a fault.
    """

    interface: str = Field("virtual", min_length=1, max_length=64)
    channel: str = Field("cmg-rig", min_length=1, max_length=256)
    bitrate: int = Field(1_000_000, ge=10_000, le=1_000_000)
    node_id: int = Field(0, ge=0, le=63)
    firmware: Literal["0.5", "0.6"] = "0.6"
    gear_ratio: float = Field(10.0, gt=0, le=200)
    motor_torque_max_nm: float = Field(1.2, gt=0, le=50)
    control_mode: Literal["torque", "velocity"] = "torque"
    current_limit_a: float = Field(60.0, gt=0, le=300)
    watchdog_timeout_s: float = Field(0.1, ge=0.005, le=2.0)
    stale_after_s: float = Field(0.006, gt=0, le=1.0)
    heartbeat_lost_s: float = Field(0.35, gt=0, le=5.0)


class EscSection(_Model):
    """The rotor ESC: a VESC on a UART.

    Attributes:
        port: Serial port path (or a pyserial URL).
        baudrate: UART baud rate; see the link budget in docs/hardware.md.
        pole_pairs: Rotor motor pole pairs (ERPM = mechanical rpm × pole pairs).
        poll_rate_hz: Rate of the selective GET_VALUES poll; must divide the loop rate.
        spin_up_rate_rad_s2: Ramp of the rotor speed command during spin-up and spin-down.
        steady_tolerance: Relative speed band for "Ω is steady".
        steady_time_s: How long Ω must stay in the band before the profile starts.
        spin_down: ``brake`` (brake current) or ``ramp`` (speed ramp to zero) at the end.
        brake_current_a: Brake current for the ``brake`` spin-down.
        stale_after_s: An ESC sample older than this is a fault.
        tracking_error_max_rad_s: Whenever the rotor has a speed command (spin-up, steady,
            profile, arrest, a ramped spin-down), Ω more than this below the command ...
        tracking_time_s: ... for this long stops the run (a stalled or failing rotor is found
            in the phase where it happens, not when the profile starts).
        brake_check_s: While the rotor is braked, Ω must fall by at least
            ``brake_decel_min_rad_s2 × brake_check_s`` in every window of this length ...
        brake_decel_min_rad_s2: ... or the brake has no effect (a faulted ESC): the run says so
            and reports the rotor coasting.
    """

    port: str = Field("mock", min_length=1, max_length=256)
    baudrate: int = Field(115200, ge=9600, le=3_000_000)
    pole_pairs: int = Field(7, ge=1, le=50)
    poll_rate_hz: float = Field(50.0, gt=0, le=500)
    spin_up_rate_rad_s2: float = Field(50.0, gt=0, le=5000)
    steady_tolerance: float = Field(0.01, gt=0, le=0.2)
    steady_time_s: float = Field(0.3, ge=0, le=30)
    spin_down: Literal["brake", "ramp"] = "brake"
    brake_current_a: float = Field(30.0, ge=0, le=200)
    stale_after_s: float = Field(0.25, gt=0, le=5.0)
    tracking_error_max_rad_s: float = Field(40.0, gt=0, le=2000)
    tracking_time_s: float = Field(1.0, gt=0, le=60)
    brake_check_s: float = Field(2.0, gt=0, le=60)
    brake_decel_min_rad_s2: float = Field(5.0, ge=0, le=1000)


class EncoderSection(_Model):
    """The absolute encoder(s): CUI AMT21 on RS-485.

    Attributes:
        port: Serial port path of the RS-485 adapter.
        baudrate: 2 Mbit/s for AMT21xA-xD parts.
        gimbal_address: Node address of the gimbal encoder.
        pendulum_address: Node address of the optional pendulum encoder.
        bits: Resolution, 12 or 14.
        echo: True when the adapter's lines are tied, so each request is echoed back.
        angle_offset_rad: Added to the raw angle so that γ = 0 at the saturation singularity of
            a positive command.
        direction: +1 or -1, the sign of γ per raw count.
        timeout_s: A missing reply after this is an error.
        checkbit_errors_max: Consecutive failed reads (timeouts, check-bit or echo errors)
            before a safe stop.
        max_jump_rad: A change between two readings larger than physically possible.
    """

    port: str = Field("mock", min_length=1, max_length=256)
    baudrate: int = Field(2_000_000, ge=9600, le=2_000_000)
    gimbal_address: int = Field(0x54, ge=0, le=0xFC)
    pendulum_address: int | None = Field(None, ge=0, le=0xFC)
    bits: Literal[12, 14] = 14
    echo: bool = False
    angle_offset_rad: float = Field(0.0, ge=-2 * math.pi, le=2 * math.pi)
    direction: Literal[-1, 1] = 1
    timeout_s: float = Field(0.0002, gt=0, le=0.1)
    checkbit_errors_max: int = Field(10, ge=1, le=100)
    max_jump_rad: float = Field(0.2, gt=0, le=math.pi)

    @model_validator(mode="after")
    def _addresses(self) -> EncoderSection:
        for name, addr in (("gimbal_address", self.gimbal_address),
                           ("pendulum_address", self.pendulum_address)):
            if addr is not None and addr % 4:
                raise _field_error(name, hex(addr), "must be a multiple of 4 (AMT21 node address)")
        if self.pendulum_address is not None and self.pendulum_address == self.gimbal_address:
            raise _field_error("pendulum_address", hex(self.pendulum_address),
                               "must differ from gimbal_address")
        return self


class PendulumSection(_Model):
    """The pendulum that carries the CMG (pivot axis +x), its encoder's calibration and limits.

    Clamped (``free = false``, the paper's experiment and the default) the pendulum stays
    upright and only the ``[moment]`` profiles run. Free, it is held at its start angle by a
    release latch until the run releases it at the start of the profile; the ``fall`` and
    ``balance`` experiments need it free and a pendulum encoder (``encoder.pendulum_address``).

    Attributes:
        free: True: the pendulum swings about its pivot (clamps removed, end stops fitted).
        mass_kg: Total moving mass (pendulum + CMG), for gravity.
        com_m: Pivot to centre of mass (the length of the pendulum for gravity, m g l sin θ).
        inertia_kg_m2: Inertia about the pivot of everything but the gimbal frame's and rotor's
            own rotational inertia (J_T(γ) is added by the physics and the balance design).
        viscous_nm_s_rad: Pivot viscous friction.
        stop_rad: The mechanical end stops at ±stop_rad (where a stopped CMG lets it fall).
        tilt_limit_rad: Beyond this tilt, while the balance loop runs, the run stops safely
            (below ``stop_rad``: the stop is what catches the pendulum after it).
        encoder_offset_rad: Added to the pendulum encoder's raw angle so that θ = 0 upright.
        encoder_direction: +1 or -1, the sign of θ per raw count (θ > 0 falls towards +y × x).
        rate_cutoff_hz: Corner of the low-pass on the differentiated angle (θ̇).
        max_jump_rad: A change of θ between two readings larger than the pendulum can make.
        encoder_errors_max: Consecutive failed pendulum encoder reads before a safe stop (the
            balance loop flies blind meanwhile, on the last θ).
        lower_rate_rad_s: After the profile the balance loop lowers the pendulum onto its
            stop at this rate (the LOWER phase).
        lower_timeout_s: The pendulum not resting on its stop this long after the profile: a
            safe stop.
        deficit_time_s: The balance loop asking for a moment the CMG cannot deliver (beyond
            J_Ws·Ω·|sin γ|·gimbal_rate_max, or at the momentum budget) for longer than this
            stops the run.
    """

    free: bool = False
    mass_kg: float = Field(6.0, ge=0, le=1000)
    com_m: float = Field(0.3, ge=-5, le=5)
    inertia_kg_m2: float = Field(0.8, ge=0, le=1000)
    viscous_nm_s_rad: float = Field(0.0, ge=0, le=1000)
    stop_rad: float = Field(0.35, gt=0, le=math.pi / 2)
    tilt_limit_rad: float = Field(0.26, gt=0, le=math.pi / 2)
    encoder_offset_rad: float = Field(0.0, ge=-2 * math.pi, le=2 * math.pi)
    encoder_direction: Literal[-1, 1] = 1
    rate_cutoff_hz: float = Field(20.0, gt=0, le=1000)
    max_jump_rad: float = Field(0.05, gt=0, le=math.pi)
    encoder_errors_max: int = Field(2, ge=1, le=100)
    lower_rate_rad_s: float = Field(0.5, gt=0, le=10)
    lower_timeout_s: float = Field(5.0, gt=0, le=60)
    deficit_time_s: float = Field(0.5, gt=0, le=60)

    @model_validator(mode="after")
    def _stops(self) -> PendulumSection:
        if self.tilt_limit_rad >= self.stop_rad:
            raise _field_error("tilt_limit_rad", self.tilt_limit_rad,
                               f"must be below stop_rad = {self.stop_rad:g} rad (the run stops "
                               "before the pendulum reaches its stops)")
        return self

    @property
    def mgl(self) -> float:
        """Gravity's torque per sin θ, N m."""
        return self.mass_kg * 9.81 * self.com_m


class LoopSection(_Model):
    """The fixed-rate control loop.

    Attributes:
        rate_hz: Loop rate; the period must be a whole number of microseconds.
        stall_max_s: A tick that starts this late stops the run: the drive went without a
            setpoint for that long (one period more, in fact). Well inside the drive's
            watchdog (``drive.watchdog_timeout_s``, 0.1 s), which would otherwise idle the axis
            mid-run; a stall is what a watchdog is for, scattered late ticks are not.
        overrun_share_max: More overruns (ticks that start more than one period late) than
            this share of the ticks in any window of ``overrun_window_s`` stops the run: the
            loop no longer keeps its rate. Fewer are counted, shown and reported, not fatal:
            a late tick on a busy lab PC sends its setpoint late, the drive holds the last one.
        overrun_window_s: The sliding window of ``overrun_share_max``.
        realtime_priority: SCHED_FIFO priority to ask for (0 = do not ask; the default, as in
            ``rig-mock.toml``, whose simulators a real-time thread starves; ``rig.toml`` asks
            for 50).
        cpu: CPU to pin the control thread to (None = do not pin; up to 1023, Linux's
            ``CPU_SETSIZE``).
        spin_s: The last part of each wait is a busy-wait of this length (real time only):
            waking from ``time.sleep`` is 50-250 µs late, and a core that slept the whole period
            runs the next tick slower (cold caches, clock scaling). Up to the whole period: the
            control thread then never sleeps (it still yields the interpreter lock to the
            writer threads every 100 µs). Not with ``realtime_priority``: a SCHED_FIFO thread
            that never sleeps starves the kernel's work on its CPU and is throttled by the
            kernel (``sched_rt_runtime_us``), so at most 90 % of the period then.
    """

    rate_hz: float = Field(500.0, ge=10, le=10_000)
    stall_max_s: float = Field(0.02, gt=0, le=1.0)
    overrun_share_max: float = Field(0.1, gt=0, le=1.0)
    overrun_window_s: float = Field(1.0, gt=0, le=60.0)
    spin_s: float = Field(0.002, ge=0, le=0.1)
    realtime_priority: int = Field(0, ge=0, le=99)
    cpu: int | None = Field(None, ge=0, le=1023)

    @model_validator(mode="before")
    @classmethod
    def _old_overrun_limit(cls, data: Any) -> Any:
        if isinstance(data, dict) and "overruns_max" in data:
            raise _field_error("overruns_max", data["overruns_max"],
                               "replaced by stall_max_s (one long stall), overrun_share_max and "
                               "overrun_window_s (too many late ticks in a window): see "
                               "docs/safety.md")
        return data

    @model_validator(mode="after")
    def _period(self) -> LoopSection:
        period_us = 1e6 / self.rate_hz
        if abs(period_us - round(period_us)) > 1e-9:
            raise _field_error("rate_hz", self.rate_hz,
                               "the period 1/rate_hz must be a whole number of microseconds "
                               "(e.g. 250, 500, 1000, 2000)")
        spin_max = 0.9 * period_us * 1e-6
        if self.realtime_priority > 0 and self.spin_s > spin_max + 1e-12:
            raise _field_error("spin_s", self.spin_s,
                               f"with realtime_priority > 0 the loop must sleep part of each "
                               f"period: allowed 0 to {spin_max:g} s (90 % of 1/rate_hz), or "
                               "set realtime_priority = 0")
        return self


class SequenceSection(_Model):
    """The phases of a run: how long each may take, and when a gimbal or a rotor counts as at rest.

    Every limit ends the run in a safe stop, with the reason, when it runs out.

    Attributes:
        arm_timeout_s: ARM: closed-loop control confirmed and every sample fresh within this.
        hold_bandwidth_hz: MOVE, SPINUP, STEADY, SPINDOWN: natural frequency of the gimbal's
            critically damped PD hold (and of the slow move to the start angle).
        steady_timeout_s: STEADY: the rotor steady at Ω within this, after the ramp.
        arrest_timeout_s: ARREST: the gimbal at rest within this after the profile.
        rest_rate_rad_s: ARREST: the gimbal is at rest below this rate ...
        rest_time_s: ... held for this long.
        spin_down_timeout_s: SPINDOWN: the rotor stopped within this.
        safe_stop_timeout_s: SAFE_STOP: the rotor stopped within this (then the run ends, the
            rotor coasting).
        rotor_stopped_fraction: The rotor counts as stopped below this fraction of Ω ...
        rotor_stopped_min_rad_s: ... or below this speed, whichever is higher.
        law_nonfinite_ticks_max: PROFILE: the guard replaces a law's non-finite setpoint by
            zero; more than this many such ticks in a row stop the run (a broken law or gain).
    """

    arm_timeout_s: float = Field(2.0, gt=0, le=60)
    hold_bandwidth_hz: float = Field(4.0, gt=0, le=50)
    steady_timeout_s: float = Field(10.0, gt=0, le=600)
    arrest_timeout_s: float = Field(5.0, gt=0, le=60)
    rest_rate_rad_s: float = Field(0.02, gt=0, le=1.0)
    rest_time_s: float = Field(0.2, ge=0, le=10)
    spin_down_timeout_s: float = Field(60.0, gt=0, le=3600)
    safe_stop_timeout_s: float = Field(60.0, gt=0, le=3600)
    rotor_stopped_fraction: float = Field(0.02, ge=0, le=0.5)
    rotor_stopped_min_rad_s: float = Field(10.0, ge=0, le=200)
    law_nonfinite_ticks_max: int = Field(3, ge=0, le=1000)


class HardwareConfig(_Model):
    """``[backend] kind = "hardware"``: the real buses and ports of the other sections.

    Attributes:
        kind: The discriminator.
    """

    kind: Literal["hardware"] = "hardware"


#: Where the profile's mock differs from the simulators' own defaults (``MockRigParams()``, the
#: paper's rig): the gimbal friction of ``rig-mock.toml``. A geared gimbal drive has friction of a
#: few per cent of its rated torque; with 0.15 N m SW at rest on the anti-saturation singularity
#: stays there under sensor noise, as the paper's SW run did (Fig. 6).
MOCK_PROFILE_DEFAULTS: dict[str, Any] = {
    "plant": {"gimbal": {"coulomb_nm": 0.15, "viscous_nm_s_rad": 0.02}},
}


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``extra`` on top, tables merged key by key (``extra`` wins)."""
    out = copy.deepcopy(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


class MockConfig(MockRigParams):
    """``[backend] kind = "mock"``: the device simulators and the physics of the mock.

    The fields of :class:`~rig.config.mock.MockRigParams` (plant, ODrive, VESC, encoders,
    serial links, faults …) plus the seed, with :data:`MOCK_PROFILE_DEFAULTS` where the shipped
    mock differs from the simulators' defaults. What the rest of the rig profile already says
    (Table I inertias, gear ratio, node id, firmware, pole pairs, encoder addresses, the loop
    period) is filled in from it (:meth:`RigProfile.mock_rig_params`); a value given here wins.

    Attributes:
        kind: The discriminator.
        seed: Seed of the simulators' noise (``--seed`` overrides it).
    """

    kind: Literal["mock"] = "mock"
    seed: int = Field(0, ge=0, lt=2**32)

    @model_validator(mode="before")
    @classmethod
    def _profile_defaults(cls, data: Any) -> Any:
        if isinstance(data, dict):
            plant = data.get("plant", {})
            if isinstance(plant, dict) and isinstance(plant.get("gimbal", {}), dict):
                return _merge(MOCK_PROFILE_DEFAULTS, data)
        return data


BackendConfig = Annotated[HardwareConfig | MockConfig, Field(discriminator="kind")]
#: The backends a rig profile can name.
BACKEND_KINDS = ("hardware", "mock")


class RigProfile(_Model):
    """A rig profile: everything about the hardware (or the mock of it).

    Attributes:
        name: A short name shown in logs (:func:`load_rig`: the file's name without ``rig-``
            when the profile does not say).
        backend: ``mock`` (device simulators and a plant) or ``hardware`` (real buses).
        cmg: Table I physical parameters.
        limits: Hard limits.
        drive: The gimbal drive (ODrive, CAN).
        esc: The rotor ESC (VESC, UART).
        encoder: The absolute encoder(s) (AMT21, RS-485).
        loop: The control loop.
        sequence: Time limits and thresholds of the run's phases.
        pendulum: The pendulum: clamped or free, its parameters, its encoder, its limits.
        backend: Which backend, and its settings (``kind`` = ``hardware`` or ``mock``).
    """

    name: str = Field("mock", min_length=1, max_length=64)
    backend: BackendConfig = MockConfig()
    cmg: CmgSection = CmgSection()
    limits: LimitsSection = LimitsSection()
    drive: DriveSection = DriveSection()
    esc: EscSection = EscSection()
    encoder: EncoderSection = EncoderSection()
    loop: LoopSection = LoopSection()
    sequence: SequenceSection = SequenceSection()
    pendulum: PendulumSection = PendulumSection()

    @model_validator(mode="before")
    @classmethod
    def _old_backend_shape(cls, data: Any) -> Any:
        # Profiles written before the backend became a table: say how to write it now.
        if isinstance(data, dict):
            if isinstance(data.get("backend"), str):
                raise _field_error("backend", data["backend"],
                                   f'the backend is a table now: write [backend] with kind = '
                                   f'"{data["backend"]}" (see profiles/rig-mock.toml)')
            if "mock" in data:
                raise _field_error("mock", "{...}", 'the mock\'s settings moved to [backend] '
                                   '(kind = "mock"): rename [mock] to [backend] and [mock.x] to '
                                   '[backend.x]')
        return data

    @property
    def backend_kind(self) -> Literal["hardware", "mock"]:
        """``hardware`` or ``mock``."""
        return self.backend.kind

    def with_backend(self, kind: Literal["hardware", "mock"],
                     source: str = "command line: --backend mock") -> RigProfile:
        """This profile on another backend (``--backend``): that backend's defaults.

        Raises:
            ConfigError: The profile's other sections make no valid mock (names ``source``).
        """
        if kind == self.backend.kind:
            return self
        new = self.model_copy(update={"backend": MockConfig() if kind == "mock"
                                      else HardwareConfig()})
        new.mock_rig_params(source)
        return new

    def with_mock_run(self, seed: int | None, faults: list[str]) -> RigProfile:
        """This (mock) profile with the command line's seed and extra faults.

        Raises:
            ConfigError: A fault is invalid (the message names it).
        """
        b = self.backend
        if not isinstance(b, MockConfig) or (seed is None and not faults):
            return self
        data = b.model_dump(exclude_unset=True)
        if seed is not None:
            data["seed"] = seed
        if faults:
            data["faults"] = [*b.faults, *faults]
        new = self.model_copy(update={"backend": validate(MockConfig, data, "command line")})
        new.mock_rig_params("command line")
        return new

    def with_pendulum_experiment(self, balance: BalanceSection | None,
                                 source: str = "experiment profile",
                                 duration_s: float = math.inf) -> RigProfile:
        """This profile for an experiment on the free pendulum (``balance``: its table).

        On the mock, the release angle and the pushes go to the plant (the latch holds it at
        θ0; the pushes are timed from the release); a push that would begin after the profile
        (``duration_s``, e.g. shortened by ``--duration``) is left out.

        Raises:
            ConfigError: The pendulum is clamped or has no encoder (one line, before anything
                moves), or the merged mock parameters are invalid.
        """
        if balance is None:
            return self
        if not self.pendulum.free:
            raise ConfigError(f"{source}: needs a free pendulum, and rig profile {self.name!r} "
                              "has it clamped ([pendulum] free = false); use a rig profile with "
                              "free = true and its end stops fitted (e.g. rig-mock-free)")
        if self.encoder.pendulum_address is None:
            raise ConfigError(f"{source}: needs the pendulum encoder, and rig profile "
                              f"{self.name!r} has none ([encoder] pendulum_address)")
        b = self.backend
        if not isinstance(b, MockConfig):
            return self
        data = b.model_dump(exclude_unset=True)
        pend = data.setdefault("plant", {}).setdefault("pendulum", {})
        pend["theta0_rad"] = balance.release_angle_rad
        pend["pushes"] = [p.model_dump() for p in balance.pushes if p.at_s < duration_s]
        new = self.model_copy(update={"backend": validate(MockConfig, data, source)})
        new.mock_rig_params(source)
        return new

    def mock_rig_params(self, source: str = "rig profile") -> MockRigParams:
        """The mock rig's parameters: the ``[backend]`` table tied to the rest of the profile.

        What the profile's sections say (Table I inertias, gear ratio, the drive's torque limit,
        node id, firmware, watchdog, pole pairs, encoder addresses, resolution, echo and offset,
        the loop period) is filled in, so that the two cannot disagree, unless the table says
        otherwise. Checked when the profile is validated, so a bad merge is a load error.

        Args:
            source: The file (or "command line") named by an error.

        Raises:
            ConfigError: The backend is not the mock, or the merged parameters are invalid
                (one line naming ``backend.<key>``).
        """
        try:
            return self._merged_mock()
        except FieldError as err:
            raise ConfigError(f"{source}: key {err.field} = {err.value!r}: {err.allowed}") from err

    def _merged_mock(self) -> MockRigParams:
        p, b = self, self.backend
        if not isinstance(b, MockConfig):
            raise FieldError("backend.kind", b.kind, "the mock's parameters need kind = "
                             '"mock"')
        derived: dict[str, Any] = {
            "tick_s": 1.0 / p.loop.rate_hz,
            "plant": {
                "cmg": {"J_Ws": p.cmg.J_Ws, "J_Ts": p.cmg.J_Ts, "J_Tt": p.cmg.J_Tt,
                        "J_Tg": p.cmg.J_Tg},
                "gimbal": {"gear_ratio": p.drive.gear_ratio},
                "rotor": {"pole_pairs": p.esc.pole_pairs, "coulomb_nm": p.cmg.rotor_coulomb_nm,
                          "viscous_nm_s_rad": p.cmg.rotor_viscous_nm_s_rad},
                "pendulum": _pendulum_params(p.pendulum),
            },
            "odrive": {"node_id": p.drive.node_id, "firmware": p.drive.firmware,
                       "torque_limit_nm": p.drive.motor_torque_max_nm,
                       "watchdog_timeout_s": p.drive.watchdog_timeout_s},
            "encoders": {
                "echo": p.encoder.echo,
                "encoders": [{"address": p.encoder.gimbal_address, "bits": p.encoder.bits,
                              "measures": "gimbal",
                              "offset_rad": -p.encoder.direction * p.encoder.angle_offset_rad,
                              "direction": p.encoder.direction}]
                + ([{"address": p.encoder.pendulum_address, "bits": p.encoder.bits,
                     "measures": "pendulum",
                     "offset_rad": -p.pendulum.encoder_direction * p.pendulum.encoder_offset_rad,
                     "direction": p.pendulum.encoder_direction}]
                   if p.encoder.pendulum_address is not None else []),
            },
        }
        # The [backend] table wins where it says something (e.g. a different initial state),
        # except that it cannot clamp a pendulum the rig profile says is free. (It may free the
        # mock's pendulum from t = 0 for the plant's own tests; the experiments on the free
        # pendulum go by [pendulum] free.)
        extra = b.model_dump(exclude_unset=True, exclude={"kind", "seed"})
        held = extra.get("plant", {}).get("pendulum", {}).get("held")
        if held is True and p.pendulum.free:
            raise FieldError("backend.plant.pendulum.held", held,
                             "contradicts pendulum.free = true: say whether the pendulum is "
                             "free in [pendulum] free")
        data = _merge(derived, extra)
        try:
            return MockRigParams.model_validate(data)
        except ValidationError as err:
            key, value, allowed = _first_error(err, MockRigParams)
            raise FieldError(f"backend.{key}", value, allowed) from None

    @model_validator(mode="after")
    def _cross(self) -> RigProfile:
        drive_max = self.drive.gear_ratio * self.drive.motor_torque_max_nm
        if self.limits.u_max_nm > drive_max + 1e-9:
            raise _field_error(
                "limits.u_max_nm", self.limits.u_max_nm,
                f"is above what the drive allows: gear_ratio × motor_torque_max_nm = "
                f"{drive_max:g} N m",
            )
        ticks = self.loop.rate_hz / self.esc.poll_rate_hz
        if abs(ticks - round(ticks)) > 1e-9:
            raise _field_error("esc.poll_rate_hz", self.esc.poll_rate_hz,
                               f"must divide loop.rate_hz = {self.loop.rate_hz:g}")
        if not (self.limits.rotor_speed_min_rad_s < self.cmg.Omega_rad_s
                < self.limits.rotor_speed_max_rad_s):
            raise _field_error(
                "cmg.Omega_rad_s", self.cmg.Omega_rad_s,
                f"must lie inside the rotor speed window ({self.limits.rotor_speed_min_rad_s:g}, "
                f"{self.limits.rotor_speed_max_rad_s:g}) rad/s",
            )
        if self.loop.stall_max_s >= self.drive.watchdog_timeout_s:
            raise _field_error("loop.stall_max_s", self.loop.stall_max_s,
                               f"must be below drive.watchdog_timeout_s = "
                               f"{self.drive.watchdog_timeout_s:g} s (a stall stops the run "
                               "before the drive's watchdog idles the axis)")
        if self.loop.stall_max_s < 1.0 / self.loop.rate_hz:
            raise _field_error("loop.stall_max_s", self.loop.stall_max_s,
                               f"must be at least one loop period ({1.0 / self.loop.rate_hz:g} s)")
        if self.drive.stale_after_s < 1.0 / self.loop.rate_hz:
            raise _field_error("drive.stale_after_s", self.drive.stale_after_s,
                               f"must be at least one loop period ({1.0 / self.loop.rate_hz:g} s)")
        if isinstance(self.backend, MockConfig):
            self._merged_mock()  # the backend's parameters, checked now, not at the run
        return self


def _pendulum_params(p: PendulumSection) -> dict[str, Any]:
    """The mock plant's pendulum from the rig profile's ``[pendulum]``.

    A clamped pendulum keeps the mock's held pendulum (the values do not enter its physics); a
    free one waits on the release latch at its start angle until the run releases it.
    """
    out: dict[str, Any] = {"held": not p.free, "mass_kg": p.mass_kg, "com_m": p.com_m,
                           "inertia_kg_m2": p.inertia_kg_m2,
                           "viscous_nm_s_rad": p.viscous_nm_s_rad}
    if p.free:
        out.update(latched=True, stop_rad=p.stop_rad)
    return out


class MomentProfile(_Model):
    """The reference moment M_ref(t) along the tracked axis.

    Attributes:
        kind: ``ramp`` (the paper: ramp at ``rate_nm_s`` to ``peak_nm``, then hold), ``step`` or
            ``sine``.
        rate_nm_s: Ramp rate.
        peak_nm: Final (ramp, step) or amplitude (sine) moment.
        start_s: Time after the profile starts at which the moment begins.
        frequency_hz: Frequency of the sine.
        direction: The tracked axis of the moment (the rig tracks +x).
    """

    kind: Literal["ramp", "step", "sine"] = "ramp"
    rate_nm_s: float = Field(280.0, gt=0, le=1e5)
    peak_nm: float = Field(10.0, ge=-1e3, le=1e3)
    start_s: float = Field(0.0, ge=0, le=60)
    frequency_hz: float = Field(1.0, gt=0, le=100)
    direction: tuple[Finite, Finite, Finite] = (1.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _unit(self) -> MomentProfile:
        n = math.sqrt(sum(c * c for c in self.direction))
        if n < 1e-9:
            raise _field_error("direction", list(self.direction), "must not be the zero vector")
        return self


class BalanceSection(_Model):
    """The outer balance loop: M_ref from the pendulum's state instead of ``[moment]``.

    An experiment with this table needs a free pendulum and a pendulum encoder in the rig
    profile; the pendulum is released at the start of the profile and the balance loop
    (:mod:`rig.control.balance`) gives the allocation law its moment every tick.

    Attributes:
        controller: ``lqr`` (the gains from the weights below, on the design model of the rig
            profile's pendulum and CMG) or ``pd`` (``k_p``, ``k_d`` as given).
        release_angle_rad: The tilt θ0 the pendulum is released from, at rest (on the mock:
            where the release latch holds it; on hardware: where the latch is set).
        q_theta: LQR weight on θ², 1/rad².
        q_theta_dot: LQR weight on θ̇², s²/rad².
        q_h: LQR weight on the stored momentum's deviation (h_x − h_ref)², 1/(N m s)²; 0: the
            two-state design, the momentum left to itself.
        r: LQR weight on M², 1/(N m)².
        h_ref_nms: The momentum along the pivot the loop brings the CMG back to (0: the
            gimbal at ±π/2), N m s.
        k_p: PD gain on θ, N m/rad.
        k_d: PD gain on θ̇, N m s/rad.
        M_max_nm: The largest moment the loop asks for.
        unmet_tolerance_nm: A demand within this of what the CMG can deliver counts as met
            (the deficit check, ``pendulum.deficit_time_s``).
        arrest_rate_rad_s: The fall counts as arrested once |θ̇| stays below this (metrics).
        pushes: Pushes on the pendulum (s after the release); on the mock, the plant applies
            them; on hardware, they are the operator's (the manifest records the plan).
    """

    controller: Literal["lqr", "pd"] = "lqr"
    release_angle_rad: float = Field(0.0, ge=-0.5, le=0.5)
    q_theta: float = Field(5000.0, ge=0, le=1e9)
    q_theta_dot: float = Field(50.0, ge=0, le=1e9)
    q_h: float = Field(0.0, ge=0, le=1e9)
    r: float = Field(1.0, gt=0, le=1e9)
    h_ref_nms: float = Field(0.0, ge=-100, le=100)
    k_p: float = Field(90.0, ge=0, le=1e5)
    k_d: float = Field(14.0, ge=0, le=1e4)
    M_max_nm: float = Field(30.0, gt=0, le=1000)
    unmet_tolerance_nm: float = Field(0.5, ge=0, le=100)
    arrest_rate_rad_s: float = Field(0.05, gt=0, le=10)
    pushes: tuple[Push, ...] = Field((), max_length=100)


_SAFE_NAME = r"[A-Za-z0-9_.-]+"


def safe_name(name: str, default: str = "experiment") -> str:
    """``name`` as a valid experiment name: other characters become ``-`` (64 at most).

    The same rule as the run folders' names (``rig.telemetry.run_folder.sanitize``).
    """
    s = re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip(".-")
    return s[:64] or default


#: Names of the allocation laws the experiments can run (see rig.control).
CONTROLLERS = ("sw", "dsr", "sr", "sda")


class ExperimentProfile(_Model):
    """An experiment: where the gimbal starts, what moment is asked for, and with which laws.

    Attributes:
        name: Experiment name used in run folder names (:func:`load_experiment`: the file's
            name, with anything but letters, digits, ``-``, ``_`` and ``.`` made ``-``, when the
            profile does not say).
        description: One line shown by ``rig list`` (up to 200 characters).
        start_angle_rad: γ(0), measured from the saturation singularity of a positive command.
        duration_s: Length of the moment profile.
        moment: The moment profile.
        controllers: The laws to run, in order, when ``--controller`` is not given (1 to 16:
            each is a run of its own).
        gains: Per law, overrides of the control parameters (Table I gains and the open
            choices of docs/control.md), e.g. ``[gains.dsr] k_uns_tau = 5.0``. Only the law
            names are checked here (``rig.config`` does not import the control core); the
            values of every law's table, run or not, are checked against
            :class:`~rig.control.params.ControlParams` when the experiment is loaded for a run
            (``rig.experiments.law_adapter.check_gains``), before any run folder exists.
        move_rate_rad_s: Gimbal rate when moving slowly to the start angle.
        settle_time_s: Hold time at the start angle before the profile.
        balance: The outer balance loop on the free pendulum (``fall``, ``balance``); None:
            the ``[moment]`` profile on a clamped (or free) pendulum.
    """

    name: str = Field(min_length=1, max_length=64)
    description: str = Field("", max_length=200)
    start_angle_rad: float = Field(ge=-2 * math.pi, le=2 * math.pi)
    duration_s: float = Field(3.0, gt=0, le=600)
    moment: MomentProfile = MomentProfile()
    controllers: list[str] = Field(default_factory=lambda: ["sw", "dsr"], min_length=1,
                                   max_length=16)
    gains: dict[str, dict[str, Any]] = Field(default_factory=dict)
    move_rate_rad_s: float = Field(1.0, gt=0, le=5)
    settle_time_s: float = Field(0.3, ge=0, le=10)
    balance: BalanceSection | None = None

    @model_validator(mode="after")
    def _names(self) -> ExperimentProfile:
        for c in self.controllers:
            if c not in CONTROLLERS:
                raise _field_error("controllers", c, f"allowed: {', '.join(CONTROLLERS)}")
        for c in self.gains:
            if c not in CONTROLLERS:
                raise _field_error("gains", c, f"allowed: {', '.join(CONTROLLERS)}")
        if not re.fullmatch(_SAFE_NAME, self.name):
            raise _field_error("name", self.name, "letters, digits, '-', '_' and '.' only "
                               f"(it names the run folders), e.g. {safe_name(self.name)!r}")
        return self


# --------------------------------------------------------------------------------------------
# Loading and one-line errors

M = TypeVar("M", bound=BaseModel)


_FieldError = FieldError


def _field_error(field: str, value: Any, allowed: str) -> FieldError:
    return FieldError(field, value, allowed)


def _short(value: Any, limit: int = 120) -> str:
    """``repr(value)``, cut to ``limit`` characters (an error line stays one readable line)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 5] + " …" + text[-3:]


def _first_error(err: ValidationError, model: type[BaseModel]) -> tuple[str, Any, str]:
    """(key, value, what is allowed) of the first error.

    For an unknown or missing key the value is a marker and "allowed" the whole explanation.
    """
    e = err.errors(include_url=False)[0]
    raw = [str(p) for p in e.get("loc", ())]
    loc = _drop_tags(model, raw)
    inner = (e.get("ctx") or {}).get("error")
    if isinstance(inner, FieldError):
        return ".".join([*loc, inner.field]), inner.value, inner.allowed
    key = ".".join(loc) or "(top level)"
    kind = e.get("type", "")
    if kind == "missing":
        return key, _MISSING, "is missing (required)"
    if kind == "extra_forbidden":
        allowed = _allowed_keys(model, raw[:-1])
        hint = f" (allowed: {', '.join(allowed)})" if allowed else ""
        close = difflib.get_close_matches(raw[-1], allowed, n=1) if raw else []
        if close:
            hint += f"; did you mean {close[0]}?"
        return key, _UNKNOWN, hint
    msg = str(e.get("msg", "invalid")).removeprefix("Value error, ")
    return key, e.get("input"), msg


_MISSING = object()
_UNKNOWN = object()


def format_validation_error(source: str, err: ValidationError, model: type[BaseModel],
                            prefix: str = "") -> str:
    """Turn the first error of a pydantic ``ValidationError`` into one line.

    Args:
        source: The file (or "command line") the data came from.
        err: The validation error.
        model: The model that was validated, used to list the allowed keys of a section.
        prefix: Where the model's data sits in the file (``"gains.dsr."``), put before the key.

    Returns:
        ``"<source>: key <a.b.c> = <value>: <what is allowed>"``, ``"<source>: unknown key
        <a.b.c> (allowed: …)"`` or ``"<source>: key <a.b.c> is missing (required)"``.
    """
    key, value, allowed = _first_error(err, model)
    key = prefix + key
    if value is _MISSING:
        return f"{source}: key {key} {allowed}"
    if value is _UNKNOWN:
        return f"{source}: unknown key {key}{allowed}"
    return f"{source}: key {key} = {_short(value)}: {allowed}"


def _members(annotation: Any) -> list[Any]:
    """The types an annotation may hold: Annotated, unions, tuples and lists unwrapped."""
    origin = get_origin(annotation)
    if origin is typing.Annotated:
        return _members(get_args(annotation)[0])
    if origin in (Union, types.UnionType, tuple, list):
        return [m for a in get_args(annotation) if a is not Ellipsis for m in _members(a)]
    return [annotation]


def _step(current: Any, part: str) -> tuple[Any, bool]:
    """The model or annotation at ``part`` below ``current``.

    Returns:
        (it or None, whether ``part`` was a union's tag or an index rather than a key).
    """
    fields = getattr(current, "model_fields", None)
    if fields and part in fields:
        return fields[part].annotation, False
    models = [m for m in _members(current) if getattr(m, "model_fields", None)]
    if part.isdigit() and models:
        return current, True  # an index into a tuple or list of models
    for m in models:  # a discriminated union: pydantic puts the tag in the location
        kind = m.model_fields.get("kind")
        if kind is not None and kind.default == part:
            return m, True
    return None, False


def _resolve(current: Any) -> Any:
    models = [m for m in _members(current) if getattr(m, "model_fields", None)]
    return models[0] if len(models) == 1 else current


def _drop_tags(model: type[BaseModel], loc: list[str]) -> list[str]:
    """The location without the union tags pydantic inserts.

    ``backend.mock.seed`` → ``backend.seed``.
    """
    out: list[str] = []
    current: Any = model
    for part in loc:
        nxt, is_tag = _step(current, part) if current is not None else (None, False)
        if not (is_tag and not part.isdigit()):
            out.append(part)
        current = _resolve(nxt) if nxt is not None else None
    return out


def _allowed_keys(model: type[BaseModel], loc: list[str]) -> list[str]:
    current: Any = model
    for part in loc:
        nxt, _ = _step(current, part)
        if nxt is None:
            return []
        current = _resolve(nxt)
    fields = getattr(_resolve(current), "model_fields", None)
    return sorted(fields) if fields else []


#: Largest profile file: the shipped ones are under 8 kB; a profile with a thousand faults is
#: about 60 kB. (A 50 MB file took 73 s to load and wrote an 88 MB manifest.)
MAX_PROFILE_BYTES = 1 << 20
#: Deepest nesting of tables and arrays: the shipped profiles nest 4 deep
#: (``backend.encoders.encoders[0]``); deeper input made the parser or pydantic recurse until
#: Python's recursion limit.
MAX_PROFILE_DEPTH = 16
#: Most keys and array items in one profile (the shipped ones have about 120).
MAX_PROFILE_VALUES = 20_000


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, turning every problem into a :class:`ConfigError`.

    The file may be at most :data:`MAX_PROFILE_BYTES` long, nest tables and arrays at most
    :data:`MAX_PROFILE_DEPTH` deep and hold at most :data:`MAX_PROFILE_VALUES` keys and items.

    Raises:
        ConfigError: The file is missing, unreadable, too large, nested too deeply, or not
            valid TOML.
    """
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_PROFILE_BYTES + 1)
        if len(raw) > MAX_PROFILE_BYTES:
            raise ConfigError(f"{path}: file size > {MAX_PROFILE_BYTES} bytes: allowed: up to "
                              f"{MAX_PROFILE_BYTES} bytes (1 MiB) for a profile")
        data = tomllib.loads(raw.decode("utf-8"))
    except FileNotFoundError as err:
        raise ConfigError(f"{path}: no such profile") from err
    except OSError as err:
        raise ConfigError(f"{path}: cannot read ({err.strerror})") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML ({err})") from err
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not valid UTF-8 text") from err
    except RecursionError as err:  # arrays or inline tables hundreds deep: the parser recursed
        raise ConfigError(f"{path}: arrays or inline tables nested hundreds of levels deep: "
                          f"allowed: up to {MAX_PROFILE_DEPTH} levels") from err
    _check_shape(path, data)
    return data


def _check_shape(path: Path, data: dict[str, Any]) -> None:
    """Refuse data nested deeper than :data:`MAX_PROFILE_DEPTH` or with too many values.

    Iterative (an explicit stack), so the check itself cannot recurse too deeply.
    """
    count = 0
    stack: list[tuple[Any, tuple[str, ...]]] = [(data, ())]
    while stack:
        node, where = stack.pop()
        items = (node.items() if isinstance(node, dict)
                 else ((str(i), v) for i, v in enumerate(node)))
        for k, v in items:
            count += 1
            if count > MAX_PROFILE_VALUES:
                raise ConfigError(f"{path}: more than {MAX_PROFILE_VALUES} keys and array items: "
                                  f"allowed: up to {MAX_PROFILE_VALUES} in a profile")
            if isinstance(v, dict | list):
                key = (*where, str(k))
                if len(key) > MAX_PROFILE_DEPTH:
                    shown = ".".join(key[:4]) + ".…"
                    raise ConfigError(f"{path}: key {shown} nests more than {MAX_PROFILE_DEPTH} "
                                      f"tables or arrays deep: allowed: up to "
                                      f"{MAX_PROFILE_DEPTH} levels")
                stack.append((v, key))


def validate(model: type[M], data: Any, source: str, prefix: str = "") -> M:
    """Validate ``data`` against ``model``; errors become one-line :class:`ConfigError`.

    Args:
        model: The model.
        data: Its input.
        source: The file (or "command line") named by an error.
        prefix: Where ``data`` sits in the file (``"gains.dsr."``), put before an error's key.

    Raises:
        ConfigError: The data does not fit the model.
    """
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(source, err, model, prefix)) from err
    except FieldError as err:  # raised outside pydantic's wrapping (should not happen)
        raise ConfigError(f"{source}: key {prefix}{err.field} = {_short(err.value)}: "
                          f"{err.allowed}") from err


def load_rig(name_or_path: str) -> tuple[RigProfile, Path]:
    """Load and validate a rig profile, the mock's merged parameters included.

    The name defaults to the file's (``rig-lab.toml`` → ``lab``).

    Raises:
        ConfigError: One line naming the file, the key, the value and what is allowed.
    """
    path = resolve_profile(name_or_path, prefix="rig-")
    data = read_toml(path)
    data.setdefault("name", path.stem.removeprefix("rig-")[:64] or "rig")
    return validate(RigProfile, data, str(path)), path


def load_experiment(name_or_path: str) -> tuple[ExperimentProfile, Path]:
    """Load and validate an experiment profile (the gains' values: see ``check_gains``).

    The name defaults to the file's, made safe for a folder name (``with space.toml`` →
    ``with-space``); a ``name`` the file gives must be safe already.

    Raises:
        ConfigError: One line naming the file, the key, the value and what is allowed.
    """
    path = resolve_profile(name_or_path)
    data = read_toml(path)
    data.setdefault("name", safe_name(path.stem))
    return validate(ExperimentProfile, data, str(path)), path
