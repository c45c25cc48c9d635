"""VESC over UART: framing, CRC, a streaming decoder, command/reply codecs, and :class:`VescUart`.

Protocol (vedderb/bldc ``comm/packet.c``, ``comm/commands.c``, ``datatypes.h``, ``util/crc.c``):

* Frame: ``0x02 len payload crc_hi crc_lo 0x03`` for payloads of 1-255 bytes; ``0x03 len_hi len_lo
  ...`` for 255-65535 bytes (the VESC decoder rejects this form for len < 255) and ``0x04`` with a
  24-bit length above that. :func:`encode_frame` uses the shortest form, as ``packet.c`` does.
* CRC-16/XMODEM (poly 0x1021, init 0, no reflection, no xorout) over the payload only, sent
  big-endian: :func:`crc16` is ``binascii.crc_hqx(payload, 0)``.
* The payload's first byte is the packet id (:class:`PacketId`); fields are big-endian; a "scaled
  float" is an int16/int32 carrying ``round(value * scale)``. The firmware truncates towards zero
  when it scales; this codec rounds to nearest, which differs by at most one count.

Every message has a pure function for each direction. Host side (used by :class:`VescUart`):
``encode_set_rpm`` ... -> frame bytes, ``decode_reply(payload)`` -> :class:`Values`. Device side
(used by the mock VESC): ``decode_command(payload)`` -> a command record,
``encode_get_values_reply`` / ``encode_get_values_selective_reply`` -> frame bytes. Decoders take
*payloads*, as produced by :class:`FrameDecoder` or :func:`decode_frame`.

GET_VALUES layout (firmware 5.x/6.x; the full payload is 74 bytes, the frame 79): see
:data:`VALUES_LAYOUT`. GET_VALUES_SELECTIVE takes a u32 mask whose bit ``i`` selects *group*
``i`` of that table, in order; group 18 carries the three MOSFET temperatures together, as in
``commands.c``. The reply echoes the mask, then carries only the selected groups.
"""

from __future__ import annotations

import binascii
import logging
import math
import struct
import time
from collections.abc import Iterable
from dataclasses import dataclass, fields, replace
from enum import IntEnum, IntFlag
from typing import Literal

import serial

from drivers.base import (
    SERIAL_ERRORS,
    DeviceBase,
    Sample,
    Stamped,
    Tap,
    TimeFn,
    close_port_quietly,
    io_failed,
    never_wait_in_write,
    try_low_latency,
    write_all,
)
from drivers.errors import LinkLostError, ProtocolError

__all__ = [
    "Alive",
    "FaultCode",
    "FrameDecoder",
    "FwVersion",
    "GetValues",
    "GetValuesSelective",
    "PacketId",
    "Reboot",
    "SetCurrent",
    "SetCurrentBrake",
    "SetDuty",
    "SetRpm",
    "VALUES_LAYOUT",
    "Values",
    "ValuesField",
    "VescCommand",
    "VescUart",
    "crc16",
    "decode_command",
    "decode_frame",
    "decode_fw_version_reply",
    "decode_get_values_reply",
    "decode_get_values_selective_reply",
    "decode_reply",
    "encode_alive",
    "encode_command",
    "encode_frame",
    "encode_get_fw_version",
    "encode_get_values",
    "encode_get_values_reply",
    "encode_get_values_selective",
    "encode_get_values_selective_reply",
    "encode_reboot",
    "encode_set_current",
    "encode_set_current_brake",
    "encode_set_duty",
    "encode_set_rpm",
    "erpm_from_rad_s",
    "fault_name",
    "rad_s_from_erpm",
]

_log = logging.getLogger(__name__)

START_SHORT = 0x02
START_LONG = 0x03
START_XLONG = 0x04
STOP = 0x03


class PacketId(IntEnum):
    """``COMM_PACKET_ID`` values used here (``datatypes.h``)."""

    FW_VERSION = 0
    GET_VALUES = 4
    SET_DUTY = 5
    SET_CURRENT = 6
    SET_CURRENT_BRAKE = 7
    SET_RPM = 8
    REBOOT = 29
    ALIVE = 30
    FORWARD_CAN = 34
    GET_VALUES_SELECTIVE = 50
    MOTOR_ESTOP = 159


class FaultCode(IntEnum):
    """``mc_fault_code`` (``datatypes.h``), as reported in GET_VALUES' ``fault`` byte."""

    NONE = 0
    OVER_VOLTAGE = 1
    UNDER_VOLTAGE = 2
    DRV = 3
    ABS_OVER_CURRENT = 4
    OVER_TEMP_FET = 5
    OVER_TEMP_MOTOR = 6
    GATE_DRIVER_OVER_VOLTAGE = 7
    GATE_DRIVER_UNDER_VOLTAGE = 8
    MCU_UNDER_VOLTAGE = 9
    BOOTING_FROM_WATCHDOG_RESET = 10
    ENCODER_SPI = 11
    ENCODER_SINCOS_BELOW_MIN_AMPLITUDE = 12
    ENCODER_SINCOS_ABOVE_MAX_AMPLITUDE = 13
    FLASH_CORRUPTION = 14
    HIGH_OFFSET_CURRENT_SENSOR_1 = 15
    HIGH_OFFSET_CURRENT_SENSOR_2 = 16
    HIGH_OFFSET_CURRENT_SENSOR_3 = 17
    UNBALANCED_CURRENTS = 18
    BRK = 19
    RESOLVER_LOT = 20
    RESOLVER_DOS = 21
    RESOLVER_LOS = 22
    FLASH_CORRUPTION_APP_CFG = 23
    FLASH_CORRUPTION_MC_CFG = 24
    ENCODER_NO_MAGNET = 25
    ENCODER_MAGNET_TOO_STRONG = 26
    PHASE_FILTER = 27
    ENCODER_FAULT = 28
    LV_OUTPUT_FAULT = 29


