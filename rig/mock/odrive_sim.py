"""A simulated ODrive axis on python-can's ``virtual`` bus, speaking CAN Simple byte for byte.

Every frame is encoded and decoded with the codec of :mod:`drivers.odrive_can`, so the simulator
and the driver agree by construction, and both are checked against ODrive's DBC in the tests.

**Synchronous delivery.** The simulator joins the channel through a
:class:`~rig.mock.virtual_can.SimBus`, whose incoming frames run the simulator's handler at once,
on the sender's thread: a driver's ``send()`` returns only after the simulator has handled the
frame, and an RTR reply is already in the driver's receive queue (no thread, no race,
deterministic in lockstep). Cyclic frames are emitted from :meth:`OdriveSim.after_advance`
(called by the mock rig after the plant stepped to ``t``).

What is modelled (firmware 0.6 layout by default, 0.5 selectable, any node id):

* Axis states IDLE (1) and CLOSED_LOOP_CONTROL (8), entered ``arm_delay_s`` after the request;
  a request to arm with an active error is refused (the axis stays IDLE). Other requested
  states (calibration ...) finish at once with procedure result SUCCESS and the axis IDLE.
* Control modes TORQUE (1) and VELOCITY (2), with the firmware's controller
  (``controller.cpp``): ``torque = vel_gain·(vel_des − vel) + vel_integrator + input_torque``,
  the torque-mode velocity limiter ``limitVel`` and the integrator decay ×0.99 while the torque
  limit is active; torque limit ``min(torque_limit, current_limit·Kt)``. Input modes are stored;
  every one behaves as PASSTHROUGH. Position control is refused (axis error BAD_CONFIG /
  CONTROLLER_FAILED).
* Set_Input_Torque, Set_Input_Vel, Set_Limits, Set_Vel_Gains, Set_Controller_Mode,
  Set_Axis_State, Clear_Errors, Estop, Reboot; RTR replies for every Get_* message of the
  firmware line; cyclic messages at configured rates.
* The watchdog (when ``watchdog_timeout_s`` > 0): in 0.6 fed by setpoints (Set_Input_*), in 0.5
  by every frame addressed to the axis, RTR included (``can_simple.cpp``); when it expires the
  axis disarms with WATCHDOG_TIMER_EXPIRED. Estop disarms with ESTOP_REQUESTED. In 0.6 a bus
  voltage below ``undervoltage_trip_v`` disarms with DC_BUS_UNDER_VOLTAGE.
* Estimates: position = gear_ratio·γ_m/(2π) + offset [rev] (motor side, quantised to
  ``encoder_cpr``), velocity = gear_ratio·γ̇_m/(2π) [rev/s] plus seeded noise.

Not modelled: endpoint access (RxSdo is ignored: endpoint ids depend on the firmware build),
position control and trajectories, calibration, thermal behaviour (temperatures are constant),
bus arbitration and wire time (the virtual bus has none).
"""

from __future__ import annotations

import math
import struct
import threading
from collections import deque
from typing import Any

import can

from drivers import odrive_can as oc
from drivers.errors import ProtocolError
from rig.config.mock import OdriveSimParams
from rig.mock.dynamics import GAMMA_M, GAMMA_M_DOT, TWO_PI
from rig.mock.faults import FaultEdge, FaultSpec
from rig.mock.noise import NoiseSource, NoiseStream
from rig.mock.plant import Plant
from rig.mock.timing import DelayLine, LinkDelay
from rig.mock.virtual_can import SimBus

# ---------------------------------------------------------------------------------------------
# The device


IDLE = int(oc.AxisState.IDLE)
CLOSED_LOOP = int(oc.AxisState.CLOSED_LOOP_CONTROL)
TORQUE_CONTROL = int(oc.ControlMode.TORQUE_CONTROL)
VELOCITY_CONTROL = int(oc.ControlMode.VELOCITY_CONTROL)

