"""CUI AMT21 absolute encoders on RS-485: a pure codec and :class:`Amt21Bus` (several per port).

Protocol (CUI/Same Sky AMT21 datasheet and sample code; mjbots/moteus ``fw/cui_amt21.h``):

* Request: one byte ``address | command``. The address has its two low bits clear (default
  0x54); command +0 reads the position, +1 the turn counter (multi-turn parts), +2 starts an
  extended command whose second byte is 0x5E (set zero, single-turn parts) or 0x75 (reset).
  These two extended bytes are the ones in CUI's own RS-485 sample code (``RS485_ZERO 0x5E``,
  ``RS485_RESET 0x75``); third-party comments that swap them are wrong. The encoder does not
  answer extended commands; it needs about 250 ms to restart after either.
* Reply: two bytes, low byte first, forming a 16-bit word. Bits 13..0 carry the value; a 12-bit
  part puts its position in bits 13..2 (shift right by 2). Bit 14 is K0 = !(b0^b2^...^b12) and
  bit 15 is K1 = !(b1^b3^...^b13) (odd parity over the even and odd bits). Example: position
  0x1234 -> word 0x9234 -> bytes ``34 92``.
* Turns (multi-turn parts): the same word format; bits 13..0 are the turn count as a 14-bit
  two's-complement signed integer (-8192..8191). That is what :func:`decode_turns_reply`
  implements.
* With the transceiver's RX left enabled while transmitting (tied A/B lines, as moteus notes),
  the request bytes are echoed back before the reply; ``echo=True`` discards and checks them.

Every message has both directions as pure functions; the device side (``decode_request``,
``encode_position_reply``, ``encode_turns_reply``) is for the mock encoder in ``rig/mock``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum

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
    record_maker,
    try_low_latency,
    write_all,
    yield_cpu,
)
from drivers.errors import DeviceTimeoutError, LinkLostError, ProtocolError

__all__ = [
    "DEFAULT_ADDRESS",
    "Amt21Bus",
    "Command",
    "EncoderSpec",
    "ExtendedCommand",
    "Position",
    "Request",
    "check_bits_ok",
    "decode_extended_request",
    "decode_position_reply",
    "decode_request",
    "decode_turns_reply",
    "decode_word",
    "encode_position_reply",
    "encode_position_request",
    "encode_reset",
    "encode_set_zero",
    "encode_turns_reply",
    "encode_turns_request",
    "encode_word",
]

_log = logging.getLogger(__name__)

DEFAULT_ADDRESS = 0x54
_DATA_MASK = 0x3FFF


class Command(IntEnum):
    """Low two bits of the request byte."""

    POSITION = 0
    TURNS = 1
    EXTENDED = 2


class ExtendedCommand(IntEnum):
    """Second byte of an extended command (CUI sample code)."""

    SET_ZERO = 0x5E
    RESET = 0x75


@dataclass(frozen=True, slots=True)
class Request:
    """A decoded request (device side).

    Attributes:
        address: Node address (two low bits clear).
        command: :class:`Command` value.
        extended: :class:`ExtendedCommand` value for an extended command, else None.
    """

    address: int
    command: int
    extended: int | None = None


def _check_address(address: int) -> int:
    if not 0 <= address <= 0xFC or address & 0x03:
        raise ValueError(
            f"AMT21: address must be 0x00..0xFC with the two low bits clear, got 0x{address:02x}"
        )
    return address


def _check_bits(bits: int) -> int:
    if bits not in (12, 14):
        raise ValueError(f"AMT21: resolution must be 12 or 14 bits, got {bits}")
    return bits


# ---------------------------------------------------------------------------------------------
# Check bits


def _parity(x: int) -> int:
    return x.bit_count() & 1


_EVEN_BITS = 0x1555  # b0, b2, ..., b12
_ODD_BITS = 0x2AAA  # b1, b3, ..., b13


def encode_word(data14: int) -> int:
    """Add the check bits K0 (bit 14) and K1 (bit 15) to a 14-bit value.

    Raises:
        ValueError: ``data14`` outside 0..0x3FFF.
    """
    if not 0 <= data14 <= _DATA_MASK:
        raise ValueError(f"AMT21: data must fit 14 bits, got 0x{data14:x}")
    k0 = 1 ^ _parity(data14 & _EVEN_BITS)
    k1 = 1 ^ _parity(data14 & _ODD_BITS)
    return data14 | (k0 << 14) | (k1 << 15)


def check_bits_ok(word: int) -> bool:
    """True if K0/K1 of a received 16-bit word are consistent with its data bits."""
    return encode_word(word & _DATA_MASK) == (word & 0xFFFF)


def decode_word(data: bytes, what: str = "reply") -> int:
    """Check a two-byte reply (low byte first) and return its 14 data bits.

    Raises:
        ProtocolError: Not two bytes, or a check-bit failure; the message shows the bytes.
    """
    if len(data) != 2:
        raise ProtocolError(f"AMT21: {what} must be 2 bytes, got {len(data)}", data)
    word = data[0] | (data[1] << 8)
    d = word & _DATA_MASK
    # check_bits_ok(word), inline (every reply): K0 and K1 make the even and the odd data bits'
    # parities odd.
    k0 = 1 ^ ((d & _EVEN_BITS).bit_count() & 1)
    k1 = 1 ^ ((d & _ODD_BITS).bit_count() & 1)
    if word >> 14 != k0 | (k1 << 1):
        raise ProtocolError(f"AMT21: check-bit failure in {what} (word 0x{word:04x})", data)
    return d


# ---------------------------------------------------------------------------------------------
# Requests (host -> encoder)


def encode_position_request(address: int = DEFAULT_ADDRESS) -> bytes:
    """One byte: read position."""
    return bytes((_check_address(address) | Command.POSITION,))


def encode_turns_request(address: int = DEFAULT_ADDRESS) -> bytes:
    """One byte: read turns (multi-turn parts)."""
    return bytes((_check_address(address) | Command.TURNS,))


def encode_set_zero(address: int = DEFAULT_ADDRESS) -> bytes:
    """Two bytes: extended command SET_ZERO (single-turn parts); no reply."""
    return bytes((_check_address(address) | Command.EXTENDED, ExtendedCommand.SET_ZERO))


def encode_reset(address: int = DEFAULT_ADDRESS) -> bytes:
    """Two bytes: extended command RESET; no reply."""
    return bytes((_check_address(address) | Command.EXTENDED, ExtendedCommand.RESET))


def decode_request(byte: int | bytes) -> Request:
    """Decode a request's first byte (device side).

    For :attr:`Command.EXTENDED` the second byte is decoded by :func:`decode_extended_request`.

    Raises:
        ProtocolError: Command 3 (undefined) or not a single byte.
    """
    if isinstance(byte, bytes | bytearray):
        if len(byte) != 1:
            raise ProtocolError("AMT21: a request's first part is one byte", bytes(byte))
        byte = byte[0]
    if not 0 <= byte <= 0xFF:
        raise ProtocolError(f"AMT21: request byte out of range: {byte}")
    cmd = byte & 0x03
    if cmd == 3:
        raise ProtocolError("AMT21: undefined command 3 in request", bytes((byte,)))
    return Request(byte & 0xFC, cmd)


def decode_extended_request(data: bytes) -> Request:
    """Decode a two-byte extended command (device side).

    Raises:
        ProtocolError: Not two bytes, not an extended command, or an unknown second byte.
    """
    if len(data) != 2:
        raise ProtocolError("AMT21: an extended command is two bytes", data)
    req = decode_request(data[0])
    if req.command != Command.EXTENDED:
        raise ProtocolError("AMT21: not an extended command", data)
    if data[1] not in (ExtendedCommand.SET_ZERO, ExtendedCommand.RESET):
        raise ProtocolError(f"AMT21: unknown extended command 0x{data[1]:02x}", data)
    return Request(req.address, Command.EXTENDED, data[1])


# ---------------------------------------------------------------------------------------------
# Replies (encoder -> host)


def encode_position_reply(position: int, bits: int = 14) -> bytes:
    """Two reply bytes for a position (device side); 12-bit values go in bits 13..2.

    Raises:
        ValueError: ``position`` outside 0..2**bits - 1, or bits not 12/14.
    """
    _check_bits(bits)
    if not 0 <= position < 1 << bits:
        raise ValueError(f"AMT21: {bits}-bit position out of range: {position}")
    word = encode_word(position << (14 - bits))
    return bytes((word & 0xFF, word >> 8))


def decode_position_reply(data: bytes, bits: int = 14) -> int:
    """Position count (0..2**bits - 1) from two reply bytes.

    Raises:
        ProtocolError: Check-bit failure or wrong length.
    """
    if bits == 14:  # _check_bits, for the usual resolution
        return decode_word(data, "position reply")
    return decode_word(data, "position reply") >> (14 - _check_bits(bits))


def encode_turns_reply(turns: int) -> bytes:
    """Two reply bytes for a turn count (-8192..8191, 14-bit two's complement; device side).

    Raises:
        ValueError: ``turns`` out of range.
    """
    if not -(1 << 13) <= turns < 1 << 13:
        raise ValueError(f"AMT21: turns must be -8192..8191, got {turns}")
    word = encode_word(turns & _DATA_MASK)
    return bytes((word & 0xFF, word >> 8))


def decode_turns_reply(data: bytes) -> int:
    """Signed turn count from two reply bytes.

    Raises:
        ProtocolError: Check-bit failure or wrong length.
    """
    raw = decode_word(data, "turns reply")
    return raw - (1 << 14) if raw & (1 << 13) else raw


# ---------------------------------------------------------------------------------------------
# Device class


@dataclass(frozen=True, slots=True)
class EncoderSpec:
    """One encoder on the port.

    Attributes:
        address: Node address (default 0x54).
        bits: Resolution, 12 or 14.
        multi_turn: True for multi-turn parts (turns command available).
        name: Label for messages (e.g. ``"gimbal"``).
    """

    address: int = DEFAULT_ADDRESS
    bits: int = 14
    multi_turn: bool = False
    name: str = ""


@dataclass(frozen=True, slots=True)
class Position:
    """One position reading.

    Attributes:
        address: Which encoder.
        count: Raw count, 0..2**bits - 1.
        bits: Resolution.
    """

    address: int
    count: int
    bits: int

    @property
    def rev(self) -> float:
        """Position as a fraction of a revolution, [0, 1)."""
        return self.count / (1 << self.bits)

    @property
    def rad(self) -> float:
        """Position [rad], [0, 2pi)."""
        return self.count * (2.0 * math.pi) / (1 << self.bits)


#: Builds a :class:`Position` (:func:`~drivers.base.record_maker`: the same, cheaper).
_make_position: Callable[[int, int, int], Position] = record_maker(Position)

_SERIAL_ERRORS = SERIAL_ERRORS


class Amt21Bus(DeviceBase):
    """One or more AMT21 encoders on one half-duplex RS-485 port.

    Requests go out one at a time (half duplex): :meth:`read_position` sends and waits;
    :meth:`send_position_request` and :meth:`receive_position` split the same exchange so the
    loop can do other work while the reply is on the wire. Each read waits at most ``timeout_s``.

    Args:
        port: An open pyserial port (2 Mbit/s for AMT21xA-xD parts); owned from now on.
        encoders: The encoders on this port; the first is the default for ``address=None``.
        echo: True if the adapter echoes our request bytes (RX enabled during TX).
        time_fn: Stamps readings [s].
        tap: Optional traffic tap: ``("tx", bytes)`` / ``("rx", bytes)``.
        timeout_s: Default reply timeout [s]. One exchange is ~15 us on the wire at 2 Mbit/s;
            the USB adapter's latency (1 ms with the FTDI latency timer at 1) dominates.
        stale_after_s: Age above which :meth:`latest` marks a reading stale [s].
        low_latency: Try ``port.set_low_latency_mode(True)``; tolerated where unsupported.
        rs485: Try to enable pyserial's RS-485 mode (RTS direction control) for native UARTs;
            tolerated where unsupported (USB adapters switch direction themselves).
        name: Device name for messages; default ``"amt21 on <port>"``.

    Raises:
        ValueError: No encoders, duplicate or invalid addresses, or bits not 12/14 (the port
            is closed: ownership starts with the call).
    """

    def __init__(
        self,
        port: serial.Serial,
        *,
        encoders: Sequence[EncoderSpec] = (EncoderSpec(),),
        echo: bool = False,
        time_fn: TimeFn = time.monotonic,
        tap: Tap | None = None,
        timeout_s: float = 0.005,
        stale_after_s: float = 0.01,
        low_latency: bool = True,
        rs485: bool = False,
        name: str | None = None,
    ) -> None:
        try:
            if not encoders:
                raise ValueError("AMT21: at least one encoder is needed")
            specs: dict[int, EncoderSpec] = {}
            for spec in encoders:
                _check_address(spec.address)
                _check_bits(spec.bits)
                if spec.address in specs:
                    raise ValueError(f"AMT21: address 0x{spec.address:02x} given twice")
                specs[spec.address] = spec
            if not timeout_s > 0:
                raise ValueError(f"AMT21: timeout_s must be > 0, got {timeout_s}")
        except ValueError:
            close_port_quietly(port)  # ownership starts with the call, even when it fails
            raise
        super().__init__(name or f"amt21 on {port.port}", time_fn, tap)
        self._port = port
        self._specs = specs
        self._default = encoders[0].address
        self.echo = echo
        self.timeout_s = timeout_s
        self.stale_after_s = stale_after_s
        self._latest: dict[int, Stamped[Position]] = {}
        #: Each address's position request, encoded once (the bytes of every tick).
        self._position_requests: dict[int, bytes] = {}
        #: Requests sent and not yet answered, oldest first (:meth:`queue_position_request`).
        self._pending: list[tuple[int, bytes]] = []
        #: Check-bit failures and echo mismatches seen.
        self.rx_error_count = 0
        #: Replies that did not arrive in time.
        self.timeout_count = 0
        never_wait_in_write(port, self.name)
        self.low_latency_enabled = try_low_latency(port, self.name) if low_latency else False
        self.rs485_enabled = False
        if rs485:
            try:
                import serial.rs485

                port.rs485_mode = serial.rs485.RS485Settings()
                self.rs485_enabled = True
            except (ValueError, OSError, AttributeError, NotImplementedError) as err:
                _log.debug("%s: RS-485 mode not available: %s", self.name, err)
        self._set_timeout(timeout_s)

    @property
    def encoders(self) -> tuple[EncoderSpec, ...]:
        """The configured encoders, in the order given."""
        return tuple(self._specs.values())

    # -- transport ---------------------------------------------------------------------------

    def _close_transport(self) -> None:
        close_port_quietly(self._port)

    def _set_timeout(self, timeout_s: float) -> None:
        if self._port.timeout != timeout_s:
            try:
                self._port.timeout = timeout_s
            except _SERIAL_ERRORS as err:
                raise LinkLostError(f"{self.name}: cannot set timeout: {err}") from err

    def _spec(self, address: int | None) -> EncoderSpec:
        addr = self._default if address is None else address
        spec = self._specs.get(addr)
        if spec is None:
            known = ", ".join(f"0x{a:02x}" for a in self._specs)
            raise ValueError(f"{self.name}: no encoder at address 0x{addr:02x} (have {known})")
        return spec

    def _label(self, spec: EncoderSpec) -> str:
        who = f" ({spec.name})" if spec.name else ""
        return f"{self.name}: encoder 0x{spec.address:02x}{who}"

    def _write(self, data: bytes) -> None:
        self._check_open()
        try:
            # Drop anything left over (a late reply to a timed-out request) so that it cannot be
            # taken for the answer to this one.
            self._port.reset_input_buffer()
            write_all(self._port, data, self.name)
        except _SERIAL_ERRORS as err:
            raise LinkLostError(io_failed(self.name, "write", err)) from err
        if self._tap is not None:
            self._tap("tx", data)

    def _read(self, n: int, timeout_s: float) -> bytes:
        """Read ``n`` bytes, waiting at most ``timeout_s`` even when the kernel is late.

        The count of bytes that have arrived (``in_waiting``) is polled rather than waited for
        in ``select()``/``read()``: on Linux both wait, whatever their timeout, until the tty's
        input worker has delivered bytes already on their way, and a busy machine schedules
        that worker milliseconds late (a 1 ms timeout then took 3 ms, and the tick overran).
        Between polls the thread yields the CPU, so the worker can run even on one core.
        """
        self._check_open()
        port = self._port
        try:
            waiting = port.in_waiting
            if waiting < n:
                deadline = time.monotonic() + timeout_s
                while waiting < n and time.monotonic() < deadline:
                    yield_cpu()
                    waiting = port.in_waiting
            data = bytes(port.read(min(n, waiting))) if waiting else b""
        except _SERIAL_ERRORS as err:
            raise LinkLostError(io_failed(self.name, "read", err)) from err
        if data and self._tap is not None:
            self._tap("rx", data)
        return data

    def _exchange_reply(self, spec: EncoderSpec, request: bytes, timeout_s: float | None) -> bytes:
        """Read the (echo and) two reply bytes for ``request``; check the echo."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        n_echo = len(request) if self.echo else 0
        data = self._read(n_echo + 2, timeout)
        if len(data) < n_echo + 2:
            self.timeout_count += 1
            got = f"got {data.hex(' ')}" if data else "got nothing"
            raise DeviceTimeoutError(
                f"{self._label(spec)}: no reply to 0x{request[0]:02x} within {timeout} s ({got})"
            )
        if n_echo and data[:n_echo] != request:
            self.rx_error_count += 1
            raise ProtocolError(
                f"{self._label(spec)}: echo {data[:n_echo].hex(' ')} does not match request "
                f"{request.hex(' ')}",
                data,
            )
        return data[n_echo:]

    # -- position ----------------------------------------------------------------------------

    def _position_request(self, address: int) -> bytes:
        request = self._position_requests.get(address)
        if request is None:
            request = self._position_requests[address] = encode_position_request(address)
        return request

    def send_position_request(self, address: int | None = None) -> None:
        """Send the position request to one encoder; pair with :meth:`receive_position`.

        Raises:
            ValueError: Unknown address.
            LinkLostError: The port failed.
        """
        spec = self._spec(address)
        request = self._position_request(spec.address)
        self._pending = []
        self._write(request)
        self._pending = [(spec.address, request)]

    def queue_position_request(self, address: int | None = None) -> None:
        """Send a position request behind the ones still unanswered (their replies kept).

        :meth:`send_position_request` drops whatever is in the input buffer first; this does
        not, so two encoders on the bus can be asked in turn before either reply is read. The
        caller must leave the bus time for the earlier exchange (a request and its 2-byte reply
        take 15 µs at 2 Mbit/s, plus the encoder's 3 µs turnaround) before queueing the next:
        a request sent while an encoder answers collides with its reply. Replies are read back
        oldest first with :meth:`receive_position`.

        Raises:
            ValueError: Unknown address.
            LinkLostError: The port failed.
        """
        spec = self._spec(address)
        request = self._position_request(spec.address)
        self._check_open()
        try:
            write_all(self._port, request, self.name)
        except _SERIAL_ERRORS as err:
            raise LinkLostError(io_failed(self.name, "write", err)) from err
        if self._tap is not None:
            self._tap("tx", request)
        self._pending.append((spec.address, request))

    @property
    def pending(self) -> tuple[int, ...]:
        """Addresses of the requests sent and not yet answered, oldest first."""
        pending = self._pending
        if not pending:  # the usual case where the loop asks
            return ()
        return tuple([a for a, _ in pending])

    def receive_all(self, timeout_s: float | None = None) -> list[Position | ProtocolError]:
        """The replies to every pending request, oldest first, read in one go.

        One poll of the input count and one read for all of them (the tick's budget: each call
        into the port costs microseconds). An item is a :class:`ProtocolError` when that reply's
        check bits (or echo) were wrong; the others are stamped as :meth:`receive_position`
        does.

        Raises:
            DeviceTimeoutError: Fewer bytes arrived than the replies take: one is missing, and
                an AMT21 reply carries no address to say whose (every request is dropped).
            ProtocolError: More bytes than asked for were waiting (a late reply to an earlier
                request in front): none can be attributed (every request is dropped).
            LinkLostError: The port failed.
        """
        pending, self._pending = self._pending, []
        if not pending:
            return []
        timeout = self.timeout_s if timeout_s is None else timeout_s
        n_echo = [len(req) if self.echo else 0 for _, req in pending]
        size = sum(n_echo) + 2 * len(pending)
        self._check_open()
        port = self._port
        try:
            waiting = int(port.in_waiting)
            if waiting < size:
                deadline = time.monotonic() + timeout
                while waiting < size and time.monotonic() < deadline:
                    yield_cpu()
                    waiting = int(port.in_waiting)
            data = bytes(port.read(waiting)) if waiting else b""
        except _SERIAL_ERRORS as err:
            raise LinkLostError(io_failed(self.name, "read", err)) from err
        if data and self._tap is not None:
            self._tap("rx", data)
        if len(data) != size:
            who = ", ".join(f"0x{a:02x}" for a, _ in pending)
            if len(data) < size:
                self.timeout_count += 1
                raise DeviceTimeoutError(f"{self.name}: {len(data)} of {size} reply bytes for "
                                         f"{who} within {timeout} s: a reply is missing")
            self.rx_error_count += 1
            raise ProtocolError(f"{self.name}: {len(data)} bytes for {size} ({who}): a late "
                                "reply in front, none can be attributed", data)
        out: list[Position | ProtocolError] = []
        now = self._time_fn()
        i = 0
        for (address, req), ne in zip(pending, n_echo, strict=True):
            spec = self._specs[address]
            echo, reply = data[i:i + ne], data[i + ne:i + ne + 2]
            i += ne + 2
            if ne and echo != req:
                self.rx_error_count += 1
                out.append(ProtocolError(f"{self._label(spec)}: echo {echo.hex(' ')} does not "
                                         f"match request {req.hex(' ')}", data))
                continue
            try:
                count = decode_position_reply(reply, spec.bits)
            except ProtocolError as err:
                self.rx_error_count += 1
                out.append(ProtocolError(f"{self._label(spec)}: {err}", reply))
                continue
            pos = _make_position(address, count, spec.bits)
            self._latest[address] = Stamped(pos, now)
            out.append(pos)
        return out

    def wait_for_bytes(self, n: int, timeout_s: float) -> int:
        """Wait (at most ``timeout_s``) until ``n`` bytes have arrived; return how many have.

        Raises:
            LinkLostError: The port failed.
        """
        self._check_open()
        port = self._port
        try:
            waiting = int(port.in_waiting)
            if waiting < n:
                deadline = time.monotonic() + timeout_s
                while waiting < n and time.monotonic() < deadline:
                    yield_cpu()
                    waiting = int(port.in_waiting)
        except _SERIAL_ERRORS as err:
            raise LinkLostError(io_failed(self.name, "read", err)) from err
        return waiting

    def drop_pending(self) -> None:
        """Forget every unanswered request (their replies, if any, are discarded unread)."""
        self._pending = []
        self._check_open()
        try:
            self._port.reset_input_buffer()
        except _SERIAL_ERRORS as err:
            raise LinkLostError(io_failed(self.name, "read", err)) from err

    def receive_position(
        self, address: int | None = None, timeout_s: float | None = None
    ) -> Position:
        """Wait for the reply to :meth:`send_position_request` (at most ``timeout_s``).

        Raises:
            ValueError: No request pending for this address.
            DeviceTimeoutError: The reply did not arrive in time (shows any partial bytes).
            ProtocolError: Check-bit failure or echo mismatch (shows the bytes).
            LinkLostError: The port failed.
        """
        spec = self._spec(address)
        if not self._pending or self._pending[0][0] != spec.address:
            raise ValueError(f"{self._label(spec)}: no position request pending")
        pending = self._pending.pop(0)
        reply = self._exchange_reply(spec, pending[1], timeout_s)
        try:
            count = decode_position_reply(reply, spec.bits)
        except ProtocolError as err:
            self.rx_error_count += 1
            raise ProtocolError(f"{self._label(spec)}: {err}") from err
        pos = _make_position(spec.address, count, spec.bits)
        self._latest[spec.address] = Stamped(pos, self._time_fn())
        return pos

    def read_position(self, address: int | None = None, timeout_s: float | None = None) -> Position:
        """Request and read one encoder's position (blocking, at most ``timeout_s``).

        Raises:
            DeviceTimeoutError, ProtocolError, LinkLostError: As :meth:`receive_position`.
        """
        self.send_position_request(address)
        return self.receive_position(address, timeout_s)

    def read_all(self, timeout_s: float | None = None) -> dict[int, Position]:
        """Read every configured encoder in turn; returns address -> position."""
        return {spec.address: self.read_position(spec.address, timeout_s) for spec in self.encoders}

    def latest(self, address: int | None = None) -> Sample[Position] | None:
        """The latest reading of one encoder with its age, or None."""
        st = self._latest.get(self._spec(address).address)
        return None if st is None else st.sample(self._time_fn(), self.stale_after_s)

    # -- turns and extended commands ---------------------------------------------------------

    def read_turns(self, address: int | None = None, timeout_s: float | None = None) -> int:
        """Read the signed turn counter of a multi-turn encoder.

        Raises:
            ValueError: The encoder is not configured as multi-turn.
            DeviceTimeoutError, ProtocolError, LinkLostError: As :meth:`receive_position`.
        """
        spec = self._spec(address)
        if not spec.multi_turn:
            raise ValueError(f"{self._label(spec)}: not a multi-turn part")
        request = encode_turns_request(spec.address)
        self._pending = []
        self._write(request)
        reply = self._exchange_reply(spec, request, timeout_s)
        try:
            return decode_turns_reply(reply)
        except ProtocolError as err:
            self.rx_error_count += 1
            raise ProtocolError(f"{self._label(spec)}: {err}") from err

    def _extended(self, spec: EncoderSpec, request: bytes) -> None:
        self._pending = []
        self._write(request)
        if self.echo:
            echo = self._read(len(request), self.timeout_s)
            if echo != request:
                self.rx_error_count += 1
                raise ProtocolError(
                    f"{self._label(spec)}: echo does not match request {request.hex(' ')}", echo
                )

    def set_zero(self, address: int | None = None) -> None:
        """Make the current position zero. Wait ~250 ms before reading again.

        The datasheet documents set-zero for single-turn parts; it is not refused for multi-turn
        ones, but check the part's datasheet first.
        """
        spec = self._spec(address)
        self._extended(spec, encode_set_zero(spec.address))

    def reset(self, address: int | None = None) -> None:
        """Reset (restart) the encoder. Wait ~250 ms before reading."""
        spec = self._spec(address)
        self._extended(spec, encode_reset(spec.address))
