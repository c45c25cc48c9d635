"""The mock's devices and plant in a child process (``[backend] devices = "process"``).

In the default mode the simulators answer inside the control thread's CAN send and serial pump,
and the plant is advanced in the run clock's hook, on the loop's thread: every sample is there
exactly when the loop wants it, and most of a real-time tick is the mock's own work. With
``devices = "process"`` a :class:`DeviceProcess` starts a child (``multiprocessing``, *spawn*)
that runs a :class:`~rig.mock.rig.MockRig` on its own: one I/O thread advances the plant at
``realtime_rate_hz`` on the run's clock and serves every link, the serial simulators (their
thread-free mode) and the ODrive simulator on a :class:`~rig.mock.process_can.LoopbackCanBus`
(python-can's ``udp_multicast`` on loopback) through a bridge, so that a tick of the host's
costs one wake-up of the child (``_Child._io``). The control process keeps only what it keeps
on the rig: the drivers, on a CAN bus and two serial ports.

* **Time.** Both processes read the same clock: the child's :class:`SharedClock` is the run's
  :class:`~rig.clock.RealtimeClock` (``time.perf_counter``, which is ``CLOCK_MONOTONIC``,
  system-wide on Linux) with the parent's zero, so fault times, frame timestamps and sample ages
  agree. Real time only: a lockstep run stays in one process, deterministic.
* **Links.** CAN: two multicast groups and a port fresh for each run
  (:func:`~rig.mock.process_can.link_addresses`). Serial (``serial_link``): ``socket`` (the
  default: the driver's end of each simulator's ``AF_UNIX`` socket pair is handed over with
  ``SCM_RIGHTS``, ``multiprocessing.reduction.send_handle``) or ``pty`` (the driver opens the
  slave's path). Either way the driver's port is the same :class:`CountingSerial` as in one
  process.
* **Truth.** After every advance the child writes the plant's t, γ, γ̇, Ω, M_x, θ, θ̇ into a
  shared block (a ``multiprocessing.RawArray``), between two increments of a sequence number
  (a seqlock: one writer, the reader never waits); the control thread takes it without a system
  call (:meth:`DeviceProcess.truth`; a copy the child was writing meanwhile is dropped and the
  previous values stay). No ``multiprocessing.Lock``: under *spawn* its semaphore would start
  multiprocessing's resource tracker, one more process for the rest of the session. The order
  of the stores is the one Python makes them in, which x86-64 keeps; on a weaker memory model a
  torn copy could in principle pass, and the truth columns are for the log, never for control.
  The truth is the plant at its last advance, up to one advance period (0.5 ms by default)
  before the read, not at the tick's deadline as in one process.
* **Control.** A pipe carries ``go``, ``release`` (the pendulum's latch) and ``stop`` to the
  child and its failure back; the child's status word is in the shared block, so the control
  thread sees a failure without a system call (:meth:`DeviceProcess.check`; it asks the OS
  whether the child still lives about five times a second).
* **Shutdown.** :meth:`DeviceProcess.close` says ``stop``, waits, and kills what did not end. The
  child ignores SIGINT, SIGTERM and SIGHUP (the control process's handlers run the safe stop,
  which needs the devices to answer) and ends by itself when the pipe breaks or its parent is
  gone (its parent pid changes), so it never outlives the run. (*Spawn* also starts
  multiprocessing's resource tracker, once per session: a helper of the parent's that ends
  with it.) A script that opens such a backend needs multiprocessing's ``if __name__ ==
  "__main__":`` guard, as every *spawn* user does; the ``rig`` command has it.
"""

from __future__ import annotations

import contextlib
import errno
import gc
import multiprocessing
import os
import select
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from multiprocessing import resource_tracker
from multiprocessing.connection import Connection
from multiprocessing.reduction import recv_handle, send_handle
from typing import Any, Literal

import can
import serial

