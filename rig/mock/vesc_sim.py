"""A simulated VESC on a pty, speaking the VESC UART protocol byte for byte.

Frames are decoded with the driver's streaming :class:`drivers.vesc_uart.FrameDecoder` and
:func:`~drivers.vesc_uart.decode_command`, and replies built with
:func:`~drivers.vesc_uart.encode_get_values_reply` /
:func:`~drivers.vesc_uart.encode_get_values_selective_reply`, so bytes on the wire are exactly
what the codec (checked against golden frames) defines.

Modelled (bldc firmware 5.x/6.x behaviour):

* SET_RPM: speed PID on ERPM as ``mcpwm_foc.c`` runs it: the set point ramps towards the target
  at ``speed_ramp_erpm_s``; ``p = e·kp/20`` (clamped to ±1), ``i += e·ki·dt/20`` clamped to
  ±(1 − |p|) (the firmware's wind-up protection), ``d = Δe·kd/(20·dt)``, output clamped to ±1
  and scaled by the motor current limit; below ``speed_min_erpm`` the motor is released.
* SET_CURRENT (0 releases the motor), SET_CURRENT_BRAKE (brakes towards standstill, never
  reverses), SET_DUTY (motor voltage = duty·V_in), ALIVE, REBOOT, GET_VALUES (full 74-byte
  payload), GET_VALUES_SELECTIVE (mask echoed, selected groups only), FW_VERSION (a minimal
  reply built here: the driver codec has no encoder for it).
* Motor current limits (``l_current_max`` / ``l_current_min``) and the input current limit
  ``l_in_current_max`` (one fixed-point step of i ≤ I_in,max·V / |R·i + Kt·ω|).
* The command timeout (``timeout.c``): SET_* and ALIVE reset it, GET_VALUES does not; after
  ``timeout_ms`` the brake current ``timeout_brake_current_a`` applies (default 0: the rotor
  coasts) and status bit 0 reports it, until the next SET_* command.
* Faults (fault injection): the fault code is reported in GET_VALUES and the motor is released
  while it lasts.
* Charge and energy counters, tachometer (6 steps per electrical revolution), seeded ERPM and
  current noise. Temperatures are constant.
"""

from __future__ import annotations

import math
import threading
from typing import Any, Literal

from drivers import vesc_uart as vu
from drivers.errors import ProtocolError
from rig.config.mock import VescSimParams
from rig.mock.dynamics import OMEGA, PHI, TWO_PI
from rig.mock.faults import FaultEdge, FaultSpec
from rig.mock.noise import NoiseSource, NoiseStream
from rig.mock.plant import Plant
from rig.mock.serial_sim import PtySim

VescMode = Literal["released", "rpm", "current", "brake", "duty"]


