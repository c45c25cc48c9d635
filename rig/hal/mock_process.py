"""The mock backend with its devices in their own process (``[backend] devices = "process"``).

The same drivers as on hardware, and as :class:`~rig.hal.mock_backend.MockBackend`, but the
simulators and the plant run in a child process (:class:`~rig.mock.process.DeviceProcess`): the
ODrive driver gets a python-can ``udp_multicast`` bus on loopback
(:class:`~rig.mock.process_can.LoopbackCanBus`), the VESC and AMT21 drivers the driver ends of the
simulators' socket pairs (or ptys). Nothing of the mock runs on the control thread: no clock
hook, no serial pump, no catch-up; the child integrates the plant over the time that passes on
the shared clock. What the thread does per tick is what it does on the rig, plus a look at the
child's status word and the truth block (no system call).

Real time only: a lockstep clock is refused (one line, exit 2), as is ``serial_link =
"memory"``. The truth columns are the plant at the child's last advance (up to
``1 / realtime_rate_hz`` before the read); see :mod:`rig.mock.process`.
"""

from __future__ import annotations

import math
from typing import Literal

from rig.clock import Clock
from rig.config import MockConfig, RigProfile
from rig.errors import ConfigError
from rig.hal.base import BackendInfo, CheckResult, Command, Measurements
from rig.hal.mock_backend import mock_params
from rig.hal.rig_backend import DriverBackend, Transports
from rig.mock.process import DeviceProcess
from rig.telemetry.traffic import TrafficLog


class ProcessMockBackend(DriverBackend):
    """:class:`DriverBackend` whose links lead to a mock rig in a child process.

    Args:
        profile: The rig profile; its ``backend`` is a :class:`~rig.config.MockConfig` with
            ``devices = "process"``.
        clock: A real-time clock.
        traffic: Traffic log, or None.

    Raises:
        ConfigError: A lockstep clock, or ``serial_link = "memory"`` (one line each).
    """

    kind = "mock"

    def __init__(self, profile: RigProfile, clock: Clock,
                 traffic: TrafficLog | None = None) -> None:
        super().__init__(profile, clock, traffic)
        where = f"rig profile {profile.name!r}: backend.devices = 'process'"
        if clock.virtual:
            raise ConfigError(f"{where}: needs a real-time clock (--realtime, or a live viewer); "
                              "a lockstep run keeps the devices in its own process "
                              "(devices = 'inprocess')")
        self.params = mock_params(profile)
        link = self.params.serial_link
        if link == "memory":
            raise ConfigError(f"{where}: backend.serial_link = 'memory' cannot cross processes; "
                              "allowed: auto, socket, pty")
        #: ``socket`` (handed over) or ``pty`` (opened by path).
        self.serial_link: Literal["socket", "pty"] = "pty" if link == "pty" else "socket"
        self._frame_timestamps = not self.params.timing.ideal
        self.seed = profile.backend.seed if isinstance(profile.backend, MockConfig) else 0
        self.devices: DeviceProcess | None = None
        self._released = False
        nan = math.nan
        self._truth: list[float] = [nan] * 7

    @property
    def info(self) -> BackendInfo:
        """What this backend is; once open, what its devices' I/O thread runs under."""
        io = "" if self.devices is None else self.devices.io_scheduling
        return BackendInfo(
            kind="mock",
            description=("real drivers; byte-exact ODrive/VESC/AMT21 simulators and the plant in "
                         "a child process, CAN over udp_multicast on loopback, serial over "
                         f"{self.serial_link} pairs"),
            details={"seed": str(self.seed), "serial_link": self.serial_link,
                     "devices": "process", **({"devices_io": io} if io else {})},
            warnings=[f"the mock devices' I/O thread runs under {io}; on a machine with few "
                      "cores their frames can be late enough to stop the run: allow real-time "
                      "scheduling (an rtprio limit of 1 or more, limits.conf) to avoid it "
                      "(docs/performance-notes.md)"] if "not granted" in io else [],
        )

    def _open_transports(self) -> Transports:
        dev = DeviceProcess(self.params, seed=self.seed, clock=self.clock,
                            serial_link=self.serial_link, loop_cpu=self.profile.loop.cpu)
        self.devices = dev
        dev.start()
        p = self.profile
        dev.alive_every = max(1, round(p.loop.rate_hz / 5.0))
        bus = dev.can_bus()
        esc = dev.open_port("vesc", baudrate=p.esc.baudrate, timeout=0)
        enc = dev.open_port("encoder", baudrate=p.encoder.baudrate, timeout=0)
        return Transports(bus=bus, esc_port=esc, encoder_port=enc)

    def preflight(self) -> list[CheckResult]:
        """As on hardware, once more after 0.5 s if a check failed.

        The simulators answer on their own threads in their own process: on a loaded machine
        the host can hold them up past the preflight's short waits (50 ms for an encoder reply),
        which a device on its own hardware never is. A link that is really broken fails twice.
        """
        rows = super().preflight()
        if all(r.ok for r in rows):
            return rows
        self.clock.sleep_until(self.clock.now() + 0.5)
        return super().preflight()

    def read(self, m: Measurements) -> None:
        """As on hardware, after a look at the child's status; plus the plant's last truth.

        Raises:
            HardwareError: The child failed or ended (its reason).
        """
        dev = self.devices
        if dev is not None:
            dev.check()
            truth = dev.truth()
            if truth is not None:
                self._truth = truth
        super().read(m)
        if dev is not None and not (m.drive_link_ok and m.esc_link_ok and m.encoder_ok):
            # A link down or a reading missed: if the devices' process is gone, that is the
            # reason (its links broke with it), not the link that noticed first.
            dev.check_alive()
        tr = self._truth
        m.gamma_true, m.gamma_dot_true, m.Omega_true, m.M_true = tr[1], tr[2], tr[3], tr[4]
        m.theta_true, m.theta_dot_true = tr[5], tr[6]

    def write(self, cmd: Command) -> None:
        """As on hardware; the mock's release latch opens on the first ``pendulum_release``."""
        if cmd.pendulum_release and not self._released and self.devices is not None:
            self._released = True
            self.devices.release_pendulum()
        super().write(cmd)

    def _do_close(self) -> None:
        try:
            super()._do_close()
        finally:
            if self.devices is not None:
                self.devices.close()


__all__ = ["ProcessMockBackend"]