def fault_name(code: int) -> str:
    """Return the :class:`FaultCode` name of ``code`` (``"UNKNOWN_<n>"`` if not listed)."""
    try:
        return str(FaultCode(code).name)
    except ValueError:
        return f"UNKNOWN_{code}"


class ValuesField(IntFlag):
    """Mask bits of GET_VALUES_SELECTIVE: bit ``i`` selects group ``i`` of :data:`VALUES_LAYOUT`."""

    TEMP_FET = 1 << 0
    TEMP_MOTOR = 1 << 1
    CURRENT_MOTOR = 1 << 2
    CURRENT_IN = 1 << 3
    ID = 1 << 4
    IQ = 1 << 5
    DUTY = 1 << 6
    RPM = 1 << 7
    V_IN = 1 << 8
    AMP_HOURS = 1 << 9
    AMP_HOURS_CHARGED = 1 << 10
    WATT_HOURS = 1 << 11
    WATT_HOURS_CHARGED = 1 << 12
    TACHOMETER = 1 << 13
    TACHOMETER_ABS = 1 << 14
    FAULT = 1 << 15
    PID_POS = 1 << 16
    CONTROLLER_ID = 1 << 17
    TEMP_MOS = 1 << 18
    VD = 1 << 19
    VQ = 1 << 20
    STATUS = 1 << 21


#: Every group this codec knows (the mask GET_VALUES uses implicitly).
ALL_FIELDS = (1 << 22) - 1

#: GET_VALUES groups in wire order: (mask bit, ((attribute, struct code, scale), ...)).
#: Scale 0 means an integer field that is not scaled.
VALUES_LAYOUT: tuple[tuple[int, tuple[tuple[str, str, float], ...]], ...] = (
    (0, (("temp_fet_c", "h", 10.0),)),
    (1, (("temp_motor_c", "h", 10.0),)),
    (2, (("current_motor_a", "i", 100.0),)),
    (3, (("current_in_a", "i", 100.0),)),
    (4, (("id_a", "i", 100.0),)),
    (5, (("iq_a", "i", 100.0),)),
    (6, (("duty", "h", 1000.0),)),
    (7, (("erpm", "i", 0.0),)),
    (8, (("v_in_v", "h", 10.0),)),
    (9, (("amp_hours", "i", 1e4),)),
    (10, (("amp_hours_charged", "i", 1e4),)),
    (11, (("watt_hours", "i", 1e4),)),
    (12, (("watt_hours_charged", "i", 1e4),)),
    (13, (("tachometer", "i", 0.0),)),
    (14, (("tachometer_abs", "i", 0.0),)),
    (15, (("fault", "B", 0.0),)),
    (16, (("pid_pos_deg", "i", 1e6),)),
    (17, (("controller_id", "B", 0.0),)),
    (18, (("temp_mos1_c", "h", 10.0), ("temp_mos2_c", "h", 10.0), ("temp_mos3_c", "h", 10.0))),
    (19, (("vd_v", "i", 1000.0),)),
    (20, (("vq_v", "i", 1000.0),)),
    (21, (("status", "B", 0.0),)),
)

#: Payload length of a full GET_VALUES reply (packet id included).
GET_VALUES_REPLY_LEN = 74


def crc16(payload: bytes) -> int:
    """CRC-16/XMODEM of ``payload`` (check value for ``b"123456789"``: 0x31C3)."""
    return binascii.crc_hqx(payload, 0)


def encode_frame(payload: bytes) -> bytes:
    """Wrap ``payload`` in a VESC frame (shortest form).

    Raises:
        ValueError: Empty payload, or longer than 2**24 - 1 bytes.
    """
    n = len(payload)
    crc = crc16(payload)
    if n == 0:
        raise ValueError("VESC: a frame needs a payload of at least one byte")
    if n <= 0xFF:
        head = bytes((START_SHORT, n))
    elif n <= 0xFFFF:
        head = bytes((START_LONG, n >> 8, n & 0xFF))
    elif n <= 0xFFFFFF:
        head = bytes((START_XLONG, n >> 16, (n >> 8) & 0xFF, n & 0xFF))
    else:
        raise ValueError(f"VESC: payload of {n} bytes is too long for a frame")
    return head + bytes(payload) + bytes((crc >> 8, crc & 0xFF, STOP))


_OK, _NEED, _BAD_FRAMING, _BAD_CRC = 0, 1, 2, 3
_STARTS = frozenset((START_SHORT, START_LONG, START_XLONG))  # what _next_start looks for


