"""ODrive "CAN Simple": a pure codec for both directions, and the :class:`OdriveCan` device class.

Protocol (odriverobotics/ODrive ``docs/can-protocol.rst``; checked frame by frame against ODrive's
DBC files ``odrive-cansimple-0.6.10.dbc`` and ``odrive-cansimple-0.5.6.dbc``):

* Standard 11-bit identifier ``node_id << 5 | cmd_id``; node 0-63 (0x3F = unaddressed), cmd 0-31.
* Every multi-byte field is little-endian; floats are IEEE-754 binary32.
* A ``Get_*`` request is a remote (RTR) frame; the reply is a data frame on the same identifier.
  The same messages can be sent cyclically by the ODrive (``axis.config.can.*_msg_rate_ms``),
  which is what the rig uses: RTR polling costs a second frame per value and a round trip.

Two firmware lines with different layouts are supported, chosen with :class:`Firmware`:

* **0.6** (ODrive Pro, S1, Micro; the default): ``Get_Version`` (0x00), ``Get_Error`` (0x03:
  active errors + disarm reason), endpoint access ``RxSdo``/``TxSdo`` (0x04/0x05), heartbeat
  carries ``Procedure_Result`` (byte 5) and ``Trajectory_Done`` (bit 48), ``Clear_Errors`` (0x18)
  carries one byte ``Identify``, ``Get_Temperature`` (0x15), ``Get_Torques`` (0x1C),
  ``Get_Powers`` (0x1D). Error bits are :class:`ODriveError`.
* **0.5** (ODrive v3.x): ``Get_Motor_Error`` (0x03), ``Get_Encoder_Error`` (0x04),
  ``Get_Controller_Error`` (0x1D), heartbeat with motor/encoder/controller error flags in bytes
  5/6/7 and ``Trajectory_Done`` in bit 63, ``Clear_Errors`` without payload. Error bits are
  :class:`AxisError05` etc. Messages that exist only in 0.6 are refused for 0.5 (``ValueError``
  when encoding, :class:`~drivers.errors.ProtocolError` when decoding).

Cyclic rates cannot be set by a dedicated CAN Simple message in either firmware line. In 0.6 they
are ordinary configuration properties reachable through endpoint access (``RxSdo`` with the
endpoint id of ``axis0.config.can.encoder_msg_rate_ms`` etc.); those ids come from the
``flat_endpoints.json`` of the exact firmware build and change between releases, so this module
takes them as arguments instead of hard-coding them (:meth:`OdriveCan.set_cyclic_rate_ms`). In 0.5
there is no endpoint access over CAN at all: set the rates with odrivetool (``docs/hardware.md``).

Every message has a pure ``encode_*`` and ``decode_*`` function; the host-side ones are used by
:class:`OdriveCan`, the device-side ones (heartbeat, estimates, ...) by the mock ODrive in
``rig/mock``. Host-side encoders refuse non-finite setpoints (``ValueError``); device-side encoders
accept NaN (an ODrive reports NaN for an absent thermistor).
"""

from __future__ import annotations

import errno
import logging
import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum, IntEnum, IntFlag
from typing import TypeVar

import can

from drivers.base import (
    DeviceBase,
    Sample,
    Stamped,
    Tap,
    TimeFn,
    deadline,
    record_maker,
    remaining,
)
from drivers.errors import (
    DeviceFaultError,
    DeviceTimeoutError,
    DriverError,
    LinkLostError,
    ProtocolError,
)

__all__ = [
    "AxisError05",
    "AxisState",
    "AxisStateRequest",
    "BusVoltageCurrent",
    "ClearErrors",
    "Cmd",
    "Cmd05",
    "DEVICE_MESSAGES",
    "ONLY_V0_6",
    "VALID_CMDS",
    "ControlMode",
    "ControllerError05",
    "ControllerErrorReport",
    "ControllerMode",
    "EncoderError05",
    "EncoderErrorReport",
    "EncoderEstimates",
    "ErrorStatus",
    "Estop",
    "Firmware",
    "Heartbeat",
    "InputMode",
    "InputTorque",
    "InputVel",
    "Iq",
    "Limits",
    "MotorError05",
    "MotorErrorReport",
    "ODriveError",
    "OdriveCan",
    "Powers",
    "ProcedureResult",
    "Reboot",
    "Record",
    "RtrRequest",
    "SdoOpcode",
    "SdoReply",
    "SdoRequest",
    "Temperature",
    "Torques",
    "Version",
    "decode_axis_state_request",
    "decode_bus_voltage_current",
    "decode_clear_errors",
    "decode_controller_error",
    "decode_controller_mode",
    "decode_encoder_error",
    "decode_encoder_estimates",
    "decode_error_status",
    "decode_estop",
    "decode_heartbeat",
    "decode_input_torque",
    "decode_input_vel",
    "decode_iq",
    "decode_limits",
    "decode_message",
    "decode_motor_error",
    "decode_powers",
    "decode_reboot",
    "decode_request",
    "decode_rxsdo",
    "decode_set_axis_state",
    "decode_set_controller_mode",
    "decode_set_input_torque",
    "decode_set_input_vel",
    "decode_set_limits",
    "decode_temperature",
    "decode_torques",
    "decode_txsdo",
    "decode_version",
    "encode_bus_voltage_current",
    "encode_clear_errors",
    "encode_controller_error",
    "encode_encoder_error",
    "encode_encoder_estimates",
    "encode_error_status",
    "encode_estop",
    "encode_heartbeat",
    "encode_iq",
    "encode_motor_error",
    "encode_powers",
    "encode_reboot",
    "encode_request",
    "encode_rxsdo",
    "encode_set_axis_state",
    "encode_set_controller_mode",
    "encode_set_input_torque",
    "encode_set_input_vel",
    "encode_set_limits",
    "encode_temperature",
    "encode_torques",
    "encode_txsdo",
    "encode_version",
    "error_names",
    "make_arbitration_id",
    "pack_sdo_value",
    "split_arbitration_id",
    "unpack_sdo_value",
]

_log = logging.getLogger(__name__)

NODE_ID_MAX = 0x3F
CMD_ID_MAX = 0x1F


class Firmware(Enum):
    """ODrive firmware line; selects the CAN Simple layout."""

    V0_5 = "0.5"
    V0_6 = "0.6"


class Cmd(IntEnum):
    """Command ids (the low 5 bits of the identifier), named as in firmware 0.6.

    The ids up to ``SET_LIMITS`` and 0x11-0x14, 0x16-0x18, 0x1A, 0x1B mean the same in 0.5;
    see :class:`Cmd05` for the ids that 0.5 uses differently.
    """

    GET_VERSION = 0x00
    HEARTBEAT = 0x01
    ESTOP = 0x02
    GET_ERROR = 0x03
    RXSDO = 0x04
    TXSDO = 0x05
    ADDRESS = 0x06
    SET_AXIS_STATE = 0x07
    GET_ENCODER_ESTIMATES = 0x09
    SET_CONTROLLER_MODE = 0x0B
    SET_INPUT_POS = 0x0C
    SET_INPUT_VEL = 0x0D
    SET_INPUT_TORQUE = 0x0E
    SET_LIMITS = 0x0F
    SET_TRAJ_VEL_LIMIT = 0x11
    SET_TRAJ_ACCEL_LIMITS = 0x12
    SET_TRAJ_INERTIA = 0x13
    GET_IQ = 0x14
    GET_TEMPERATURE = 0x15
    REBOOT = 0x16
    GET_BUS_VOLTAGE_CURRENT = 0x17
    CLEAR_ERRORS = 0x18
    SET_ABSOLUTE_POSITION = 0x19
    SET_POS_GAIN = 0x1A
    SET_VEL_GAINS = 0x1B
    GET_TORQUES = 0x1C
    GET_POWERS = 0x1D
    ENTER_DFU_MODE = 0x1F


class Cmd05(IntEnum):
    """Command ids that firmware 0.5 uses differently from 0.6 (see :class:`Cmd`)."""

    GET_MOTOR_ERROR = 0x03
    GET_ENCODER_ERROR = 0x04
    GET_SENSORLESS_ERROR = 0x05
    SET_AXIS_NODE_ID = 0x06
    GET_ENCODER_COUNT = 0x0A
    START_ANTICOGGING = 0x10
    GET_SENSORLESS_ESTIMATES = 0x15
    GET_ADC_VOLTAGE = 0x1C
    GET_CONTROLLER_ERROR = 0x1D


#: Commands that exist only in firmware 0.6.
ONLY_V0_6: frozenset[int] = frozenset(
    {
        Cmd.GET_VERSION,
        Cmd.GET_ERROR,
        Cmd.RXSDO,
        Cmd.TXSDO,
        Cmd.ADDRESS,
        Cmd.GET_TEMPERATURE,
        Cmd.SET_ABSOLUTE_POSITION,
        Cmd.GET_TORQUES,
        Cmd.GET_POWERS,
        Cmd.ENTER_DFU_MODE,
    }
)


#: Every command id each firmware line defines.
VALID_CMDS: dict[Firmware, frozenset[int]] = {
    Firmware.V0_6: frozenset(int(c) for c in Cmd),
    Firmware.V0_5: frozenset(int(c) for c in Cmd if c not in ONLY_V0_6)
    | frozenset(int(c) for c in Cmd05),
}


class AxisState(IntEnum):
    """``Axis_State`` / ``Axis_Requested_State`` (DBC value table, both lines)."""

    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    SENSORLESS_CONTROL = 5
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8
    LOCKIN_SPIN = 9
    ENCODER_DIR_FIND = 10
    HOMING = 11
    ENCODER_HALL_POLARITY_CALIBRATION = 12
    ENCODER_HALL_PHASE_CALIBRATION = 13
    ANTICOGGING_CALIBRATION = 14


class ControlMode(IntEnum):
    """``Control_Mode`` of Set_Controller_Mode."""

    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3