from rig.clock import Clock
from rig.config.mock import MockRigParams
from rig.errors import HardwareError
from rig.mock.process_can import LoopbackCanBus, link_addresses
from rig.mock.serial_sim import CountingSerial, PtySim, SocketSerial

ProcessLink = Literal["socket", "pty"]

# The shared block: status, advances, the truth's sequence number, then the truth
# (t, γ, γ̇, Ω, M_x, θ, θ̇).
_STATUS, _ADVANCES, _SEQ, _T = 0, 1, 2, 3
_BLOCK_LEN = 10
_STARTING, _RUNNING, _FAILED, _STOPPED = 0.0, 1.0, 2.0, 3.0


class SharedClock:
    """The run's real-time clock, read in another process (same zero, same source).

    Args:
        epoch_s: ``time.perf_counter()`` at the run clock's zero.
    """

    virtual = False

    def __init__(self, epoch_s: float) -> None:
        self._epoch = epoch_s

    def now(self) -> float:
        """Seconds since the run clock's zero."""
        return time.perf_counter() - self._epoch


@dataclass(frozen=True)
class _ChildArgs:
    """What the child needs (pickled by ``multiprocessing``)."""

    params: MockRigParams
    seed: int | None
    serial_link: ProcessLink
    host_group: str
    device_group: str
    port: int
    epoch_s: float
    parent_pid: int
    loop_cpu: int | None = None