def _try_frame(buf: bytes | bytearray, i: int, max_len: int) -> tuple[int, int, int]:
    """Try to parse a frame at ``buf[i]``: return (status, payload start, frame length)."""
    avail = len(buf) - i
    start = buf[i]
    if start == START_SHORT:
        hdr = 2
        if avail < hdr:
            return _NEED, 0, 0
        n = buf[i + 1]
        if n == 0:
            return _BAD_FRAMING, 0, 0
    elif start == START_LONG:
        hdr = 3
        if avail < hdr:
            return _NEED, 0, 0
        n = (buf[i + 1] << 8) | buf[i + 2]
        if n < 0xFF:
            return _BAD_FRAMING, 0, 0
    elif start == START_XLONG:
        hdr = 4
        if avail < hdr:
            return _NEED, 0, 0
        n = (buf[i + 1] << 16) | (buf[i + 2] << 8) | buf[i + 3]
        if n < 0xFFFF:
            return _BAD_FRAMING, 0, 0
    else:
        return _BAD_FRAMING, 0, 0
    if n > max_len:
        return _BAD_FRAMING, 0, 0
    total = hdr + n + 3
    if avail < total:
        return _NEED, 0, 0
    end = i + total
    if buf[end - 1] != STOP:
        return _BAD_FRAMING, 0, 0
    p0 = i + hdr
    if binascii.crc_hqx(buf[p0 : p0 + n], 0) != (buf[end - 3] << 8) | buf[end - 2]:
        return _BAD_CRC, 0, 0
    return _OK, p0, total


def decode_frame(frame: bytes, *, max_payload_len: int = 0xFFFFFF) -> bytes:
    """Decode exactly one complete frame and return its payload.

    Raises:
        ProtocolError: Not exactly one valid frame (bad start, length, stop byte or CRC).
    """
    if not frame:
        raise ProtocolError("VESC: empty frame")
    status, p0, total = _try_frame(frame, 0, max_payload_len)
    if status == _OK and total == len(frame):
        return bytes(frame[p0 : total - 3])
    reason = {
        _NEED: "truncated frame",
        _BAD_FRAMING: "bad start byte, length or stop byte",
        _BAD_CRC: "CRC mismatch",
        _OK: "trailing bytes after the frame",
    }[status]
    raise ProtocolError(f"VESC: {reason}", frame)


class FrameDecoder:
    """Streaming frame decoder: feed it bytes as they arrive, get complete payloads back.

    It survives garbage, partial frames and corrupted frames. On a bad frame (bad length, stop
    byte or CRC) it skips one byte and rescans, so a valid frame that starts inside the bad one is
    still found. While a frame is incomplete it also looks ahead: if a complete valid frame
    follows, the incomplete start was garbage (e.g. a corrupted length byte) and is dropped, so
    one bad byte cannot stall reception until ``max_payload_len`` bytes have arrived.

    Args:
        max_payload_len: Longest payload accepted; a longer declared length is garbage. 512 is
            ``PACKET_MAX_PL_LEN`` of the bldc firmware; raise it for configuration transfers.

    Attributes:
        frames: Valid frames decoded so far.
        crc_errors: Candidate frames with a CRC mismatch.
        framing_errors: Candidates with a bad length or stop byte, and incomplete starts
            superseded by a later valid frame.
        discarded_bytes: Bytes dropped because they belonged to no valid frame.
    """

    def __init__(self, max_payload_len: int = 512) -> None:
        if max_payload_len < 1:
            raise ValueError(f"max_payload_len must be >= 1, got {max_payload_len}")
        self.max_payload_len = max_payload_len
        self._buf = bytearray()
        self.frames = 0
        self.crc_errors = 0
        self.framing_errors = 0
        self.discarded_bytes = 0

    @property
    def errors(self) -> int:
        """``crc_errors + framing_errors``."""
        return self.crc_errors + self.framing_errors

    @property
    def pending(self) -> int:
        """Bytes buffered that do not form a complete frame yet."""
        return len(self._buf)

    def reset(self) -> None:
        """Drop buffered bytes (counters are kept)."""
        self.discarded_bytes += len(self._buf)
        self._buf.clear()

    def _next_start(self, buf: bytearray, i: int) -> int:
        if i >= len(buf):
            return -1
        if buf[i] in _STARTS:  # a frame starts right here (the usual case): no search
            return i
        best = -1
        for b in (b"\x02", b"\x03", b"\x04"):
            j = buf.find(b, i)
            if j >= 0 and (best < 0 or j < best):
                best = j
        return best

    def _count(self, status: int) -> None:
        if status == _BAD_CRC:
            self.crc_errors += 1
        else:
            self.framing_errors += 1

    def feed(self, data: bytes | bytearray) -> list[bytes]:
        """Add received bytes; return the payloads of every frame completed by them, in order."""
        buf = self._buf
        buf += data
        out: list[bytes] = []
        i = 0
        max_len = self.max_payload_len
        while True:
            j = self._next_start(buf, i)
            if j < 0:
                self.discarded_bytes += len(buf) - i
                i = len(buf)
                break
            self.discarded_bytes += j - i
            i = j
            status, p0, total = _try_frame(buf, i, max_len)
            if status == _OK:
                out.append(bytes(buf[p0 : i + total - 3]))
                self.frames += 1
                i += total
            elif status == _NEED:
                k = self._look_ahead(buf, i + 1)
                if k < 0:
                    break
                self.framing_errors += 1
                self.discarded_bytes += k - i
                i = k
            else:
                self._count(status)
                self.discarded_bytes += 1
                i += 1
        del buf[:i]
        return out

    def _look_ahead(self, buf: bytearray, k: int) -> int:
        """Return the start of the first complete valid frame at or after ``k``, or -1."""
        while True:
            k = self._next_start(buf, k)
            if k < 0:
                return -1
            if _try_frame(buf, k, self.max_payload_len)[0] == _OK:
                return k
            k += 1


