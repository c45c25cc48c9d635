"""The mock rig: the plant and the device simulators, advanced together.

:class:`MockRig` owns the plant (:mod:`rig.mock.plant`), a simulated ODrive on a unique python-can
``virtual`` channel (:mod:`rig.mock.odrive_sim`), a simulated VESC on a pty (or a socket pair,
``serial_link``; :mod:`rig.mock.vesc_sim`) and simulated AMT21 encoders on another
(:mod:`rig.mock.amt21_sim`), plus the fault schedule (:mod:`rig.mock.faults`). The real drivers
connect to it::

    rig = MockRig(MockRigParams(), seed=1, clock=clock)
    rig.start()
    bus = rig.open_can_bus()  # python-can's virtual interface, on the simulator's channel
    odrive = OdriveCan(bus, node_id=rig.params.odrive.node_id, time_fn=clock.now)
    vesc = VescUart(rig.open_port("vesc", baudrate=115200), pole_pairs=7, time_fn=clock.now)
    enc = Amt21Bus(rig.open_port("encoder", baudrate=2_000_000), time_fn=clock.now)
    ...
    rig.close()

Time. With a :class:`~rig.clock.LockstepClock`, :meth:`MockRig.start` registers
:meth:`MockRig.advance_to` as the clock's advance hook: every ``sleep_until`` first settles the
serial ports (every byte the drivers wrote is handled before the plant moves), then steps the
plant from the last time to the new one with RK4 sub-steps (none longer than ``max_step_s``),
runs the drives' controllers every sub-step, applies due fault edges, checks the ODrive watchdog
and the VESC timeout and emits the due cyclic CAN frames. With a real-time clock a background thread
calls ``advance_to(clock.now())`` at ``realtime_rate_hz``; its exception (and those of the serial
simulators' threads) is stored and raised by :meth:`MockRig.check`. Without a clock, call
:meth:`MockRig.advance_to` yourself.

Determinism (lockstep): everything the simulators do happens either inside ``advance_to`` or in
answer to a driver's bytes; call :meth:`MockRig.settle` before reading a serial reply that is
not read blockingly (the VESC's ``poll()``), so that it is complete. Same seed, same commands →
the same bytes and the same truth, bit for bit.
"""

from __future__ import annotations

import math
import threading
import time
import uuid
from collections.abc import Iterable
from typing import Any, Literal

from rig.clock import Clock
from rig.config.faults import FaultSpec
from rig.config.mock import MockRigParams
from rig.errors import ConfigError, HardwareError
from rig.mock.amt21_sim import Amt21Sim
from rig.mock.dynamics import OMEGA
from rig.mock.faults import FaultEdge, FaultSchedule, parse_faults
from rig.mock.noise import child_generators
from rig.mock.odrive_sim import OdriveSim
from rig.mock.plant import Plant, Truth
from rig.mock.serial_sim import CountingSerial, PtySim
from rig.mock.timing import LinkDelay
from rig.mock.vesc_sim import VescSim
from rig.mock.virtual_can import DriverBus

PortName = Literal["vesc", "encoder"]


