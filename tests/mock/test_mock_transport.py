"""The mock's transports: the drivers' virtual CAN bus and the counting serial port.

Both take shortcuts on the 500 Hz path (a field-by-field frame copy, a lock-free empty poll, one
``read``/``write`` of the descriptor); these tests hold them to what python-can's ``VirtualBus``
and pyserial's ``Serial`` do. The serial port is tested on both links: the slave of a raw pty
(:class:`CountingSerial`) and the driver's end of a socket pair (:class:`SocketSerial`).
"""

from __future__ import annotations

import os
import queue
import socket
import threading
import time
import tty
import uuid
from collections.abc import Iterator

import can
import pytest
import serial
from can.interfaces.virtual import VirtualBus

from rig.mock import MockRig, MockRigParams
from rig.mock.serial_sim import CountingSerial, MemorySerial, SocketSerial
from rig.mock.virtual_can import DriverBus, SimBus, _FrameQueue, _replace_queue

FIELDS = ("arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "dlc",
          "data", "is_fd", "bitrate_switch", "error_state_indicator", "channel", "is_rx")

FRAMES = (
    can.Message(arbitration_id=0x00E, is_extended_id=False, data=b"\x01\x02\x03\x04\0\0\0\0"),
    can.Message(arbitration_id=0x1234567, is_extended_id=True, data=b"\xff"),
    can.Message(arbitration_id=0x009, is_extended_id=False, is_remote_frame=True, dlc=8),
    can.Message(arbitration_id=0x000, is_error_frame=True, dlc=0),
    can.Message(arbitration_id=0x123, is_extended_id=False, is_fd=True, bitrate_switch=True,
                error_state_indicator=True, data=bytes(range(12))),
)


def _channel() -> str:
    return f"mock-test-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def buses() -> Iterator[list[can.BusABC]]:
    made: list[can.BusABC] = []
    yield made
    for bus in made:
        bus.shutdown()


def _copy(msg: can.Message) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
                       dlc=msg.dlc, data=bytes(msg.data), is_fd=msg.is_fd,
                       bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator)


def _fields(msg: can.Message | None) -> tuple[object, ...]:
    assert msg is not None
    return tuple(getattr(msg, f) for f in FIELDS)


@pytest.mark.parametrize("preserve", [False, True])
def test_driver_bus_delivers_what_virtual_bus_delivers(buses: list[can.BusABC],
                                                       preserve: bool) -> None:
    ch = _channel()
    ours = DriverBus(channel=ch, preserve_timestamps=preserve)
    theirs = VirtualBus(channel=ch, preserve_timestamps=preserve)
    rx = VirtualBus(channel=ch)
    buses += [ours, theirs, rx]
    for frame in FRAMES:
        sent = _copy(frame)
        sent.timestamp = 12.5
        t0 = time.time()
        theirs.send(sent)
        ours.send(sent)
        a, b = rx.recv(0), rx.recv(0)
        assert a is not None and b is not None
        assert _fields(b) == _fields(a)
        assert b.data is not sent.data  # a copy: the sender may reuse its message
        if preserve:
            assert b.timestamp == 12.5
        else:
            assert t0 <= b.timestamp <= time.time()
        # The other sender got ours too, and ours got theirs.
        assert _fields(theirs.recv(0)) == _fields(b)
        assert _fields(ours.recv(0)) == _fields(a)
    assert ours.recv(0) is None and rx.recv(0) is None


def test_driver_bus_receives_in_order_and_waits_when_asked(buses: list[can.BusABC]) -> None:
    ch = _channel()
    ours, tx = DriverBus(channel=ch), VirtualBus(channel=ch)
    buses += [ours, tx]
    assert ours.recv(0) is None
    for i in range(5):
        tx.send(can.Message(arbitration_id=i, is_extended_id=False))
    assert [m.arbitration_id for m in iter(lambda: ours.recv(0), None)] == list(range(5))
    # A receive with a timeout waits for the frame (python-can's own path).
    timer = threading.Timer(0.05, lambda: tx.send(can.Message(arbitration_id=7,
                                                              is_extended_id=False)))
    timer.start()
    try:
        msg = ours.recv(timeout=10.0)
    finally:
        timer.join()
    assert msg is not None and msg.arbitration_id == 7
    assert ours.recv(timeout=0.01) is None