_F32X2 = struct.Struct("<ff")
_VEL_GAINS = _F32X2
_F32 = struct.Struct("<f")
_SET_INPUT_TORQUE = int(oc.Cmd.SET_INPUT_TORQUE)
_F32_MAX = 3.4028234663852886e38
_ENCODER_ESTIMATES = int(oc.Cmd.GET_ENCODER_ESTIMATES)
_TORQUES = int(oc.Cmd.GET_TORQUES)
_IQ = int(oc.Cmd.GET_IQ)
_BUS_VOLTAGE_CURRENT = int(oc.Cmd.GET_BUS_VOLTAGE_CURRENT)
_HEARTBEAT = int(oc.Cmd.HEARTBEAT)
# The firmware lines, looked up once (an enum member's lookup costs about 0.1 µs here, on every
# frame).
_V0_5, _V0_6 = oc.Firmware.V0_5, oc.Firmware.V0_6


def _decode_set_vel_gains(msg: can.Message) -> tuple[float, float]:
    """Set_Vel_Gains (0x1B): f32 vel_gain, f32 vel_integrator_gain (not in drivers' codec)."""
    data = bytes(msg.data)
    if len(data) < 8:
        raise ProtocolError("ODrive: Set_Vel_Gains needs 8 data bytes", data)
    gain, integrator = _VEL_GAINS.unpack_from(data)
    return float(gain), float(integrator)


class _Cyclic:
    """One cyclic message: its command id and period in µs (integer time: no drift)."""

    __slots__ = ("cmd", "period_us", "next_us", "next_dev_s")

    def __init__(self, cmd: int, period_ms: int) -> None:
        self.cmd = cmd
        self.period_us = period_ms * 1000
        self.next_us = self.period_us
        #: With timed links: the next time it is due on the drive's own clock [s].
        self.next_dev_s = self.period_us * 1e-6