class MockRig:
    """The plant plus the ODrive, VESC and AMT21 simulators (see the module docstring).

    Args:
        params: Parameters (defaults: the paper's rig).
        seed: Seed of every noise generator (None: fresh entropy, not reproducible).
        clock: Lockstep clock (hook), real-time clock (background thread), or None (manual
            :meth:`advance_to`).
        faults: More faults, added to ``params.faults`` (CLI strings or specs).
        serial_threads: True (default): each serial simulator answers on its own reader
            thread, as a device would. False: no threads; :meth:`pump` handles the serial
            traffic on the caller's thread (the mock backend calls it from the clock's hook),
            which keeps the interpreter lock for the control loop in real time and makes a
            lockstep tick cheaper.
        serial_link: ``pty``, ``socket`` or ``memory``, overriding ``params.serial_link``
            (whose ``auto`` means ``pty`` here; the mock backend resolves it by its clock).

    Raises:
        ConfigError: An invalid fault string.
    """

    def __init__(
        self,
        params: MockRigParams | None = None,
        *,
        seed: int | None = None,
        clock: Clock | None = None,
        faults: Iterable[str | FaultSpec] = (),
        serial_threads: bool = True,
        serial_link: Literal["pty", "socket", "memory"] | None = None,
    ) -> None:
        self.params = params or MockRigParams()
        #: ``params.settle_timeout_s`` as a plain attribute (read every tick; a pydantic
        #: field costs about four times as much to read, in CPython 3.11).
        self._settle_timeout_s = self.params.settle_timeout_s
        link = serial_link or self.params.serial_link
        #: The serial link of both simulators (``pty``, ``socket`` or ``memory``).
        self.serial_link = "pty" if link == "auto" else link
        self.serial_threads = serial_threads
        self.seed = seed
        self.clock = clock
        self.lock = threading.RLock()
        specs = list(self.params.faults) + parse_faults(faults)
        self.schedule = FaultSchedule(specs)
        self.can_channel = f"cmg-mock-{uuid.uuid4().hex[:12]}"
        self.plant = Plant(self.params.plant)
        # Children 0-2 are the noise's (as before the timing model existed), 3-7 the links'.
        rng_odrive, rng_vesc, rng_enc, *rng_links = child_generators(seed, 8)
        p = self.params
        self.odrive = OdriveSim(p.odrive, self.plant, channel=self.can_channel, lock=self.lock,
                                noise_rng=rng_odrive, tick_s=p.tick_s)
        self.vesc = VescSim(p.vesc, self.plant, lock=self.lock, noise_rng=rng_vesc,
                            link=self.serial_link)
        self.encoders = Amt21Sim(p.encoders, self.plant, lock=self.lock, noise_rng=rng_enc,
                                 link=self.serial_link)
        self._h_max = p.tick_s / p.substeps if p.substeps is not None else p.max_step_s
        #: True unless the timing is ``ideal`` (:mod:`rig.mock.timing`).
        self.timed = not p.timing.ideal
        if self.timed:
            tm = p.timing
            self.odrive.set_timing(LinkDelay(tm.can_to_host, rng_links[0]),
                                   LinkDelay(tm.can_to_device, rng_links[1]),
                                   tm.odrive_clock_ppm, float(rng_links[4].random()))
            self.vesc.timing = LinkDelay(tm.vesc_reply, rng_links[2])
            self.encoders.timing = LinkDelay(tm.encoder_reply, rng_links[3])
        self._ports: dict[str, CountingSerial] = {}
        self._state: Literal["new", "started", "closed"] = "new"
        self._rt_thread: threading.Thread | None = None
        self._rt_stop = threading.Event()
        self._error: BaseException | None = None
        self._fault_log: list[tuple[float, FaultSpec, FaultEdge]] = []
        self.ticks = 0
        #: Wall-clock seconds spent in the plant and in the simulators (for the benchmark).
        self.time_plant_s = 0.0
        self.time_devices_s = 0.0
        self.time_settle_s = 0.0
        #: Set by the first :meth:`step_to`: the ports wait for the replies when read.
        self._settle_on_read = False

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> MockRig:
        """Join the CAN channel, start the serial simulators and hook into the clock.

        Returns:
            ``self``, for chaining.

        Raises:
            HardwareError: The rig was closed.
        """
        if self._state == "closed":
            raise HardwareError("mock rig: start() after close()")
        if self._state == "started":
            return self
        self.odrive.start()
        if self.serial_threads:
            self.vesc.start()
            self.encoders.start()
        self._state = "started"
        clk = self.clock
        if clk is not None:
            if clk.virtual:
                add_hook = getattr(clk, "add_hook", None)
                if add_hook is None:
                    raise ConfigError("mock rig: a virtual clock must offer add_hook()")
                add_hook(self.advance_to)
            else:
                self._rt_thread = threading.Thread(target=self._realtime, name="mock-advance",
                                                   daemon=True)
                self._rt_thread.start()
        return self

    def close(self) -> None:
        """Stop the background thread, close the ptys and leave the CAN channel (idempotent).

        Ports opened with :meth:`open_port` are closed too (a driver closing them first is
        fine).
        """
        if self._state == "closed":
            return
        self._state = "closed"
        self._rt_stop.set()
        t = self._rt_thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)
        for port in self._ports.values():
            try:
                port.close()
            except Exception:  # noqa: BLE001 - closing must not raise
                pass
        self._ports.clear()
        self.vesc.close()
        self.encoders.close()
        self.odrive.close()

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._state == "closed"

    def __enter__(self) -> MockRig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- ports -------------------------------------------------------------------------------

    @property
    def vesc_port_path(self) -> str:
        """Path of the VESC's pty (``socket:vesc`` on a socket pair; see :meth:`open_port`)."""
        return self.vesc.path

    @property
    def encoder_port_path(self) -> str:
        """Path of the encoder bus' pty (``socket:amt21`` on a socket pair)."""
        return self.encoders.path

    def _sim(self, name: str) -> PtySim:
        if name == "vesc":
            return self.vesc
        if name == "encoder":
            return self.encoders
        raise ValueError(f"mock rig: unknown port {name!r}; valid: vesc, encoder")

    def register_port(self, name: PortName, port: CountingSerial) -> None:
        """Tell :meth:`settle` which driver port talks to simulator ``name``.

        Raises:
            ValueError: Unknown name, or ``port`` is not a :class:`CountingSerial`.
        """
        self._sim(name)
        if not isinstance(port, CountingSerial):
            raise ValueError("mock rig: settle() needs a CountingSerial port "
                             f"(got {type(port).__name__})")
        self._ports[name] = port
        if self._settle_on_read:
            port.settle_on_read(self._sim(name), self.params.settle_timeout_s)

    def open_port(self, name: PortName, **serial_kwargs: Any) -> CountingSerial:
        """Open the driver side of a simulator's link as a :class:`CountingSerial`; register it.

        On a pty, the slave opened by path; on a socket pair, a
        :class:`~rig.mock.serial_sim.SocketSerial` on the driver's end.

        Args:
            name: ``vesc`` or ``encoder``.
            **serial_kwargs: Passed to :class:`serial.Serial` (``baudrate``, ``timeout`` ...).
        """
        port = self._sim(name).open_port(**serial_kwargs)
        self.register_port(name, port)
        return port

    def open_can_bus(self, **bus_kwargs: Any) -> DriverBus:
        """Open a bus for the drivers on the simulator's virtual CAN channel.

        A :class:`~rig.mock.virtual_can.DriverBus`: python-can's ``virtual`` interface, whose
        frames are copied more cheaply. ``can.Bus(interface="virtual", channel=rig.can_channel)``
        works as well.

        Args:
            **bus_kwargs: Passed to :class:`~can.interfaces.virtual.VirtualBus`.
        """
        return DriverBus(channel=self.can_channel, **bus_kwargs)

    def settle(self, timeout_s: float | None = None) -> None:
        """Wait until the registered ports and their simulators agree on every byte.

        Settled: every simulator has handled every byte its port wrote, and every byte it
        produced is readable on that port.

        Raises:
            SettleTimeoutError: Not settled within ``timeout_s`` (default
                ``params.settle_timeout_s``); the message names the port and the byte counts.
            HardwareError: A simulator thread failed.
        """
        limit = self.params.settle_timeout_s if timeout_s is None else timeout_s
        t0 = time.perf_counter()
        for name, port in self._ports.items():
            self._sim(name).wait_settled(port, limit)
        self.time_settle_s += time.perf_counter() - t0

    def pump(self, timeout_s: float | None = None, *, strict: bool = True,
             replies: bool = True) -> None:
        """Thread-free mode: handle every serial byte the drivers wrote, on this thread.

        Returns when every registered port is settled (every request handled, every reply
        readable), or after ``timeout_s``: raising when ``strict`` (lockstep), leaving the rest
        for the next call otherwise (real time). With ``replies=False`` it returns once every
        request is handled; the replies' trip through the ptys then overlaps with whatever the
        caller does next (advancing the plant), and a second call waits for them.

        Raises:
            SettleTimeoutError: ``strict`` and not settled in time.
        """
        limit = self.params.settle_timeout_s if timeout_s is None else timeout_s
        t0 = time.perf_counter()
        for name in ("vesc", "encoder"):
            self._sim(name).pump(self._ports.get(name), limit, strict=strict, replies=replies)
        self.time_settle_s += time.perf_counter() - t0

    # -- time --------------------------------------------------------------------------------

    def step_to(self, t: float) -> None:
        """Thread-free lockstep: handle the serial traffic and advance to ``t``.

        The same result as ``pump(replies=False)``, ``advance_to(t)``, ``pump()``, bit for bit,
        in less wall time:

        * the encoder requests written before the call are answered as at the present time
          (:meth:`Amt21Sim.latch`), but read after the plant has been integrated, so that their
          trip through the pty (the kernel's tty worker) overlaps the integration instead of
          being waited for (the ESC's requests are handled first, as in ``pump``);
        * the call returns while the replies are still crossing the ptys: from the first call
          on, the registered ports wait for them when the drivers look at their input
          (:meth:`CountingSerial.settle_on_read`), so the trip overlaps whatever the caller does
          first (the CAN poll of a tick).

        Raises:
            SettleTimeoutError: A serial request did not arrive in time (here), or a reply
                (from the port's ``in_waiting``, when the driver reads).
        """
        if self._state != "started":
            return
        limit = self._settle_timeout_s
        t0 = time.perf_counter()
        self.vesc.pump(self._ports.get("vesc"), limit, strict=True, replies=False)
        self.time_settle_s += time.perf_counter() - t0
        if not self._settle_on_read:
            self._settle_on_read = True
            for name, port in self._ports.items():
                port.settle_on_read(self._sim(name), limit)
        self._advance(t, latched_encoders=True)

    def _pump_latched_encoders(self, t0: float) -> float:
        """Handle the latched encoder requests; their time from ``t0`` is settling time.

        Returns:
            When it ended (``time.perf_counter``), for the caller's next span.
        """
        enc = self.encoders
        try:
            enc.pump(self._ports.get("encoder"), self._settle_timeout_s, strict=True,
                     replies=False)
        finally:
            enc.release()
        t1 = time.perf_counter()
        self.time_settle_s += t1 - t0
        return t1

    def advance_to(self, t: float) -> None:
        """Advance the plant and the simulators to time ``t`` [s] (no-op if ``t`` is not later).

        Raises:
            SettleTimeoutError: With a lockstep clock, the serial ports did not settle.
        """
        if self._state != "started":
            return
        if self.clock is not None and self.clock.virtual and self._ports:
            self.settle()
        self._advance(t)

    def _advance(self, t: float, *, latched_encoders: bool = False) -> None:
        """The plant's sub-steps, then the faults and the devices' time-driven work.

        With ``latched_encoders`` the encoder requests are handled between the sub-steps and the
        faults, from the state latched before the sub-steps (:meth:`step_to`).
        """
        disconnect: list[PtySim] = []
        with self.lock:
            plant = self.plant
            dt = t - plant.t
            if dt <= 0:
                return
            if latched_encoders:
                self.encoders.latch()
            w0 = time.perf_counter()
            n = max(1, math.ceil(dt / self._h_max - 1e-9))
            h = dt / n
            od, ve = self.odrive, self.vesc
            if self.timed:
                # Timed links: the drive's frames arrive, and its cyclic messages fall due,
                # between the sub-steps too.
                step = plant.step
                service = od.service
                for i in range(n):
                    if i:
                        service(plant.t)
                    step(h, od.motor_current(h), ve.rotor_current(h))
            else:
                plant.steps(n, h, od.motor_current, ve.rotor_current)
            plant.t = t
            w1 = time.perf_counter()
            self.time_plant_s += w1 - w0
            if latched_encoders:
                w1 = self._pump_latched_encoders(w1)
            schedule = self.schedule
            if schedule.next_t <= t + 1e-12:  # an edge is due (else no call)
                for spec, edge in schedule.due(t):
                    self._fault_log.append((t, spec, edge))
                    sim = self._apply_fault(spec, edge)
                    if sim is not None:
                        disconnect.append(sim)
            od.after_advance(t)
            ve.after_advance(t, dt)
            self.encoders.after_advance(t)
            if self.timed:
                ve.deliver_due(t)
                self.encoders.deliver_due(t)
            self.ticks += 1
            self.time_devices_s += time.perf_counter() - w1
        for sim in disconnect:
            sim.disconnect()

    def _apply_fault(self, spec: FaultSpec, edge: FaultEdge) -> PtySim | None:
        k = spec.kind
        if k in ("can-drop", "can-delay", "odrive-error", "odrive-disarm"):
            self.odrive.apply_fault(spec, edge)
        elif k in ("encoder-checkbit", "encoder-missing", "encoder-jump"):
            self.encoders.apply_fault(spec, edge)
        elif k == "vesc-fault":
            self.vesc.apply_fault(spec, edge)
        elif k == "rotor-stall":
            self.plant.rotor_locked = edge == "start"
            if edge == "start":
                self.plant.set_state(Omega=0.0)
        elif k == "serial-disconnect" and edge == "start":
            return self._sim(str(spec.value))
        return None

    def _realtime(self) -> None:
        clk = self.clock
        if clk is None:  # pragma: no cover - only started with a clock
            return
        period = 1.0 / self.params.realtime_rate_hz
        t0 = clk.now()
        with self.lock:
            self.plant.t = max(self.plant.t, t0)
        try:
            while not self._rt_stop.is_set():
                self.advance_to(clk.now())
                self._rt_stop.wait(period)
        except BaseException as err:  # stored; check() raises it
            self._error = err

    def check(self) -> None:
        """Raise the first exception of a background thread, if any.

        Raises:
            HardwareError: Naming the thread's exception (chained).
        """
        if self._error is None and self.vesc.error is None and self.encoders.error is None:
            return  # every tick: no tuple of pairs to build
        for what, err in (("advance thread", self._error), ("vesc simulator", self.vesc.error),
                          ("encoder simulator", self.encoders.error)):
            if err is not None:
                raise HardwareError(f"mock rig: {what} failed: {err!r}") from err

    # -- inspection --------------------------------------------------------------------------

    @property
    def t(self) -> float:
        """Plant time [s]."""
        return self.plant.t

    def truth(self) -> Truth:
        """A snapshot of the plant (for logging beside the measurements, and tests)."""
        with self.lock:
            return self.plant.truth()

    def row_truth(self) -> tuple[float, float, float, float, float, float]:
        """(θ, θ̇, γ, γ̇, Ω, M_x) of :meth:`truth`, for a telemetry row (:meth:`Plant.row_truth`)."""
        with self.lock:
            return self.plant.row_truth()

    @property
    def fault_log(self) -> list[tuple[float, FaultSpec, FaultEdge]]:
        """Fault edges applied so far: (rig time, spec, start/end)."""
        return list(self._fault_log)

    def release_pendulum(self) -> bool:
        """Open the pendulum's release latch (a free pendulum falls from where it was held).

        Returns True when the pendulum was latched (see :meth:`Plant.release_pendulum`).
        """
        with self.lock:
            return self.plant.release_pendulum()

    def set_state(self, **values: float) -> None:
        """Overwrite plant state entries (``gamma``, ``Omega`` ...), e.g. to start at speed."""
        with self.lock:
            self.plant.set_state(**values)

    @property
    def rotor_speed_rad_s(self) -> float:
        """Ω (truth)."""
        return self.plant.x[OMEGA]