def test_driver_bus_own_messages_full_queues_and_shutdown(buses: list[can.BusABC]) -> None:
    ch = _channel()
    ours = DriverBus(channel=ch, receive_own_messages=True)
    small = VirtualBus(channel=ch, rx_queue_size=1)
    buses += [ours, small]
    ours.send(FRAMES[0])
    own = ours.recv(0)
    assert own is not None and own.is_rx is False and bytes(own.data) == bytes(FRAMES[0].data)
    assert small.recv(0) is not None
    ours.send(FRAMES[0])  # fills the small queue
    ours.recv(0)
    with pytest.raises(can.CanOperationError, match="one or more recipients"):
        ours.send(FRAMES[0], timeout=0.01)
    ours.shutdown()
    with pytest.raises(can.CanOperationError):
        ours.send(FRAMES[0])
    with pytest.raises(can.CanOperationError):
        ours.recv(0)


def test_driver_bus_filters_logs_and_wakes_a_waiting_receive(
        buses: list[can.BusABC], caplog: pytest.LogCaptureFixture) -> None:
    ch = _channel()
    ours, theirs, tx = DriverBus(channel=ch), VirtualBus(channel=ch), VirtualBus(channel=ch)
    buses += [ours, theirs, tx]
    # Filters set: the poll takes python-can's own path and filters (a frame filtered out
    # ends a receive with timeout 0 there, so a poll returns None and the next one goes on).
    for bus in (ours, theirs):
        bus.set_filters([{"can_id": 0x10, "can_mask": 0x7FF, "extended": False}])
    for aid in (0x11, 0x10, 0x12, 0x10):
        tx.send(can.Message(arbitration_id=aid, is_extended_id=False))

    def polls(bus: can.BusABC) -> list[int | None]:
        return [None if (m := bus.recv(0)) is None else m.arbitration_id for _ in range(5)]

    assert polls(ours) == polls(theirs) == [None, 0x10, None, 0x10, None]
    ours.set_filters(None)
    # python-can logs every received frame at level 9; so does the short way.
    with caplog.at_level(ours.RECV_LOGGING_LEVEL, logger="can.bus"):
        tx.send(can.Message(arbitration_id=0x33, is_extended_id=False))
        assert ours.recv(0) is not None
    assert any(r.getMessage().startswith("Received:") for r in caplog.records)
    # A reader blocked in the queue's get is woken by a put from another thread (the queue's
    # own put skips the condition variable's layers, not the notification).
    got: list[can.Message] = []
    q = ours.queue
    assert isinstance(q, _FrameQueue)
    reader = threading.Thread(target=lambda: got.append(q.get(timeout=30.0)))
    reader.start()
    deadline = time.monotonic() + 10.0
    while not q.waiting and time.monotonic() < deadline:
        time.sleep(0.001)
    time.sleep(0.02)  # counted in: now (almost surely) blocked in the condition's wait
    tx.send(can.Message(arbitration_id=0x44, is_extended_id=False))
    reader.join(timeout=10.0)
    assert not reader.is_alive(), "the put did not wake the waiting get"
    assert got[0].arbitration_id == 0x44


def test_the_buses_replace_only_their_own_queue_in_the_channel(buses: list[can.BusABC]) -> None:
    ch = _channel()
    plain = VirtualBus(channel=ch)
    ours = DriverBus(channel=ch)
    sim = SimBus(ch, lambda msg: None)
    buses += [plain, ours, sim]
    assert ours.channel is plain.channel is sim.channel
    assert [id(q) for q in ours.channel] == [id(plain.queue), id(ours.queue), id(sim.queue)]
    assert type(ours.queue) is _FrameQueue and type(plain.queue) is queue.Queue
    # A queue that is no longer python-can's plain one (another python-can) is refused.
    with pytest.raises(TypeError, match="pinned in pyproject.toml"):
        _replace_queue(ours, _FrameQueue())
    sim.shutdown()
    ours.shutdown()
    assert plain.channel == [plain.queue]


