"""AMT21 codec (check bits, golden bytes) and Amt21Bus against scripted encoders on a pty."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator

import pytest
import serial
from hypothesis import given
from hypothesis import strategies as st

from drivers import DeviceTimeoutError, DriverError, LinkLostError, ProtocolError
from drivers import amt21 as a
from rig.mock.answer_port import AnswerPort

from ._drivers_support import FUZZ, FakeAmt21, Resources, read_fd, wait_until

PtyFactory = Callable[..., tuple[int, serial.Serial]]

# -- codec --------------------------------------------------------------------------------------


def test_golden_position_reply() -> None:  # PROTOCOLS.md, measured
    assert a.encode_word(0x1234) == 0x9234
    assert a.encode_position_reply(0x1234, 14) == bytes.fromhex("34 92")
    assert a.decode_position_reply(bytes.fromhex("34 92"), 14) == 0x1234


def test_check_bits_definition() -> None:
    # K0 = !(b0^b2^...^b12), K1 = !(b1^b3^...^b13), straight from the datasheet wording.
    for data in (0, 1, 2, 0x3FFF, 0x2AAA, 0x1555, 0x1234):
        bits = [(data >> i) & 1 for i in range(14)]
        k0 = 1 ^ (sum(bits[0::2]) & 1)
        k1 = 1 ^ (sum(bits[1::2]) & 1)
        assert a.encode_word(data) == data | k0 << 14 | k1 << 15


def test_every_value_round_trips_and_every_single_bit_flip_is_caught() -> None:
    for data in range(0, 1 << 14, 7):
        reply = a.encode_position_reply(data, 14)
        assert a.decode_position_reply(reply, 14) == data
        word = reply[0] | reply[1] << 8
        for bit in range(16):
            assert not a.check_bits_ok(word ^ (1 << bit))


def test_12_bit_parts_use_bits_13_to_2() -> None:
    reply = a.encode_position_reply(4095, 12)
    assert (reply[0] | reply[1] << 8) & 0x3FFF == 4095 << 2
    assert a.decode_position_reply(reply, 12) == 4095
    with pytest.raises(ValueError):
        a.encode_position_reply(4096, 12)


@pytest.mark.parametrize(
    ("turns", "data"), [(0, 0), (1, 1), (-1, 0x3FFF), (8191, 0x1FFF), (-8192, 0x2000)]
)
def test_turns_are_14_bit_signed(turns: int, data: int) -> None:
    reply = a.encode_turns_reply(turns)
    assert (reply[0] | reply[1] << 8) & 0x3FFF == data
    assert a.decode_turns_reply(reply) == turns


def test_requests() -> None:
    assert a.encode_position_request() == b"\x54"
    assert a.encode_turns_request(0x54) == b"\x55"
    assert a.encode_set_zero(0x54) == b"\x56\x5e"
    assert a.encode_reset(0x54) == b"\x56\x75"
    assert a.decode_request(0x55) == a.Request(0x54, a.Command.TURNS)
    assert a.decode_request(b"\x54") == a.Request(0x54, a.Command.POSITION)
    assert a.decode_extended_request(b"\x56\x5e") == a.Request(
        0x54, a.Command.EXTENDED, a.ExtendedCommand.SET_ZERO
    )
    with pytest.raises(ProtocolError, match="undefined command"):
        a.decode_request(0x57)
    with pytest.raises(ProtocolError, match="unknown extended"):
        a.decode_extended_request(b"\x56\x00")
    with pytest.raises(ValueError, match="low bits"):
        a.encode_position_request(0x55)


def test_check_bit_failure_shows_the_bytes() -> None:
    with pytest.raises(ProtocolError, match=r"check-bit.*bytes: 35 92"):
        a.decode_position_reply(bytes.fromhex("35 92"))


def test_every_two_byte_reply_decodes_or_raises_protocol_error() -> None:
    ok = 0
    for word in range(1 << 16):
        try:
            a.decode_position_reply(bytes((word & 0xFF, word >> 8)))
            ok += 1
        except ProtocolError:
            pass
    assert ok == 1 << 14  # exactly one valid word per data value


@FUZZ
@given(data=st.binary(max_size=4), bits=st.sampled_from([12, 14]))
def test_fuzz_reply_decoders_raise_only_driver_errors(data: bytes, bits: int) -> None:
    for fn in (
        lambda d: a.decode_position_reply(d, bits),
        a.decode_turns_reply,
        a.decode_extended_request,
    ):
        try:
            fn(data)
        except DriverError:
            pass


# -- Amt21Bus -----------------------------------------------------------------------------------


class FakeClock:
    def __init__(self) -> None:
        self.t = 5.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def peer(pty_port: PtyFactory) -> Iterator[tuple[FakeAmt21, serial.Serial]]:
    master, port = pty_port()
    fake = FakeAmt21(master, {0x54: 0x1234, 0x58: 100}, bits={0x54: 14, 0x58: 12}, turns={0x54: -3})
    yield fake, port
    fake.stop()


GIMBAL = a.EncoderSpec(0x54, 14, multi_turn=True, name="gimbal")
PENDULUM = a.EncoderSpec(0x58, 12, name="pendulum")


def test_read_position_and_several_encoders(peer: tuple[FakeAmt21, serial.Serial]) -> None:
    fake, port = peer
    clock = FakeClock()
    with a.Amt21Bus(port, encoders=[GIMBAL, PENDULUM], time_fn=clock, timeout_s=0.5) as bus:
        pos = bus.read_position()
        assert pos == a.Position(0x54, 0x1234, 14)
        assert pos.rad == pytest.approx(0x1234 / 16384 * 2 * math.pi)
        assert bus.read_all() == {0x54: pos, 0x58: a.Position(0x58, 100, 12)}
        assert fake.requests == [b"\x54", b"\x54", b"\x58"]
        s = bus.latest(0x58)
        assert s is not None and s.t_rx_s == 5.0 and not s.stale
        clock.t += 0.02
        s = bus.latest(0x58)
        assert s is not None and s.stale
        with pytest.raises(ValueError, match="no encoder at address 0x5c"):
            bus.read_position(0x5C)


def test_split_request_and_receive(peer: tuple[FakeAmt21, serial.Serial]) -> None:
    _, port = peer
    with a.Amt21Bus(port, encoders=[GIMBAL], timeout_s=0.5) as bus:
        bus.send_position_request()
        # ... the loop does other work here ...
        assert bus.receive_position().count == 0x1234
        with pytest.raises(ValueError, match="no position request pending"):
            bus.receive_position()


def test_turns(peer: tuple[FakeAmt21, serial.Serial]) -> None:
    _, port = peer
    with a.Amt21Bus(port, encoders=[GIMBAL, PENDULUM], timeout_s=0.5) as bus:
        assert bus.read_turns() == -3
        with pytest.raises(ValueError, match="not a multi-turn"):
            bus.read_turns(0x58)


def test_echo_is_discarded_and_checked(pty_port: PtyFactory) -> None:
    master, port = pty_port()
    fake = FakeAmt21(master, {0x54: 777}, echo=True)
    try:
        with a.Amt21Bus(port, echo=True, timeout_s=0.5) as bus:
            assert bus.read_position().count == 777
            bus.set_zero()
            bus.reset()
            wait_until(lambda: len(fake.requests) == 3)
            assert fake.requests[1:] == [b"\x56\x5e", b"\x56\x75"]
            fake.bad_echo = True
            with pytest.raises(ProtocolError, match="echo 50 does not match request 54"):
                bus.read_position()
    finally:
        fake.stop()


def test_check_bit_failure_raises_with_bytes(peer: tuple[FakeAmt21, serial.Serial]) -> None:
    fake, port = peer
    with a.Amt21Bus(port, timeout_s=0.5) as bus:
        fake.corrupt = True
        with pytest.raises(ProtocolError, match=r"encoder 0x54.*check-bit.*bytes: 35 92"):
            bus.read_position()
        assert bus.rx_error_count == 1
        fake.corrupt = False
        assert bus.read_position().count == 0x1234


def test_missing_reply_times_out(peer: tuple[FakeAmt21, serial.Serial]) -> None:
    fake, port = peer
    fake.mute.add(0x54)
    with a.Amt21Bus(port, timeout_s=0.02) as bus:
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeoutError, match="no reply to 0x54 within 0.02 s"):
            bus.read_position()
        assert time.monotonic() - t0 < 0.5
        assert bus.timeout_count == 1


def test_partial_reply_is_shown_and_late_bytes_are_flushed(pty_port: PtyFactory) -> None:
    master, port = pty_port()
    with a.Amt21Bus(port, timeout_s=0.05) as bus:
        bus.send_position_request()
        assert read_fd(master, 1) == b"\x54"
        os.write(master, b"\x34")
        with pytest.raises(DeviceTimeoutError, match="got 34"):
            bus.receive_position()
        os.write(master, b"\x92")  # the late second byte, and a whole stale reply
        os.write(master, a.encode_position_reply(1, 14))
        wait_until(lambda: port.in_waiting == 3)
        bus.send_position_request()  # drops the leftovers first
        assert read_fd(master, 1) == b"\x54"
        os.write(master, a.encode_position_reply(42, 14))
        wait_until(lambda: port.in_waiting == 2)  # through the pty at the kernel's pace first
        assert bus.receive_position().count == 42


def test_vanished_peer_is_link_lost(pty_port: PtyFactory, resources: Resources) -> None:
    master, port = pty_port()
    with a.Amt21Bus(port, timeout_s=0.05) as bus:
        resources.close_fd(master)
        with pytest.raises(LinkLostError):
            bus.read_position()


def test_configuration_errors_close_the_port(pty_port: PtyFactory) -> None:
    _, port = pty_port()
    with pytest.raises(ValueError, match="given twice"):
        a.Amt21Bus(port, encoders=[GIMBAL, GIMBAL])
    assert not port.is_open
    _, port2 = pty_port()
    with pytest.raises(ValueError, match="12 or 14"):
        a.Amt21Bus(port2, encoders=[a.EncoderSpec(0x54, 10)])


def test_close_is_idempotent(pty_port: PtyFactory) -> None:
    _, port = pty_port()
    bus = a.Amt21Bus(port)
    assert not bus.low_latency_enabled and not bus.rs485_enabled
    bus.close()
    bus.close()
    assert not port.is_open


class _LateKernelPort:
    """A port whose reply is still in the kernel: ``read()`` would block there (as a tty read
    does, whatever its timeout, until the kernel's input worker has run), ``in_waiting`` says
    what has arrived. The reply arrives after ``arrive_after`` polls (None: never)."""

    port = "late-kernel"

    def __init__(self, arrive_after: int | None) -> None:
        self.is_open = True
        self.timeout: float | None = None
        self.arrive_after = arrive_after
        self.polls = 0
        self.written = b""

    @property
    def in_waiting(self) -> int:
        self.polls += 1
        return 2 if self.arrive_after is not None and self.polls > self.arrive_after else 0

    def read(self, n: int) -> bytes:
        if self.arrive_after is None or self.polls <= self.arrive_after:
            raise AssertionError("read() while the reply is still in the kernel would block")
        return a.encode_position_reply(0x0ABC, 14)[:n]

    def write(self, data: bytes) -> int:
        self.written += data
        return len(data)

    def reset_input_buffer(self) -> None:
        pass

    def set_low_latency_mode(self, on: bool) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self.is_open = False


def test_receive_polls_what_has_arrived_and_never_blocks_in_the_kernel() -> None:
    port = _LateKernelPort(arrive_after=None)
    with a.Amt21Bus(port, timeout_s=0.01) as bus:
        bus.send_position_request()
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeoutError, match="no reply to 0x54 within 0.01 s"):
            bus.receive_position()
        assert 0.01 <= time.monotonic() - t0 < 0.5  # the timeout, not the kernel, ends the wait
        assert port.polls > 1 and bus.timeout_count == 1
    late = _LateKernelPort(arrive_after=3)
    with a.Amt21Bus(late, timeout_s=1.0) as bus:
        bus.send_position_request()
        assert bus.receive_position().count == 0x0ABC
        assert late.polls == 4  # read only once the count said the two bytes were there


def test_writes_never_wait_and_a_short_write_is_link_lost(pty_port: PtyFactory) -> None:
    """pyserial waits in select() after a write unless write_timeout is 0, and a select() of a
    tty waits for the kernel's input worker: the drivers make their ports' writes non-blocking."""
    from drivers import vesc_uart as v

    _, port = pty_port()
    assert port.write_timeout is None
    with a.Amt21Bus(port):
        assert port.write_timeout == 0
    _, port2 = pty_port()
    with v.VescUart(port2, pole_pairs=7):
        assert port2.write_timeout == 0
    full = _LateKernelPort(arrive_after=None)
    full.write = lambda data: 0  # type: ignore[method-assign]  # the output buffer is full
    with a.Amt21Bus(full, timeout_s=0.01) as bus:
        with pytest.raises(LinkLostError, match="write incomplete: the output buffer took 0 of 1"):
            bus.send_position_request()


# ------------------------------------------------------------------ two encoders in one tick


def _two(replies: dict[int, bytes]) -> tuple[a.Amt21Bus, AnswerPort]:
    port = AnswerPort(replies)
    specs = [a.EncoderSpec(address=0x54, bits=14, name="gimbal"),
             a.EncoderSpec(address=0x58, bits=14, name="pendulum")]
    bus = a.Amt21Bus(port, encoders=specs, low_latency=False,
                     timeout_s=1e-4)
    return bus, port


def test_two_requests_queued_are_read_back_in_order() -> None:
    bus, _ = _two({0x54: a.encode_position_reply(100), 0x58: a.encode_position_reply(9000)})
    bus.send_position_request(0x58)
    bus.queue_position_request(0x54)
    assert bus.pending == (0x58, 0x54)
    got = bus.receive_all()
    assert [p.count for p in got if isinstance(p, a.Position)] == [9000, 100]
    assert not bus.pending


def test_a_missing_reply_drops_both() -> None:
    bus, _ = _two({0x54: a.encode_position_reply(100)})  # the pendulum does not answer
    bus.send_position_request(0x58)
    bus.queue_position_request(0x54)
    with pytest.raises(DeviceTimeoutError, match="2 of 4 reply bytes"):
        bus.receive_all()
    assert bus.pending == ()


def test_a_bad_checkbit_is_that_reply_only() -> None:
    bad = a.encode_position_reply(9000)
    bus, _ = _two({0x54: a.encode_position_reply(100), 0x58: bytes((bad[0], bad[1] ^ 0x40))})
    bus.send_position_request(0x58)
    bus.queue_position_request(0x54)
    first, second = bus.receive_all()
    assert isinstance(first, ProtocolError) and isinstance(second, a.Position)
    assert second.count == 100