class DeviceProcess:
    """The parent's handle of the child running the devices and the plant.

    Args:
        params: The mock rig's parameters (faults, timing and plant included).
        seed: Seed of the simulators' noise.
        clock: The run's real-time clock.
        serial_link: ``socket`` (socket pairs handed over) or ``pty`` (opened by path).
        ready_timeout_s: Longest wait for the child to start (a spawned interpreter imports
            numpy and the mock: about a second here, longer on a loaded machine).
        loop_cpu: The CPU the control loop is pinned to (``loop.cpu``), or None: the child then
            runs on the other CPUs it may use (see :func:`_keep_off`).

    Raises:
        HardwareError: A virtual clock (lockstep stays in one process).
    """

    def __init__(self, params: MockRigParams, *, seed: int | None, clock: Clock,
                 serial_link: ProcessLink = "socket", ready_timeout_s: float = 60.0,
                 loop_cpu: int | None = None) -> None:
        if clock.virtual:
            raise HardwareError("mock device process: needs a real-time clock")
        self.params = params
        self.seed = seed
        self.clock = clock
        self.serial_link: ProcessLink = serial_link
        self.ready_timeout_s = ready_timeout_s
        self.loop_cpu = loop_cpu
        self._ctx = multiprocessing.get_context("spawn")
        self._block: Any = None
        self._conn: Connection | None = None
        self._proc: multiprocessing.process.BaseProcess | None = None
        self._pid: int | None = None
        #: The child's exit code once it ended (None while it runs).
        self.exitcode: int | None = None
        #: The scheduling its I/O thread got, as the child said when ready (``SCHED_FIFO 1``,
        #: or the policy it kept and why); empty before.
        self.io_scheduling = ""
        self._bus: LoopbackCanBus | None = None
        self._ports: dict[str, tuple[str, int | None]] = {}
        self._send_lock = threading.Lock()
        self._reason: str | None = None
        self._polls = 0
        #: Reads between two questions to the OS whether the child lives (about 0.2 s at 500 Hz).
        self.alive_every = 100
        self._closed = False

    # -- lifecycle ---------------------------------------------------------------------------

    @property
    def pid(self) -> int | None:
        """The child's process id (None before :meth:`start`)."""
        return self._pid

    def start(self) -> DeviceProcess:
        """Start the child, wait until its devices answer, join the CAN link, let it run.

        Raises:
            HardwareError: The child failed or did not get ready in time (its reason).
        """
        if self._proc is not None:
            return self
        ctx = self._ctx
        self._block = ctx.RawArray("d", _BLOCK_LEN)
        host, device, port = link_addresses()
        parent_conn, child_conn = ctx.Pipe(duplex=True)
        self._conn = parent_conn
        args = _ChildArgs(params=self.params, seed=self.seed, serial_link=self.serial_link,
                          host_group=host, device_group=device, port=port,
                          epoch_s=time.perf_counter() - self.clock.now(),
                          parent_pid=os.getpid(), loop_cpu=self.loop_cpu)
        proc = ctx.Process(target=child_main, args=(args, child_conn, self._block),
                           name="cmg-mock-devices", daemon=True)
        try:
            _start_shielded(proc)
        finally:
            child_conn.close()
        self._proc = proc
        self._pid = proc.pid
        try:
            info = self._wait_ready()
            self.io_scheduling = str(info.get("io", ""))
            for name in ("vesc", "encoder"):
                path = str(info[name])
                fd = recv_handle(parent_conn) if self.serial_link == "socket" else None
                self._ports[name] = (path, fd)
            self._bus = LoopbackCanBus(rx_group=host, tx_group=device, port=port)
            self._send(("go",))
        except BaseException:
            self.close()
            raise
        return self

    def _wait_ready(self) -> dict[str, Any]:
        conn, proc = self._conn, self._proc
        assert conn is not None and proc is not None
        deadline = time.monotonic() + self.ready_timeout_s
        while not conn.poll(0.05):
            if not proc.is_alive():
                raise HardwareError(f"mock device process {proc.pid}: ended before it was ready "
                                    f"(exit code {proc.exitcode})")
            if time.monotonic() > deadline:
                raise HardwareError(f"mock device process {proc.pid}: not ready within "
                                    f"{self.ready_timeout_s:g} s")
        try:
            msg = conn.recv()
        except (EOFError, OSError) as err:
            raise HardwareError(f"mock device process {proc.pid}: ended before it was ready "
                                f"({err!r})") from err
        if msg[0] == "error":
            raise HardwareError(f"mock device process {proc.pid}: {msg[1]}")
        info: dict[str, Any] = msg[1]
        return info

    def _send(self, msg: tuple[Any, ...]) -> None:
        conn = self._conn
        if conn is None:
            return
        with self._send_lock:
            conn.send(msg)

    def close(self) -> None:
        """Stop the child (``stop``, then a kill after 5 s) and close the pipe (idempotent).

        The CAN bus and the ports belong to the drivers that were handed them; the descriptors
        never handed over are closed here.
        """
        if self._closed:
            return
        self._closed = True
        proc = self._proc
        if proc is not None:
            try:
                self._send(("stop",))
            except (OSError, ValueError):
                pass
            proc.join(5.0)
            if proc.is_alive():
                proc.kill()
                proc.join(2.0)
            self.exitcode = proc.exitcode
            if self.exitcode is not None:
                proc.close()  # its sentinel pipe
        if self._bus is not None:  # never handed to a driver
            self._bus.shutdown()
            self._bus = None
        for name, (path, fd) in list(self._ports.items()):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
            self._ports[name] = (path, None)
        if self._conn is not None:
            self._conn.close()
        if self._block is not None:
            self._block[_STATUS] = _STOPPED

    def __enter__(self) -> DeviceProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- links -------------------------------------------------------------------------------

    def can_bus(self) -> LoopbackCanBus:
        """The drivers' end of the CAN link (once; the driver owns it from then on).

        Raises:
            HardwareError: Not started, or already handed out.
        """
        bus = self._bus
        if bus is None:
            raise HardwareError("mock device process: no CAN bus (not started, or handed out)")
        self._bus = None
        return bus

    def open_port(self, name: Literal["vesc", "encoder"], **serial_kwargs: Any) -> CountingSerial:
        """The drivers' end of simulator ``name``'s serial link, as a :class:`CountingSerial`.

        Args:
            name: ``vesc`` or ``encoder``.
            **serial_kwargs: As :class:`serial.Serial` (``baudrate``, ``timeout`` ...).

        Raises:
            HardwareError: Not started, the port was handed out already, or it cannot be opened.
        """
        if name not in self._ports:
            raise HardwareError(f"mock device process: no port {name!r} (not started?)")
        path, fd = self._ports[name]
        try:
            if self.serial_link == "socket":
                if fd is None:
                    raise HardwareError(f"mock device process: port {name!r} handed out already")
                try:
                    return SocketSerial(fd, path, **serial_kwargs)
                finally:
                    os.close(fd)  # the port holds its own duplicate
                    self._ports[name] = (path, None)
            return CountingSerial(path, **serial_kwargs)
        except (serial.SerialException, OSError) as err:
            raise HardwareError(f"mock device process: port {name} ({path}): {err}") from err

    # -- per tick ----------------------------------------------------------------------------

    def check(self) -> None:
        """Raise when the child failed or ended (no system call, except every ``alive_every``).

        Raises:
            HardwareError: The child's reason (an exception on one of its threads), or that it
                ended.
        """
        if self._block[_STATUS] == _FAILED:
            raise HardwareError(self._failure())
        self._polls += 1
        if self._polls >= self.alive_every:
            self._polls = 0
            self.check_alive()

    def check_alive(self) -> None:
        """Ask the OS whether the child still runs (one ``waitpid``).

        Raises:
            HardwareError: It ended (its exit code).
        """
        proc = self._proc
        if proc is not None and not self._closed and not proc.is_alive():
            raise HardwareError(f"mock device process {self._pid}: ended during the run "
                                f"(exit code {proc.exitcode})")

    def _failure(self) -> str:
        if self._reason is None:
            reason = "failed (no reason received)"
            conn = self._conn
            try:
                while conn is not None and conn.poll(1.0):
                    msg = conn.recv()
                    if msg[0] == "error":
                        reason = str(msg[1])
                        break
            except (EOFError, OSError):
                pass
            self._reason = f"mock device process {self.pid}: {reason}"
        return self._reason

    def truth(self) -> list[float] | None:
        """The plant's [t, γ, γ̇, Ω, M_x, θ, θ̇] at its last advance (never waits).

        None when the child was writing them right now, or has not advanced yet.
        """
        block = self._block
        seq = block[_SEQ]
        if seq == 0 or seq % 2:
            return None
        values: list[float] = block[_T:_BLOCK_LEN]
        if block[_SEQ] != seq:
            return None
        return values

    @property
    def advances(self) -> int:
        """How many times the child has advanced the plant."""
        return int(self._block[_ADVANCES]) if self._block is not None else 0

    def release_pendulum(self) -> None:
        """Open the plant's release latch (asynchronously: the child does it at once)."""
        try:
            self._send(("release",))
        except (OSError, ValueError) as err:
            raise HardwareError(f"mock device process {self.pid}: {err}") from err