class InputMode(IntEnum):
    """``Input_Mode`` of Set_Controller_Mode."""

    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2
    POS_FILTER = 3
    MIX_CHANNELS = 4
    TRAP_TRAJ = 5
    TORQUE_RAMP = 6
    MIRROR = 7
    TUNING = 8


class ProcedureResult(IntEnum):
    """``Procedure_Result`` of the 0.6 heartbeat."""

    SUCCESS = 0
    BUSY = 1
    CANCELLED = 2
    DISARMED = 3
    NO_RESPONSE = 4
    POLE_PAIR_CPR_MISMATCH = 5
    PHASE_RESISTANCE_OUT_OF_RANGE = 6
    PHASE_INDUCTANCE_OUT_OF_RANGE = 7
    UNBALANCED_PHASES = 8
    INVALID_MOTOR_TYPE = 9
    ILLEGAL_HALL_STATE = 10
    TIMEOUT = 11
    HOMING_WITHOUT_ENDSTOP = 12
    INVALID_STATE = 13
    NOT_CALIBRATED = 14
    NOT_CONVERGING = 15


class ODriveError(IntFlag):
    """Firmware 0.6 ``ODrive.Error`` bits.

    Used by the heartbeat's ``Axis_Error``, ``Active_Errors`` and ``Disarm_Reason``; names and
    values from the 0.6.10 DBC value table.
    """

    NONE = 0
    INITIALIZING = 0x1
    SYSTEM_LEVEL = 0x2
    TIMING_ERROR = 0x4
    MISSING_ESTIMATE = 0x8
    BAD_CONFIG = 0x10
    DRV_FAULT = 0x20
    MISSING_INPUT = 0x40
    DC_BUS_OVER_VOLTAGE = 0x100
    DC_BUS_UNDER_VOLTAGE = 0x200
    DC_BUS_OVER_CURRENT = 0x400
    DC_BUS_OVER_REGEN_CURRENT = 0x800
    CURRENT_LIMIT_VIOLATION = 0x1000
    MOTOR_OVER_TEMP = 0x2000
    INVERTER_OVER_TEMP = 0x4000
    VELOCITY_LIMIT_VIOLATION = 0x8000
    POSITION_LIMIT_VIOLATION = 0x10000
    WATCHDOG_TIMER_EXPIRED = 0x1000000
    ESTOP_REQUESTED = 0x2000000
    SPINOUT_DETECTED = 0x4000000
    BRAKE_RESISTOR_DISARMED = 0x8000000
    THERMISTOR_DISCONNECTED = 0x10000000
    CALIBRATION_ERROR = 0x40000000


class AxisError05(IntFlag):
    """Firmware 0.5 ``Axis.Error`` bits (heartbeat ``Axis_Error``), from the 0.5.6 DBC."""

    NONE = 0
    INVALID_STATE = 0x1
    MOTOR_FAILED = 0x40
    SENSORLESS_ESTIMATOR_FAILED = 0x80
    ENCODER_FAILED = 0x100
    CONTROLLER_FAILED = 0x200
    WATCHDOG_TIMER_EXPIRED = 0x800
    MIN_ENDSTOP_PRESSED = 0x1000
    MAX_ENDSTOP_PRESSED = 0x2000
    ESTOP_REQUESTED = 0x4000
    HOMING_WITHOUT_ENDSTOP = 0x20000
    OVER_TEMP = 0x40000
    UNKNOWN_POSITION = 0x80000


class MotorError05(IntFlag):
    """Firmware 0.5 ``Motor.Error`` bits (Get_Motor_Error), from the 0.5.6 DBC."""

    NONE = 0
    PHASE_RESISTANCE_OUT_OF_RANGE = 0x1
    PHASE_INDUCTANCE_OUT_OF_RANGE = 0x2
    DRV_FAULT = 0x8
    CONTROL_DEADLINE_MISSED = 0x10
    MODULATION_MAGNITUDE = 0x80
    CURRENT_SENSE_SATURATION = 0x400
    CURRENT_LIMIT_VIOLATION = 0x1000
    MODULATION_IS_NAN = 0x10000
    MOTOR_THERMISTOR_OVER_TEMP = 0x20000
    FET_THERMISTOR_OVER_TEMP = 0x40000
    TIMER_UPDATE_MISSED = 0x80000
    CURRENT_MEASUREMENT_UNAVAILABLE = 0x100000
    CONTROLLER_FAILED = 0x200000
    I_BUS_OUT_OF_RANGE = 0x400000
    BRAKE_RESISTOR_DISARMED = 0x800000
    SYSTEM_LEVEL = 0x1000000
    BAD_TIMING = 0x2000000
    UNKNOWN_PHASE_ESTIMATE = 0x4000000
    UNKNOWN_PHASE_VEL = 0x8000000
    UNKNOWN_TORQUE = 0x10000000
    UNKNOWN_CURRENT_COMMAND = 0x20000000
    UNKNOWN_CURRENT_MEASUREMENT = 0x40000000
    UNKNOWN_VBUS_VOLTAGE = 0x80000000
    UNKNOWN_VOLTAGE_COMMAND = 0x100000000
    UNKNOWN_GAINS = 0x200000000
    CONTROLLER_INITIALIZING = 0x400000000
    UNBALANCED_PHASES = 0x800000000


class EncoderError05(IntFlag):
    """Firmware 0.5 ``Encoder.Error`` bits (Get_Encoder_Error), from the 0.5.6 DBC."""

    NONE = 0
    UNSTABLE_GAIN = 0x1
    CPR_POLEPAIRS_MISMATCH = 0x2
    NO_RESPONSE = 0x4
    UNSUPPORTED_ENCODER_MODE = 0x8
    ILLEGAL_HALL_STATE = 0x10
    INDEX_NOT_FOUND_YET = 0x20
    ABS_SPI_TIMEOUT = 0x40
    ABS_SPI_COM_FAIL = 0x80
    ABS_SPI_NOT_READY = 0x100
    HALL_NOT_CALIBRATED_YET = 0x200


class ControllerError05(IntFlag):
    """Firmware 0.5 ``Controller.Error`` bits (Get_Controller_Error), from the 0.5.6 DBC."""

    NONE = 0
    OVERSPEED = 0x1
    INVALID_INPUT_MODE = 0x2
    UNSTABLE_GAIN = 0x4
    INVALID_MIRROR_AXIS = 0x8
    INVALID_LOAD_ENCODER = 0x10
    INVALID_ESTIMATE = 0x20
    INVALID_CIRCULAR_RANGE = 0x40
    SPINOUT_DETECTED = 0x80


class SdoOpcode(IntEnum):
    """``Opcode`` of RxSdo (0.6 endpoint access)."""

    READ = 0
    WRITE = 1


def error_names(code: int, flags: type[IntFlag]) -> list[str]:
    """Split an error bit field into the names of its bits.

    Args:
        code: The raw bit field.
        flags: The flag type that names the bits, e.g. :class:`ODriveError`.

    Returns:
        One name per set bit, lowest bit first; undocumented bits as ``"BIT_<n>"``;
        ``["NONE"]`` for 0.
    """
    if code == 0:
        return ["NONE"]
    known = {int(m): str(m.name) for m in flags.__members__.values() if int(m) != 0}
    names = []
    bit = 0
    rest = code
    while rest:
        if rest & 1:
            value = 1 << bit
            names.append(known.get(value, f"BIT_{bit}"))
        rest >>= 1
        bit += 1
    return names


def _enum_name(enum: type[IntEnum], value: int) -> str:
    try:
        return str(enum(value).name)
    except ValueError:
        return f"UNKNOWN_{value}"


# ---------------------------------------------------------------------------------------------
# Records


@dataclass(frozen=True, slots=True)
class RtrRequest:
    """A remote (RTR) frame asking for message ``cmd``."""

    cmd: int


@dataclass(frozen=True, slots=True)
class Version:
    """Get_Version (0x00, 0.6 only): eight unsigned bytes."""

    protocol_version: int
    hw_version_major: int
    hw_version_minor: int
    hw_version_variant: int
    fw_version_major: int
    fw_version_minor: int
    fw_version_revision: int
    fw_version_unreleased: int


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """Heartbeat (0x01), cyclic.

    Attributes:
        axis_error: Error bits (:class:`ODriveError` in 0.6, active errors | disarm reason;
            :class:`AxisError05` in 0.5).
        axis_state: :class:`AxisState` value.
        procedure_result: :class:`ProcedureResult` value (0.6; 0 in 0.5).
        trajectory_done: Trajectory-done flag (0.6 bit 48, 0.5 bit 63).
        motor_error_flag: 0.5 only (bit 40): the motor has an error; read Get_Motor_Error.
        encoder_error_flag: 0.5 only (bit 48).
        controller_error_flag: 0.5 only (bit 56).
    """

    axis_error: int
    axis_state: int
    procedure_result: int = 0
    trajectory_done: bool = False
    motor_error_flag: bool = False
    encoder_error_flag: bool = False
    controller_error_flag: bool = False


@dataclass(frozen=True, slots=True)
class Estop:
    """Estop (0x02): no payload; the axis disarms with ESTOP_REQUESTED."""


@dataclass(frozen=True, slots=True)
class ErrorStatus:
    """Get_Error (0x03, 0.6): :class:`ODriveError` bits."""

    active_errors: int
    disarm_reason: int


@dataclass(frozen=True, slots=True)
class MotorErrorReport:
    """Get_Motor_Error (0x03, 0.5): :class:`MotorError05` bits (u64 on the wire)."""

    motor_error: int


@dataclass(frozen=True, slots=True)
class EncoderErrorReport:
    """Get_Encoder_Error (0x04, 0.5): :class:`EncoderError05` bits."""

    encoder_error: int


@dataclass(frozen=True, slots=True)
class ControllerErrorReport:
    """Get_Controller_Error (0x1D, 0.5): :class:`ControllerError05` bits."""

    controller_error: int