def test_sim_bus_hears_at_once_and_sends_what_virtual_bus_sends(
        buses: list[can.BusABC]) -> None:
    """The simulator's end: every sender's frame reaches the handler before ``send`` returns
    (as a VirtualBus receiver would get it), and what it sends arrives as from a VirtualBus
    that preserves timestamps."""
    ch = _channel()
    heard: list[can.Message] = []
    sim = SimBus(ch, heard.append)
    reference = VirtualBus(channel=ch, preserve_timestamps=True)
    rx = VirtualBus(channel=ch)
    tx = DriverBus(channel=ch)
    buses += [sim, reference, rx, tx]
    classic = [f for f in FRAMES if not f.is_fd]  # the simulator sends classic frames only
    for frame in classic:
        for sender in (tx, rx):
            before = len(heard)
            sender.send(_copy(frame))
            assert len(heard) == before + 1  # handled on the sender's thread, at once
        assert _fields(heard[-2]) == _fields(reference.recv(0))  # from tx
        reference.recv(0)  # from rx
        rx.recv(0)  # tx's frame
        tx.recv(0)  # rx's frame
        theirs, ours = _copy(frame), _copy(frame)
        theirs.timestamp = ours.timestamp = 7.25
        reference.send(theirs)
        sim.send(ours)
        a, b = rx.recv(0), rx.recv(0)
        assert a is not None and b is not None
        assert _fields(b) == _fields(a) and b.timestamp == a.timestamp == 7.25
        # tx hears both as well (its own copy, not the message rx got).
        c, d = tx.recv(0), tx.recv(0)
        assert c is not None and d is not None and _fields(d) == _fields(b) and d is not b
        assert reference.recv(0) is ours  # the first receiver gets the message itself
    assert len(heard) == 2 * len(classic) + len(classic)  # both senders' frames + reference's
    assert sim.recv(0) is None and rx.recv(0) is None and tx.recv(0) is None


@pytest.fixture(params=["pty", "socket"])
def pty_port(request: pytest.FixtureRequest) -> Iterator[tuple[int, CountingSerial]]:
    """(the simulator's end, the driver's port) of a pty pair or a socket pair."""
    port: CountingSerial
    if request.param == "pty":
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        port = CountingSerial(os.ttyname(slave), timeout=5.0)
    else:
        a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        master, slave = a.detach(), b.detach()
        port = SocketSerial(slave, "socket:test", timeout=5.0)
    os.set_blocking(master, False)
    try:
        yield master, port
    finally:
        port.close()
        os.close(master)
        os.close(slave)


def _settled_read(port: CountingSerial, n: int) -> bytes:
    deadline = time.monotonic() + 2.0
    while port.in_waiting < n and time.monotonic() < deadline:
        time.sleep(0.001)
    return port.read(n)


def test_counting_serial_reads_what_is_there_and_waits_for_the_rest(
        pty_port: tuple[int, CountingSerial]) -> None:
    master, port = pty_port
    os.write(master, b"\x01\x02\x03")
    assert _settled_read(port, 3) == b"\x01\x02\x03"
    assert port.read_count == 3
    # One byte there, the second later: pyserial's read waits for it within the timeout.
    os.write(master, b"\x04")
    _settled_read(port, 0)
    timer = threading.Timer(0.05, lambda: os.write(master, b"\x05"))
    timer.start()
    try:
        assert port.read(2) == b"\x04\x05"
    finally:
        timer.join()
    assert port.read_count == 5
    port.timeout = 0
    assert port.read(2) == b""
    assert port.read(0) == b""
    assert port.read_count == 5


def test_counting_serial_writes_and_counts_in_both_write_modes(
        pty_port: tuple[int, CountingSerial]) -> None:
    master, port = pty_port
    port.write_timeout = 0
    assert port.write(b"\xaa\xbb") == 2
    port.write_timeout = None
    assert port.write(bytearray(b"\xcc")) == 1
    assert port.write_count == 3
    deadline = time.monotonic() + 2.0
    got = b""
    while len(got) < 3 and time.monotonic() < deadline:
        try:
            got += os.read(master, 16)
        except BlockingIOError:
            time.sleep(0.001)
    assert got == b"\xaa\xbb\xcc"