# ---------------------------------------------------------------------------------------------
# Commands (host -> ESC)

_I32 = struct.Struct(">i")
_U32 = struct.Struct(">I")
_I32_MIN, _I32_MAX = -(2**31), 2**31 - 1


@dataclass(frozen=True, slots=True)
class SetRpm:
    """COMM_SET_RPM: electrical RPM (mechanical RPM x pole pairs), i32."""

    erpm: int


@dataclass(frozen=True, slots=True)
class SetCurrent:
    """COMM_SET_CURRENT: motor current [A], i32 in mA on the wire."""

    current_a: float


@dataclass(frozen=True, slots=True)
class SetCurrentBrake:
    """COMM_SET_CURRENT_BRAKE: brake current [A], i32 in mA on the wire."""

    current_a: float


@dataclass(frozen=True, slots=True)
class SetDuty:
    """COMM_SET_DUTY: duty cycle (-1..1), i32 x 100000 on the wire."""

    duty: float


@dataclass(frozen=True, slots=True)
class Alive:
    """COMM_ALIVE: no payload; resets the ESC's command timeout."""


@dataclass(frozen=True, slots=True)
class GetValues:
    """COMM_GET_VALUES request (does *not* reset the ESC's timeout)."""


@dataclass(frozen=True, slots=True)
class GetValuesSelective:
    """COMM_GET_VALUES_SELECTIVE request with its u32 mask (:class:`ValuesField`)."""

    mask: int


@dataclass(frozen=True, slots=True)
class Reboot:
    """COMM_REBOOT."""


VescCommand = (
    SetRpm
    | SetCurrent
    | SetCurrentBrake
    | SetDuty
    | Alive
    | GetValues
    | GetValuesSelective
    | Reboot
)


def _scaled_i32(name: str, value: float, scale: float) -> int:
    if not math.isfinite(value):
        raise ValueError(f"VESC: {name} must be finite, got {value!r}")
    raw = round(value * scale)
    if not _I32_MIN <= raw <= _I32_MAX:
        raise ValueError(f"VESC: {name}={value!r} does not fit an i32 at scale {scale:g}")
    return raw


def _cmd_frame(packet_id: int, body: bytes = b"") -> bytes:
    return encode_frame(bytes((packet_id,)) + body)


def encode_set_rpm(erpm: int) -> bytes:
    """Frame for COMM_SET_RPM; golden: ``encode_set_rpm(10000) == 02 05 08 00 00 27 10 8f 6d 03``.

    Raises:
        ValueError: ``erpm`` outside i32.
    """
    if not _I32_MIN <= erpm <= _I32_MAX:
        raise ValueError(f"VESC: erpm {erpm} does not fit an i32")
    return _cmd_frame(PacketId.SET_RPM, _I32.pack(int(erpm)))


def encode_set_current(current_a: float) -> bytes:
    """Frame for COMM_SET_CURRENT [A] (sent in mA)."""
    return _cmd_frame(PacketId.SET_CURRENT, _I32.pack(_scaled_i32("current_a", current_a, 1e3)))


def encode_set_current_brake(current_a: float) -> bytes:
    """Frame for COMM_SET_CURRENT_BRAKE [A] (sent in mA)."""
    return _cmd_frame(
        PacketId.SET_CURRENT_BRAKE, _I32.pack(_scaled_i32("current_a", current_a, 1e3))
    )


def encode_set_duty(duty: float) -> bytes:
    """Frame for COMM_SET_DUTY (duty x 100000)."""
    return _cmd_frame(PacketId.SET_DUTY, _I32.pack(_scaled_i32("duty", duty, 1e5)))


def encode_alive() -> bytes:
    """Frame for COMM_ALIVE; golden: ``02 01 1e f3 ff 03``."""
    return _cmd_frame(PacketId.ALIVE)


def encode_get_values() -> bytes:
    """Frame for COMM_GET_VALUES; golden: ``02 01 04 40 84 03``."""
    return _cmd_frame(PacketId.GET_VALUES)


def encode_get_fw_version() -> bytes:
    """Frame for COMM_FW_VERSION; golden: ``02 01 00 00 00 03``."""
    return _cmd_frame(PacketId.FW_VERSION)


@dataclass(frozen=True, slots=True)
class FwVersion:
    """The COMM_FW_VERSION reply (``commands.c``): firmware, hardware name, the MCU's UUID.

    Attributes:
        major: Firmware major version.
        minor: Firmware minor version.
        hw_name: The hardware's name (``HW_NAME``).
        uuid: The STM32's 96-bit unique id (12 bytes): the controller's serial number.
    """

    major: int
    minor: int
    hw_name: str
    uuid: bytes


def decode_fw_version_reply(payload: bytes) -> FwVersion:
    """Decode a COMM_FW_VERSION reply payload (id, major, minor, name NUL, 12-byte UUID, …).

    Raises:
        ProtocolError: Another packet id, or a reply too short for its fields.
    """
    if len(payload) < 4 or payload[0] != PacketId.FW_VERSION:
        raise ProtocolError("VESC: not a FW_VERSION reply", payload[:16])
    end = payload.find(0, 3)
    if end < 0 or len(payload) < end + 13:
        raise ProtocolError("VESC: FW_VERSION reply too short", payload[:16])
    return FwVersion(major=payload[1], minor=payload[2],
                     hw_name=payload[3:end].decode("ascii", "replace"),
                     uuid=bytes(payload[end + 1:end + 13]))