@dataclass(frozen=True, slots=True)
class SdoRequest:
    """RxSdo (0x04, 0.6): read or write an endpoint.

    Attributes:
        opcode: :class:`SdoOpcode` value.
        endpoint_id: Endpoint id from the firmware's ``flat_endpoints.json``.
        value: The four value bytes (little-endian, type depends on the endpoint).
    """

    opcode: int
    endpoint_id: int
    value: bytes


@dataclass(frozen=True, slots=True)
class SdoReply:
    """TxSdo (0x05, 0.6): the ODrive's answer to an RxSdo read."""

    endpoint_id: int
    value: bytes


@dataclass(frozen=True, slots=True)
class AxisStateRequest:
    """Set_Axis_State (0x07): :class:`AxisState` value."""

    requested_state: int


@dataclass(frozen=True, slots=True)
class EncoderEstimates:
    """Get_Encoder_Estimates (0x09), cyclic: position [rev] and velocity [rev/s]."""

    pos_rev: float
    vel_rev_s: float


@dataclass(frozen=True, slots=True)
class ControllerMode:
    """Set_Controller_Mode (0x0B): :class:`ControlMode` and :class:`InputMode` values."""

    control_mode: int
    input_mode: int


@dataclass(frozen=True, slots=True)
class InputVel:
    """Set_Input_Vel (0x0D): velocity setpoint [rev/s] and torque feed-forward [N m]."""

    vel_rev_s: float
    torque_ff_nm: float


@dataclass(frozen=True, slots=True)
class InputTorque:
    """Set_Input_Torque (0x0E): torque setpoint [N m]."""

    torque_nm: float


@dataclass(frozen=True, slots=True)
class Limits:
    """Set_Limits (0x0F): velocity limit [rev/s], current limit [A]."""

    vel_limit_rev_s: float
    current_limit_a: float


@dataclass(frozen=True, slots=True)
class Iq:
    """Get_Iq (0x14): q-axis current setpoint and measurement [A]."""

    iq_setpoint_a: float
    iq_measured_a: float


@dataclass(frozen=True, slots=True)
class Temperature:
    """Get_Temperature (0x15, 0.6): FET and motor temperature [deg C] (NaN if absent)."""

    fet_temperature_c: float
    motor_temperature_c: float


@dataclass(frozen=True, slots=True)
class Reboot:
    """Reboot (0x16).

    ``action`` (0.6): 0 reboot, 1 save_configuration, 2 erase_configuration, 3 enter_dfu_mode;
    0.5 has no payload and always reboots.
    """

    action: int


@dataclass(frozen=True, slots=True)
class BusVoltageCurrent:
    """Get_Bus_Voltage_Current (0x17): DC bus voltage [V] and current [A]."""

    bus_voltage_v: float
    bus_current_a: float


@dataclass(frozen=True, slots=True)
class ClearErrors:
    """Clear_Errors (0x18). ``identify`` (0.6 only) blinks the status LED."""

    identify: bool


@dataclass(frozen=True, slots=True)
class Torques:
    """Get_Torques (0x1C, 0.6): torque target and estimate [N m]."""

    torque_target_nm: float
    torque_estimate_nm: float


@dataclass(frozen=True, slots=True)
class Powers:
    """Get_Powers (0x1D, 0.6): electrical and mechanical power [W]."""

    electrical_power_w: float
    mechanical_power_w: float


Record = (
    RtrRequest
    | Version
    | Heartbeat
    | Estop
    | ErrorStatus
    | MotorErrorReport
    | EncoderErrorReport
    | ControllerErrorReport
    | SdoRequest
    | SdoReply
    | AxisStateRequest
    | EncoderEstimates
    | ControllerMode
    | InputVel
    | InputTorque
    | Limits
    | Iq
    | Temperature
    | Reboot
    | BusVoltageCurrent
    | ClearErrors
    | Torques
    | Powers
)

# ---------------------------------------------------------------------------------------------
# Identifier and field helpers

_F32X2 = struct.Struct("<ff")
_F32 = struct.Struct("<f")
_F32_PAD4 = struct.Struct("<f4x")  # _F32.pack(a) + _ZERO4
_U32X2 = struct.Struct("<II")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_HB06 = struct.Struct("<IBBB")
_HB05 = struct.Struct("<IBBBB")
_SDO = struct.Struct("<BHB4s")
_ZERO4 = bytes(4)
_NOT_CMD_OF_11_BIT = ~0x7FF  # bits that must be clear in an 11-bit identifier


def make_arbitration_id(node_id: int, cmd: int) -> int:
    """Return the 11-bit identifier ``node_id << 5 | cmd``.

    Raises:
        ValueError: ``node_id`` outside 0-63 or ``cmd`` outside 0-31.
    """
    if not 0 <= node_id <= NODE_ID_MAX:
        raise ValueError(f"ODrive node_id must be 0..{NODE_ID_MAX}, got {node_id}")
    if not 0 <= cmd <= CMD_ID_MAX:
        raise ValueError(f"ODrive cmd must be 0..{CMD_ID_MAX}, got {cmd}")
    return (node_id << 5) | cmd


def split_arbitration_id(arbitration_id: int) -> tuple[int, int]:
    """Return ``(node_id, cmd)`` of an 11-bit identifier.

    Raises:
        ProtocolError: The identifier does not fit in 11 bits.
    """
    if not 0 <= arbitration_id <= 0x7FF:
        raise ProtocolError(f"ODrive: identifier 0x{arbitration_id:x} is not an 11-bit id")
    return arbitration_id >> 5, arbitration_id & CMD_ID_MAX


def _check_fw(cmd: int, fw: Firmware) -> None:
    if fw is Firmware.V0_5 and cmd in ONLY_V0_6:
        raise ValueError(f"ODrive: {_cmd_name(cmd, fw)} (0x{cmd:02x}) exists only in firmware 0.6")


def _cmd_name(cmd: int, fw: Firmware) -> str:
    if fw is Firmware.V0_5:
        try:
            return str(Cmd05(cmd).name)
        except ValueError:
            pass
    try:
        return str(Cmd(cmd).name)
    except ValueError:
        return f"CMD_0x{cmd:02x}"


def _msg(node_id: int, cmd: int, data: bytes) -> can.Message:
    # Positional, in the constructor's documented order (timestamp, arbitration_id,
    # is_extended_id, is_remote_frame, is_error_frame, channel, dlc, data): the same message
    # as with keywords, at half the cost (one a tick, at least).
    return can.Message(0.0, make_arbitration_id(node_id, cmd), False, False, False, None,
                       len(data), data)


def _finite(name: str, value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"ODrive: {name} must be finite, got {value!r}")
    return value


def _pack_f32x2(a: float, b: float) -> bytes:
    try:
        return _F32X2.pack(a, b)
    except (OverflowError, struct.error) as err:
        raise ValueError(f"ODrive: ({a!r}, {b!r}) does not fit in float32") from err


def _pack_f32(a: float) -> bytes:
    try:
        return _F32_PAD4.pack(a)  # the float and four zero bytes, in one go
    except (OverflowError, struct.error) as err:
        raise ValueError(f"ODrive: {a!r} does not fit in float32") from err


def _u32(name: str, value: int) -> int:
    if not 0 <= value <= 0xFFFFFFFF:
        raise ValueError(f"ODrive: {name} must fit in u32, got {value}")
    return value


def _u8(name: str, value: int) -> int:
    if not 0 <= value <= 0xFF:
        raise ValueError(f"ODrive: {name} must fit in u8, got {value}")
    return value


def _payload(msg: can.Message, cmd: int, nbytes: int, fw: Firmware, only06: bool = False) -> bytes:
    """Check a received frame against the expected message and return its data bytes.

    ``only06`` marks a message that exists only in 0.6 (the caller knows the meaning of
    ``cmd``; the numbers overlap with different 0.5 messages).
    """
    data = bytes(msg.data)
    if (
        len(data) >= nbytes
        and not msg.is_extended_id
        and not msg.is_remote_frame
        and msg.arbitration_id & _NOT_CMD_OF_11_BIT == 0
        and msg.arbitration_id & CMD_ID_MAX == cmd
        and not (only06 and fw is Firmware.V0_5)
    ):
        return data  # the usual case, checked in one go (these run at the loop rate)
    if only06 and fw is Firmware.V0_5:
        raise ProtocolError(
            f"ODrive: {_cmd_name(cmd, fw)} (0x{cmd:02x}) does not exist in firmware 0.5", data
        )
    if msg.is_extended_id:
        raise ProtocolError(
            f"ODrive: extended identifier 0x{msg.arbitration_id:x} is not CAN Simple", data
        )
    if msg.is_remote_frame:
        raise ProtocolError(
            f"ODrive: identifier 0x{msg.arbitration_id:x} is an RTR request, not a data frame"
        )
    _, got = split_arbitration_id(msg.arbitration_id)
    if got != cmd:
        raise ProtocolError(
            f"ODrive: identifier 0x{msg.arbitration_id:x} carries cmd 0x{got:02x}, "
            f"expected {_cmd_name(cmd, fw)} (0x{cmd:02x})",
            data,
        )
    if len(data) < nbytes:
        raise ProtocolError(
            f"ODrive: {_cmd_name(cmd, fw)} needs {nbytes} data bytes, got {len(data)}", data
        )
    return data


# ---------------------------------------------------------------------------------------------
# RTR requests


def encode_request(node_id: int, cmd: int, *, fw: Firmware = Firmware.V0_6) -> can.Message:
    """Build the RTR frame that asks node ``node_id`` for message ``cmd``.

    The DLC is 8, the length of every reply, as the CAN standard recommends for remote frames.

    Raises:
        ValueError: Bad node/cmd, or a command the firmware line does not define.
    """
    if cmd not in VALID_CMDS[fw]:
        raise ValueError(f"ODrive: cmd 0x{cmd:02x} is not defined in firmware {fw.value}")
    return can.Message(
        arbitration_id=make_arbitration_id(node_id, cmd),
        is_extended_id=False,
        is_remote_frame=True,
        dlc=8,
    )