def test_counting_serial_keeps_pyserials_errors(pty_port: tuple[int, CountingSerial]) -> None:
    _, port = pty_port
    port.close()
    with pytest.raises(serial.PortNotOpenError):
        port.read(1)
    port.write_timeout = 0
    with pytest.raises(serial.PortNotOpenError):
        port.write(b"\x01")


def test_socket_serial_does_what_a_pty_port_does(pty_port: tuple[int, CountingSerial]) -> None:
    """Input count, discard, flush, settings and the tty-only calls: the same on both links."""
    master, port = pty_port
    os.write(master, b"\x10\x11\x12")
    deadline = time.monotonic() + 2.0
    while port.in_waiting < 3 and time.monotonic() < deadline:
        time.sleep(0.001)
    assert port.in_waiting == 3
    port.reset_input_buffer()
    assert port.in_waiting == 0 and port.discarded_count == 3 and port.consumed_count == 3
    port.baudrate = 2_000_000  # accepted and meaningless, as on a pty
    port.timeout = 0
    assert port.read(1) == b""
    port.write(b"\x20")
    port.flush()
    with pytest.raises(OSError):
        port.rts = False  # no modem lines (ENOTTY)
    with pytest.raises(ValueError):
        port.set_low_latency_mode(True)


def test_a_closed_simulator_end_fails_reads_and_writes_as_on_a_pty(
        pty_port: tuple[int, CountingSerial]) -> None:
    master, port = pty_port
    port.timeout = 0.5
    null = os.open(os.devnull, os.O_RDONLY)  # for the fixture to close in the master's place
    os.close(master)
    try:
        with pytest.raises(serial.SerialException, match="returned no data|read failed"):
            port.read(1)
        with pytest.raises(serial.SerialException):
            for _ in range(10_000):  # a pty may take some bytes before it fails
                port.write(b"\x01" * 64)
    finally:
        os.dup2(null, master)
        os.close(null)


_PORT_TYPES = {"pty": CountingSerial, "socket": SocketSerial, "memory": MemorySerial}


@pytest.mark.parametrize("link", ["pty", "socket", "memory"])
def test_mock_rig_opens_the_drivers_port_on_its_link(link: str) -> None:
    with MockRig(MockRigParams(serial_link=link), seed=1, serial_threads=False) as rig:
        assert rig.serial_link == link
        port = rig.open_port("encoder", baudrate=2_000_000, timeout=0)
        try:
            assert type(port) is _PORT_TYPES[link]
            assert port.port == rig.encoder_port_path
            port.write(b"\x54")  # the gimbal encoder's position request
            rig.pump(1.0, strict=True)
            assert len(port.read(2)) == 2
        finally:
            port.close()
    with MockRig(MockRigParams(), seed=1, serial_link="socket") as rig:
        assert rig.serial_link == "socket"  # the argument overrides the parameters' auto
    with MockRig(MockRigParams(), seed=1) as rig:
        assert rig.serial_link == "pty"  # auto, outside the mock backend


def test_the_memory_link_counts_settles_and_fails_as_a_pty_does() -> None:
    with MockRig(MockRigParams(serial_link="memory"), seed=1, serial_threads=False) as rig:
        sim = rig.encoders
        port = rig.open_port("encoder", baudrate=2_000_000, timeout=0)
        assert port.in_waiting == 0 and port.read(4) == b""
        port.write(b"\x54\x54")  # two requests in one write: one chunk for the simulator
        assert sim.consumed == 0  # handled only when the rig pumps (thread-free mode)
        rig.pump(1.0, strict=True)
        assert (sim.consumed, sim.produced, port.write_count) == (2, 4, 2)
        assert sim.settled_with(port)
        assert port.in_waiting == 4
        assert len(port.read(3)) == 3
        port.reset_input_buffer()
        assert (port.read_count, port.discarded_count, port.in_waiting) == (3, 1, 0)
        with pytest.raises(ValueError, match="thread-free"):
            sim.start()
        with pytest.raises(serial.SerialException):
            port.fileno()
        sim.disconnect()  # fault injection: the next read and write fail, as on a closed pty
        with pytest.raises(serial.SerialException, match="returned no data"):
            port.read(1)
        with pytest.raises(serial.SerialException):
            port.write(b"\x54")
        port.close()
        with pytest.raises(serial.PortNotOpenError):
            port.flush()