def _start_shielded(proc: multiprocessing.process.BaseProcess) -> None:
    """Start ``proc`` with SIGINT, SIGTERM and SIGHUP ignored in it from its first instruction.

    The child ignores them once :func:`child_main` runs, but a spawned interpreter first
    imports for about a second, with Python's default handlers: a Ctrl-C at the terminal (sent
    to the whole process group) would end it there, and the run with "ended before it was
    ready" instead of the operator's stop. An ignored signal stays ignored across ``exec``, so
    they are ignored here while the child is started (and blocked meanwhile: one that comes in
    that window stays pending and reaches this process's own handler afterwards). The resource
    tracker is started first: its start unblocks SIGINT and SIGTERM when it is done. Off the main
    thread (no handlers can be set there) the child is started as it is.
    """
    if threading.current_thread() is not threading.main_thread():
        proc.start()
        return
    hup = getattr(signal, "SIGHUP", None)  # the tracker ignores SIGINT and SIGTERM, not SIGHUP
    previous = None if hup is None else signal.signal(hup, signal.SIG_IGN)
    try:
        resource_tracker.ensure_running()
    finally:
        if hup is not None:
            signal.signal(hup, signal.SIG_DFL if previous is None else previous)
    shield = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP")
                   if hasattr(signal, n))
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, shield)
    handlers = [signal.signal(s, signal.SIG_IGN) for s in shield]
    try:
        proc.start()
    finally:
        for s, h in zip(shield, handlers, strict=True):
            signal.signal(s, signal.SIG_DFL if h is None else h)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