class OdriveSim:
    """One simulated ODrive axis driving the plant's gimbal motor.

    The mock rig owns it and calls, under the rig lock: :meth:`motor_current` once per plant
    sub-step (the drive's controller), :meth:`after_advance` after each advance (watchdog, arm
    delay, delayed frames, cyclic frames), :meth:`apply_fault` on fault edges.

    Args:
        params: The device configuration.
        plant: The plant (read for estimates; the gear ratio and Kt come from it).
        channel: The virtual CAN channel.
        lock: The rig lock (shared by every simulator).
        noise_rng: Generator for the estimate noise.
        tick_s: The loop period, for ``can-delay`` faults given in ticks.
    """

    def __init__(
        self, params: OdriveSimParams, plant: Plant, *, channel: str, lock: threading.RLock,
        noise_rng: Any, tick_s: float = 0.002,
    ) -> None:
        self.params = params
        self.plant = plant
        self.channel = channel
        self.lock = lock
        self.tick_s = tick_s
        self.fw = oc.Firmware(params.firmware)
        self.node_id = params.node_id
        noise = NoiseSource(noise_rng)  # both streams share the generator
        self._vel_noise = NoiseStream(noise, params.vel_noise_rev_s)
        self._iq_noise = NoiseStream(noise, params.iq_noise_a)
        self._bus: SimBus | None = None
        self._kt = plant.k.kt_m
        self._turns_per_rad = plant.k.N / TWO_PI
        self._torque_lim_param = params.torque_limit_nm
        self._torque_mode_vel_limit = params.enable_torque_mode_vel_limit
        # What every advance reads, as plain attributes: a (frozen) pydantic model's field
        # costs about four times as much to read, in CPython 3.11.
        self._watchdog_s = params.watchdog_timeout_s
        self._undervoltage_v = params.undervoltage_trip_v
        self._pos_offset_rev = params.pos_offset_rev
        self._cpr = params.encoder_cpr
        # Axis and controller state.
        self.axis_state = IDLE
        self.active_errors = 0
        self.disarm_reason = 0
        self.procedure_result = int(oc.ProcedureResult.SUCCESS)
        self.control_mode = TORQUE_CONTROL
        self.input_mode = int(oc.InputMode.PASSTHROUGH)
        self.input_torque_nm = 0.0
        self.input_vel_rev_s = 0.0
        self.vel_gain = params.vel_gain
        self.vel_integrator_gain = params.vel_integrator_gain
        self.vel_limit_rev_s = params.vel_limit_rev_s
        self.current_limit_a = params.current_limit_a
        self.vel_integrator_nm = 0.0
        self.torque_setpoint_nm = 0.0
        self._arm_at: float | None = None
        self._last_feed = 0.0
        # Fault state.
        self.drop_frames = False
        self.delay_ticks = 0
        self._delayed_rx: deque[tuple[float, can.Message]] = deque()
        self._delayed_tx: deque[tuple[float, can.Message]] = deque()
        # Counters (for tests and the benchmark).
        self.frames_received = 0
        self.frames_sent = 0
        self.frames_dropped = 0
        self.rx_errors = 0
        self.last_rx_error: ProtocolError | None = None
        self._cyclic = self._make_cyclic(params)
        # The link timing (set_timing; None: every frame delivered at once, on the loop's clock).
        self._to_host: LinkDelay | None = None
        self._to_device: LinkDelay | None = None
        self._tx_line: DelayLine[can.Message] = DelayLine()
        self._rx_line: DelayLine[can.Message] = DelayLine()
        self._clock_rate = 1.0
        self._clock_offset_s = 0.0
        self._next_cyclic_dev_s = math.inf
        #: Frames the links lost (timing model), each way.
        self.frames_lost_to_host = 0
        self.frames_lost_to_device = 0
        self._arbitration_ids = {int(c): oc.make_arbitration_id(self.node_id, int(c))
                                 for c in oc.Cmd}

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Join the virtual channel."""
        if self._bus is None:
            self._bus = SimBus(self.channel, self._on_frame)

    def close(self) -> None:
        """Leave the channel (idempotent)."""
        bus, self._bus = self._bus, None
        if bus is not None:
            bus.shutdown()

    def _make_cyclic(self, p: OdriveSimParams) -> list[_Cyclic]:
        r = p.rates
        table: list[tuple[int, int]] = [
            (oc.Cmd.GET_ENCODER_ESTIMATES, r.encoder_ms),
            (oc.Cmd.GET_IQ, r.iq_ms),
            (oc.Cmd.GET_BUS_VOLTAGE_CURRENT, r.bus_voltage_ms),
            (oc.Cmd.HEARTBEAT, r.heartbeat_ms),
        ]
        if self.fw is oc.Firmware.V0_6:
            table[1:1] = [(oc.Cmd.GET_TORQUES, r.torques_ms)]
            table += [(oc.Cmd.GET_TEMPERATURE, r.temperature_ms), (oc.Cmd.GET_ERROR, r.error_ms),
                      (oc.Cmd.GET_POWERS, r.powers_ms)]
        return [_Cyclic(int(cmd), ms) for cmd, ms in table if ms > 0]

    def set_timing(self, to_host: LinkDelay, to_device: LinkDelay, clock_ppm: float,
                   clock_phase: float) -> None:
        """Deliver through timed links and send the cyclic messages on the drive's own clock.

        Args:
            to_host: The link of the drive's frames to the host.
            to_device: The link of the host's frames to the drive.
            clock_ppm: How much faster the drive's crystal runs than the loop's clock.
            clock_phase: Where in its periods the drive's clock starts, as a fraction (0-1) of
                the shortest cyclic period (the drive booted at some moment of the loop's).
        """
        self._to_host, self._to_device = to_host, to_device
        self._clock_rate = 1.0 + clock_ppm * 1e-6
        periods = [c.period_us for c in self._cyclic]
        self._clock_offset_s = clock_phase * min(periods) * 1e-6 if periods else 0.0
        for c in self._cyclic:
            c.next_dev_s = c.period_us * 1e-6
        self._next_cyclic_dev_s = min((c.next_dev_s for c in self._cyclic), default=math.inf)

    @property
    def timed(self) -> bool:
        """True when the links are timed (:meth:`set_timing`)."""
        return self._to_host is not None

    def service(self, t: float) -> None:
        """Timed links: what happens at ``t`` [s] on the drive and its link.

        Apply the host's frames that have arrived, send the due cyclic messages (on the drive's
        clock) and deliver the drive's frames that have arrived. The mock rig calls it at every
        plant sub-step boundary and at the end of every advance.
        """
        rx = self._rx_line
        if rx.earliest <= t + 1e-12:
            for msg in rx.due(t):
                self._handle(msg, t)
        dev = t * self._clock_rate + self._clock_offset_s
        if dev >= self._next_cyclic_dev_s - 1e-12:
            earliest = math.inf
            for c in self._cyclic:
                if dev >= c.next_dev_s - 1e-12:
                    self._send(self._device_message(c.cmd, t), t)
                    period = c.period_us * 1e-6
                    c.next_dev_s += period
                    if c.next_dev_s <= dev:  # fell behind (real time): skip, never burst
                        c.next_dev_s = (math.floor(dev / period) + 1) * period
                if c.next_dev_s < earliest:
                    earliest = c.next_dev_s
            self._next_cyclic_dev_s = earliest
        tx = self._tx_line
        if tx.earliest <= t + 1e-12:
            bus = self._bus
            for msg in tx.due(t):
                if bus is not None:
                    bus.send(msg)
                    self.frames_sent += 1

    # -- controller (per plant sub-step) -----------------------------------------------------

    @property
    def armed(self) -> bool:
        """True in CLOSED_LOOP_CONTROL."""
        return self.axis_state == CLOSED_LOOP

    def _torque_limit(self) -> float:
        lim = self.current_limit_a * self._kt
        t = self._torque_lim_param
        return t if t < lim else lim

    def motor_current(self, h: float) -> float:
        """Run the drive's controller for one sub-step and return the current it asks for [A].

        Args:
            h: Sub-step length [s] (the integrator's sample time).
        """
        if self.axis_state != CLOSED_LOOP:
            self.torque_setpoint_nm = 0.0
            self.vel_integrator_nm = 0.0
            return 0.0
        vel = self.plant.x[GAMMA_M_DOT] * self._turns_per_rad
        torque = self.input_torque_nm
        vel_lim = self.vel_limit_rev_s
        if self.control_mode == VELOCITY_CONTROL:
            vel_des = self.input_vel_rev_s
            if vel_des > vel_lim:
                vel_des = vel_lim
            elif vel_des < -vel_lim:
                vel_des = -vel_lim
            v_err = vel_des - vel
            torque += self.vel_gain * v_err + self.vel_integrator_nm
            lim = self.current_limit_a * self._kt  # self._torque_limit(), inline
            t_lim = self._torque_lim_param
            if t_lim < lim:
                lim = t_lim
            if torque > lim or torque < -lim:
                torque = lim if torque > 0 else -lim
                self.vel_integrator_nm *= 0.99
            else:
                self.vel_integrator_nm += self.vel_integrator_gain * h * v_err
        else:
            if self._torque_mode_vel_limit:
                t_max = (vel_lim - vel) * self.vel_gain
                t_min = (-vel_lim - vel) * self.vel_gain
                if torque > t_max:
                    torque = t_max
                elif torque < t_min:
                    torque = t_min
            lim = self.current_limit_a * self._kt  # self._torque_limit(), inline
            t_lim = self._torque_lim_param
            if t_lim < lim:
                lim = t_lim
            if torque > lim:
                torque = lim
            elif torque < -lim:
                torque = -lim
            self.vel_integrator_nm = 0.0
        self.torque_setpoint_nm = torque
        return torque / self._kt

    # -- time-driven behaviour ---------------------------------------------------------------

    def after_advance(self, t: float) -> None:
        """Arm delay, watchdog, under-voltage, delayed frames and due cyclic frames at ``t``."""
        if self._arm_at is not None and t >= self._arm_at - 1e-12:
            self._arm_at = None
            if self.active_errors == 0:
                self.axis_state = CLOSED_LOOP
                self._last_feed = t
                self.vel_integrator_nm = 0.0
        if self.axis_state == CLOSED_LOOP:
            wd = self._watchdog_s
            if wd > 0 and t - self._last_feed > wd + 1e-9:
                self._disarm(self._code("WATCHDOG_TIMER_EXPIRED"))
            elif (self.fw is _V0_6
                  and self.plant.elec.bus_voltage_v < self._undervoltage_v):
                self._disarm(int(oc.ODriveError.DC_BUS_UNDER_VOLTAGE))
        while self._delayed_rx and self._delayed_rx[0][0] <= t + 1e-12:
            self._handle(self._delayed_rx.popleft()[1], t)
        while self._delayed_tx and self._delayed_tx[0][0] <= t + 1e-12:
            self._transmit(self._delayed_tx.popleft()[1])
        if self._to_host is not None:
            self.service(t)
            return
        now_us = round(t * 1e6)
        bus = self._bus
        # No fault holding frames back, no link timing (returned above): each frame goes to
        # the bus as _send() and _transmit() would send it, without their layers.
        direct = not self.drop_frames and not self.delay_ticks
        for c in self._cyclic:
            if now_us >= c.next_us:
                msg = self._device_message(c.cmd, t)
                if direct and bus is not None:
                    msg.timestamp = t
                    bus.send(msg)
                    self.frames_sent += 1
                else:
                    self._send(msg, t)
                c.next_us += c.period_us
                if c.next_us <= now_us:  # fell behind (real time): skip, never burst
                    c.next_us = (now_us // c.period_us + 1) * c.period_us

    def _code(self, name: str) -> int:
        if self.fw is oc.Firmware.V0_6:
            return int(oc.ODriveError[name])
        return int(oc.AxisError05[name])

    def _disarm(self, code: int) -> None:
        self.active_errors |= code
        self.disarm_reason = code
        self.axis_state = IDLE
        self._arm_at = None
        self.torque_setpoint_nm = 0.0
        self.vel_integrator_nm = 0.0

    # -- faults ------------------------------------------------------------------------------

    def apply_fault(self, spec: FaultSpec, edge: FaultEdge) -> None:
        """Start or end a fault that concerns this device."""
        k = spec.kind
        if k == "can-drop":
            self.drop_frames = edge == "start"
        elif k == "can-delay":
            self.delay_ticks = spec.int_value(1) if edge == "start" else 0
        elif k == "odrive-error" and edge == "start":
            default = 0x20 if self.fw is oc.Firmware.V0_6 else 0x40
            self._disarm(spec.int_value(default))
        elif k == "odrive-disarm" and edge == "start":
            self.axis_state = IDLE
            self._arm_at = None

    # -- frames ------------------------------------------------------------------------------

    def _on_frame(self, msg: can.Message) -> None:
        """Handler of every frame another bus sends (runs on the sender's thread)."""
        if msg.is_error_frame or msg.is_extended_id or (msg.arbitration_id >> 5) != self.node_id:
            return
        with self.lock:
            self.frames_received += 1
            if self.drop_frames:
                self.frames_dropped += 1
                return
            t = self.plant.t
            if self.delay_ticks:
                self._delayed_rx.append((t + self.delay_ticks * self.tick_s, msg))
                return
            link = self._to_device
            if link is not None:
                arrival = link.arrival(t)
                if arrival is None:
                    self.frames_lost_to_device += 1
                elif arrival > t + 1e-12:
                    self._rx_line.put(arrival, msg)
                else:
                    self._handle(msg, t)
                return
            self._handle(msg, t)

    def _send(self, msg: can.Message, t: float) -> None:
        msg.timestamp = t
        if self.drop_frames:
            self.frames_dropped += 1
            return
        if self.delay_ticks:
            self._delayed_tx.append((t + self.delay_ticks * self.tick_s, msg))
            return
        self._transmit(msg)

    def _transmit(self, msg: can.Message) -> None:
        bus = self._bus
        if bus is None:
            return
        link = self._to_host
        if link is not None:
            arrival = link.arrival(msg.timestamp)
            if arrival is None:
                self.frames_lost_to_host += 1
            else:
                self._tx_line.put(arrival, msg)  # delivered by service() when it arrives
            return
        bus.send(msg)
        self.frames_sent += 1

    def _handle(self, msg: can.Message, t: float) -> None:
        cmd = msg.arbitration_id & oc.CMD_ID_MAX
        fw = self.fw
        if fw is _V0_5:
            self._last_feed = t  # 0.5 feeds the watchdog on every frame for the axis
        if cmd == _SET_INPUT_TORQUE and not msg.is_remote_frame and len(msg.data) >= 4:
            # The set point of every tick: decoded here without the generic path's layers.
            self.input_torque_nm = _F32.unpack_from(msg.data)[0]
            self._last_feed = t
            return
        if msg.is_remote_frame:
            try:
                reply = self._device_message(cmd, t)
            except KeyError:
                return  # not a message the ODrive sends: no reply, like the device
            self._send(reply, t)
            return
        if cmd == oc.Cmd.SET_VEL_GAINS:
            try:
                self.vel_gain, self.vel_integrator_gain = _decode_set_vel_gains(msg)
            except ProtocolError as err:
                self._rx_error(err)
            return
        if cmd in (oc.Cmd.SET_INPUT_POS, oc.Cmd.SET_POS_GAIN, oc.Cmd.SET_TRAJ_VEL_LIMIT,
                   oc.Cmd.SET_TRAJ_ACCEL_LIMITS, oc.Cmd.SET_TRAJ_INERTIA, oc.Cmd.RXSDO):
            if cmd == oc.Cmd.SET_INPUT_POS:
                self._last_feed = t
            return  # accepted and ignored (not modelled)
        try:
            _, rec = oc.decode_message(msg, fw=fw)
        except ProtocolError as err:
            self._rx_error(err)
            return
        if isinstance(rec, oc.InputTorque):
            self.input_torque_nm = rec.torque_nm
            self._last_feed = t
        elif isinstance(rec, oc.InputVel):
            self.input_vel_rev_s = rec.vel_rev_s
            self.input_torque_nm = rec.torque_ff_nm
            self._last_feed = t
        elif isinstance(rec, oc.AxisStateRequest):
            self._request_state(rec.requested_state, t)
        elif isinstance(rec, oc.ControllerMode):
            self._set_mode(rec.control_mode, rec.input_mode)
        elif isinstance(rec, oc.Limits):
            self.vel_limit_rev_s = abs(rec.vel_limit_rev_s)
            self.current_limit_a = abs(rec.current_limit_a)
        elif isinstance(rec, oc.ClearErrors):
            self.active_errors = 0
            self.disarm_reason = 0
        elif isinstance(rec, oc.Estop):
            self._disarm(self._code("ESTOP_REQUESTED"))
        elif isinstance(rec, oc.Reboot):
            self._reboot()

    def _rx_error(self, err: ProtocolError) -> None:
        self.rx_errors += 1
        self.last_rx_error = err

    def _request_state(self, state: int, t: float) -> None:
        if state == CLOSED_LOOP:
            if self.axis_state == CLOSED_LOOP:
                return
            if self.active_errors:
                self.procedure_result = int(oc.ProcedureResult.DISARMED)
                return
            self.procedure_result = int(oc.ProcedureResult.SUCCESS)
            if self.params.arm_delay_s <= 0:
                self._arm_at = None
                self.axis_state = CLOSED_LOOP
                self._last_feed = t
            else:
                self._arm_at = t + self.params.arm_delay_s
        elif state == IDLE:
            self.axis_state = IDLE
            self._arm_at = None
        else:  # calibration and friends: done at once
            self.axis_state = IDLE
            self._arm_at = None
            self.procedure_result = int(oc.ProcedureResult.SUCCESS)

    def _set_mode(self, control_mode: int, input_mode: int) -> None:
        if control_mode in (TORQUE_CONTROL, VELOCITY_CONTROL):
            if control_mode != self.control_mode:
                self.vel_integrator_nm = 0.0
            self.control_mode = control_mode
            self.input_mode = input_mode
            return
        code = self._code("BAD_CONFIG") if self.fw is oc.Firmware.V0_6 else \
            int(oc.AxisError05.CONTROLLER_FAILED)
        self._disarm(code)

    def _reboot(self) -> None:
        p = self.params
        self.axis_state = IDLE
        self.active_errors = self.disarm_reason = 0
        self._arm_at = None
        self.control_mode = TORQUE_CONTROL
        self.input_mode = int(oc.InputMode.PASSTHROUGH)
        self.input_torque_nm = self.input_vel_rev_s = 0.0
        self.vel_gain, self.vel_integrator_gain = p.vel_gain, p.vel_integrator_gain
        self.vel_limit_rev_s, self.current_limit_a = p.vel_limit_rev_s, p.current_limit_a
        self.vel_integrator_nm = self.torque_setpoint_nm = 0.0

    # -- device messages ---------------------------------------------------------------------

    def estimates(self) -> tuple[float, float]:
        """Position [rev] and velocity [rev/s] estimates, motor side, as the ODrive reports."""
        x = self.plant.x
        pos = x[GAMMA_M] * self._turns_per_rad + self._pos_offset_rev
        cpr = self._cpr
        if cpr:
            pos = math.floor(pos * cpr) / cpr
        vel = x[GAMMA_M_DOT] * self._turns_per_rad + self._vel_noise.sample()
        return pos, vel

    def _f32_pair(self, cmd: int, a: float, b: float) -> can.Message:
        """A device message of two float32 values, packed here (the hot cyclic messages).

        Packed here rather than with the drivers' codec and its layers of checks: these
        messages go out at up to the loop rate. The tests check the bytes against ODrive's DBC
        and the codec. A value beyond float32 becomes ±inf, as a C float conversion gives.
        """
        try:
            data = _F32X2.pack(a, b)
        except OverflowError:
            data = _F32X2.pack(*(math.copysign(math.inf, v) if abs(v) > _F32_MAX else v
                                 for v in (a, b)))
        # Positional (timestamp, arbitration_id, is_extended_id, is_remote_frame,
        # is_error_frame, channel, dlc, data): half the cost of keywords.
        return can.Message(0.0, self._arbitration_ids[cmd], False, False, False, None, 8, data)

    def _device_message(self, cmd: int, t: float) -> can.Message:
        """Encode the current value of device message ``cmd``.

        Raises:
            KeyError: ``cmd`` is not a message this firmware line sends.
        """
        n, fw = self.node_id, self.fw
        e = self.plant.elec
        if cmd == _ENCODER_ESTIMATES:
            pos, vel = self.estimates()
            return self._f32_pair(cmd, pos, vel)
        if cmd == _HEARTBEAT:
            err = self.active_errors
            if fw is _V0_6:
                hb = oc.Heartbeat(err | self.disarm_reason, self.axis_state,
                                  self.procedure_result, True)
            else:
                hb = oc.Heartbeat(err, self.axis_state, trajectory_done=True)
            return oc.encode_heartbeat(n, hb, fw=fw)
        armed = self.axis_state == CLOSED_LOOP
        armed_current = e.motor_current_a if armed else 0.0
        if cmd == _TORQUES and fw is _V0_6:
            return self._f32_pair(cmd, self.torque_setpoint_nm, armed_current * self._kt)
        if cmd == _IQ:
            sp = self.torque_setpoint_nm / self._kt
            return self._f32_pair(cmd, sp, armed_current + self._iq_noise.sample())
        if cmd == _BUS_VOLTAGE_CURRENT:
            return self._f32_pair(cmd, e.bus_voltage_v,
                                  e.odrive_bus_current_a if armed else 0.0)
        if fw is _V0_6:
            if cmd == oc.Cmd.GET_ERROR:
                return oc.encode_error_status(
                    n, oc.ErrorStatus(self.active_errors, self.disarm_reason), fw=fw)
            if cmd == oc.Cmd.GET_TEMPERATURE:
                return oc.encode_temperature(
                    n, oc.Temperature(self.params.fet_temperature_c,
                                      self.params.motor_temperature_c), fw=fw)
            if cmd == oc.Cmd.GET_POWERS:
                mech = armed_current * self._kt * self.plant.x[GAMMA_M_DOT] * self.plant.k.N
                elec = e.bus_voltage_v * (e.odrive_bus_current_a if self.armed else 0.0)
                return oc.encode_powers(n, oc.Powers(elec, mech), fw=fw)
            if cmd == oc.Cmd.GET_VERSION:
                hw, sw = self.params.hw_version, self.params.fw_version
                return oc.encode_version(n, oc.Version(2, *hw, *sw), fw=fw)
        else:
            if cmd == oc.Cmd05.GET_MOTOR_ERROR:
                return oc.encode_motor_error(n, oc.MotorErrorReport(0), fw=fw)
            if cmd == oc.Cmd05.GET_ENCODER_ERROR:
                return oc.encode_encoder_error(n, oc.EncoderErrorReport(0), fw=fw)
            if cmd == oc.Cmd05.GET_CONTROLLER_ERROR:
                ctrl = int(oc.ControllerError05.NONE)
                if self.active_errors & int(oc.AxisError05.CONTROLLER_FAILED):
                    ctrl = int(oc.ControllerError05.INVALID_INPUT_MODE)
                return oc.encode_controller_error(n, oc.ControllerErrorReport(ctrl), fw=fw)
        raise KeyError(cmd)