def encode_get_values_selective(mask: int) -> bytes:
    """Frame for COMM_GET_VALUES_SELECTIVE with a u32 ``mask`` of :class:`ValuesField` bits."""
    if not 0 <= mask <= 0xFFFFFFFF:
        raise ValueError(f"VESC: mask 0x{mask:x} does not fit a u32")
    return _cmd_frame(PacketId.GET_VALUES_SELECTIVE, _U32.pack(int(mask)))


def encode_reboot() -> bytes:
    """Frame for COMM_REBOOT."""
    return _cmd_frame(PacketId.REBOOT)


def encode_command(command: VescCommand) -> bytes:
    """Frame for any command record (the inverse of :func:`decode_command`)."""
    if isinstance(command, SetRpm):
        return encode_set_rpm(command.erpm)
    if isinstance(command, SetCurrent):
        return encode_set_current(command.current_a)
    if isinstance(command, SetCurrentBrake):
        return encode_set_current_brake(command.current_a)
    if isinstance(command, SetDuty):
        return encode_set_duty(command.duty)
    if isinstance(command, Alive):
        return encode_alive()
    if isinstance(command, GetValues):
        return encode_get_values()
    if isinstance(command, GetValuesSelective):
        return encode_get_values_selective(command.mask)
    return encode_reboot()


def _body(payload: bytes, size: int, what: str) -> bytes:
    if len(payload) < 1 + size:
        raise ProtocolError(f"VESC: {what} needs {size} payload bytes after the id", payload)
    return payload[1 : 1 + size]


def decode_command(payload: bytes) -> VescCommand:
    """Decode a host command payload (device side, e.g. the mock VESC).

    Raises:
        ProtocolError: Empty, unknown packet id, or too short.
    """
    if not payload:
        raise ProtocolError("VESC: empty payload")
    pid = payload[0]
    if pid == PacketId.SET_RPM:
        return SetRpm(_I32.unpack(_body(payload, 4, "SET_RPM"))[0])
    if pid == PacketId.SET_CURRENT:
        return SetCurrent(_I32.unpack(_body(payload, 4, "SET_CURRENT"))[0] / 1e3)
    if pid == PacketId.SET_CURRENT_BRAKE:
        return SetCurrentBrake(_I32.unpack(_body(payload, 4, "SET_CURRENT_BRAKE"))[0] / 1e3)
    if pid == PacketId.SET_DUTY:
        return SetDuty(_I32.unpack(_body(payload, 4, "SET_DUTY"))[0] / 1e5)
    if pid == PacketId.ALIVE:
        return Alive()
    if pid == PacketId.GET_VALUES:
        return GetValues()
    if pid == PacketId.GET_VALUES_SELECTIVE:
        return GetValuesSelective(_U32.unpack(_body(payload, 4, "GET_VALUES_SELECTIVE"))[0])
    if pid == PacketId.REBOOT:
        return Reboot()
    raise ProtocolError(f"VESC: unsupported command packet id {pid}", payload[:16])


# ---------------------------------------------------------------------------------------------
# GET_VALUES replies (ESC -> host)


@dataclass(frozen=True, slots=True)
class Values:
    """A GET_VALUES or GET_VALUES_SELECTIVE reply; fields not selected by ``mask`` are None.

    Attributes:
        mask: The groups present (:data:`ALL_FIELDS` for a full GET_VALUES reply).
        temp_fet_c: Filtered MOSFET temperature [deg C].
        temp_motor_c: Filtered motor temperature [deg C].
        current_motor_a: Average motor current [A].
        current_in_a: Average input (battery) current [A].
        id_a: Average d-axis current [A].
        iq_a: Average q-axis current [A].
        duty: Duty cycle (-1..1).
        erpm: Electrical RPM (mechanical RPM x pole pairs).
        v_in_v: Input voltage [V].
        amp_hours: Charge drawn [A h].
        amp_hours_charged: Charge regenerated [A h].
        watt_hours: Energy drawn [W h].
        watt_hours_charged: Energy regenerated [W h].
        tachometer: Tachometer [electrical steps, 6 per electrical revolution].
        tachometer_abs: Absolute tachometer [steps].
        fault: :class:`FaultCode` value.
        pid_pos_deg: Position of the position PID [deg].
        controller_id: The ESC's CAN id.
        temp_mos1_c: MOSFET 1 temperature [deg C] (groups 18: mos1..3 together).
        temp_mos2_c: MOSFET 2 temperature [deg C].
        temp_mos3_c: MOSFET 3 temperature [deg C].
        vd_v: Average d-axis voltage [V].
        vq_v: Average q-axis voltage [V].
        status: Bit 0 timeout active, bit 1 kill switch active.
    """

    mask: int = ALL_FIELDS
    temp_fet_c: float | None = None
    temp_motor_c: float | None = None
    current_motor_a: float | None = None
    current_in_a: float | None = None
    id_a: float | None = None
    iq_a: float | None = None
    duty: float | None = None
    erpm: int | None = None
    v_in_v: float | None = None
    amp_hours: float | None = None
    amp_hours_charged: float | None = None
    watt_hours: float | None = None
    watt_hours_charged: float | None = None
    tachometer: int | None = None
    tachometer_abs: int | None = None
    fault: int | None = None
    pid_pos_deg: float | None = None
    controller_id: int | None = None
    temp_mos1_c: float | None = None
    temp_mos2_c: float | None = None
    temp_mos3_c: float | None = None
    vd_v: float | None = None
    vq_v: float | None = None
    status: int | None = None

    @property
    def fault_name(self) -> str | None:
        """The :class:`FaultCode` name of ``fault``, or None if not selected."""
        return None if self.fault is None else fault_name(self.fault)

    @property
    def timeout_active(self) -> bool | None:
        """Status bit 0: the ESC's command timeout has fired."""
        return None if self.status is None else bool(self.status & 1)

    @property
    def kill_switch_active(self) -> bool | None:
        """Status bit 1: the kill switch is active."""
        return None if self.status is None else bool(self.status & 2)