# -------------------------------------------------------------------------------------------
# The child


def _keep_off(cpu: int | None) -> None:
    """Keep this process (and the threads it starts) off the loop's CPU, if it has others.

    A device is not on the control computer's CPU. A thread woken by the host's write is
    otherwise often placed on the writer's CPU (the kernel expects a writer that waits for the
    answer), where it preempts the loop inside its system call: measured at 500 Hz on this VM,
    1.2 preemptions a tick and the tick's writes 224 µs median instead of about 100. Only with
    ``loop.cpu`` set is the loop's CPU known; a CPU that is not ours, or the only one, is left.
    """
    if cpu is None or not hasattr(os, "sched_setaffinity"):
        return
    with contextlib.suppress(OSError):
        allowed = os.sched_getaffinity(0)
        if cpu not in allowed or len(allowed) == 1:
            return
        # Every thread there is already (numpy's BLAS pool, started by the imports), and this
        # one, whose new threads inherit it.
        for task in os.listdir("/proc/self/task"):
            with contextlib.suppress(OSError, ValueError):
                os.sched_setaffinity(int(task), allowed - {cpu})


def _no_wakeup_preemption() -> None:
    """Put this process's threads (and those it starts) under ``SCHED_BATCH``, where allowed.

    The same share of the CPU as before (nice 0), but a woken thread of this process no longer
    preempts the thread running on its CPU: Linux's fair scheduler lets only ``SCHED_NORMAL``
    threads preempt on wake-up. Without it the I/O thread, woken by the host's write and often
    placed on the host's CPU, preempted the loop inside that write for as long as it handled
    the tick's traffic (500 Hz, this VM at a load of 8-9, two pairs: the loop preempted 1.2-1.3
    times a tick against 0.33-0.37, the tick's writes 302-346 µs median against 125). A device
    does not preempt the control computer; a thread queued behind the loop waits for the
    scheduler's tick or another CPU instead. Without ``SCHED_BATCH`` (not Linux), nothing.
    """
    batch = getattr(os, "SCHED_BATCH", None)
    if batch is None or not hasattr(os, "sched_setscheduler"):
        return
    with contextlib.suppress(OSError):
        for task in os.listdir("/proc/self/task"):
            with contextlib.suppress(OSError, ValueError):
                os.sched_setscheduler(int(task), batch, os.sched_param(0))


#: The ``SCHED_FIFO`` priority the I/O thread asks for: the lowest, so that a control loop that
#: asks for real-time priority itself (``loop.realtime_priority``) stays above its devices.
IO_PRIORITY = 1