class VescSim(PtySim):
    """A simulated VESC driving the plant's rotor motor.

    The mock rig calls, under its lock: :meth:`rotor_current` once per plant sub-step (the
    ESC's control), :meth:`after_advance` after each advance (timeout, counters),
    :meth:`apply_fault` on fault edges. Commands arrive on the reader thread (:meth:`handle`).

    Args:
        params: The ESC configuration.
        plant: The plant (rotor state, pole pairs, Kt, electrics).
        lock: The rig lock.
        noise_rng: Generator for the reported values' noise.
        link: The serial link, ``pty`` or ``socket`` (:class:`~rig.mock.serial_sim.PtySim`).
    """

    def __init__(self, params: VescSimParams, plant: Plant, *, lock: threading.RLock,
                 noise_rng: Any, link: str = "pty") -> None:
        super().__init__("vesc", lock, link)
        self.params = params
        self.plant = plant
        self.decoder = vu.FrameDecoder()
        self._pp = plant.k.pole_pairs
        self._erpm_per_rad_s = 60.0 / TWO_PI * self._pp
        noise = NoiseSource(noise_rng)  # both streams share the generator
        self._erpm_noise = NoiseStream(noise, params.erpm_noise)
        self._current_noise = NoiseStream(noise, params.current_noise_a)
        self.mode: VescMode = "released"
        self.target_erpm = 0.0
        self.target_current_a = 0.0
        self.target_duty = 0.0
        self._i_term = 0.0
        self._prev_err = 0.0
        self._setpoint_erpm = 0.0
        self._kp20 = params.speed_kp / 20.0
        self._ki20 = params.speed_ki / 20.0
        self._kd20 = params.speed_kd / 20.0
        # What every sub-step and advance reads, as plain attributes: a (frozen) pydantic
        # model's field costs about four times as much to read, in CPython 3.11.
        self._ramp_erpm_s = params.speed_ramp_erpm_s
        self._i_max = params.current_max_a
        self._i_min = params.current_min_a
        self._in_i_max = params.in_current_max_a
        self._timeout_on = params.timeout_ms > 0
        self._timeout_s = params.timeout_ms / 1000.0 + 1e-9
        self.last_reset_s = 0.0
        self.timed_out = False
        self.fault = 0
        self.current_request_a = 0.0
        self.amp_hours = self.amp_hours_charged = 0.0
        self.watt_hours = self.watt_hours_charged = 0.0
        self._tacho_abs = 0.0
        self._last_phi = plant.x[PHI]
        #: Commands handled, by packet id (for tests).
        self.commands: dict[int, int] = {}
        self.unknown_packets = 0

    # -- control (per plant sub-step) --------------------------------------------------------

    def rotor_current(self, h: float) -> float:
        """Run the ESC's control for one sub-step; return the motor current it asks for [A]."""
        if self.fault:
            self.current_request_a = 0.0
            return 0.0
        mode = self.mode
        p = self.params
        if self.timed_out:
            mode = "brake" if p.timeout_brake_current_a > 0 else "released"
        if mode == "released":
            self.current_request_a = 0.0
            return 0.0
        plant = self.plant
        omega = plant.x[OMEGA]
        i = 0.0
        if mode == "rpm":
            # The set point ramps towards the target (s_pid_ramp_erpms_s).
            sp, target = self._setpoint_erpm, self.target_erpm
            ramp = self._ramp_erpm_s * h
            if ramp <= 0 or abs(target - sp) <= ramp:
                sp = target
            else:
                sp += ramp if target > sp else -ramp
            self._setpoint_erpm = sp
            err = sp - omega * self._erpm_per_rad_s
            p_term = err * self._kp20
            p_term = 1.0 if p_term > 1.0 else (-1.0 if p_term < -1.0 else p_term)
            # I-term wind-up protection: |i| ≤ 1 − |p|.
            i_lim = 1.0 - abs(p_term)
            i_term = self._i_term + err * self._ki20 * h
            i_term = i_lim if i_term > i_lim else (-i_lim if i_term < -i_lim else i_term)
            self._i_term = i_term
            out = p_term + i_term
            if h > 0:
                out += (err - self._prev_err) * self._kd20 / h
            self._prev_err = err
            out = 1.0 if out > 1.0 else (-1.0 if out < -1.0 else out)
            i = out * self._i_max
        elif mode == "current":
            i = self.target_current_a
        elif mode == "brake":
            brake = p.timeout_brake_current_a if self.timed_out else abs(self.target_current_a)
            # Brake towards standstill; fade out near zero speed so it never reverses.
            i = -math.copysign(brake, omega) * min(1.0, abs(omega) / 2.0)
        elif mode == "duty":
            k = plant.k
            v = self.target_duty * plant.elec.bus_voltage_v
            i = (v - k.kt_r * omega) / k.R_r
        i_hi = self._i_max
        if i > i_hi:
            i = i_hi
        else:
            i_lo = self._i_min
            if i < i_lo:
                i = i_lo
        # Input current limit: i ≤ I_in,max·V / |R·i + Kt·ω| (one fixed-point step).
        k = plant.k
        v_motor = abs(k.R_r * i + k.kt_r * omega)
        if v_motor > 1e-9:
            i_max = self._in_i_max * plant.elec.bus_voltage_v / v_motor
            if i > i_max:
                i = i_max
            elif i < -i_max:
                i = -i_max
        self.current_request_a = i
        return i

    # -- time-driven behaviour ---------------------------------------------------------------

    def after_advance(self, t: float, dt: float) -> None:
        """The command timeout and the charge/energy/tachometer counters at ``t``."""
        if (self._timeout_on and not self.timed_out and self.mode != "released"
                and t - self.last_reset_s > self._timeout_s):
            self.timed_out = True
            self._i_term = 0.0
        e = self.plant.elec
        i_in = e.vesc_input_current_a
        ah = i_in * dt / 3600.0
        if ah >= 0:
            self.amp_hours += ah
            self.watt_hours += ah * e.bus_voltage_v
        else:
            self.amp_hours_charged -= ah
            self.watt_hours_charged -= ah * e.bus_voltage_v
        phi = self.plant.x[PHI]
        self._tacho_abs += abs(phi - self._last_phi)
        self._last_phi = phi

    def apply_fault(self, spec: FaultSpec, edge: FaultEdge) -> None:
        """Start or end a ``vesc-fault``."""
        if spec.kind == "vesc-fault":
            self.fault = spec.int_value(int(vu.FaultCode.ABS_OVER_CURRENT)) if edge == "start" \
                else 0
            self._i_term = 0.0

    # -- commands (reader thread, rig lock held) ---------------------------------------------

    def request_times(self) -> tuple[float, float]:
        """The plant's time, twice (see :class:`~rig.mock.serial_sim.PtySim`)."""
        t = self.plant.t
        return t, t

    def handle(self, data: bytes) -> bytes:
        """Decode the frames in ``data``; return the replies."""
        out = b""
        for payload in self.decoder.feed(data):
            pid = payload[0]
            self.commands[pid] = self.commands.get(pid, 0) + 1
            if pid == vu.PacketId.FW_VERSION:
                out += self._fw_version()
                continue
            try:
                cmd = vu.decode_command(payload)
            except ProtocolError:
                self.unknown_packets += 1
                continue
            out += self._command(cmd)
        return out

    def _reset_timeout(self) -> None:
        self.last_reset_s = self.plant.t
        self.timed_out = False

    def _command(self, cmd: vu.VescCommand) -> bytes:
        p = self.params
        if isinstance(cmd, vu.GetValues):
            return vu.encode_get_values_reply(self.values())
        if isinstance(cmd, vu.GetValuesSelective):
            return vu.encode_get_values_selective_reply(self.values(), cmd.mask)
        if isinstance(cmd, vu.Alive):
            self._reset_timeout()
        elif isinstance(cmd, vu.SetRpm):
            self._reset_timeout()
            target = max(-p.erpm_max, min(p.erpm_max, float(cmd.erpm)))
            if abs(target) < p.speed_min_erpm:
                self.mode = "released"
            else:
                if self.mode != "rpm" or self.timed_out:
                    self._i_term = 0.0
                    self._setpoint_erpm = self.plant.x[OMEGA] * self._erpm_per_rad_s
                    self._prev_err = 0.0
                self.mode = "rpm"
            self.target_erpm = target
        elif isinstance(cmd, vu.SetCurrent):
            self._reset_timeout()
            self.target_current_a = cmd.current_a
            self.mode = "current" if cmd.current_a != 0 else "released"
        elif isinstance(cmd, vu.SetCurrentBrake):
            self._reset_timeout()
            self.target_current_a = cmd.current_a
            self.mode = "brake"
        elif isinstance(cmd, vu.SetDuty):
            self._reset_timeout()
            self.target_duty = max(-0.95, min(0.95, cmd.duty))
            self.mode = "duty" if cmd.duty != 0 else "released"
        elif isinstance(cmd, vu.Reboot):
            self.mode = "released"
            self.fault = 0
            self.timed_out = False
            self._i_term = 0.0
        return b""

    def _fw_version(self) -> bytes:
        """Build the COMM_FW_VERSION reply frame.

        Payload: id, major, minor, hw name + NUL, 12-byte UUID, pairing_done, fw test version,
        hw type (0 = VESC), custom config count.
        """
        major, minor = self.params.fw_version
        body = bytes((vu.PacketId.FW_VERSION, major, minor))
        body += self.params.hw_name.encode("ascii") + b"\x00" + bytes(12) + bytes((0, 0, 0, 0))
        return vu.encode_frame(body)

    def values(self) -> vu.Values:
        """Everything GET_VALUES reports, now."""
        p = self.params
        k, x, e = self.plant.k, self.plant.x, self.plant.elec
        omega = x[OMEGA]
        i_m = e.rotor_current_a
        v_in = e.bus_voltage_v
        v_motor = k.R_r * i_m + k.kt_r * omega
        duty = max(-1.0, min(1.0, v_motor / v_in)) if v_in > 0 and i_m != 0 else 0.0
        erpm = round(omega * self._erpm_per_rad_s + self._erpm_noise.sample())
        steps_per_rad = 6.0 * self._pp / TWO_PI
        status = 1 if self.timed_out else 0
        i_rep = i_m + (self._current_noise.sample() if i_m != 0 else 0.0)
        return vu.Values(
            temp_fet_c=p.temp_fet_c, temp_motor_c=p.temp_motor_c, current_motor_a=i_rep,
            current_in_a=e.vesc_input_current_a, id_a=0.0, iq_a=i_rep, duty=duty, erpm=erpm,
            v_in_v=v_in, amp_hours=self.amp_hours, amp_hours_charged=self.amp_hours_charged,
            watt_hours=self.watt_hours, watt_hours_charged=self.watt_hours_charged,
            tachometer=_i32(round(x[PHI] * steps_per_rad)),
            tachometer_abs=_i32(round(self._tacho_abs * steps_per_rad)), fault=self.fault,
            pid_pos_deg=math.degrees(x[PHI] % TWO_PI), controller_id=p.controller_id,
            temp_mos1_c=p.temp_fet_c, temp_mos2_c=p.temp_fet_c, temp_mos3_c=p.temp_fet_c,
            vd_v=0.0, vq_v=v_motor, status=status,
        )


def _i32(v: int) -> int:
    """Wrap to a signed 32-bit integer, as the firmware's counters do."""
    return (v + (1 << 31)) % (1 << 32) - (1 << 31)
