"""Shared helpers for the driver tests: hypothesis settings, waiting, scripted peers."""

from __future__ import annotations

import itertools
import os
import select
import threading
import time
import tty
from collections.abc import Callable

import can
import serial
from hypothesis import HealthCheck, settings

from drivers import amt21
from drivers import odrive_can as od

#: Deterministic, moderate fuzzing (the whole driver suite should stay well under 30 s).
FUZZ = settings(
    derandomize=True,
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
FEW = settings(
    derandomize=True,
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


_counter = itertools.count()


class Resources:
    """Every bus, port and fd a test opened, so the autouse check can find leaks."""

    def __init__(self) -> None:
        self.buses: list[can.BusABC] = []  # handed to drivers: must be closed by them
        self.peer_buses: list[can.BusABC] = []  # the tests' own side: closed here
        self.ports: list[serial.Serial] = []
        self.fds: list[int] = []

    def channel(self) -> str:
        return f"drivers-test-{os.getpid()}-{next(_counter)}"

    def bus(self, channel: str, *, peer: bool = False) -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=channel)
        (self.peer_buses if peer else self.buses).append(bus)
        return bus

    def pty(self) -> tuple[int, str]:
        """Return (master fd, slave path); both ends raw. The peer owns the master fd."""
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        path = os.ttyname(slave)
        self.fds.append(master)
        self.fds.append(slave)  # held open until teardown so the pty stays alive
        return master, path

    def close_fd(self, fd: int) -> None:
        """Close one fd now (e.g. the peer's master, to make the peer vanish)."""
        self.fds.remove(fd)
        os.close(fd)

    def serial(self, path: str, **kwargs: object) -> serial.Serial:
        port = serial.Serial(path, **kwargs)
        self.ports.append(port)
        return port


def wait_until(pred: Callable[[], bool], timeout_s: float = 2.0) -> None:
    """Call ``pred`` until it is true; fail after ``timeout_s`` (pty delivery is asynchronous)."""
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            raise AssertionError("condition not met in time")
        time.sleep(0.0005)


def read_fd(fd: int, n: int, timeout_s: float = 2.0) -> bytes:
    """Read exactly ``n`` bytes from ``fd`` (the peer's side of a pty)."""
    out = b""
    end = time.monotonic() + timeout_s
    while len(out) < n:
        left = end - time.monotonic()
        if left <= 0:
            raise AssertionError(f"peer got only {out.hex(' ')} of {n} bytes")
        r, _, _ = select.select([fd], [], [], left)
        if r:
            out += os.read(fd, n - len(out))
    return out


class FakeOdrive:
    """A scripted ODrive on a virtual bus, answering in a thread.

    It answers RTR requests from ``replies`` (cmd -> can.Message factory), applies Set_Axis_State
    (then sends a heartbeat at once), and records every frame it receives.
    """

    def __init__(self, bus: can.BusABC, node_id: int, fw: od.Firmware = od.Firmware.V0_6) -> None:
        self.bus = bus
        self.node_id = node_id
        self.fw = fw
        self.state = od.AxisState.IDLE
        self.axis_error = 0
        self.arm_error = 0  # set to make the next CLOSED_LOOP request fail with this error
        self.replies: dict[int, Callable[[], can.Message]] = {}
        self.received: list[can.Message] = []
        self.silent = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def heartbeat(self) -> can.Message:
        return od.encode_heartbeat(
            self.node_id, od.Heartbeat(self.axis_error, self.state), fw=self.fw
        )

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.005)
            if msg is None or self.silent:
                continue
            self.received.append(msg)
            node, cmd = od.split_arbitration_id(msg.arbitration_id)
            if node != self.node_id:
                continue
            if msg.is_remote_frame:
                factory = self.replies.get(cmd)
                if factory is not None:
                    self.bus.send(factory())
                elif cmd == od.Cmd.HEARTBEAT:
                    self.bus.send(self.heartbeat())
                continue
            if cmd == od.Cmd.SET_AXIS_STATE:
                req = od.decode_set_axis_state(msg, fw=self.fw)
                if req.requested_state == od.AxisState.CLOSED_LOOP_CONTROL and self.arm_error:
                    self.axis_error = self.arm_error
                    self.state = od.AxisState.IDLE
                else:
                    self.state = od.AxisState(req.requested_state)
                self.bus.send(self.heartbeat())
            elif cmd == od.Cmd.RXSDO and self.fw is od.Firmware.V0_6:
                sdo = od.decode_rxsdo(msg, fw=self.fw)
                if sdo.opcode == od.SdoOpcode.READ:
                    self.bus.send(
                        od.encode_txsdo(
                            self.node_id, od.SdoReply(sdo.endpoint_id, b"\x0a\x00\x00\x00")
                        )
                    )

    def commands(self, cmd: int) -> list[can.Message]:
        return [
            m
            for m in list(self.received)
            if not m.is_remote_frame and m.arbitration_id == (self.node_id << 5 | cmd)
        ]

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)


class FakeAmt21:
    """Scripted AMT21 encoders behind the master fd of a pty, answering in a thread.

    Args:
        master: The peer's pty fd.
        positions: address -> position count.
        bits: address -> resolution.
        echo: Echo every request byte before answering (tied lines).
    """

    def __init__(
        self,
        master: int,
        positions: dict[int, int],
        bits: dict[int, int] | None = None,
        echo: bool = False,
        turns: dict[int, int] | None = None,
    ) -> None:
        self.master = master
        self.positions = positions
        self.bits = bits or {a: 14 for a in positions}
        self.turns = turns or {}
        self.echo = echo
        self.corrupt = False  # flip a data bit in the next replies
        self.mute: set[int] = set()  # addresses that do not answer
        self.bad_echo = False
        self.requests: list[bytes] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        pending_ext: int | None = None
        while not self._stop.is_set():
            try:
                r, _, _ = select.select([self.master], [], [], 0.005)
                if not r:
                    continue
                data = os.read(self.master, 64)
            except OSError:
                return
            for byte in data:
                if pending_ext is not None:
                    self.requests.append(bytes((pending_ext, byte)))
                    if self.echo:
                        os.write(self.master, bytes((byte,)))
                    pending_ext = None
                    continue
                req = amt21.decode_request(byte)
                if req.command == amt21.Command.EXTENDED:
                    pending_ext = byte
                    if self.echo:
                        os.write(self.master, bytes((byte,)))
                    continue
                self.requests.append(bytes((byte,)))
                if req.address not in self.positions or req.address in self.mute:
                    continue
                if req.command == amt21.Command.TURNS:
                    reply = amt21.encode_turns_reply(self.turns.get(req.address, 0))
                else:
                    reply = amt21.encode_position_reply(
                        self.positions[req.address], self.bits[req.address]
                    )
                if self.corrupt:
                    reply = bytes((reply[0] ^ 0x01, reply[1]))
                out = bytes((byte ^ 0x04,)) if self.bad_echo else bytes((byte,))
                os.write(self.master, (out if self.echo else b"") + reply)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
