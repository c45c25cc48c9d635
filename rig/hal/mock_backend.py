"""The mock backend: the same drivers as on hardware, talking to device simulators.

Only the wire and the hardware are replaced. The ODrive driver gets a python-can ``virtual`` bus
on the mock rig's unique channel; the VESC and AMT21 drivers get the driver ends of the
simulators' serial links (as :class:`~rig.mock.serial_sim.CountingSerial`, so that a lockstep run
can wait until every byte has been handled): in-process buffers in lockstep, socket pairs in real
time (``[backend] serial_link``). Behind the simulators the plant of :mod:`rig.mock.plant` is
advanced by the run clock's hook, on the loop's thread, in both modes. :meth:`MockBackend.read`
adds the plant's truth (γ, γ̇, Ω, M) to the measurements, which hardware leaves NaN.

The mock's parameters come from the rig profile's ``[backend]`` table (``kind = "mock"``,
:class:`~rig.config.MockConfig`); what the rig profile already says (Table I inertias, gear
ratio, the drive's torque limit, node id, firmware, watchdog, pole pairs, encoder address,
resolution and echo, the loop period) is filled in from it so that the two cannot disagree,
unless the table says otherwise.

This is the only module of ``rig`` outside ``rig/mock`` that imports :mod:`rig.mock`.
"""

from __future__ import annotations

from typing import Literal

from rig.clock import Clock
from rig.config import MockConfig, RigProfile
from rig.config.mock import MockRigParams
from rig.hal.base import BackendInfo, Command, Measurements
from rig.hal.rig_backend import DriverBackend, Transports
from rig.mock.rig import MockRig
from rig.telemetry.traffic import TrafficLog


def mock_params(profile: RigProfile) -> MockRigParams:
    """The mock rig's parameters: the profile's ``[backend]`` table, tied to the rest of it.

    :meth:`RigProfile.mock_rig_params <rig.config.RigProfile.mock_rig_params>` does the work;
    it already ran when the profile was validated, so a profile loaded from a file cannot fail
    here.

    Raises:
        ConfigError: The profile's backend is not the mock, or the merged table is invalid
            (names ``backend.<key>``).
    """
    return profile.mock_rig_params(f"rig profile {profile.name!r}")


