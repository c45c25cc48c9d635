"""Serial transport of the simulators: a raw pty pair (or a socket pair) per port, byte counting.

**pty (the default).** The simulator owns the pty master; the driver opens the slave path
(``path``) with pyserial, preferably as a :class:`CountingSerial`. Both ends are put in raw mode
first: in cooked mode the line discipline would eat the VESC stop byte 0x03 (VINTR), translate
CR/LF and echo input. Baud rate and parity are ignored by a pty, so there is no wire time.

**Socket pair** (``link="socket"``; the mock backend's real-time runs). The same bytes through an
``AF_UNIX`` stream socket pair; the driver's end is a :class:`SocketSerial`, a
:class:`CountingSerial` (so a pyserial ``Serial``: the same ``read``, ``write``, ``in_waiting``
and exceptions) that adopts its descriptor instead of opening a device and has no line settings.
The difference is in the kernel: a pty hands every write to the kernel's tty worker, a thread
woken (usually on another CPU) to move the bytes to the other end, while a socket delivers them
within the writer's system call. On a virtual machine that worker's hops cost the real-time loop:
at 2 kHz, 3,200 inter-processor interrupts a second to a vCPU that wakes from halt up to a
millisecond late, and replies that miss their tick (docs/performance-notes.md).

**Memory** (``link="memory"``; the mock backend's lockstep runs). The same bytes through two
in-process buffers, without the kernel: the driver's end is a :class:`MemorySerial` (a
:class:`CountingSerial` whose ``read``, ``write``, ``in_waiting`` and ``reset_input_buffer`` take
and put bytes in the simulator's buffers, as python-can's ``virtual`` interface does for the CAN
frames). A byte written is readable at once, so a link is always settled; it needs the
thread-free mode (:meth:`PtySim.pump`), and a disconnect (fault injection) makes the driver's
next read or write raise :class:`serial.SerialException`, as a closed pty master does. On this
virtual machine a system call costs 20-700 µs when the host is busy (a pty's write and read
about 750 µs at a load of 20): the four to six a tick of the pty link were most of a lockstep
tick.

**Settling (lockstep determinism).** Bytes through a pty arrive asynchronously (the kernel
pushes them through a work queue) and the simulator answers on its own thread. Each simulator
counts the bytes it consumed and produced; :class:`CountingSerial` counts what the driver wrote
and read. A port is settled when ``sim.consumed == port.write_count`` (every request handled)
and ``port.read_count + port.discarded_count + port.in_waiting == sim.produced`` (every reply
readable). :meth:`PtySim.wait_settled` waits for that; the mock rig's ``settle()`` does it for
every registered port.
"""

from __future__ import annotations

import errno
import fcntl
import os
import select
import socket
import struct
import termios
import threading
import time
import tty
from typing import Any

import serial

from drivers.base import yield_cpu
from rig.errors import HardwareError
from rig.mock.timing import DelayLine, LinkDelay

#: The serial links a simulator can have (see the module docstring).
LINKS = ("pty", "socket", "memory")


class SettleTimeoutError(HardwareError, TimeoutError):
    """The simulators and the driver ports did not settle in time."""