_VALUE_FIELD_NAMES = frozenset(f.name for f in fields(Values)) - {"mask"}

_Plan = tuple[struct.Struct, tuple[tuple[str, float], ...]]
_PLANS: dict[int, _Plan] = {}


def _plan(mask: int) -> _Plan:
    """Struct and (attribute, scale) list for the groups selected by ``mask`` (cached)."""
    key = mask & ALL_FIELDS
    plan = _PLANS.get(key)
    if plan is None:
        codes = ">"
        attrs: list[tuple[str, float]] = []
        for bit, group in VALUES_LAYOUT:
            if key >> bit & 1:
                for attr, code, scale in group:
                    codes += code
                    attrs.append((attr, scale))
        plan = (struct.Struct(codes), tuple(attrs))
        if len(_PLANS) < 4096:
            _PLANS[key] = plan
    return plan


def _decode_fields(data: bytes, offset: int, mask: int, what: str) -> Values:
    st, attrs = _plan(mask)
    if len(data) - offset < st.size:
        raise ProtocolError(
            f"VESC: {what} with mask 0x{mask:08x} needs {offset + st.size} payload bytes, "
            f"got {len(data)}",
            data[:96],
        )
    raw = st.unpack_from(data, offset)
    kwargs: dict[str, float | int] = {}
    for (attr, scale), r in zip(attrs, raw, strict=True):
        kwargs[attr] = r / scale if scale else r
    return Values(mask, **kwargs)  # type: ignore[arg-type]


def decode_get_values_reply(payload: bytes) -> Values:
    """Decode a full GET_VALUES reply payload (74 bytes; extra trailing bytes are ignored).

    Raises:
        ProtocolError: Wrong packet id or too short.
    """
    if not payload or payload[0] != PacketId.GET_VALUES:
        raise ProtocolError("VESC: not a GET_VALUES reply", payload[:16])
    return _decode_fields(payload, 1, ALL_FIELDS, "GET_VALUES reply")


def decode_get_values_selective_reply(payload: bytes) -> Values:
    """Decode a GET_VALUES_SELECTIVE reply payload: id, echoed u32 mask, selected groups.

    Mask bits above the known groups (newer firmware) are kept in ``mask``; their fields come
    after the known ones on the wire and are ignored.

    Raises:
        ProtocolError: Wrong packet id or too short.
    """
    if not payload or payload[0] != PacketId.GET_VALUES_SELECTIVE:
        raise ProtocolError("VESC: not a GET_VALUES_SELECTIVE reply", payload[:16])
    if len(payload) < 5:
        raise ProtocolError("VESC: GET_VALUES_SELECTIVE reply without its mask", payload)
    mask = _U32.unpack_from(payload, 1)[0]
    return _decode_fields(payload, 5, mask, "GET_VALUES_SELECTIVE reply")


def decode_reply(payload: bytes) -> Values:
    """Decode a reply payload the host understands (GET_VALUES or GET_VALUES_SELECTIVE).

    Raises:
        ProtocolError: Another packet id, or a malformed reply.
    """
    if payload and payload[0] == PacketId.GET_VALUES:
        return decode_get_values_reply(payload)
    if payload and payload[0] == PacketId.GET_VALUES_SELECTIVE:
        return decode_get_values_selective_reply(payload)
    raise ProtocolError("VESC: unsupported reply", payload[:16])


def _encode_fields(values: Values, mask: int) -> bytes:
    st, attrs = _plan(mask)
    raw: list[int] = []
    for attr, scale in attrs:
        v = getattr(values, attr)
        if v is None:
            v = 0
        if scale:
            if not math.isfinite(v):
                raise ValueError(f"VESC: {attr}={v!r} must be finite")
            raw.append(round(v * scale))
        else:
            raw.append(int(v))
    try:
        return st.pack(*raw)
    except struct.error as err:
        raise ValueError(f"VESC: a value of {values!r} does not fit its wire type: {err}") from err


def encode_get_values_reply(values: Values) -> bytes:
    """Frame of a full GET_VALUES reply (device side); None fields are sent as 0.

    Raises:
        ValueError: A value that does not fit its scaled wire type.
    """
    return _cmd_frame(PacketId.GET_VALUES, _encode_fields(values, ALL_FIELDS))


def encode_get_values_selective_reply(values: Values, mask: int) -> bytes:
    """Frame of a GET_VALUES_SELECTIVE reply (device side): echoes ``mask``, then its groups.

    Raises:
        ValueError: ``mask`` not a u32, or a value that does not fit its wire type.
    """
    if not 0 <= mask <= 0xFFFFFFFF:
        raise ValueError(f"VESC: mask 0x{mask:x} does not fit a u32")
    return _cmd_frame(PacketId.GET_VALUES_SELECTIVE, _U32.pack(mask) + _encode_fields(values, mask))