def decode_request(msg: can.Message) -> RtrRequest:
    """Decode an RTR frame into the message it asks for.

    Raises:
        ProtocolError: Not a standard-id remote frame.
    """
    if not msg.is_remote_frame or msg.is_extended_id:
        raise ProtocolError(
            f"ODrive: identifier 0x{msg.arbitration_id:x} is not a standard RTR request",
            bytes(msg.data),
        )
    return RtrRequest(split_arbitration_id(msg.arbitration_id)[1])


# ---------------------------------------------------------------------------------------------
# Host -> device


def encode_estop(node_id: int, *, fw: Firmware = Firmware.V0_6) -> can.Message:
    """Estop (0x02), no payload."""
    del fw  # same layout in both lines
    return _msg(node_id, Cmd.ESTOP, b"")


def decode_estop(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> Estop:
    """Decode Estop (0x02)."""
    _payload(msg, Cmd.ESTOP, 0, fw)
    return Estop()


def encode_set_axis_state(node_id: int, state: int, *, fw: Firmware = Firmware.V0_6) -> can.Message:
    """Set_Axis_State (0x07): u32 requested state (:class:`AxisState`)."""
    del fw
    return _msg(node_id, Cmd.SET_AXIS_STATE, _U32.pack(_u32("state", int(state))) + _ZERO4)


def decode_set_axis_state(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> AxisStateRequest:
    """Decode Set_Axis_State (0x07)."""
    data = _payload(msg, Cmd.SET_AXIS_STATE, 4, fw)
    return AxisStateRequest(_U32.unpack_from(data)[0])


decode_axis_state_request = decode_set_axis_state


def encode_set_controller_mode(
    node_id: int,
    control_mode: int,
    input_mode: int = InputMode.PASSTHROUGH,
    *,
    fw: Firmware = Firmware.V0_6,
) -> can.Message:
    """Set_Controller_Mode (0x0B): u32 control mode, u32 input mode."""
    del fw
    data = _U32X2.pack(_u32("control_mode", int(control_mode)), _u32("input_mode", int(input_mode)))
    return _msg(node_id, Cmd.SET_CONTROLLER_MODE, data)


def decode_set_controller_mode(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> ControllerMode:
    """Decode Set_Controller_Mode (0x0B)."""
    data = _payload(msg, Cmd.SET_CONTROLLER_MODE, 8, fw)
    control, inp = _U32X2.unpack_from(data)
    return ControllerMode(control, inp)


decode_controller_mode = decode_set_controller_mode


# The set points' ids, looked up once (an enum member's lookup costs about 0.1 µs: one a tick).
_SET_INPUT_VEL, _SET_INPUT_TORQUE = int(Cmd.SET_INPUT_VEL), int(Cmd.SET_INPUT_TORQUE)


def encode_set_input_vel(
    node_id: int, vel_rev_s: float, torque_ff_nm: float = 0.0, *, fw: Firmware = Firmware.V0_6
) -> can.Message:
    """Set_Input_Vel (0x0D): f32 velocity [rev/s], f32 torque feed-forward [N m].

    Raises:
        ValueError: A non-finite or float32-overflowing value.
    """
    del fw
    data = _pack_f32x2(_finite("vel_rev_s", vel_rev_s), _finite("torque_ff_nm", torque_ff_nm))
    return _msg(node_id, _SET_INPUT_VEL, data)


def decode_set_input_vel(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> InputVel:
    """Decode Set_Input_Vel (0x0D)."""
    data = _payload(msg, Cmd.SET_INPUT_VEL, 8, fw)
    vel, ff = _F32X2.unpack_from(data)
    return InputVel(vel, ff)


decode_input_vel = decode_set_input_vel


def encode_set_input_torque(
    node_id: int, torque_nm: float, *, fw: Firmware = Firmware.V0_6
) -> can.Message:
    """Set_Input_Torque (0x0E): f32 torque [N m], padded to DLC 8 like the DBC.

    Raises:
        ValueError: A non-finite or float32-overflowing value.
    """
    del fw
    return _msg(node_id, _SET_INPUT_TORQUE, _pack_f32(_finite("torque_nm", torque_nm)))


def decode_set_input_torque(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> InputTorque:
    """Decode Set_Input_Torque (0x0E)."""
    data = _payload(msg, Cmd.SET_INPUT_TORQUE, 4, fw)
    return InputTorque(_F32.unpack_from(data)[0])


decode_input_torque = decode_set_input_torque


def encode_set_limits(
    node_id: int, vel_limit_rev_s: float, current_limit_a: float, *, fw: Firmware = Firmware.V0_6
) -> can.Message:
    """Set_Limits (0x0F): f32 velocity limit [rev/s], f32 current limit [A].

    Raises:
        ValueError: A non-finite or float32-overflowing value.
    """
    del fw
    data = _pack_f32x2(
        _finite("vel_limit_rev_s", vel_limit_rev_s), _finite("current_limit_a", current_limit_a)
    )
    return _msg(node_id, Cmd.SET_LIMITS, data)


def decode_set_limits(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> Limits:
    """Decode Set_Limits (0x0F)."""
    data = _payload(msg, Cmd.SET_LIMITS, 8, fw)
    vel, cur = _F32X2.unpack_from(data)
    return Limits(vel, cur)


decode_limits = decode_set_limits


def encode_reboot(node_id: int, action: int = 0, *, fw: Firmware = Firmware.V0_6) -> can.Message:
    """Reboot (0x16): 0.6 carries u8 ``action`` (see :class:`Reboot`); 0.5 has no payload.

    Raises:
        ValueError: ``action`` other than 0 with ``fw=V0_5``, or not a u8.
    """
    if fw is Firmware.V0_5:
        if action != 0:
            raise ValueError("ODrive: firmware 0.5 Reboot has no action byte (only reboot)")
        return _msg(node_id, Cmd.REBOOT, b"")
    return _msg(node_id, Cmd.REBOOT, bytes([_u8("action", action)]))


def decode_reboot(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> Reboot:
    """Decode Reboot (0x16)."""
    if fw is Firmware.V0_5:
        _payload(msg, Cmd.REBOOT, 0, fw)
        return Reboot(0)
    data = _payload(msg, Cmd.REBOOT, 1, fw)
    return Reboot(data[0])


def encode_clear_errors(
    node_id: int, identify: bool = False, *, fw: Firmware = Firmware.V0_6
) -> can.Message:
    """Clear_Errors (0x18): 0.6 carries u8 ``Identify`` (DLC 1); 0.5 has no payload.

    Raises:
        ValueError: ``identify=True`` with ``fw=V0_5``.
    """
    if fw is Firmware.V0_5:
        if identify:
            raise ValueError("ODrive: firmware 0.5 Clear_Errors has no Identify byte")
        return _msg(node_id, Cmd.CLEAR_ERRORS, b"")
    return _msg(node_id, Cmd.CLEAR_ERRORS, b"\x01" if identify else b"\x00")


def decode_clear_errors(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> ClearErrors:
    """Decode Clear_Errors (0x18); a 0.6 frame without the Identify byte reads as False."""
    data = _payload(msg, Cmd.CLEAR_ERRORS, 0, fw)
    return ClearErrors(fw is Firmware.V0_6 and len(data) >= 1 and data[0] != 0)


def encode_rxsdo(
    node_id: int,
    opcode: int,
    endpoint_id: int,
    value: bytes = b"",
    *,
    fw: Firmware = Firmware.V0_6,
) -> can.Message:
    """RxSdo (0x04, 0.6): u8 opcode, u16 endpoint id, u8 reserved, 4 value bytes.

    Args:
        node_id: Target node.
        opcode: :class:`SdoOpcode` (0 read, 1 write).
        endpoint_id: From the firmware's ``flat_endpoints.json``.
        value: Up to four little-endian value bytes (zero-padded); see :func:`pack_sdo_value`.
        fw: Must be ``V0_6``.

    Raises:
        ValueError: ``fw=V0_5``, or a field out of range.
    """
    _check_fw(Cmd.RXSDO, fw)
    if len(value) > 4:
        raise ValueError(f"ODrive: SDO value is at most 4 bytes, got {len(value)}")
    if not 0 <= endpoint_id <= 0xFFFF:
        raise ValueError(f"ODrive: endpoint_id must fit in u16, got {endpoint_id}")
    data = _SDO.pack(_u8("opcode", int(opcode)), endpoint_id, 0, bytes(value).ljust(4, b"\0"))
    return _msg(node_id, Cmd.RXSDO, data)


def decode_rxsdo(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> SdoRequest:
    """Decode RxSdo (0x04, 0.6)."""
    data = _payload(msg, Cmd.RXSDO, 8, fw, only06=True)
    opcode, endpoint, _, value = _SDO.unpack_from(data)
    return SdoRequest(opcode, endpoint, value)


# ---------------------------------------------------------------------------------------------
# Device -> host


def encode_version(node_id: int, version: Version, *, fw: Firmware = Firmware.V0_6) -> can.Message:
    """Get_Version reply (0x00, 0.6): eight u8 in the order of :class:`Version`."""
    _check_fw(Cmd.GET_VERSION, fw)
    fields = (
        version.protocol_version,
        version.hw_version_major,
        version.hw_version_minor,
        version.hw_version_variant,
        version.fw_version_major,
        version.fw_version_minor,
        version.fw_version_revision,
        version.fw_version_unreleased,
    )
    return _msg(node_id, Cmd.GET_VERSION, bytes(_u8("version field", f) for f in fields))


def decode_version(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> Version:
    """Decode Get_Version (0x00, 0.6)."""
    d = _payload(msg, Cmd.GET_VERSION, 8, fw, only06=True)
    return Version(d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7])


def encode_heartbeat(
    node_id: int, heartbeat: Heartbeat, *, fw: Firmware = Firmware.V0_6
) -> can.Message:
    """Heartbeat (0x01), device side.

    0.6: u32 Axis_Error, u8 Axis_State, u8 Procedure_Result, bit 48 Trajectory_Done.
    0.5: u32 Axis_Error, u8 Axis_State, bits 40/48/56 motor/encoder/controller error flags,
    bit 63 Trajectory_Done.
    """
    err = _u32("axis_error", heartbeat.axis_error)
    state = _u8("axis_state", int(heartbeat.axis_state))
    if fw is Firmware.V0_5:
        b7 = (0x80 if heartbeat.trajectory_done else 0) | (
            0x01 if heartbeat.controller_error_flag else 0
        )
        data = _HB05.pack(
            err,
            state,
            1 if heartbeat.motor_error_flag else 0,
            1 if heartbeat.encoder_error_flag else 0,
            b7,
        )
    else:
        data = (
            _HB06.pack(
                err,
                state,
                _u8("procedure_result", int(heartbeat.procedure_result)),
                1 if heartbeat.trajectory_done else 0,
            )
            + b"\x00"
        )
    return _msg(node_id, Cmd.HEARTBEAT, data)


def decode_heartbeat(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> Heartbeat:
    """Decode Heartbeat (0x01); see :func:`encode_heartbeat` for the layouts."""
    if fw is Firmware.V0_5:
        data = _payload(msg, Cmd.HEARTBEAT, 8, fw)
        err, state, b5, b6, b7 = _HB05.unpack_from(data)
        return Heartbeat(
            axis_error=err,
            axis_state=state,
            trajectory_done=bool(b7 & 0x80),
            motor_error_flag=bool(b5 & 1),
            encoder_error_flag=bool(b6 & 1),
            controller_error_flag=bool(b7 & 1),
        )
    data = _payload(msg, Cmd.HEARTBEAT, 7, fw)
    err, state, result, b6 = _HB06.unpack_from(data)
    return Heartbeat(err, state, result, bool(b6 & 1))


def encode_error_status(
    node_id: int, status: ErrorStatus, *, fw: Firmware = Firmware.V0_6
) -> can.Message:
    """Get_Error reply (0x03, 0.6): u32 active errors, u32 disarm reason."""
    _check_fw(Cmd.GET_ERROR, fw)
    data = _U32X2.pack(
        _u32("active_errors", status.active_errors), _u32("disarm_reason", status.disarm_reason)
    )
    return _msg(node_id, Cmd.GET_ERROR, data)


def decode_error_status(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> ErrorStatus:
    """Decode Get_Error (0x03, 0.6)."""
    data = _payload(msg, Cmd.GET_ERROR, 8, fw, only06=True)
    active, reason = _U32X2.unpack_from(data)
    return ErrorStatus(active, reason)


def _only_05(cmd: int, fw: Firmware) -> None:
    if fw is not Firmware.V0_5:
        raise ValueError(f"ODrive: {Cmd05(cmd).name} exists only in firmware 0.5")


def encode_motor_error(
    node_id: int, report: MotorErrorReport, *, fw: Firmware = Firmware.V0_5
) -> can.Message:
    """Get_Motor_Error reply (0x03, 0.5): u64 motor error bits."""
    _only_05(Cmd05.GET_MOTOR_ERROR, fw)
    if not 0 <= report.motor_error < 1 << 64:
        raise ValueError(f"ODrive: motor_error must fit in u64, got {report.motor_error}")
    return _msg(node_id, Cmd05.GET_MOTOR_ERROR, _U64.pack(report.motor_error))


def decode_motor_error(msg: can.Message, *, fw: Firmware = Firmware.V0_5) -> MotorErrorReport:
    """Decode Get_Motor_Error (0x03, 0.5); a 4-byte reply is read as u32."""
    if fw is not Firmware.V0_5:
        raise ProtocolError("ODrive: Get_Motor_Error exists only in firmware 0.5")
    data = _payload(msg, Cmd05.GET_MOTOR_ERROR, 4, fw)
    value = _U64.unpack_from(data)[0] if len(data) >= 8 else _U32.unpack_from(data)[0]
    return MotorErrorReport(value)


def encode_encoder_error(
    node_id: int, report: EncoderErrorReport, *, fw: Firmware = Firmware.V0_5
) -> can.Message:
    """Get_Encoder_Error reply (0x04, 0.5): u32 encoder error bits."""
    _only_05(Cmd05.GET_ENCODER_ERROR, fw)
    data = _U32.pack(_u32("encoder_error", report.encoder_error)) + _ZERO4
    return _msg(node_id, Cmd05.GET_ENCODER_ERROR, data)


def decode_encoder_error(msg: can.Message, *, fw: Firmware = Firmware.V0_5) -> EncoderErrorReport:
    """Decode Get_Encoder_Error (0x04, 0.5)."""
    if fw is not Firmware.V0_5:
        raise ProtocolError("ODrive: Get_Encoder_Error exists only in firmware 0.5")
    data = _payload(msg, Cmd05.GET_ENCODER_ERROR, 4, fw)
    return EncoderErrorReport(_U32.unpack_from(data)[0])


def encode_controller_error(
    node_id: int, report: ControllerErrorReport, *, fw: Firmware = Firmware.V0_5
) -> can.Message:
    """Get_Controller_Error reply (0x1D, 0.5): u32 controller error bits."""
    _only_05(Cmd05.GET_CONTROLLER_ERROR, fw)
    data = _U32.pack(_u32("controller_error", report.controller_error)) + _ZERO4
    return _msg(node_id, Cmd05.GET_CONTROLLER_ERROR, data)


def decode_controller_error(
    msg: can.Message, *, fw: Firmware = Firmware.V0_5
) -> ControllerErrorReport:
    """Decode Get_Controller_Error (0x1D, 0.5)."""
    if fw is not Firmware.V0_5:
        raise ProtocolError("ODrive: Get_Controller_Error exists only in firmware 0.5")
    data = _payload(msg, Cmd05.GET_CONTROLLER_ERROR, 4, fw)
    return ControllerErrorReport(_U32.unpack_from(data)[0])


def encode_txsdo(node_id: int, reply: SdoReply, *, fw: Firmware = Firmware.V0_6) -> can.Message:
    """TxSdo (0x05, 0.6): u8 reserved, u16 endpoint id, u8 reserved, 4 value bytes."""
    _check_fw(Cmd.TXSDO, fw)
    if len(reply.value) > 4:
        raise ValueError(f"ODrive: SDO value is at most 4 bytes, got {len(reply.value)}")
    if not 0 <= reply.endpoint_id <= 0xFFFF:
        raise ValueError(f"ODrive: endpoint_id must fit in u16, got {reply.endpoint_id}")
    data = _SDO.pack(0, reply.endpoint_id, 0, bytes(reply.value).ljust(4, b"\0"))
    return _msg(node_id, Cmd.TXSDO, data)


def decode_txsdo(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> SdoReply:
    """Decode TxSdo (0x05, 0.6)."""
    data = _payload(msg, Cmd.TXSDO, 8, fw, only06=True)
    _, endpoint, _, value = _SDO.unpack_from(data)
    return SdoReply(endpoint, value)


def _encode_f32_pair(node_id: int, cmd: int, a: float, b: float, fw: Firmware) -> can.Message:
    _check_fw(cmd, fw)
    return _msg(node_id, cmd, _pack_f32x2(a, b))


def _decode_f32_pair(msg: can.Message, cmd: int, fw: Firmware) -> tuple[float, float]:
    # Callers pass 0.6 meanings (temperature, torques, powers) or ids common to both lines.
    data = _payload(msg, cmd, 8, fw, only06=cmd in ONLY_V0_6)
    a, b = _F32X2.unpack_from(data)
    return a, b


def encode_encoder_estimates(
    node_id: int, estimates: EncoderEstimates, *, fw: Firmware = Firmware.V0_6
) -> can.Message:
    """Get_Encoder_Estimates (0x09): f32 pos [rev], f32 vel [rev/s]."""
    return _encode_f32_pair(
        node_id, Cmd.GET_ENCODER_ESTIMATES, estimates.pos_rev, estimates.vel_rev_s, fw
    )


def decode_encoder_estimates(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> EncoderEstimates:
    """Decode Get_Encoder_Estimates (0x09)."""
    return EncoderEstimates(*_decode_f32_pair(msg, Cmd.GET_ENCODER_ESTIMATES, fw))


def encode_iq(node_id: int, iq: Iq, *, fw: Firmware = Firmware.V0_6) -> can.Message:
    """Get_Iq (0x14): f32 Iq setpoint [A], f32 Iq measured [A]."""
    return _encode_f32_pair(node_id, Cmd.GET_IQ, iq.iq_setpoint_a, iq.iq_measured_a, fw)


def decode_iq(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> Iq:
    """Decode Get_Iq (0x14)."""
    return Iq(*_decode_f32_pair(msg, Cmd.GET_IQ, fw))


def encode_temperature(
    node_id: int, temperature: Temperature, *, fw: Firmware = Firmware.V0_6
) -> can.Message:
    """Get_Temperature (0x15, 0.6): f32 FET [deg C], f32 motor [deg C]."""
    return _encode_f32_pair(
        node_id,
        Cmd.GET_TEMPERATURE,
        temperature.fet_temperature_c,
        temperature.motor_temperature_c,
        fw,
    )


def decode_temperature(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> Temperature:
    """Decode Get_Temperature (0x15, 0.6)."""
    return Temperature(*_decode_f32_pair(msg, Cmd.GET_TEMPERATURE, fw))


def encode_bus_voltage_current(
    node_id: int, bus: BusVoltageCurrent, *, fw: Firmware = Firmware.V0_6
) -> can.Message:
    """Get_Bus_Voltage_Current (0x17): f32 voltage [V], f32 current [A]."""
    return _encode_f32_pair(
        node_id, Cmd.GET_BUS_VOLTAGE_CURRENT, bus.bus_voltage_v, bus.bus_current_a, fw
    )


def decode_bus_voltage_current(
    msg: can.Message, *, fw: Firmware = Firmware.V0_6
) -> BusVoltageCurrent:
    """Decode Get_Bus_Voltage_Current (0x17)."""
    return BusVoltageCurrent(*_decode_f32_pair(msg, Cmd.GET_BUS_VOLTAGE_CURRENT, fw))


def encode_torques(node_id: int, torques: Torques, *, fw: Firmware = Firmware.V0_6) -> can.Message:
    """Get_Torques (0x1C, 0.6): f32 torque target [N m], f32 torque estimate [N m]."""
    return _encode_f32_pair(
        node_id, Cmd.GET_TORQUES, torques.torque_target_nm, torques.torque_estimate_nm, fw
    )


def decode_torques(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> Torques:
    """Decode Get_Torques (0x1C, 0.6)."""
    return Torques(*_decode_f32_pair(msg, Cmd.GET_TORQUES, fw))


def encode_powers(node_id: int, powers: Powers, *, fw: Firmware = Firmware.V0_6) -> can.Message:
    """Get_Powers (0x1D, 0.6): f32 electrical [W], f32 mechanical [W]."""
    return _encode_f32_pair(
        node_id, Cmd.GET_POWERS, powers.electrical_power_w, powers.mechanical_power_w, fw
    )


def decode_powers(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> Powers:
    """Decode Get_Powers (0x1D, 0.6)."""
    return Powers(*_decode_f32_pair(msg, Cmd.GET_POWERS, fw))


# ---------------------------------------------------------------------------------------------
# SDO values


def pack_sdo_value(value: float | int | bool, fmt: str) -> bytes:
    """Pack an endpoint value for RxSdo.

    Args:
        value: The value to write.
        fmt: One :mod:`struct` code for the endpoint's type: ``"f"`` float, ``"I"`` uint32,
            ``"i"`` int32, ``"H"``/``"h"`` (u)int16, ``"B"``/``"b"`` (u)int8, ``"?"`` bool.

    Returns:
        The little-endian bytes (1-4), unpadded.

    Raises:
        ValueError: Unknown ``fmt`` or a value that does not fit.
    """
    if fmt not in _SDO_FORMATS:
        raise ValueError(f"ODrive: SDO format must be one of {sorted(_SDO_FORMATS)}, got {fmt!r}")
    try:
        return struct.pack("<" + fmt, value)
    except (struct.error, OverflowError) as err:
        raise ValueError(f"ODrive: {value!r} does not fit SDO format {fmt!r}") from err


def unpack_sdo_value(raw: bytes, fmt: str) -> float | int | bool:
    """Unpack an endpoint value from TxSdo's four value bytes (see :func:`pack_sdo_value`).

    Raises:
        ValueError: Unknown ``fmt``.
        ProtocolError: Too few bytes.
    """
    if fmt not in _SDO_FORMATS:
        raise ValueError(f"ODrive: SDO format must be one of {sorted(_SDO_FORMATS)}, got {fmt!r}")
    size = struct.calcsize("<" + fmt)
    if len(raw) < size:
        raise ProtocolError(f"ODrive: SDO value needs {size} bytes for {fmt!r}", raw)
    value: float | int | bool = struct.unpack_from("<" + fmt, raw)[0]
    return value


_SDO_FORMATS = frozenset({"f", "I", "i", "H", "h", "B", "b", "?"})

# ---------------------------------------------------------------------------------------------
# Generic decode

_Decoder = Callable[..., Record]

_COMMON_DECODERS: dict[int, _Decoder] = {
    Cmd.HEARTBEAT: decode_heartbeat,
    Cmd.ESTOP: decode_estop,
    Cmd.SET_AXIS_STATE: decode_set_axis_state,
    Cmd.GET_ENCODER_ESTIMATES: decode_encoder_estimates,
    Cmd.SET_CONTROLLER_MODE: decode_set_controller_mode,
    Cmd.SET_INPUT_VEL: decode_set_input_vel,
    Cmd.SET_INPUT_TORQUE: decode_set_input_torque,
    Cmd.SET_LIMITS: decode_set_limits,
    Cmd.GET_IQ: decode_iq,
    Cmd.REBOOT: decode_reboot,
    Cmd.GET_BUS_VOLTAGE_CURRENT: decode_bus_voltage_current,
    Cmd.CLEAR_ERRORS: decode_clear_errors,
}

_DECODERS: dict[Firmware, dict[int, _Decoder]] = {
    Firmware.V0_6: {
        **_COMMON_DECODERS,
        Cmd.GET_VERSION: decode_version,
        Cmd.GET_ERROR: decode_error_status,
        Cmd.RXSDO: decode_rxsdo,
        Cmd.TXSDO: decode_txsdo,
        Cmd.GET_TEMPERATURE: decode_temperature,
        Cmd.GET_TORQUES: decode_torques,
        Cmd.GET_POWERS: decode_powers,
    },
    Firmware.V0_5: {
        **_COMMON_DECODERS,
        Cmd05.GET_MOTOR_ERROR: decode_motor_error,
        Cmd05.GET_ENCODER_ERROR: decode_encoder_error,
        Cmd05.GET_CONTROLLER_ERROR: decode_controller_error,
    },
}

#: Messages the ODrive sends (replies and cyclic messages), per firmware line.
DEVICE_MESSAGES: dict[Firmware, frozenset[int]] = {
    Firmware.V0_6: frozenset(
        {
            Cmd.GET_VERSION,
            Cmd.HEARTBEAT,
            Cmd.GET_ERROR,
            Cmd.TXSDO,
            Cmd.GET_ENCODER_ESTIMATES,
            Cmd.GET_IQ,
            Cmd.GET_TEMPERATURE,
            Cmd.GET_BUS_VOLTAGE_CURRENT,
            Cmd.GET_TORQUES,
            Cmd.GET_POWERS,
        }
    ),
    Firmware.V0_5: frozenset(
        {
            Cmd.HEARTBEAT,
            Cmd05.GET_MOTOR_ERROR,
            Cmd05.GET_ENCODER_ERROR,
            Cmd.GET_ENCODER_ESTIMATES,
            Cmd.GET_IQ,
            Cmd.GET_BUS_VOLTAGE_CURRENT,
            Cmd05.GET_CONTROLLER_ERROR,
        }
    ),
}


def decode_message(msg: can.Message, *, fw: Firmware = Firmware.V0_6) -> tuple[int, Record]:
    """Decode any CAN Simple frame this module knows, in either direction.

    RTR frames decode to :class:`RtrRequest`. Used by the mock ODrive (host frames) and by
    traffic tools; :class:`OdriveCan` uses the device-side subset.

    Returns:
        ``(node_id, record)``.

    Raises:
        ProtocolError: Extended id, unknown or unsupported command, or a malformed payload.
    """
    if msg.is_error_frame:
        raise ProtocolError("ODrive: CAN error frame", bytes(msg.data))
    if msg.is_extended_id:
        raise ProtocolError(
            f"ODrive: extended identifier 0x{msg.arbitration_id:x} is not CAN Simple",
            bytes(msg.data),
        )
    node_id, cmd = split_arbitration_id(msg.arbitration_id)
    if msg.is_remote_frame:
        if cmd not in VALID_CMDS[fw]:
            raise ProtocolError(f"ODrive: RTR for 0x{cmd:02x}, undefined in firmware {fw.value}")
        return node_id, RtrRequest(cmd)
    decoder = _DECODERS[fw].get(cmd)
    if decoder is None:
        raise ProtocolError(
            f"ODrive: no decoder for {_cmd_name(cmd, fw)} (0x{cmd:02x}) in firmware {fw.value}",
            bytes(msg.data),
        )
    return node_id, decoder(msg, fw=fw)


# ---------------------------------------------------------------------------------------------
# Device class

R = TypeVar("R")


def _shutdown_quietly(bus: can.BusABC) -> None:
    try:
        bus.shutdown()
    except can.CanError as err:  # closing must not raise; the bus is gone either way
        _log.debug("bus shutdown failed: %s", err)


_FAST_CMDS = frozenset({Cmd.GET_ENCODER_ESTIMATES, Cmd.GET_TORQUES, Cmd.GET_IQ})

#: The decoders of the device messages of two float32 values, and their records' constructors
#: (:func:`~drivers.base.record_maker`: the same records, cheaper to build).
_F32_PAIR_RECORDS: dict[_Decoder, Callable[[float, float], Record]] = {
    decode_encoder_estimates: record_maker(EncoderEstimates),
    decode_iq: record_maker(Iq),
    decode_bus_voltage_current: record_maker(BusVoltageCurrent),
    decode_torques: record_maker(Torques),
    decode_temperature: record_maker(Temperature),
    decode_powers: record_maker(Powers),
}


class OdriveCan(DeviceBase):
    """One ODrive axis over CAN Simple.

    The loop calls :meth:`poll` once per tick (it drains the bus without blocking and keeps the
    latest value of every message with its receive time), reads ``latest_*()`` samples (each
    with its age and a stale flag), and sends one setpoint per tick with
    :meth:`set_input_torque` or :meth:`set_input_vel`, which also feeds the ODrive watchdog.
    Blocking helpers (:meth:`request`, :meth:`wait_heartbeat`, :meth:`arm`, :meth:`idle`) take
    an explicit timeout and are meant for setup and shutdown, not for the tick.

    Args:
        bus: An open python-can bus; owned from now on (:meth:`close` shuts it down).
        node_id: The axis' ``can.config.node_id`` (0-63).
        firmware: Which CAN Simple layout the ODrive speaks.
        time_fn: Stamps received frames [s].
        tap: Optional traffic tap; gets ``("tx", msg)``/``("rx", msg)`` for every frame sent or
            received on ``bus`` (also frames of other nodes, so the log shows the whole bus).
        stale_after_s: Age above which a fast cyclic sample (encoder estimates, torques, Iq) is
            marked stale [s]; a few cyclic periods.
        slow_stale_after_s: The same for every other message (heartbeat at 100 ms, ...) [s].
        send_timeout_s: Longest time :meth:`bus.send` may block on a full TX queue [s].
        name: Device name for error messages; default ``"odrive node <id>"``.
        frame_timestamps: Stamp a sample with its frame's own ``timestamp`` instead of
            ``time_fn()`` at the poll, so that its age counts from when the frame was on the bus:
            for an interface whose timestamps are on ``time_fn``'s clock (the mock's timed
            links; an adapter's hardware timestamps mapped to the host's clock).

    Raises:
        ValueError: ``node_id`` outside 0-63 (the bus is shut down: ownership starts with the
            call).
    """

    def __init__(
        self,
        bus: can.BusABC,
        node_id: int,
        *,
        firmware: Firmware = Firmware.V0_6,
        time_fn: TimeFn = time.monotonic,
        tap: Tap | None = None,
        stale_after_s: float = 0.01,
        slow_stale_after_s: float = 0.5,
        send_timeout_s: float = 0.001,
        name: str | None = None,
        frame_timestamps: bool = False,
    ) -> None:
        try:
            make_arbitration_id(node_id, 0)  # validates node_id
        except ValueError:
            _shutdown_quietly(bus)  # ownership starts with the call, even when it fails
            raise
        super().__init__(name or f"odrive node {node_id}", time_fn, tap)
        self._bus = bus
        self.node_id = node_id
        self.firmware = firmware
        self.stale_after_s = stale_after_s
        self.slow_stale_after_s = slow_stale_after_s
        self._send_timeout_s = send_timeout_s
        self._frame_timestamps = frame_timestamps
        self._decoders = {
            cmd: dec for cmd, dec in _DECODERS[firmware].items() if cmd in DEVICE_MESSAGES[firmware]
        }
        #: The device messages of two float32 values: decoded in :meth:`_ingest` straight into
        #: their record, the same as their decoder does once ``_ingest`` has checked the frame.
        self._f32_pairs: dict[int, Callable[[float, float], Record]] = {
            cmd: _F32_PAIR_RECORDS[dec] for cmd, dec in self._decoders.items()
            if dec in _F32_PAIR_RECORDS and not (firmware is Firmware.V0_5 and cmd in ONLY_V0_6)
        }
        self._latest: dict[int, Stamped[Record]] = {}
        self._seq: dict[int, int] = {}
        self._control_mode: int = ControlMode.TORQUE_CONTROL
        #: Frames for this node that failed to decode (counted, never raised by :meth:`poll`).
        self.rx_error_count = 0
        #: The most recent decode failure, for diagnostics.
        self.last_rx_error: ProtocolError | None = None

    # -- transport ---------------------------------------------------------------------------

    def _close_transport(self) -> None:
        _shutdown_quietly(self._bus)

    def _translate(self, err: can.CanError, what: str) -> DriverError:
        if isinstance(err, can.CanOperationError) and (
            err.error_code == errno.ENOBUFS or "buffer full" in str(err).lower()
        ):
            return DriverError(
                f"{self.name}: {what} failed, transmit queue full ({err}); "
                "raise txqueuelen (docs/hardware.md)"
            )
        return LinkLostError(f"{self.name}: CAN {what} failed on {self._bus.channel_info}: {err}")

    def send(self, msg: can.Message) -> None:
        """Send one frame (already encoded) on the owned bus.

        Raises:
            LinkLostError: The bus is closed or down.
            DriverError: The transmit queue is full (transient).
        """
        self._check_open()
        try:
            self._bus.send(msg, self._send_timeout_s)  # BusABC.send(msg, timeout)
        except can.CanError as err:
            raise self._translate(err, "send") from err
        if self._tap is not None:
            self._tap("tx", msg)

    def _recv(self, timeout_s: float) -> can.Message | None:
        self._check_open()
        try:
            msg: can.Message | None = self._bus.recv(timeout=timeout_s)
        except can.CanError as err:
            raise self._translate(err, "receive") from err
        if msg is not None and self._tap is not None:
            self._tap("rx", msg)
        return msg

    def _ingest(self, msg: can.Message) -> int | None:
        """Store a received frame if it is a device message of this node; return its cmd."""
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            return None
        aid = msg.arbitration_id
        if aid >> 5 != self.node_id:
            return None
        cmd = aid & CMD_ID_MAX
        pair = self._f32_pairs.get(cmd)
        data = msg.data
        if pair is not None and len(data) >= 8:
            # The cyclic messages (the frame's kind and node are checked above; an 11-bit id).
            record: Record = pair(*_F32X2.unpack_from(data))
        else:
            decoder = self._decoders.get(cmd)
            if decoder is None:
                return None
            try:
                record = decoder(msg, fw=self.firmware)
            except ProtocolError as err:
                self.rx_error_count += 1
                self.last_rx_error = err
                return None
        self._latest[cmd] = Stamped(
            record, msg.timestamp if self._frame_timestamps else self._time_fn())
        self._seq[cmd] = self._seq.get(cmd, 0) + 1
        return cmd

    # -- per tick ----------------------------------------------------------------------------

    def poll(self, max_frames: int = 512) -> int:
        """Drain every frame already received, without blocking.

        Args:
            max_frames: Upper bound per call so that a flooded bus cannot stall the tick.

        Returns:
            How many frames were read (of any node).

        Raises:
            LinkLostError: The bus failed or is closed.
        """
        n = 0
        # _recv(0.0), inline (a call less per frame, every tick).
        self._check_open()
        recv, tap, ingest = self._bus.recv, self._tap, self._ingest
        while n < max_frames:
            try:
                msg: can.Message | None = recv(0.0)
            except can.CanError as err:
                raise self._translate(err, "receive") from err
            if msg is None:
                break
            if tap is not None:
                tap("rx", msg)
            n += 1
            ingest(msg)
        return n

    def set_input_torque(self, torque_nm: float) -> None:
        """Send Set_Input_Torque [N m]; once per tick, which also feeds the watchdog."""
        self.send(encode_set_input_torque(self.node_id, torque_nm, fw=self.firmware))

    def set_input_vel(self, vel_rev_s: float, torque_ff_nm: float = 0.0) -> None:
        """Send Set_Input_Vel [rev/s] with torque feed-forward [N m]."""
        self.send(encode_set_input_vel(self.node_id, vel_rev_s, torque_ff_nm, fw=self.firmware))

    def set_axis_state(self, state: int) -> None:
        """Send Set_Axis_State (:class:`AxisState`); see also :meth:`arm` and :meth:`idle`."""
        self.send(encode_set_axis_state(self.node_id, state, fw=self.firmware))

    def set_controller_mode(
        self, control_mode: int, input_mode: int = InputMode.PASSTHROUGH
    ) -> None:
        """Send Set_Controller_Mode (:class:`ControlMode`, :class:`InputMode`)."""
        self.send(
            encode_set_controller_mode(self.node_id, control_mode, input_mode, fw=self.firmware)
        )
        self._control_mode = int(control_mode)

    def set_limits(self, vel_limit_rev_s: float, current_limit_a: float) -> None:
        """Send Set_Limits: velocity limit [rev/s], current limit [A]."""
        self.send(
            encode_set_limits(self.node_id, vel_limit_rev_s, current_limit_a, fw=self.firmware)
        )

    def clear_errors(self, identify: bool = False) -> None:
        """Send Clear_Errors (``identify`` only in 0.6)."""
        self.send(encode_clear_errors(self.node_id, identify, fw=self.firmware))

    def estop(self) -> None:
        """Send Estop: the axis disarms with ESTOP_REQUESTED and must be cleared to re-arm."""
        self.send(encode_estop(self.node_id, fw=self.firmware))

    # -- samples -----------------------------------------------------------------------------

    def _sample(self, cmd: int, cls: type[R]) -> Sample[R] | None:
        stamped = self._latest.get(cmd)
        if stamped is None:
            return None
        value = stamped.value
        if not isinstance(value, cls):
            return None
        limit = self.stale_after_s if cmd in _FAST_CMDS else self.slow_stale_after_s
        age = self._time_fn() - stamped.t_rx_s
        return Sample(value, stamped.t_rx_s, age, age > limit)

    def latest_stamped(self, cmd: int) -> Stamped[Record] | None:
        """The latest value of device message ``cmd`` and when it arrived, or None.

        The driver's own entry (replaced, never changed, when a frame arrives; do not modify
        it): no :class:`~drivers.base.Sample` is built and no age worked out, for a caller that
        reads every message each tick and works out the ages itself.
        """
        return self._latest.get(cmd)

    def latest(self, cmd: int) -> Sample[Record] | None:
        """Return the latest sample of device message ``cmd`` (any type), or None."""
        return self._sample(cmd, object)  # type: ignore[arg-type]

    def latest_heartbeat(self) -> Sample[Heartbeat] | None:
        """Latest Heartbeat, or None if none was received yet."""
        return self._sample(Cmd.HEARTBEAT, Heartbeat)

    def latest_encoder(self) -> Sample[EncoderEstimates] | None:
        """Latest Get_Encoder_Estimates (position [rev], velocity [rev/s]) with its age."""
        return self._sample(Cmd.GET_ENCODER_ESTIMATES, EncoderEstimates)

    def latest_torques(self) -> Sample[Torques] | None:
        """Latest Get_Torques (0.6)."""
        return self._sample(Cmd.GET_TORQUES, Torques)

    def latest_iq(self) -> Sample[Iq] | None:
        """Latest Get_Iq."""
        return self._sample(Cmd.GET_IQ, Iq)

    def latest_bus(self) -> Sample[BusVoltageCurrent] | None:
        """Latest Get_Bus_Voltage_Current."""
        return self._sample(Cmd.GET_BUS_VOLTAGE_CURRENT, BusVoltageCurrent)

    def latest_temperature(self) -> Sample[Temperature] | None:
        """Latest Get_Temperature (0.6)."""
        return self._sample(Cmd.GET_TEMPERATURE, Temperature)

    def latest_powers(self) -> Sample[Powers] | None:
        """Latest Get_Powers (0.6)."""
        return self._sample(Cmd.GET_POWERS, Powers)

    def latest_error(self) -> Sample[ErrorStatus] | None:
        """Latest Get_Error (0.6): active errors and disarm reason."""
        return self._sample(Cmd.GET_ERROR, ErrorStatus)

    # -- faults ------------------------------------------------------------------------------

    def check_faults(self) -> None:
        """Raise if the latest heartbeat (or 0.5 error report) shows an error.

        Raises:
            DeviceFaultError: With the decoded error names; the detail gives the axis state and
                (0.6) the disarm reason from the latest Get_Error, or (0.5) which subsystem
                flags are set and their decoded errors.
        """
        hb = self._sample(Cmd.HEARTBEAT, Heartbeat)
        if hb is None:
            return
        beat = hb.value
        flags05 = beat.motor_error_flag or beat.encoder_error_flag or beat.controller_error_flag
        if beat.axis_error == 0 and not flags05:
            return
        detail = [f"axis state {_enum_name(AxisState, beat.axis_state)}"]
        if self.firmware is Firmware.V0_6:
            names = error_names(beat.axis_error, ODriveError)
            err = self._sample(Cmd.GET_ERROR, ErrorStatus)
            if err is not None:
                reason = "|".join(error_names(err.value.disarm_reason, ODriveError))
                detail.append(f"disarm reason {reason}")
        else:
            names = error_names(beat.axis_error, AxisError05) if beat.axis_error else []
            for flag, cmd, cls, flag_type, label in (
                (
                    beat.motor_error_flag,
                    Cmd05.GET_MOTOR_ERROR,
                    MotorErrorReport,
                    MotorError05,
                    "motor",
                ),
                (
                    beat.encoder_error_flag,
                    Cmd05.GET_ENCODER_ERROR,
                    EncoderErrorReport,
                    EncoderError05,
                    "encoder",
                ),
                (
                    beat.controller_error_flag,
                    Cmd05.GET_CONTROLLER_ERROR,
                    ControllerErrorReport,
                    ControllerError05,
                    "controller",
                ),
            ):
                if not flag:
                    continue
                names.append(f"{label.upper()}_ERROR_FLAG")
                rep = self._latest.get(cmd)
                if rep is not None and isinstance(rep.value, cls):
                    code = int(getattr(rep.value, f"{label}_error"))
                    detail.append(f"{label} error {'|'.join(error_names(code, flag_type))}")
        raise DeviceFaultError(self.name, beat.axis_error, "|".join(names), "; ".join(detail))

    # -- blocking helpers --------------------------------------------------------------------

    def _wait_for(self, cmd: int, dl: float) -> bool:
        """Receive until a new ``cmd`` frame arrives (True) or the deadline passes (False)."""
        start = self._seq.get(cmd, 0)
        while True:
            msg = self._recv(remaining(dl))
            if msg is None:
                return self._seq.get(cmd, 0) != start
            if self._ingest(msg) == cmd:
                return True

    def request(self, cmd: int, timeout_s: float) -> Record:
        """Ask for one message with an RTR frame and wait for it.

        A frame of that message already queued but not yet polled also satisfies the request.

        Args:
            cmd: A device message (:class:`Cmd` / :class:`Cmd05`), e.g. ``Cmd.GET_IQ``.
            timeout_s: Longest wait (wall clock) [s].

        Returns:
            The decoded record.

        Raises:
            ValueError: ``cmd`` is not a message the ODrive sends in this firmware.
            DeviceTimeoutError: No reply within ``timeout_s``.
            LinkLostError: The bus failed.
        """
        if cmd not in self._decoders:
            raise ValueError(
                f"{self.name}: {_cmd_name(cmd, self.firmware)} (0x{cmd:02x}) is not a message "
                f"the ODrive sends in firmware {self.firmware.value}"
            )
        dl = deadline(timeout_s)
        start = self._seq.get(cmd, 0)
        self.send(encode_request(self.node_id, cmd, fw=self.firmware))
        if self._seq.get(cmd, 0) == start and not self._wait_for(cmd, dl):
            raise DeviceTimeoutError(
                f"{self.name}: no reply to {_cmd_name(cmd, self.firmware)} request within "
                f"{timeout_s} s"
            )
        return self._latest[cmd].value

    def get_version(self, timeout_s: float = 0.1) -> Version:
        """Request Get_Version (0.6).

        Raises:
            ValueError: Firmware 0.5.
            DeviceTimeoutError: No reply.
        """
        _check_fw(Cmd.GET_VERSION, self.firmware)
        record = self.request(Cmd.GET_VERSION, timeout_s)
        if not isinstance(record, Version):  # pragma: no cover - the decoder table guarantees it
            raise ProtocolError(f"{self.name}: unexpected Get_Version record {record!r}")
        return record

    def wait_heartbeat(self, timeout_s: float) -> Heartbeat:
        """Wait for the next heartbeat not yet seen by this driver.

        Raises:
            DeviceTimeoutError: None within ``timeout_s`` (the ODrive is off, on another node id
                or bit rate, or its heartbeat rate is 0).
        """
        if not self._wait_for(Cmd.HEARTBEAT, deadline(timeout_s)):
            raise DeviceTimeoutError(f"{self.name}: no heartbeat within {timeout_s} s")
        return self._heartbeat()

    def _heartbeat(self) -> Heartbeat:
        value = self._latest[Cmd.HEARTBEAT].value
        if not isinstance(value, Heartbeat):  # pragma: no cover - guaranteed by the decoders
            raise ProtocolError(f"{self.name}: unexpected heartbeat record {value!r}")
        return value

    def _feed_zero(self) -> None:
        if self._control_mode == ControlMode.VELOCITY_CONTROL:
            self.set_input_vel(0.0, 0.0)
        else:
            self.set_input_torque(0.0)

    def _wait_state(
        self, state: AxisState, timeout_s: float, feed_period_s: float | None, raise_on_error: bool
    ) -> Heartbeat:
        dl = deadline(timeout_s)
        next_feed = time.monotonic()
        last: Heartbeat | None = None
        while True:
            if feed_period_s is not None and time.monotonic() >= next_feed:
                self._feed_zero()
                next_feed = time.monotonic() + feed_period_s
            until = dl if feed_period_s is None else min(dl, next_feed)
            got = self._wait_for(Cmd.HEARTBEAT, until)
            if got:
                last = self._heartbeat()
                if last.axis_state == state:
                    return last
                if raise_on_error and last.axis_error:
                    self.check_faults()
            if time.monotonic() >= dl:
                seen = (
                    "no heartbeat"
                    if last is None
                    else f"last state {_enum_name(AxisState, last.axis_state)}, procedure result "
                    f"{_enum_name(ProcedureResult, last.procedure_result)}"
                )
                raise DeviceTimeoutError(
                    f"{self.name}: axis did not reach {state.name} within {timeout_s} s ({seen})"
                )

    def arm(self, timeout_s: float = 1.0, *, feed_period_s: float = 0.01) -> Heartbeat:
        """Enter CLOSED_LOOP_CONTROL and wait until the heartbeat confirms it.

        A zero setpoint (torque, or velocity in velocity control) is sent first and then every
        ``feed_period_s`` while waiting, so the axis starts from rest and the watchdog is fed.

        Raises:
            DeviceFaultError: The heartbeat reports an axis error (e.g. a failed arm).
            DeviceTimeoutError: CLOSED_LOOP_CONTROL not confirmed within ``timeout_s``.
        """
        self.poll()
        self._feed_zero()
        self.set_axis_state(AxisState.CLOSED_LOOP_CONTROL)
        return self._wait_state(AxisState.CLOSED_LOOP_CONTROL, timeout_s, feed_period_s, True)

    def idle(self, timeout_s: float = 1.0) -> Heartbeat:
        """Request IDLE and wait until the heartbeat confirms it (errors do not raise here).

        Raises:
            DeviceTimeoutError: IDLE not confirmed within ``timeout_s``.
        """
        self.set_axis_state(AxisState.IDLE)
        return self._wait_state(AxisState.IDLE, timeout_s, None, False)

    # -- endpoint access (0.6) ---------------------------------------------------------------

    def sdo_write(self, endpoint_id: int, value: float | int | bool, fmt: str) -> None:
        """Write an endpoint (0.6 RxSdo, opcode WRITE); the ODrive sends no reply.

        Args:
            endpoint_id: From ``flat_endpoints.json`` of the ODrive's exact firmware version.
            value: The value.
            fmt: Its type, see :func:`pack_sdo_value`.
        """
        self.send(
            encode_rxsdo(
                self.node_id,
                SdoOpcode.WRITE,
                endpoint_id,
                pack_sdo_value(value, fmt),
                fw=self.firmware,
            )
        )

    def sdo_read(self, endpoint_id: int, fmt: str, timeout_s: float = 0.1) -> float | int | bool:
        """Read an endpoint (0.6 RxSdo READ, answered by TxSdo).

        Raises:
            DeviceTimeoutError: No TxSdo for ``endpoint_id`` within ``timeout_s``.
        """
        dl = deadline(timeout_s)
        self.send(encode_rxsdo(self.node_id, SdoOpcode.READ, endpoint_id, fw=self.firmware))
        while True:
            if not self._wait_for(Cmd.TXSDO, dl):
                raise DeviceTimeoutError(
                    f"{self.name}: no TxSdo for endpoint {endpoint_id} within {timeout_s} s"
                )
            reply = self._latest[Cmd.TXSDO].value
            if isinstance(reply, SdoReply) and reply.endpoint_id == endpoint_id:
                return unpack_sdo_value(reply.value, fmt)

    def set_cyclic_rate_ms(self, endpoint_id: int, rate_ms: int) -> None:
        """Set one cyclic message rate (0.6) through endpoint access; 0 turns it off.

        Args:
            endpoint_id: The endpoint id of ``axis0.config.can.<msg>_msg_rate_ms`` in the
                ``flat_endpoints.json`` of the ODrive's firmware version (it is a uint32).
            rate_ms: Period in whole ms.

        Raises:
            ValueError: Firmware 0.5 (no endpoint access over CAN; use odrivetool).
        """
        _check_fw(Cmd.RXSDO, self.firmware)
        self.sdo_write(endpoint_id, int(rate_ms), "I")