class MockBackend(DriverBackend):
    """:class:`DriverBackend` whose links lead to a :class:`~rig.mock.rig.MockRig`.

    Args:
        profile: The rig profile; its ``backend`` is a :class:`~rig.config.MockConfig` (seed,
            faults, serial links, plant).
        clock: Lockstep (virtual: deterministic, the plant advances in the clock's hook) or
            real time.
        traffic: Traffic log, or None.

    Raises:
        ConfigError: The profile's backend is not the mock, or its table is invalid.
    """

    kind = "mock"

    def __init__(self, profile: RigProfile, clock: Clock,
                 traffic: TrafficLog | None = None) -> None:
        super().__init__(profile, clock, traffic)
        lockstep = clock.virtual
        if lockstep:
            # The clock hook settles the serial links before every tick, so a reply the encoder
            # simulator sent is already readable: the tick need not wait for one (and a missing
            # reply, e.g. an injected fault, costs no wall-clock time).
            self._encoder_timeout_s = 1e-4
        self.params = mock_params(profile)
        # Timed links: the simulator stamps each frame with the time it sampled and sent it,
        # on the loop's clock, as an adapter's hardware timestamps would; the drive's ages then
        # count from then, so the links' delays show in them (and in the stale checks).
        self._frame_timestamps = not self.params.timing.ideal
        self.seed = profile.backend.seed if isinstance(profile.backend, MockConfig) else 0
        self.lockstep = lockstep
        # The serial links (serial_link = "auto"): in-process buffers in lockstep (the same
        # bytes through the drivers' pyserial ports, without the kernel: on this virtual
        # machine the pty's system calls were most of a lockstep tick, and the settling needs
        # no waiting); socket pairs in real time, where a pty's bytes wait for the kernel's tty
        # worker, woken on the other CPU at every write (on a virtual machine up to a
        # millisecond late: replies missed their tick). "pty" keeps the real tty in lockstep.
        link = self.params.serial_link
        #: ``pty``, ``socket`` or ``memory``: how the serial simulators reach the drivers' ports.
        self.serial_link: Literal["pty", "socket", "memory"] = (
            ("memory" if lockstep else "socket") if link == "auto" else link)
        self.mock: MockRig | None = None
        nan = float("nan")
        self._truth: tuple[float, float, float, float] = (nan, nan, nan, nan)
        self._truth_theta: tuple[float, float] = (nan, nan)
        self._released = False
        #: Real time: how late a read or write may be before the plant catches up (half a
        #: period), and how often it did.
        self._late_s = 0.5 / profile.loop.rate_hz
        self.late_advances = 0

    @property
    def info(self) -> BackendInfo:
        """What this backend is."""
        return BackendInfo(
            kind="mock",
            description=(f"real drivers on a virtual CAN bus and {self.serial_link} pairs, "
                         "byte-exact ODrive/VESC/AMT21 simulators, CMG-on-pendulum physics"),
            details={"seed": str(self.seed), "serial_link": self.serial_link},
        )

    def _open_transports(self) -> Transports:
        # The mock rig is advanced from the run clock's hook in both modes: in lockstep at every
        # virtual tick (after the serial links have settled, so the run is deterministic); in
        # real time just before every deadline, on the loop's thread, so that the plant and the
        # cyclic CAN frames keep pace without a thread competing for the interpreter.
        # The serial simulators run without threads: their traffic is handled in the same hook
        # (in lockstep until every reply is readable, which makes the run deterministic; in real
        # time for what has arrived, the rest at the next tick).
        mock = MockRig(self.params, seed=self.seed, clock=None, serial_threads=False,
                       serial_link=self.serial_link)
        self.mock = mock
        mock.start()
        lockstep = self.lockstep
        # Real time: how long the hook may wait for requests still in the kernel (yielding the
        # CPU): 0.3 ms, at most a fifth of the period.
        budget = min(3e-4, 0.2 / self.profile.loop.rate_hz)

        def advance(t: float) -> None:
            if lockstep:
                # Handle the requests, advance the plant while the bytes cross the ptys, then
                # wait until every reply is readable (MockRig.step_to).
                mock.step_to(t)
            else:
                # Handle what has arrived, then advance the plant; the replies have until the
                # deadline.
                mock.pump(budget, strict=False, replies=False)
                # A late hook integrates up to now: the time that passed is physics.
                now = self.clock.now()
                mock.advance_to(now if now > t else t)
            # The truth for this tick's telemetry row, computed here, before the deadline, so
            # that the mock's bookkeeping does not count as the control loop's compute time.
            theta, theta_dot, gamma, gamma_dot, omega, m_x = mock.row_truth()
            self._truth = (gamma, gamma_dot, omega, float(m_x))
            self._truth_theta = (theta, theta_dot)

        self.clock.add_hook(advance)
        p = self.profile
        bus = mock.open_can_bus()
        esc = mock.open_port("vesc", baudrate=p.esc.baudrate, timeout=0)
        enc = mock.open_port("encoder", baudrate=p.encoder.baudrate, timeout=0)
        return Transports(bus=bus, esc_port=esc, encoder_port=enc)

    def _catch_up(self, mock: MockRig) -> None:
        """Real time: a tick late by more than half a period first integrates up to now.

        The plant was advanced (in the clock's hook) to the tick's deadline; a tick that starts
        late, or a write that comes late, finds the world further on, with the previous
        setpoint in force meanwhile, as on the rig (a late tick is physics, not a glitch).
        Lockstep never gets here. On-time ticks do not pay for it.
        """
        now = self.clock.now()
        if now - mock.t > self._late_s:
            mock.advance_to(now)
            self.late_advances += 1

    def read(self, m: Measurements) -> None:
        """As on hardware, after checking the simulators; plus the plant's truth.

        In real time, a late tick first integrates the plant up to now (:meth:`_catch_up`).
        """
        mock = self.mock
        if mock is not None:
            mock.check()
            if not self.lockstep:
                self._catch_up(mock)
        super().read(m)
        m.gamma_true, m.gamma_dot_true, m.Omega_true, m.M_true = self._truth
        m.theta_true, m.theta_dot_true = self._truth_theta

    def write(self, cmd: Command) -> None:
        """As on hardware; the mock's release latch opens on the first ``pendulum_release``."""
        if cmd.pendulum_release and not self._released and self.mock is not None:
            self._released = True
            self.mock.release_pendulum()
        if not self.lockstep and self.mock is not None:
            self._catch_up(self.mock)  # the previous setpoint was in force until now
        super().write(cmd)

    def _do_close(self) -> None:
        try:
            super()._do_close()
        finally:
            if self.mock is not None:
                self.mock.close()