# ---------------------------------------------------------------------------------------------
# Units


def erpm_from_rad_s(omega_rad_s: float, pole_pairs: int) -> int:
    """Electrical RPM for a mechanical speed [rad/s]: ``round(omega * 60 / 2pi * pole_pairs)``."""
    return round(omega_rad_s * 60.0 / (2.0 * math.pi) * pole_pairs)


def rad_s_from_erpm(erpm: float, pole_pairs: int) -> float:
    """Mechanical speed [rad/s] for an electrical RPM."""
    return erpm / pole_pairs * 2.0 * math.pi / 60.0


# ---------------------------------------------------------------------------------------------
# Device class

_SERIAL_ERRORS = SERIAL_ERRORS


class VescUart(DeviceBase):
    """A VESC on a serial port: non-blocking sends, non-blocking :meth:`poll`, keep-alive.

    Nothing here blocks: ``send_*`` write one frame, :meth:`poll` reads only what the OS has
    already buffered (``port.read(port.in_waiting)``) and decodes it; the reply to
    :meth:`request_values_selective` is picked up by a later :meth:`poll` and stamped with its
    receive time. Call :meth:`service` every tick: it re-sends the last non-zero SET command (or
    ALIVE) whenever the last SET/ALIVE is older than ``keepalive_period_s``, so the ESC's own
    timeout (default 1 s) never lapses while the rotor should spin. Never poll full GET_VALUES per
    tick: at 115200 baud its 79-byte reply takes ~7 ms on the wire.

    Args:
        port: An open pyserial port (baud etc. already set); owned from now on.
        pole_pairs: Motor pole pairs, for the mechanical-speed helpers.
        time_fn: Stamps replies and times the keep-alive [s].
        tap: Optional traffic tap: ``("tx", frame_bytes)`` / ``("rx", chunk_bytes)``.
        keepalive_period_s: Keep-alive period [s]; well inside the ESC's ``timeout_msec``.
        keepalive: ``"repeat"`` re-sends the last SET command, ``"alive"`` sends COMM_ALIVE.
        stale_after_s: Age above which :meth:`latest_values` marks a reply stale [s].
        max_payload_len: Longest payload the decoder accepts.
        low_latency: Try ``port.set_low_latency_mode(True)`` (FTDI latency timer 1 ms). Ports
            that cannot (a pty raises ValueError) are used as they are;
            :attr:`low_latency_enabled` tells which happened.
        name: Device name for messages; default ``"vesc on <port>"``.

    Raises:
        ValueError: ``pole_pairs`` < 1 or a non-positive period (the port is closed:
            ownership starts with the call).
    """

    def __init__(
        self,
        port: serial.Serial,
        *,
        pole_pairs: int,
        time_fn: TimeFn = time.monotonic,
        tap: Tap | None = None,
        keepalive_period_s: float = 0.1,
        keepalive: Literal["repeat", "alive"] = "repeat",
        stale_after_s: float = 0.05,
        max_payload_len: int = 512,
        low_latency: bool = True,
        name: str | None = None,
    ) -> None:
        try:
            if pole_pairs < 1:
                raise ValueError(f"VESC: pole_pairs must be >= 1, got {pole_pairs}")
            if not keepalive_period_s > 0:
                raise ValueError(f"VESC: keepalive_period_s must be > 0, got {keepalive_period_s}")
            decoder = FrameDecoder(max_payload_len)
        except ValueError:
            close_port_quietly(port)  # ownership starts with the call, even when it fails
            raise
        super().__init__(name or f"vesc on {port.port}", time_fn, tap)
        self._port = port
        self.pole_pairs = pole_pairs
        self.keepalive_period_s = keepalive_period_s
        self.keepalive = keepalive
        self.stale_after_s = stale_after_s
        self.decoder = decoder
        self._values: Stamped[Values] | None = None
        self._fw_version: FwVersion | None = None
        self._last_set_t: float | None = None
        self._keepalive_frame: bytes | None = None
        self._awaiting_reply = False
        #: Replies that were framed correctly but could not be decoded, or were not understood.
        self.bad_replies = 0
        never_wait_in_write(port, self.name)
        self.low_latency_enabled = try_low_latency(port, self.name) if low_latency else False

    # -- transport ---------------------------------------------------------------------------

    def _close_transport(self) -> None:
        close_port_quietly(self._port)

    def _write(self, data: bytes) -> None:
        self._check_open()
        try:
            write_all(self._port, data, self.name)
        except _SERIAL_ERRORS as err:
            raise LinkLostError(io_failed(self.name, "write", err)) from err
        if self._tap is not None:
            self._tap("tx", data)

    def send_frames(self, frames: Iterable[bytes]) -> None:
        """Write several encoded frames in one ``write()``.

        One syscall, and no Nagle stall on ``socket://`` ports (see docs/hardware.md). SET/ALIVE
        frames among them count for the keep-alive.

        Raises:
            LinkLostError: The port failed or is closed.
        """
        frames = list(frames)
        self._write(b"".join(frames))
        for f in frames:
            self._note_sent(f)

    def _note_sent(self, frame: bytes) -> None:
        if len(frame) < 3 or frame[0] != START_SHORT:
            return
        pid = frame[2]
        if pid in (PacketId.GET_VALUES, PacketId.GET_VALUES_SELECTIVE):
            self._awaiting_reply = True
            return
        if pid not in (
            PacketId.SET_RPM,
            PacketId.SET_CURRENT,
            PacketId.SET_CURRENT_BRAKE,
            PacketId.SET_DUTY,
            PacketId.ALIVE,
        ):
            return
        self._last_set_t = self._time_fn()
        if pid == PacketId.ALIVE:
            return
        # A SET with a zero argument ends the keep-alive: the ESC may time out, it is stopped.
        self._keepalive_frame = frame if any(frame[3:7]) else None

    def _send(self, frame: bytes) -> None:
        self._write(frame)
        self._note_sent(frame)

    # -- commands ----------------------------------------------------------------------------

    def send_rpm(self, erpm: int) -> None:
        """SET_RPM in electrical RPM (mechanical RPM x pole pairs)."""
        self._send(encode_set_rpm(erpm))

    def send_speed_rad_s(self, omega_rad_s: float) -> None:
        """SET_RPM for a mechanical rotor speed [rad/s]."""
        self._send(encode_set_rpm(erpm_from_rad_s(omega_rad_s, self.pole_pairs)))

    def send_current(self, current_a: float) -> None:
        """SET_CURRENT [A]; 0 releases the motor (it coasts)."""
        self._send(encode_set_current(current_a))

    def send_current_brake(self, current_a: float) -> None:
        """SET_CURRENT_BRAKE [A]."""
        self._send(encode_set_current_brake(current_a))

    def send_duty(self, duty: float) -> None:
        """SET_DUTY (-1..1)."""
        self._send(encode_set_duty(duty))

    def send_alive(self) -> None:
        """ALIVE: resets the ESC's timeout without changing the command."""
        self._send(encode_alive())

    def release(self) -> None:
        """SET_CURRENT 0: stop driving (the rotor coasts) and end the keep-alive."""
        self.send_current(0.0)

    def request_values(self) -> None:
        """Send GET_VALUES (79-byte reply; setup and diagnostics, not per tick)."""
        self._send(encode_get_values())

    def request_fw_version(self) -> None:
        """Send COMM_FW_VERSION; a later :meth:`poll` keeps the reply (:attr:`fw_version`)."""
        self._send(encode_get_fw_version())

    @property
    def fw_version(self) -> FwVersion | None:
        """The last COMM_FW_VERSION reply, or None."""
        return self._fw_version

    def request_values_selective(self, mask: int) -> None:
        """Send GET_VALUES_SELECTIVE; a later :meth:`poll` picks up the reply."""
        self._send(encode_get_values_selective(mask))

    def service(self, now_s: float | None = None) -> bool:
        """Send a keep-alive if one is due; call every tick.

        Args:
            now_s: Current time from ``time_fn``; read if None.

        Returns:
            True if a keep-alive was sent.
        """
        frame = self._keepalive_frame
        if frame is None:
            return False
        now = self._time_fn() if now_s is None else now_s
        if self._last_set_t is not None and now - self._last_set_t < self.keepalive_period_s:
            return False
        if self.keepalive == "alive":
            self._write(encode_alive())
        else:
            self._write(frame)
        self._last_set_t = now
        return True

    # -- receive -----------------------------------------------------------------------------

    def poll(self) -> int:
        """Read what the OS has buffered, decode it, keep the latest values reply.

        Returns:
            How many frames were completed by this read.

        Raises:
            LinkLostError: The port failed (unplugged adapter, closed pty).
        """
        self._check_open()
        try:
            n = self._port.in_waiting
            data = self._port.read(n) if n else b""
        except _SERIAL_ERRORS as err:
            raise LinkLostError(io_failed(self.name, "read", err)) from err
        if not data:
            return 0
        if self._tap is not None:
            self._tap("rx", data)
        payloads = self.decoder.feed(data)
        if payloads:
            now = self._time_fn()
            for p in payloads:
                if p and p[0] == PacketId.FW_VERSION:
                    try:
                        self._fw_version = decode_fw_version_reply(p)
                    except ProtocolError as err:
                        self.bad_replies += 1
                        _log.debug("%s: %s", self.name, err)
                    continue
                try:
                    values = decode_reply(p)
                except ProtocolError as err:
                    self.bad_replies += 1
                    _log.debug("%s: %s", self.name, err)
                    continue
                self._values = Stamped(values, now)
                self._awaiting_reply = False
        return len(payloads)

    @property
    def awaiting_reply(self) -> bool:
        """True while a values request has been sent and no reply has been decoded since."""
        return self._awaiting_reply

    @property
    def rx_error_count(self) -> int:
        """Framing and CRC errors of the decoder plus undecodable replies."""
        return self.decoder.errors + self.bad_replies

    def latest_values(self) -> Sample[Values] | None:
        """The latest GET_VALUES / GET_VALUES_SELECTIVE reply with its age, or None."""
        st = self._values
        if st is None:
            return None
        return st.sample(self._time_fn(), self.stale_after_s)

    def merged_values(self, base: Values | None) -> Values | None:
        """Overlay the latest reply's selected fields on ``base`` (e.g. a full GET_VALUES).

        Useful when fast selective replies and a slow full reply are polled alternately.
        """
        st = self._values
        if st is None:
            return base
        if base is None:
            return st.value
        update = {
            k: getattr(st.value, k) for k in _VALUE_FIELD_NAMES if getattr(st.value, k) is not None
        }
        return replace(base, mask=base.mask | st.value.mask, **update)