def _io_scheduling(priority: int = IO_PRIORITY) -> str:
    """Ask for ``SCHED_FIFO`` at ``priority`` for the calling thread; say what it runs under.

    A device has its own CPU: its cyclic messages leave on its clock whatever the control
    computer does. Here the I/O thread must get a CPU as soon as it is woken, and a thread of the
    fair scheduler does not: a woken thread queued behind one that computes (the loop's spin,
    the writer's conversion) waits for the scheduler's tick, not for the other thread to block.
    On this VM's kernel (HZ 250, no preemption) that was 2-5 ms each time, in about one
    advance in 200 (2026-12-17, 500 Hz runs of 30 s: 250-980 advances more than 2 ms apart,
    the longest 6-16 ms, 80 % of each gap spent queued), and three encoder estimates in a row
    missed stopped the run (``drive.stale_after_s``). A real-time thread preempts at once: the
    same runs had 4-7 such gaps, none over 3.2 ms. Granted to root, or with ``RLIMIT_RTPRIO``
    (``ulimit -r``, ``limits.conf``'s ``rtprio``) at least ``priority``; else the thread keeps
    the process's policy (``SCHED_BATCH``) and the returned text says why.
    """
    fifo = getattr(os, "SCHED_FIFO", None)
    if fifo is None or not hasattr(os, "sched_setscheduler"):
        return "the default policy (no SCHED_FIFO here)"
    try:
        os.sched_setscheduler(0, fifo, os.sched_param(priority))
    except OSError as err:
        batch = getattr(os, "SCHED_BATCH", None)
        policy = "SCHED_BATCH" if os.sched_getscheduler(0) == batch else "SCHED_OTHER"
        return f"{policy} (SCHED_FIFO {priority} not granted: {err.strerror})"
    return f"SCHED_FIFO {priority}"


