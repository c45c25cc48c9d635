"""The rig backend: the real drivers (ODrive on CAN, VESC on a UART, AMT21 on RS-485).

The same class serves real hardware and the mock: only where the bus and the ports come from
differs (:meth:`DriverBackend._open_transports`). Units are converted here, once: the loop sees
gimbal-side SI units (rad, rad/s, N m); the drive speaks motor turns and motor torque.

Per tick, :meth:`read` drains the CAN bus and the ESC's serial buffer and collects the encoder
reply to the request sent at the end of the previous tick (so the adapter's latency, about 1 ms
for an FTDI cable at latency_timer 1, overlaps the wait for the next deadline instead of
blocking the tick). The encoder latches its count when the request reaches it (a 3 µs
turnaround), so the angle was sampled about one period before the tick that reads it, however
late its reply sat in the adapter: ``age_encoder_s`` (and the pendulum's ``age_theta_s``, and the
times θ̇ is differentiated over) count from the clock's reading just before the request was
written, an upper bound of the sample's age by the adapter's write latency. A reading that
succeeds is about one period old; the age grows while readings fail. The ESC's ``age_esc_s``
counts the same way from the poll its reply answers (the VESC reads its values when it handles
the request): a reply is taken for the answer to the first poll since the previous reply, which
overstates the age by a poll period when a poll went unanswered, and does not understate it.
:meth:`write` sends one CAN setpoint (which feeds the ODrive watchdog), the next encoder
request and, every ``loop.rate_hz / esc.poll_rate_hz`` ticks, one coalesced serial write to the
ESC: its speed (or brake) command plus a selective GET_VALUES poll. A failing device never
raises out of :meth:`read` or :meth:`write`: its link flag and error counters in
:class:`~rig.hal.base.Measurements` tell the loop, which stops safely.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can
import serial

from drivers.amt21 import Amt21Bus, EncoderSpec
from drivers.errors import DriverError
from drivers.odrive_can import (
    AxisState,
    BusVoltageCurrent,
    Cmd,
    ControlMode,
    EncoderEstimates,
    Firmware,
    Heartbeat,
    InputMode,
    Iq,
    OdriveCan,
    ODriveError,
    Temperature,
    Torques,
    Version,
    encode_request,
    error_names,
)
from drivers.vesc_uart import (
    ValuesField,
    VescUart,
    encode_get_values_selective,
    encode_set_current,
    encode_set_current_brake,
    encode_set_rpm,
    erpm_from_rad_s,
    fault_name,
    rad_s_from_erpm,
)
from rig.clock import Clock
from rig.config import RigProfile
from rig.errors import HardwareError
from rig.hal.base import Backend, BackendInfo, CheckResult, Command, Measurements
from rig.telemetry.traffic import TrafficLog

TWO_PI = 2.0 * math.pi
#: The drive's device messages read every tick, as the driver's store keys them.
_ENCODER_ESTIMATES, _TORQUES, _TEMPERATURE = (int(Cmd.GET_ENCODER_ESTIMATES),
                                              int(Cmd.GET_TORQUES), int(Cmd.GET_TEMPERATURE))
_IQ, _BUS_VOLTAGE_CURRENT, _HEARTBEAT = (int(Cmd.GET_IQ), int(Cmd.GET_BUS_VOLTAGE_CURRENT),
                                         int(Cmd.HEARTBEAT))
# Looked up once (an enum member's lookup costs about 0.1 µs here, every tick).
_V0_6, _CLOSED_LOOP = Firmware.V0_6, int(AxisState.CLOSED_LOOP_CONTROL)

#: Fields of the ESC's fast selective poll (22-byte reply).
ESC_POLL_MASK = int(ValuesField.CURRENT_MOTOR | ValuesField.RPM | ValuesField.V_IN
                    | ValuesField.FAULT | ValuesField.STATUS)


@dataclass(slots=True)
class Transports:
    """The opened links a backend hands to the drivers."""

    bus: can.BusABC
    esc_port: serial.Serial
    encoder_port: serial.Serial


class DriverBackend(Backend):
    """Backend over the real drivers; subclasses say where the links come from.

    Args:
        profile: The rig profile.
        clock: The run's clock; stamps every sample (lockstep runs are deterministic).
        traffic: Where raw traffic is logged, or None.
    """

    kind = "hardware"

    def __init__(self, profile: RigProfile, clock: Clock,
                 traffic: TrafficLog | None = None) -> None:
        super().__init__()
        self.profile = profile
        self.clock = clock
        self.traffic = traffic
        self._encoder_timeout_s = profile.encoder.timeout_s
        self._encoder_pending = False
        self.odrive: OdriveCan | None = None
        self.vesc: VescUart | None = None
        self.encoders: Amt21Bus | None = None
        self._encoder_port: serial.Serial | None = None
        #: The drive's samples are stamped with their frames' timestamps (see OdriveCan).
        self._frame_timestamps = False
        fw = Firmware.V0_6 if profile.drive.firmware == "0.6" else Firmware.V0_5
        self._fw = fw
        self._gear = profile.drive.gear_ratio
        self._poll_every = max(1, round(profile.loop.rate_hz / profile.esc.poll_rate_hz))
        #: Read every tick: a plain attribute (a pydantic field costs about four times as much
        #: to read, in CPython 3.11; the profile is frozen).
        self._pole_pairs = profile.esc.pole_pairs
        self._tick = 0
        self._gamma_unwrapped = math.nan
        self._encoder_errors = 0
        #: The pendulum encoder's address (None: not fitted), its state and θ̇'s filter.
        self._pendulum = profile.encoder.pendulum_address
        pe = profile.pendulum
        self._theta_dir = float(pe.encoder_direction)
        self._theta_offset = pe.encoder_offset_rad
        self._theta_tau = 1.0 / (2.0 * math.pi * pe.rate_cutoff_hz)
        self._theta_errors = 0
        self._theta_requested = False
        self._theta_prev: tuple[float, float] | None = None  # (t asked, θ) of the last good one
        self._theta_dot = 0.0
        #: When the gimbal's and the pendulum's pending requests were written (the clock just
        #: before the write: when the encoder latched its count, to within the write latency).
        self._gamma_asked = math.nan
        self._theta_asked = math.nan
        self._gamma_t: float | None = None  # when the gimbal's last good reading was sampled
        #: The ESC's polls: the first since the last reply was read (None: none since), the
        #: latest, the reply last seen (its receive stamp) and when the values it carries were
        #: sampled (the poll it answers: the VESC reads them when it handles the request).
        self._esc_first_ask: float | None = None
        self._esc_last_ask: float | None = None
        self._esc_seen_rx = math.nan
        self._esc_sampled = math.nan
        self._esc_link_ok = True
        self._drive_link_ok = True
        self._link_error = ""
        self._rotor_released = False
        self._armed_requested = False
        self._drive_enabled = False
        # Names of the last error codes seen (computed when a code changes, not every tick).
        self._axis_state = -1
        self._axis_state_name = "UNKNOWN"
        self._axis_error = 0
        self._axis_error_text = ""
        self._esc_fault = 0
        self._esc_fault_text = ""
        #: The fields of the ESC's poll (a procedure may add the temperatures: ``rig spin``).
        self.esc_poll_mask = ESC_POLL_MASK

    # ------------------------------------------------------------------------------ lifecycle

    @property
    def info(self) -> BackendInfo:
        """What this backend is."""
        p = self.profile
        return BackendInfo(
            kind=self.kind,
            description=(f"ODrive node {p.drive.node_id} on {p.drive.interface}:{p.drive.channel}, "
                         f"VESC on {p.esc.port}, AMT21 0x{p.encoder.gimbal_address:02x} on "
                         f"{p.encoder.port}"),
        )

    def _open_transports(self) -> Transports:
        p = self.profile
        try:
            bus = can.Bus(interface=p.drive.interface, channel=p.drive.channel,
                          bitrate=p.drive.bitrate)
        except (can.CanError, OSError, ValueError, ImportError) as err:
            raise HardwareError(f"CAN {p.drive.interface}:{p.drive.channel}: cannot open "
                                f"({err})") from err
        ports: list[serial.Serial] = []
        try:
            for port, baud in ((p.esc.port, p.esc.baudrate),
                               (p.encoder.port, p.encoder.baudrate)):
                try:
                    # Non-blocking both ways (the drivers poll what has arrived and never
                    # wait in a write: drivers.base.never_wait_in_write).
                    ports.append(serial.serial_for_url(port, baudrate=baud, timeout=0,
                                                       write_timeout=0))
                except (serial.SerialException, OSError, ValueError) as err:
                    raise HardwareError(f"serial port {port}: cannot open ({err})") from err
        except HardwareError:
            bus.shutdown()
            for s in ports:
                s.close()
            raise
        return Transports(bus=bus, esc_port=ports[0], encoder_port=ports[1])

    def _do_open(self) -> None:
        p = self.profile
        links = self._open_transports()
        self._encoder_port = links.encoder_port
        now = self.clock.now
        tr = self.traffic
        self.odrive = OdriveCan(
            links.bus, p.drive.node_id, firmware=self._fw, time_fn=now,
            tap=tr.can_tap() if tr else None, stale_after_s=p.drive.stale_after_s,
            slow_stale_after_s=p.drive.heartbeat_lost_s,
            frame_timestamps=self._frame_timestamps,
        )
        self.vesc = VescUart(
            links.esc_port, pole_pairs=p.esc.pole_pairs, time_fn=now,
            tap=tr.serial_tap("esc") if tr else None, keepalive_period_s=0.1,
            stale_after_s=p.esc.stale_after_s,
        )
        specs = [EncoderSpec(address=p.encoder.gimbal_address, bits=p.encoder.bits, name="gimbal")]
        if p.encoder.pendulum_address is not None:
            specs.append(EncoderSpec(address=p.encoder.pendulum_address, bits=p.encoder.bits,
                                     name="pendulum"))
        self.encoders = Amt21Bus(
            links.encoder_port, encoders=specs, echo=p.encoder.echo, time_fn=now,
            tap=tr.serial_tap("encoder") if tr else None, timeout_s=self._encoder_timeout_s,
            stale_after_s=p.drive.stale_after_s,
        )

    def _devices(self) -> tuple[OdriveCan, VescUart, Amt21Bus]:
        if self.odrive is None or self.vesc is None or self.encoders is None:
            raise HardwareError("backend is not open")
        return self.odrive, self.vesc, self.encoders

    def _do_configure(self) -> None:
        od, vesc, _ = self._devices()
        p = self.profile
        try:
            od.clear_errors()
            mode = (ControlMode.VELOCITY_CONTROL if p.drive.control_mode == "velocity"
                    else ControlMode.TORQUE_CONTROL)
            od.set_controller_mode(mode, InputMode.PASSTHROUGH)
            vel_limit_rev_s = 1.5 * p.limits.gimbal_rate_max_rad_s * self._gear / TWO_PI
            od.set_limits(vel_limit_rev_s, self.drive_current_limit_a())
            vesc.release()
        except DriverError as err:
            raise HardwareError(f"configure: {err}") from err

    def drive_current_limit_a(self) -> float:
        """The motor current limit the run sets on the drive (Set_Limits).

        In torque mode the profile's ``drive.current_limit_a``: the guard clips every torque
        setpoint to u_max. In velocity mode the drive's own loop makes the torque, so the limit
        is also at most u_max / (gear_ratio × torque_constant_nm_a), which holds u_max there.
        """
        d = self.profile.drive
        kt = self.profile.drive_torque_constant_nm_a()
        if d.control_mode != "velocity" or kt is None:
            return d.current_limit_a
        return min(d.current_limit_a, self.profile.limits.u_max_nm / (d.gear_ratio * kt))

    def _do_arm(self) -> None:
        od, _, _ = self._devices()
        try:
            od.set_input_torque(0.0) if self.profile.drive.control_mode == "torque" \
                else od.set_input_vel(0.0, 0.0)
            od.set_axis_state(AxisState.CLOSED_LOOP_CONTROL)
        except DriverError as err:
            raise HardwareError(f"arm: {err}") from err
        self._request_encoder()
        self._armed_requested = True
        self._drive_enabled = True

    def _do_disarm(self) -> None:
        self._drive_enabled = False
        od = self.odrive
        if od is None or od.closed:
            return
        try:
            od.set_input_torque(0.0)
            od.set_axis_state(AxisState.IDLE)
        except DriverError as err:
            self._link_error = f"disarm: {err}"

    def _do_close(self) -> None:
        for dev in (self.odrive, self.vesc, self.encoders):
            if dev is not None:
                dev.close()

    # ------------------------------------------------------------------------------ preflight

    def preflight(self) -> list[CheckResult]:
        """Listen for a moment, then check every device; one row per check."""
        od, vesc, enc = self._devices()
        p = self.profile
        rows: list[CheckResult] = []
        try:
            vesc.request_values()
        except DriverError as err:
            rows.append(CheckResult("VESC", "link", False, str(err)))
        if self._fw is Firmware.V0_6:
            # Asked now, answered while we listen: a reply that takes the link's time (the
            # mock's timing model, a slow adapter) is there when it is looked for below.
            try:
                od.send(encode_request(p.drive.node_id, Cmd.GET_VERSION, fw=self._fw))
            except DriverError as err:
                rows.append(CheckResult("ODrive", "CAN link", False, str(err)))
        # Let cyclic messages and replies arrive (the lockstep clock advances the mock here).
        t_end = self.clock.now() + 0.25
        while self.clock.now() < t_end:
            self.clock.sleep_until(min(t_end, self.clock.now() + 0.01))
            try:
                od.poll()
            except DriverError as err:
                rows.append(CheckResult("ODrive", "CAN link", False, str(err)))
                break
        try:
            vesc.poll()
        except DriverError as err:
            rows.append(CheckResult("VESC", "link", False, str(err)))
        if self._fw is Firmware.V0_6:
            try:
                got = od.latest(Cmd.GET_VERSION)
                v = got.value if got is not None and isinstance(got.value, Version) \
                    else od.get_version(timeout_s=0.2)
                rows.append(CheckResult("ODrive", "firmware version", True,
                                        f"{v.fw_version_major}.{v.fw_version_minor}."
                                        f"{v.fw_version_revision}, hw {v.hw_version_major}."
                                        f"{v.hw_version_minor}"))
            except DriverError as err:
                rows.append(CheckResult("ODrive", "firmware version", False, str(err)))
        hb = od.latest_heartbeat()
        if hb is None:
            rows.append(CheckResult("ODrive", "heartbeat", False,
                                    f"none received (node {p.drive.node_id}, "
                                    f"{p.drive.bitrate} bit/s?)"))
        else:
            rows.append(CheckResult("ODrive", "heartbeat", True,
                                    f"state {AxisState(hb.value.axis_state).name}"))
            names = error_names(hb.value.axis_error, ODriveError)
            rows.append(CheckResult("ODrive", "no active errors", hb.value.axis_error == 0,
                                    "|".join(names) or "none"))
        bus = od.latest_bus()
        if bus is None:
            rows.append(CheckResult("ODrive", "bus voltage", False, "no Get_Bus_Voltage_Current"))
        else:
            volts = bus.value.bus_voltage_v
            ok = p.limits.bus_voltage_min_v <= volts <= p.limits.bus_voltage_max_v
            rows.append(CheckResult("ODrive", "bus voltage", ok,
                                    f"{volts:.1f} V (allowed {p.limits.bus_voltage_min_v:g}-"
                                    f"{p.limits.bus_voltage_max_v:g} V)"))
        vals = vesc.latest_values()
        if vals is None:
            rows.append(CheckResult("VESC", "GET_VALUES reply", False, f"none from {p.esc.port}"))
        else:
            fault = vals.value.fault or 0
            rows.append(CheckResult("VESC", "GET_VALUES reply", True,
                                    f"v_in {vals.value.v_in_v} V, "
                                    f"rpm {vals.value.erpm} erpm"))
            rows.append(CheckResult("VESC", "no fault", fault == 0, fault_name(fault)))
        for spec in enc.encoders:
            try:
                enc.send_position_request(spec.address)
                # Wait on the run's clock (on the mock, its hook answers the request).
                self.clock.sleep_until(self.clock.now() + 0.005)
                # A slow adapter (an FTDI latency timer of 16 ms): wait on the clock for it.
                port, waited = self._encoder_port, 0.005
                want = 4 if p.encoder.echo else 2
                while port is not None and waited < 0.05 and port.in_waiting < want:
                    self.clock.sleep_until(self.clock.now() + 0.005)
                    waited += 0.005
                pos = enc.receive_position(spec.address,
                                           timeout_s=max(0.05, self._encoder_timeout_s))
                rows.append(CheckResult(f"AMT21 {spec.name}", "position valid", True,
                                        f"0x{spec.address:02x}: {math.degrees(pos.rad):.2f} deg "
                                        f"({spec.bits}-bit)"))
            except DriverError as err:
                rows.append(CheckResult(f"AMT21 {spec.name}", "position valid", False, str(err)))
        return rows

    def device_info(self) -> list[CheckResult]:
        """Each device's firmware and serial where its protocol reports them (``rig check``).

        Beside the preflight's ODrive Get_Version (0.6 firmware): the VESC's COMM_FW_VERSION
        (firmware, hardware name, the MCU's UUID as its serial number); the AMT21 protocol
        reports neither, so its row says what answered (address, resolution). Not part of a
        run's preflight.
        """
        _, vesc, enc = self._devices()
        rows: list[CheckResult] = []
        if self._fw is not Firmware.V0_6:  # the preflight reports 0.6's Get_Version
            rows.append(CheckResult("ODrive", "firmware", True,
                                    "0.5 line (CAN Simple 0.5 has no Get_Version)"))
        try:
            vesc.request_fw_version()
            t_end = self.clock.now() + 0.1
            while vesc.fw_version is None and self.clock.now() < t_end:
                self.clock.sleep_until(min(t_end, self.clock.now() + 0.005))
                vesc.poll()
            fw = vesc.fw_version
            rows.append(CheckResult("VESC", "firmware", fw is not None,
                                    f"{fw.major}.{fw.minor}, hw '{fw.hw_name}', UUID "
                                    f"{fw.uuid.hex()}" if fw is not None
                                    else f"no COMM_FW_VERSION reply from {self.profile.esc.port}"))
        except DriverError as err:
            rows.append(CheckResult("VESC", "firmware", False, str(err)))
        for spec in enc.encoders:
            rows.append(CheckResult(f"AMT21 {spec.name}", "firmware", True,
                                    f"0x{spec.address:02x}, {spec.bits}-bit (the AMT21 protocol "
                                    "reports no firmware or serial)"))
        return rows

    # ------------------------------------------------------------------------------ per tick

    def _gamma_from_count(self, rad_raw: float) -> float:
        p = self.profile.encoder
        g = p.direction * rad_raw + p.angle_offset_rad
        prev = self._gamma_unwrapped
        if math.isnan(prev):
            g = (g + math.pi) % TWO_PI - math.pi
        else:
            g = prev + ((g - prev + math.pi) % TWO_PI - math.pi)
        self._gamma_unwrapped = g
        return g

    def read(self, m: Measurements) -> None:
        """Fill ``m``: encoder, drive and ESC samples with their ages."""
        od, vesc, enc = self._devices()
        now = self.clock.now()
        m.t = now
        gimbal = self.profile.encoder.gimbal_address
        if self._drive_link_ok:
            try:
                od.poll()
            except DriverError as err:
                self._drive_link_ok = False
                self._link_error = str(err)
        if self._esc_link_ok and vesc.awaiting_reply:  # the ESC speaks only when asked
            try:
                vesc.poll()
            except DriverError as err:
                self._esc_link_ok = False
                self._link_error = str(err)
        m.encoder_ok = False
        if self._pendulum is not None:
            self._read_both(enc, m, now)
        elif self._encoder_pending:
            self._encoder_pending = False
            try:
                pos = enc.receive_position(gimbal, self._encoder_timeout_s)
                m.gamma = self._gamma_from_count(pos.rad)
                self._gamma_t = self._gamma_asked
                m.encoder_ok = True
                self._encoder_errors = 0
            except DriverError as err:  # timeout, check bits, echo, link
                self._encoder_errors += 1
                self._link_error = str(err)
        else:
            self._encoder_errors += 1
        t_sampled = self._gamma_t
        m.age_encoder_s = math.inf if t_sampled is None else now - t_sampled
        m.encoder_errors = self._encoder_errors
        g = self._gear
        # The drive's entries as stored (od.latest_encoder() & co. would build a Sample each,
        # with an age this does not use: six a tick).
        latest = od.latest_stamped
        es = latest(_ENCODER_ESTIMATES)
        if es is not None and isinstance(enc_v := es.value, EncoderEstimates):
            m.gamma_drive = enc_v.pos_rev * TWO_PI / g
            m.gamma_dot = enc_v.vel_rev_s * TWO_PI / g
            m.age_drive_s = now - es.t_rx_s
        if self._fw is _V0_6:
            tq = latest(_TORQUES)
            if tq is not None and isinstance(tq_v := tq.value, Torques):
                m.torque_meas = tq_v.torque_estimate_nm * g
                m.torque_target = tq_v.torque_target_nm * g
            temp = latest(_TEMPERATURE)
            if temp is not None and isinstance(temp_v := temp.value, Temperature):
                m.drive_fet_c = temp_v.fet_temperature_c
                m.drive_motor_c = temp_v.motor_temperature_c
        iq = latest(_IQ)
        if iq is not None and isinstance(iq_v := iq.value, Iq):
            m.iq_a = iq_v.iq_measured_a
        bus = latest(_BUS_VOLTAGE_CURRENT)
        if bus is not None and isinstance(bus_v := bus.value, BusVoltageCurrent):
            m.bus_v = bus_v.bus_voltage_v
            m.bus_a = bus_v.bus_current_a
        hb_st = latest(_HEARTBEAT)
        if hb_st is not None and isinstance(hb := hb_st.value, Heartbeat):
            m.age_heartbeat_s = now - hb_st.t_rx_s
            state = hb.axis_state
            if state != self._axis_state:
                self._axis_state = state
                try:
                    self._axis_state_name = AxisState(state).name
                except ValueError:
                    self._axis_state_name = f"UNKNOWN_STATE_{state}"
            m.drive_armed = state == _CLOSED_LOOP
            m.drive_state = self._axis_state_name
            error = hb.axis_error
            if error != self._axis_error:
                self._axis_error = error
                self._axis_error_text = "|".join(error_names(error, ODriveError))
            m.drive_error = error
            m.drive_error_text = self._axis_error_text
        vals = vesc.latest_values()
        if vals is not None:
            v = vals.value
            if v.erpm is not None:
                m.Omega = rad_s_from_erpm(v.erpm, self._pole_pairs)
            if v.v_in_v is not None:
                m.esc_v = v.v_in_v
            if v.current_motor_a is not None:
                m.esc_current_a = v.current_motor_a
            if v.temp_fet_c is not None:
                m.esc_fet_c = v.temp_fet_c
            if v.temp_motor_c is not None:
                m.esc_motor_c = v.temp_motor_c
            fault = v.fault or 0
            if fault != self._esc_fault:
                self._esc_fault = fault
                self._esc_fault_text = fault_name(fault) if fault else ""
            m.esc_fault = fault
            m.esc_fault_text = self._esc_fault_text
            t_rx = vals.t_rx_s
            if t_rx != self._esc_seen_rx:  # a reply read since the last tick: whose poll?
                self._esc_seen_rx = t_rx
                asked = self._esc_first_ask if self._esc_first_ask is not None \
                    else self._esc_last_ask
                if asked is None or asked > t_rx:  # a reply to a poll before ours (preflight)
                    self._esc_sampled = t_rx
                else:
                    self._esc_sampled = asked
                    self._esc_first_ask = None
            m.age_esc_s = now - self._esc_sampled
        m.drive_link_ok = self._drive_link_ok
        m.esc_link_ok = self._esc_link_ok
        m.link_error = self._link_error

    def write(self, cmd: Command) -> None:
        """Send the gimbal setpoint every tick and the rotor command at the ESC poll rate.

        The first write with ``cmd.drive_enabled`` False idles the drive (zero setpoint, then
        ``IDLE``) before this tick's setpoint goes out.
        """
        od, vesc, _ = self._devices()
        g = self._gear
        if not cmd.drive_enabled and self._drive_enabled:
            self._drive_enabled = False
            self._do_disarm()
        if self._drive_link_ok:
            try:
                if cmd.gimbal_mode == "velocity":
                    od.set_input_vel(cmd.gimbal_velocity_rad_s * g / TWO_PI,
                                     cmd.gimbal_torque_nm / g)
                else:
                    od.set_input_torque(cmd.gimbal_torque_nm / g)
            except DriverError as err:
                self._drive_link_ok = False
                self._link_error = str(err)
        self._request_encoder()
        tick = self._tick
        self._tick = tick + 1
        if not self._esc_link_ok or tick % self._poll_every:
            return
        frames = []
        if cmd.rotor_mode == "speed":
            frames.append(encode_set_rpm(erpm_from_rad_s(cmd.rotor_speed_rad_s,
                                                         self.profile.esc.pole_pairs)))
            self._rotor_released = False
        elif cmd.rotor_mode == "brake":
            frames.append(encode_set_current_brake(self.profile.esc.brake_current_a))
            self._rotor_released = False
        elif cmd.rotor_mode == "current":
            frames.append(encode_set_current(cmd.rotor_current_a))
            self._rotor_released = False
        elif not self._rotor_released:
            frames.append(encode_set_current(0.0))
            self._rotor_released = True
        frames.append(encode_get_values_selective(self.esc_poll_mask))
        try:
            t_ask = self.clock.now()
            vesc.send_frames(frames)
        except DriverError as err:
            self._esc_link_ok = False
            self._link_error = str(err)
            return
        # A reply is taken for the answer to the first poll since the last reply (its age an
        # upper bound when a poll went unanswered), or to the latest one when that came before.
        if self._esc_first_ask is None:
            self._esc_first_ask = t_ask
        self._esc_last_ask = t_ask

    def _request_encoder(self) -> None:
        enc = self.encoders
        if enc is None or self._encoder_pending:
            return
        try:
            t_ask = self.clock.now()
            if enc.pending:
                # The pendulum's request went out at the start of the tick; its exchange (18 µs
                # on the wire) ended long before: ask the gimbal behind it, keeping its reply.
                enc.queue_position_request(self.profile.encoder.gimbal_address)
            else:
                enc.send_position_request(self.profile.encoder.gimbal_address)
            self._gamma_asked = t_ask
            self._encoder_pending = True
        except DriverError as err:
            self._link_error = str(err)

    def _read_both(self, enc: Amt21Bus, m: Measurements, now: float) -> None:
        """Both encoders of the bus: the replies to the pendulum's and the gimbal's requests.

        The pendulum was asked at the start of the last tick, the gimbal at its end; both
        replies are read now in one go (:meth:`Amt21Bus.receive_all`), and the pendulum is asked
        again. When fewer reply bytes arrived than were asked for, the bus cannot tell whose
        reply is missing (an AMT21 reply carries no address): both readings count as failed
        this tick; so do both when a late reply stands in front.
        """
        gimbal, pend = self.profile.encoder.gimbal_address, self._pendulum
        asked = enc.pending
        self._encoder_pending = False
        m.theta_ok = False
        got_gamma = got_theta = False
        clean = True
        try:
            replies = enc.receive_all(self._encoder_timeout_s)
            for address, r in zip(asked, replies, strict=True):
                if isinstance(r, DriverError):
                    self._link_error = str(r)
                elif address == gimbal:
                    m.gamma = self._gamma_from_count(r.rad)
                    self._gamma_t = self._gamma_asked
                    got_gamma = True
                else:
                    self._theta_from_count(m, r.rad, self._theta_asked)
                    got_theta = True
        except DriverError as err:  # a reply missing, a late one in front, the link
            self._link_error = str(err)
            clean = False
        if got_gamma:
            m.encoder_ok = True
            self._encoder_errors = 0
        else:
            self._encoder_errors += 1
        if got_theta:
            m.theta_ok = True
            self._theta_errors = 0
        elif self._theta_requested:
            self._theta_errors += 1
        m.theta_errors = self._theta_errors
        prev = self._theta_prev
        m.age_theta_s = math.inf if prev is None else now - prev[0]
        m.theta_dot = self._theta_dot
        try:
            t_ask = self.clock.now()
            if clean:  # everything that arrived was read: nothing to flush
                enc.queue_position_request(pend)
            else:
                enc.send_position_request(pend)
            self._theta_asked = t_ask
            self._theta_requested = True
        except DriverError as err:
            self._link_error = str(err)

    def _theta_from_count(self, m: Measurements, rad_raw: float, t_sampled: float) -> None:
        """θ (0 upright, wrapped to ±π) and θ̇ (differentiated, low-passed) from a reading.

        ``t_sampled``: when its request was written (the times θ̇ is differentiated over are the
        samples', not those of the replies' arrival, which the adapter's latency scatters).
        """
        th = self._theta_dir * rad_raw + self._theta_offset
        th = (th + math.pi) % TWO_PI - math.pi
        prev = self._theta_prev
        if prev is not None and t_sampled > prev[0]:
            dt = t_sampled - prev[0]
            raw = ((th - prev[1] + math.pi) % TWO_PI - math.pi) / dt
            self._theta_dot += dt / (self._theta_tau + dt) * (raw - self._theta_dot)
        self._theta_prev = (t_sampled, th)
        m.theta = th

    def service(self) -> None:
        """ESC keep-alive (never lets its own timeout lapse while the rotor should spin)."""
        vesc = self.vesc
        if vesc is None or not self._esc_link_ok:
            return
        try:
            vesc.service()
        except DriverError as err:
            self._esc_link_ok = False
            self._link_error = str(err)

    def emergency_stop(self) -> None:
        """Best effort when the loop itself has failed: zero torque, idle, brake the rotor."""
        for action in (self._do_disarm, self._brake_now):
            try:
                action()
            except (DriverError, HardwareError):
                pass

    def _brake_now(self) -> None:
        vesc = self.vesc
        if vesc is not None and not vesc.closed:
            vesc.send_current_brake(self.profile.esc.brake_current_a)
