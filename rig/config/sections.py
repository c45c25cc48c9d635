"""The sections of a rig profile.

The CMG (Table I), limits, the drive, the ESC, the encoders, the pendulum, the loop and the
phases' time limits; :mod:`rig.config.rig` puts them together with the backend.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from rig.config.fields import ProfileModel
from rig.config.loading import _field_error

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
        torque_constant_nm_a: The motor's torque constant as configured on the drive (ODrive:
            ``motor.config.torque_constant``, about 8.27 / KV). Needed in velocity mode: the run
            then sets the drive's current limit to at most u_max / (gear_ratio × this), so that
            the drive's own velocity loop cannot exceed ``limits.u_max_nm`` either. On the
            mock, unset means the mock motor's (``plant.gimbal.motor_kt_nm_a``), and a value
            set here is the mock motor's too.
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
    torque_constant_nm_a: float | None = Field(None, gt=0, le=10)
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
        realtime_priority: SCHED_FIFO priority to ask for (0 = do not ask; 50, the default,
            as in ``rig-mock.toml`` and ``rig.toml``). Granted to root or to a user with an
            ``rtprio`` limit (docs/hardware.md); the run log says whether it was.
        cpu: CPU to pin the control thread to (None = do not pin; up to 1023, Linux's
            ``CPU_SETSIZE``). The run's other threads and child processes then keep off it
            (``rig.loop.realtime_section``).
        spin_s: The last part of each wait is a busy-wait of this length (real time only):
            waking from ``time.sleep`` is 50-250 µs late, and a core that slept the whole period
            runs the next tick slower (cold caches, clock scaling). Up to the whole period: the
            control thread then never sleeps (it still yields the interpreter lock to the
            writer threads every 100 µs). Not with ``realtime_priority``: a SCHED_FIFO thread
            busy the whole period starves the other tasks on its CPU, and the kernel then runs
            them for up to 50 ms at once (``sched_rt_runtime_us``; a 54 ms stall at 2 kHz with
            0.3 ms of spin on the development VM), so at most half the period then (the tick's
            own work needs the rest).
        spin_fallback_s: The busy-wait instead of ``spin_s`` whenever the loop runs without
            SCHED_FIFO (not asked for, or not granted: no ``rtprio`` limit); None = ``spin_s``.
            Up to the whole period (longer: the whole period).
            A thread of the normal scheduler that sleeps most of the period is woken late on a
            busy kernel, a real-time one is not: ``rig-mock.toml`` spins 0.3 ms under
            SCHED_FIFO and the whole period without it.
    """

    rate_hz: float = Field(500.0, ge=10, le=10_000)
    stall_max_s: float = Field(0.02, gt=0, le=1.0)
    overrun_share_max: float = Field(0.1, gt=0, le=1.0)
    overrun_window_s: float = Field(1.0, gt=0, le=60.0)
    spin_s: float = Field(0.0003, ge=0, le=0.1)
    spin_fallback_s: float | None = Field(0.002, ge=0, le=0.1)
    realtime_priority: int = Field(50, ge=0, le=99)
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
        spin_max = 0.5 * period_us * 1e-6
        if self.realtime_priority > 0 and self.spin_s > spin_max + 1e-12:
            raise _field_error("spin_s", self.spin_s,
                               f"with realtime_priority = {self.realtime_priority} (SCHED_FIFO; "
                               f"50 by default) the loop must sleep part of each "
                               f"period: allowed 0 to {spin_max:g} s (half of 1/rate_hz), or "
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