def child_main(args: _ChildArgs, conn: Connection, block: Any) -> None:
    """The child process: the mock rig, its links, until ``stop`` or the parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent's Ctrl-C runs the safe stop
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if hasattr(signal, "SIGHUP"):  # the terminal closed: the parent stops the run
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
    _keep_off(args.loop_cpu)
    _no_wakeup_preemption()
    child = _Child(args, conn, block)
    try:
        child.run()
    except BaseException as err:  # noqa: BLE001 - the parent gets it as the reason
        child.fail(f"{type(err).__name__}: {err}", err)
    finally:
        child.close()


class _Child:
    def __init__(self, args: _ChildArgs, conn: Connection, block: Any) -> None:
        self.args = args
        self.conn = conn
        self.block = block
        self.lock = threading.Lock()  # the status word's
        self.stop = threading.Event()
        self.send_lock = threading.Lock()
        self.rig: Any = None
        self.bus: LoopbackCanBus | None = None
        self.sim_end: Any = None
        self.threads: list[threading.Thread] = []
        self.frames_lost = 0
        #: Set by the I/O thread once its scheduling is settled (``io_scheduling``).
        self.io_ready = threading.Event()
        self.io_scheduling = ""
        #: Set when the parent says ``go``: the I/O thread waits for it.
        self.go = threading.Event()

    def send(self, msg: tuple[Any, ...]) -> None:
        with self.send_lock:
            self.conn.send(msg)

    def fail(self, text: str, err: BaseException | None = None) -> None:
        """Record a failure in the block and tell the parent (once)."""
        with self.lock:
            if self.block[_STATUS] == _FAILED:
                return
            self.block[_STATUS] = _FAILED
        if err is not None and os.environ.get("RIG_DEBUG_CHILD"):
            traceback.print_exception(err)
        with contextlib.suppress(OSError, ValueError):
            self.send(("error", text))

    def run(self) -> None:
        # Imported here: the parent needs none of the simulators.
        from rig.mock.rig import MockRig
        from rig.mock.virtual_can import SimBus

        a = self.args
        # No simulator threads: the I/O thread below serves every link (see _io).
        rig = MockRig(a.params, seed=a.seed, clock=None, serial_threads=False,
                      serial_link=a.serial_link)
        self.rig = rig
        rig.start()
        self.bus = LoopbackCanBus(rx_group=a.device_group, tx_group=a.host_group, port=a.port)
        # The simulator's frames reach the bridge's handler on the simulator's thread, and go
        # out as datagrams at once.
        self.sim_end = SimBus(rig.can_channel, self._to_host)
        ports = {name: rig.open_port(name) for name in ("vesc", "encoder")}
        # Started now, so that the parent learns its scheduling with ``ready``; it waits for
        # ``go`` before it touches anything.
        t = threading.Thread(target=self._io, name="mock-io", daemon=True)
        self.threads.append(t)
        t.start()
        self.io_ready.wait(5.0)
        self.send(("ready", {"vesc": rig.vesc_port_path, "encoder": rig.encoder_port_path,
                             "pid": os.getpid(), "io": self.io_scheduling}))
        if a.serial_link == "socket":
            for name in ("vesc", "encoder"):
                send_handle(self.conn, ports[name].fileno(), a.parent_pid)
        for name in ("vesc", "encoder"):
            ports[name].close()  # the parent has its own; the simulator keeps its end
        # As the control loop does (rig.loop.realtime_section): no collector pauses (a
        # collection of the mock's objects held every thread here for hundreds of ms on a
        # loaded machine, long enough for the drive's watchdog), and the interpreter lock
        # handed over every 100 µs, so the I/O thread does not wait for the pipe's.
        gc.collect()
        gc.freeze()
        gc.disable()
        sys.setswitchinterval(1e-4)
        self._control(wait_for_go=True)
        self.go.set()
        self._control(wait_for_go=False)

    def _control(self, *, wait_for_go: bool) -> None:
        """Serve the pipe until ``go`` (or ``stop``, or the parent is gone)."""
        conn = self.conn
        while not self.stop.is_set():
            if os.getppid() != self.args.parent_pid:
                self.stop.set()
                return
            try:
                if not conn.poll(0.25):
                    continue
                msg = conn.recv()
            except (EOFError, OSError):  # the parent closed the pipe or died
                self.stop.set()
                return
            kind = msg[0]
            if kind == "stop":
                self.stop.set()
                return
            if kind == "go" and wait_for_go:
                return
            if kind == "release":
                self.rig.release_pendulum()

    def _to_host(self, msg: can.Message) -> None:
        bus = self.bus
        if bus is None:
            return
        try:
            bus.send(msg)
        except can.CanError:
            self.frames_lost += 1  # a full socket buffer: lost, as on a bus nobody reads

    def _serial_links(self, hung_up: set[int]) -> dict[int, PtySim]:
        """The simulators' ends of the serial links to serve, by descriptor.

        Not a link disconnected (a fault) or closed, nor one whose host end was closed
        (``hung_up``: a socket at its end of file would be readable for ever). The encoder
        first: its reply is what the host's next tick waits for.
        """
        rig = self.rig
        links: dict[int, PtySim] = {}
        for sim in (rig.encoders, rig.vesc):
            # The descriptor the simulator's own reader thread would wait on (PtySim._run).
            fd = sim._master
            if not (sim.disconnected or sim.closed) and fd >= 0 and fd not in hung_up:
                links[fd] = sim
        return links

    def _io(self) -> None:
        """Every link and the plant's advance, on one thread.

        One ``select`` waits for the CAN socket, both serial links and the next advance (at
        ``realtime_rate_hz``). The host writes a tick's traffic right after each other (the CAN
        setpoint, the encoder request, every few ticks the ESC's frames): the first wakes this
        thread and the rest are usually here by the time it looks, so a tick costs the host one
        wake-up of this process, not one per link (each a hand-over to the other CPU, paid in the
        host's system call), and no thread here waits for another's interpreter lock. After a
        wake-up everything ready is handled, the serial requests first (the encoder's reply at
        once, from the plant's last advance), then the host's frames, each at the present time:
        the plant is first advanced to now (that advance counts as the next periodic one), so a
        frame takes effect when it arrives and the drive's watchdog counts from then (fed at a
        plant time that lags, the watchdog would expire at the next advance). The serial bytes
        are handled as the simulators' reader threads do (``PtySim._run``: one ``read``, then
        ``_handle_chunk`` under the rig lock). ``select``, not ``poll``/``epoll``: their
        timeouts are whole milliseconds, the advance period is 0.5 ms. The thread runs under
        ``SCHED_FIFO`` where that is granted (:func:`_io_scheduling`).
        """
        self.io_scheduling = _io_scheduling()
        self.io_ready.set()
        while not self.go.wait(0.25):
            if self.stop.is_set():
                return
        rig, block, bus, sim_end = self.rig, self.block, self.bus, self.sim_end
        assert bus is not None
        now = SharedClock(self.args.epoch_s).now
        period = 1.0 / self.args.params.realtime_rate_hz
        stop = self.stop
        can_fd = bus.fileno()
        recv = bus.recv
        to_sim = sim_end.send
        hung_up: set[int] = set()
        serial = self._serial_links(hung_up)
        fds = [*serial, can_fd]
        with rig.lock:
            rig.plant.t = max(rig.plant.t, now())
        with self.lock:
            if block[_STATUS] == _STARTING:
                block[_STATUS] = _RUNNING
        next_advance = now()
        what = "advance"
        changed = False
        try:
            while not stop.is_set():
                t = now()
                if t >= next_advance:
                    what = "advance"
                    self._advance(t)
                    next_advance += period
                    if next_advance <= t:  # held up: from now on, not a burst of catch-ups
                        next_advance = t + period
                else:
                    ready, _, _ = select.select(fds, [], [], next_advance - t)
                    for fd in ready:
                        sim = serial.get(fd)
                        if sim is None:
                            continue
                        what = f"{sim.name} simulator"
                        try:
                            data = os.read(fd, 4096)
                        except BlockingIOError:
                            continue
                        except OSError as err:
                            if err.errno != errno.EIO:  # EIO: a pty with no slave open
                                raise
                            data = b""
                        if data:
                            sim._handle_chunk(data)
                        else:
                            hung_up.add(fd)
                            changed = True
                    if can_fd in ready:
                        what = "CAN bridge"
                        msg = recv(0.0)
                        if msg is not None:
                            # This advance stands for the next periodic one: an advance right
                            # after it would integrate microseconds, and keep this thread
                            # (woken by the host's write, perhaps on the host's CPU) busy.
                            t = now()
                            self._advance(t)
                            next_advance = t + period
                            while msg is not None:
                                to_sim(msg)
                                msg = recv(0.0)
                # A link disconnected by a fault (its descriptor closed by the advance) or hung
                # up: never select on a descriptor that may be closed (or reused) by now.
                if changed or any(s.disconnected for s in serial.values()):
                    serial = self._serial_links(hung_up)
                    fds = [*serial, can_fd]
                    changed = False
        except BaseException as err:  # noqa: BLE001
            if not stop.is_set():
                self.fail(str(err) if isinstance(err, HardwareError)
                          else f"{'' if what == 'advance' else what + ' failed: '}"
                          f"{type(err).__name__}: {err}", err)

    def _advance(self, t: float) -> None:
        """Advance the plant to ``t`` and publish its truth (the seqlock of the block)."""
        rig, block = self.rig, self.block
        rig.advance_to(t)
        tr = rig.truth()
        values = (tr.t, tr.gamma, tr.gamma_dot, tr.Omega, float(tr.moment_nm[0]),
                  tr.theta, tr.theta_dot)
        seq = block[_SEQ]
        block[_SEQ] = seq + 1.0  # odd: being written
        block[_T:_BLOCK_LEN] = values
        block[_SEQ] = seq + 2.0
        block[_ADVANCES] += 1.0
        rig.check()

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=2.0)
        if self.rig is not None:
            with contextlib.suppress(Exception):
                self.rig.close()
        for bus in (self.sim_end, self.bus):
            if bus is not None:
                with contextlib.suppress(Exception):
                    bus.shutdown()
        if self.block[_STATUS] != _FAILED:
            self.block[_STATUS] = _STOPPED
        with contextlib.suppress(OSError):
            self.conn.close()


__all__ = ["DeviceProcess", "SharedClock", "child_main"]