class CountingSerial(serial.Serial):  # type: ignore[misc]
    """A :class:`serial.Serial` that counts the bytes written, read and discarded.

    Open the driver's port with it (same arguments as :class:`serial.Serial`), hand it to the
    driver, and register it with the mock rig (``MockRig.register_port``) so ``settle()`` can
    tell when every byte has been handled.

    ``reset_input_buffer()`` first reads what is already buffered (counted in
    ``discarded_count``) so the counts stay exact.

    Attributes:
        write_count: Bytes written so far.
        read_count: Bytes returned by :meth:`read` so far.
        discarded_count: Bytes dropped by :meth:`reset_input_buffer`.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.write_count = 0
        self.read_count = 0
        self.discarded_count = 0
        #: The simulator whose replies this port waits for before it counts its input
        #: (:meth:`settle_on_read`), and how many of its bytes are known to be readable.
        self._settle_sim: PtySim | None = None
        self._settle_timeout_s = 0.0
        self._readable_upto = 0
        super().__init__(*args, **kwargs)

    def settle_on_read(self, sim: PtySim | None, timeout_s: float = 1.0) -> None:
        """Make every look at the input wait until all that ``sim`` produced is readable.

        The thread-free lockstep mock (``MockRig.step_to``) answers the requests and returns
        while the replies are still crossing the pty. From then on :attr:`in_waiting` (and
        :meth:`read`, when it comes without a look at :attr:`in_waiting` first) waits
        (at most ``timeout_s``) until every byte the simulator produced has arrived, once per
        batch of replies, and then counts the bytes instead of asking the kernel: a driver polling
        the port sees each reply complete, as determinism needs. None turns this off.
        """
        self._settle_sim = sim
        self._settle_timeout_s = timeout_s
        self._readable_upto = -1

    @property
    def in_waiting(self) -> int:
        """Bytes readable now (see :meth:`settle_on_read`; else pyserial's ``TIOCINQ``).

        Raises:
            SettleTimeoutError: Settling on read, and the simulator's bytes did not arrive in
                time.
        """
        sim = self._settle_sim
        if sim is None or not self.is_open or sim.disconnected or sim.closed:
            return int(super().in_waiting)
        produced = sim.produced
        if self._readable_upto != produced:
            sim.wait_readable(self, self._settle_timeout_s)
            self._readable_upto = produced
        return produced - self.read_count - self.discarded_count

    def read(self, size: int = 1) -> bytes:
        """Read as :meth:`serial.Serial.read`, counting the bytes.

        The bytes already in the pty are taken with one ``read`` of the (non-blocking)
        descriptor, skipping pyserial's ``select()`` and timeout bookkeeping; only what is
        missing after that goes through :meth:`serial.Serial.read`, with its timeout. Every
        error, and a closed port, goes through pyserial too, so the exceptions are its own.
        (pyserial's ``cancel_read()`` is not honoured by bytes that are already there.)
        """
        sim = self._settle_sim
        if sim is not None and self._readable_upto != sim.produced:
            _ = self.in_waiting  # settling on read: a read without a look first waits as well
        data: bytes = b""
        if self.is_open and size > 0:
            try:
                data = os.read(self.fd, size)
            except OSError:  # BlockingIOError: none there yet; other errors: pyserial's turn
                data = b""
        if len(data) < size:
            data += super().read(size - len(data))
        self.read_count += len(data)
        return data

    def write(self, data: bytes | bytearray | memoryview) -> int | None:
        """Write as :meth:`serial.Serial.write`, counting the bytes.

        With ``write_timeout = 0`` (what the drivers set: ``drivers.base.never_wait_in_write``)
        pyserial makes one ``write`` of the descriptor and returns its count; this does the same
        without pyserial's timeout bookkeeping. Other timeouts, a closed port and errors go
        through :meth:`serial.Serial.write`.
        """
        n: int | None
        if self.is_open and self._write_timeout == 0:
            try:
                n = os.write(self.fd, data)
            except OSError:  # a full buffer (pyserial retries) or an error (pyserial raises)
                n = super().write(data)
        else:
            n = super().write(data)
        self.write_count += len(data) if n is None else n
        return n

    def reset_input_buffer(self) -> None:
        """Discard buffered input, counting it (no flush needed when nothing is buffered)."""
        n = self.in_waiting
        if n:
            got = serial.Serial.read(self, n)
            self.discarded_count += len(got)
            super().reset_input_buffer()

    @property
    def consumed_count(self) -> int:
        """``read_count + discarded_count``."""
        return self.read_count + self.discarded_count


class SocketSerial(CountingSerial):
    """The driver's end of a simulator's socket pair, as a :class:`CountingSerial`.

    Everything a driver calls is pyserial's own code on the adopted descriptor (``read`` and
    ``write`` with their timeouts and exceptions, ``in_waiting`` by ``TIOCINQ``, which is
    ``FIONREAD`` on a socket). What needs a terminal is left out: there are no line settings to
    apply (baud rate and parity mean nothing here, as on a pty), ``reset_input_buffer`` reads
    and drops what is buffered, and ``flush`` has nothing to wait for. The modem lines, low
    latency mode and RS-485 mode fail as they do on a pty (``ENOTTY``, ``ValueError``).

    A closed simulator end makes a read raise :class:`serial.SerialException` ("readiness to
    read but returned no data") and a write raise it too (broken pipe), as a closed pty master
    does.

    Args:
        fd: The driver's end of the socket pair (duplicated: the port owns its copy).
        name: The port's name (``socket:<device>``), for messages.
        **kwargs: As :class:`serial.Serial` (``baudrate``, ``timeout`` ...), except ``port``.
    """

    def __init__(self, fd: int, name: str, **kwargs: Any) -> None:
        self._link_fd = fd
        super().__init__(None, **kwargs)
        self.port = name  # pyserial keeps the name; open() adopts the descriptor instead
        self.open()

    def open(self) -> None:
        """Adopt (a duplicate of) the socket descriptor; make the cancel pipes pyserial uses."""
        if getattr(self, "is_open", False):
            raise serial.SerialException("Port is already open.")
        fd = os.dup(self._link_fd)
        os.set_blocking(fd, False)
        self.fd = fd
        self.pipe_abort_read_r, self.pipe_abort_read_w = os.pipe()
        self.pipe_abort_write_r, self.pipe_abort_write_w = os.pipe()
        os.set_blocking(self.pipe_abort_read_r, False)
        os.set_blocking(self.pipe_abort_write_r, False)
        self.is_open = True

    def _reconfigure_port(self, force_update: bool = False) -> None:
        """No line settings on a socket (pyserial calls this when a setting changes)."""

    def _reset_input_buffer(self) -> None:
        while True:
            try:
                if not os.read(self.fd, 4096):
                    return
            except OSError:  # nothing left (or the link is gone: the next read says so)
                return

    def flush(self) -> None:
        """Nothing to wait for: a socket has delivered the bytes when ``write`` returns."""
        if not self.is_open:
            raise serial.PortNotOpenError()


class MemorySerial(CountingSerial):
    """The driver's end of a simulator's in-process link (``link="memory"``).

    A :class:`serial.Serial` without a descriptor: :meth:`write` appends to the simulator's
    input buffer, :meth:`read` takes from its output buffer (what is there: never waiting, as
    everything the simulator wrote is there already), :attr:`in_waiting` is that buffer's
    length. The counts are :class:`CountingSerial`'s.

    Args:
        sim: The simulator.
        name: The port's name (``memory:<device>``), for messages.
        **kwargs: As :class:`serial.Serial` (``baudrate``, ``timeout`` ...), except ``port``.
    """

    def __init__(self, sim: PtySim, name: str, **kwargs: Any) -> None:
        self._sim = sim
        super().__init__(None, **kwargs)
        self.port = name
        self.is_open = True

    def open(self) -> None:
        """Nothing to open (the buffers are the simulator's)."""
        self.is_open = True

    def close(self) -> None:
        """Close the port (idempotent)."""
        self.is_open = False

    def _reconfigure_port(self, force_update: bool = False) -> None:
        """No line settings (pyserial calls this when a setting changes)."""

    def _check(self) -> None:
        if not self.is_open:
            raise serial.PortNotOpenError()
        sim = self._sim
        if sim.disconnected or sim._closed:
            raise serial.SerialException(
                "device reports readiness to read but returned no data (device disconnected "
                "or multiple access on port?)")

    @property
    def in_waiting(self) -> int:
        """Bytes readable now."""
        self._check()
        return len(self._sim._to_driver)

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes of what the simulator wrote (counted)."""
        self._check()
        buf = self._sim._to_driver
        if size >= len(buf):  # all of it (the usual read): no slice to copy first
            data = bytes(buf)
            buf.clear()
        else:
            data = bytes(buf[:size])
            del buf[:size]
        self.read_count += len(data)
        return data

    def write(self, data: bytes | bytearray | memoryview) -> int | None:
        """Hand ``data`` to the simulator (counted); all of it, at once."""
        self._check()
        self._sim._to_sim += data
        n = len(data)
        self.write_count += n
        return n

    def reset_input_buffer(self) -> None:
        """Discard what the simulator wrote and nobody read (counted)."""
        self._check()
        buf = self._sim._to_driver
        self.discarded_count += len(buf)
        buf.clear()

    def flush(self) -> None:
        """Nothing to wait for."""
        if not self.is_open:
            raise serial.PortNotOpenError()

    def fileno(self) -> int:
        """A memory link has no descriptor.

        Raises:
            serial.SerialException: Always.
        """
        raise serial.SerialException(f"{self.port}: an in-process link has no descriptor")


class PtySim:
    """Base of a serial device simulator: a raw pty pair (or a socket pair) and a reader thread.

    A subclass implements :meth:`handle` (bytes in → bytes out), called on the reader thread
    with the rig lock held. Exceptions on the thread are stored in :attr:`error` (the rig's
    ``check()`` raises them) and end the thread.

    Args:
        name: Device name for messages and the thread name.
        lock: The rig lock.
        link: ``pty`` (a raw pty pair; the driver opens :attr:`path`) or ``socket`` (an
            ``AF_UNIX`` socket pair; the driver's port is :meth:`open_port`'s
            :class:`SocketSerial`). See the module docstring.

    Raises:
        ValueError: Unknown ``link``.
    """

    def __init__(self, name: str, lock: threading.RLock, link: str = "pty") -> None:
        if link not in LINKS:
            raise ValueError(f"mock {name}: unknown serial link {link!r}; valid: "
                             f"{', '.join(LINKS)}")
        self.name = name
        self.lock = lock
        self.link = link
        self.consumed = 0
        self.produced = 0
        self.error: BaseException | None = None
        self.disconnected = False
        #: The memory link's buffers: what the driver wrote, what the simulator wrote.
        self._to_sim = bytearray()
        self._to_driver = bytearray()
        if link == "memory":
            self._master = self._slave = -1
            self.path = f"memory:{name}"
        elif link == "pty":
            self._master, self._slave = os.openpty()
            tty.setraw(self._master)
            tty.setraw(self._slave)
            self.path = os.ttyname(self._slave)
        else:
            a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
            self._master, self._slave = a.detach(), b.detach()
            self.path = f"socket:{name}"
        # Never block on a full pty or socket (a driver that stops reading): the bytes are lost,
        # as on a real UART whose receiver overflows, and counted in overflow_bytes. (A socket
        # buffers far more than a pty's 4 KiB before that happens.)
        if self._master >= 0:
            os.set_blocking(self._master, False)
        self.overflow_bytes = 0
        self._wake_r, self._wake_w = os.pipe()
        self._handled = threading.Condition(threading.Lock())
        self._stop = False
        self._thread: threading.Thread | None = None
        self._closed = False
        #: The link's timing (:mod:`rig.mock.timing`; None: every reply written at once).
        self.timing: LinkDelay | None = None
        self._held: DelayLine[bytes] = DelayLine()
        #: Replies the link lost (timing model).
        self.replies_lost = 0

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Start the reader thread (once).

        Raises:
            ValueError: A memory link (it has no descriptor to wait on: use :meth:`pump`).
        """
        if self.link == "memory":
            raise ValueError(f"mock {self.name}: a memory link needs the thread-free mode "
                             "(serial_threads=False)")
        if self._thread is None and not self._closed:
            self._thread = threading.Thread(target=self._run, name=f"mock-{self.name}",
                                            daemon=True)
            self._thread.start()

    def open_port(self, **serial_kwargs: Any) -> CountingSerial:
        """Open the driver's end: :class:`CountingSerial` on the pty, or :class:`SocketSerial`.

        Args:
            **serial_kwargs: As :class:`serial.Serial` (``baudrate``, ``timeout`` ...).
        """
        if self.link == "socket":
            return SocketSerial(self._slave, self.path, **serial_kwargs)
        if self.link == "memory":
            return MemorySerial(self, self.path, **serial_kwargs)
        return CountingSerial(self.path, **serial_kwargs)

    def _stop_thread(self) -> None:
        self._stop = True
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)

    def disconnect(self) -> None:
        """Close the pty master (fault injection): the driver's next read/write fails.

        Do not call with the rig lock held (it joins the reader thread).
        """
        if self.disconnected or self._closed:
            return
        self._stop_thread()
        self.disconnected = True
        _close_fd(self._master)
        self._master = -1

    def close(self) -> None:
        """Stop the thread and close every descriptor (idempotent)."""
        if self._closed:
            return
        self._stop_thread()
        self._closed = True
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            _close_fd(fd)
        self._master = self._slave = self._wake_r = self._wake_w = -1

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    # -- I/O ---------------------------------------------------------------------------------

    def pump(self, port: CountingSerial | None, timeout_s: float, *, strict: bool,
             replies: bool = True) -> None:
        """Handle the driver's bytes on the caller's thread (the thread-free mode).

        Instead of a reader thread, the rig calls this from the clock's hook before it advances
        the plant: every byte ``port`` wrote is read from the pty and handled, and the call
        returns once every reply is readable on ``port`` (:meth:`settled_with`), so a lockstep
        run is deterministic without any thread hand-off.

        Args:
            port: The driver's port (None: handle what is there, do not wait).
            timeout_s: Longest wall-clock wait for bytes still in the pty.
            strict: Raise :class:`SettleTimeoutError` on a timeout (lockstep); else return and
                handle the rest at the next call (real time).
            replies: Also wait until the replies are readable on ``port``. False returns once
                every request is handled (the replies are written, still on their way through
                the pty): the caller can do other work meanwhile and call again to wait for
                them.

        Raises:
            SettleTimeoutError: ``strict`` and not settled within ``timeout_s``.
        """
        if self._closed or self.disconnected:
            return
        if (port is not None and self.consumed == port.write_count
                and (not replies or port.consumed_count == self.produced)):
            return  # settled, and nothing to read (the usual case of a port polled rarely)
        if self.link == "memory":
            # Every byte is where it is going at once: handle the requests, and it is settled.
            while self._to_sim:
                data = bytes(self._to_sim)
                self._to_sim.clear()
                self._handle_chunk(data)
            return
        deadline = time.monotonic() + timeout_s
        master = self._master
        while True:
            if port is not None and self.requests_handled(port):
                # Every request is handled: nothing of the driver's is left in the pty, so no
                # read (an empty read still costs a system call).
                if not replies or self.settled_with(port):
                    return
                data = b""  # the replies are still on their way: wait for them below
            else:
                data = self._read_master(master) if strict else self._read_available(master)
            if data:
                self._handle_chunk(data)
                continue
            if port is None:
                return
            if not strict:
                # Real time: poll within the budget, yielding the CPU between polls; what has
                # not arrived by then is handled at the next call. Never sleep in select() or a
                # read (see _read_available): on a virtual machine whose vCPU halts meanwhile the
                # thread can be woken milliseconds late (0.5-2.7 ms against a 0.3 ms budget
                # here). The yield matters: the kernel's pty worker is often queued on this very
                # CPU, and the loop spins up to the hook, so without it the bytes would only
                # arrive when the scheduler preempts the loop (up to a scheduler tick later).
                if time.monotonic() >= deadline:
                    return
                yield_cpu()
                continue
            left = deadline - time.monotonic()
            if left <= 0:
                raise self._settle_timeout(port, timeout_s)
            # Bytes are still on their way through the pty (either direction).
            fd = master if self.consumed != port.write_count else port.fileno()
            try:
                select.select([fd], [], [], min(left, 0.0002))
            except (OSError, ValueError):
                return

    @staticmethod
    def _read_master(master: int) -> bytes:
        """Read what the driver wrote, waiting for bytes the kernel is still delivering.

        A read of a pty waits (in the kernel's ``flush_work``) until the bytes already written
        to the other end have been pushed through its work queue: with every request written,
        one read returns all of them, which is what lockstep needs.
        """
        try:
            return os.read(master, 4096)
        except BlockingIOError:
            return b""
        except OSError as err:
            if err.errno != errno.EIO:  # EIO: no slave open yet
                raise
            return b""

    @staticmethod
    def _read_available(master: int) -> bytes:
        """Read only what has already arrived (real time): never wait for the kernel.

        Unlike :meth:`_read_master`, this asks the line discipline how many bytes it holds
        (``TIOCINQ``, which does not wait for the work queue) and reads only when there are
        some: a read while bytes are still in flight would wait for the kernel's worker, which a
        busy virtual machine schedules up to milliseconds late (the tick would start late).
        Bytes still in flight are handled at the next call.
        """
        try:
            n = struct.unpack("i", fcntl.ioctl(master, termios.TIOCINQ, b"\0\0\0\0"))[0]
        except OSError:
            n = 0
        if n <= 0:
            return b""
        return PtySim._read_master(master)

    def _run(self) -> None:
        master, wake = self._master, self._wake_r
        try:
            while not self._stop:
                ready, _, _ = select.select([master, wake], [], [])
                if self._stop:
                    break
                if master not in ready:
                    continue
                try:
                    data = os.read(master, 4096)
                except BlockingIOError:
                    continue
                except OSError as err:
                    if err.errno == errno.EIO:  # no slave open: wait for one
                        time.sleep(0.001)
                        continue
                    raise
                if not data:
                    continue
                self._handle_chunk(data)
                with self._handled:
                    self._handled.notify_all()
        except BaseException as err:  # stored and raised by the rig's check()
            self.error = err
            with self._handled:
                self._handled.notify_all()

    def _handle_chunk(self, data: bytes) -> None:
        """Handle bytes read from the pty and write the reply (under the rig lock).

        With a link timing (:attr:`timing`), a reply that arrives later than the simulated
        present is held until :meth:`deliver_due` reaches its arrival, and a lost one is dropped.
        """
        with self.lock:
            out = self.handle(data)
            timing = self.timing
            if out and timing is not None:
                t_request, t_now = self.request_times()
                arrival = timing.arrival(t_request)
                if arrival is None:
                    self.replies_lost += 1
                    out = b""
                elif arrival > t_now + 1e-12:
                    self._held.put(arrival, out)
                    out = b""
            # Count before writing: once the driver sees the reply, the counts are final.
            self.produced += len(out)
            self.consumed += len(data)
            if out:
                self._write_all(out)

    def request_times(self) -> tuple[float, float]:
        """(When the requests being handled were written, the simulated present) [s].

        The link timing counts a reply's delay from the first; a reply due by the second is
        written at once. The simulators override this with their plant's time.
        """
        return 0.0, 0.0

    def deliver_due(self, t: float) -> None:
        """Write the held replies whose arrival is at or before ``t`` [s] (under the rig lock)."""
        held = self._held
        if held.earliest > t + 1e-12 or self._closed or self.disconnected:
            return
        out = b"".join(held.due(t))
        self.produced += len(out)
        self._write_all(out)

    def _settle_timeout(self, port: CountingSerial, timeout_s: float) -> SettleTimeoutError:
        return SettleTimeoutError(
            f"mock {self.name} on {self.path}: not settled within {timeout_s} s "
            f"(driver wrote {port.write_count} B, simulator consumed {self.consumed} B; "
            f"simulator produced {self.produced} B, driver read {port.read_count} B + "
            f"discarded {port.discarded_count} B + {_waiting(port)} B waiting)"
        )

    def _write_all(self, data: bytes) -> None:
        """Write without blocking; what does not fit is lost (and no longer counted)."""
        if self.link == "memory":
            self._to_driver += data
            return
        try:
            n = os.write(self._master, data)
        except (BlockingIOError, BrokenPipeError, ConnectionResetError):
            n = 0  # full, or (socket pair) the driver's end is closed: nobody receives them
        if n < len(data):
            lost = len(data) - n
            self.overflow_bytes += lost
            self.produced -= lost

    def handle(self, data: bytes) -> bytes:
        """Process bytes the driver wrote; return the bytes to send back (may be empty)."""
        raise NotImplementedError

    # -- settling ----------------------------------------------------------------------------

    def requests_handled(self, port: CountingSerial) -> bool:
        """True when every byte ``port`` wrote was handled (the replies may still be in flight)."""
        if self.disconnected or self._closed or not port.is_open:
            return True
        return self.consumed == port.write_count

    def wait_readable(self, port: CountingSerial, timeout_s: float) -> None:
        """Wait until every byte this simulator produced is read or readable on ``port``.

        Unlike :meth:`wait_settled` this does not wait for the driver's requests to be handled
        (in the thread-free mode a request written now is handled at the next step).

        Raises:
            SettleTimeoutError: Not within ``timeout_s`` (wall clock); the message gives the
                byte counts.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                waiting = _kernel_waiting(port)
            except (OSError, serial.SerialException):
                return  # the port failed: its next read says so
            if port.consumed_count + waiting >= self.produced or self.disconnected:
                return
            left = deadline - time.monotonic()
            if left <= 0:
                raise self._settle_timeout(port, timeout_s)
            try:
                select.select([port.fileno()], [], [], min(left, 0.0002))
            except (OSError, ValueError):
                return

    def settled_with(self, port: CountingSerial) -> bool:
        """True when every byte ``port`` wrote was handled and every reply is readable."""
        if self.disconnected or self._closed or not port.is_open:
            return True
        if self.consumed != port.write_count:
            return False
        if port.consumed_count == self.produced:
            return True  # everything produced was already read: nothing can be waiting
        try:
            waiting = _kernel_waiting(port)
        except (OSError, serial.SerialException):
            return True
        return bool(port.consumed_count + waiting == self.produced)

    def wait_settled(self, port: CountingSerial, timeout_s: float) -> None:
        """Wait until :meth:`settled_with` holds.

        Raises:
            SettleTimeoutError: Not settled within ``timeout_s`` (wall clock); the message gives
                the byte counts.
            HardwareError: The reader thread failed.
        """
        deadline = time.monotonic() + timeout_s
        while not self.settled_with(port):
            if self.error is not None:
                raise HardwareError(f"mock {self.name}: simulator thread failed: "
                                    f"{self.error!r}") from self.error
            left = deadline - time.monotonic()
            if left <= 0:
                raise self._settle_timeout(port, timeout_s)
            if self.consumed != port.write_count:
                # The simulator has not handled every request yet: wait for its next handle().
                with self._handled:
                    if self.consumed != port.write_count and self.error is None:
                        self._handled.wait(min(left, 0.01))
            else:
                # Every request handled; the reply is on its way through the pty.
                try:
                    select.select([port.fileno()], [], [], min(left, 0.0002))
                except (OSError, ValueError):
                    return


def _kernel_waiting(port: CountingSerial) -> int:
    """The kernel's count of readable bytes (``TIOCINQ``), never the settled count.

    A :class:`MemorySerial` has no kernel: its buffer's length.
    """
    if isinstance(port, MemorySerial):
        return port.in_waiting
    return int(serial.Serial.in_waiting.fget(port))


def _waiting(port: CountingSerial) -> int | str:
    try:
        return _kernel_waiting(port)
    except (OSError, serial.SerialException):
        return "?"


def _close_fd(fd: int) -> None:
    if fd >= 0:
        try:
            os.close(fd)
        except OSError:
            pass
