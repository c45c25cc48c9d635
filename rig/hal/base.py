"""What a backend offers the control loop, whatever is behind it.

Lifecycle: :meth:`Backend.open` → :meth:`Backend.configure` → :meth:`Backend.arm` → per tick
:meth:`Backend.read` and :meth:`Backend.write` → :meth:`Backend.disarm` → :meth:`Backend.close`.
:meth:`Backend.close` is idempotent and safe to call from any state. When the loop itself
failed, :meth:`Backend.emergency_stop` does what it can (zero torque, idle, brake).

:class:`Measurements` and :class:`Command` are slotted records that the loop allocates once and
the backend fills (or reads) in place every tick: no new record per tick. (A backend may still
allocate small objects inside its drivers, e.g. a received CAN frame.) A safe stop goes through
the same :meth:`Backend.write` as every tick: it clears :attr:`Command.drive_enabled`, and the
backend idles the drive on that write.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Literal

from rig.errors import HardwareError

NAN = math.nan


@dataclass(slots=True)
class Measurements:
    """One tick's view of the rig, in SI units, gimbal side.

    Every sample carries its age (``now - receive time``) so the loop tells a fresh sample from
    a stale one; a ``nan`` sample (age ``inf``) was never received. The exceptions: ``theta``
    and ``theta_dot`` are 0 unless a pendulum encoder is fitted (the pendulum is clamped upright
    then), and the ``*_true`` fields are the mock's physics, NaN on hardware.

    Attributes:
        t: Clock time of the read, s.
        gamma: Gimbal angle from the absolute encoder, rad, 0 at the saturation singularity of a
            positive command, unwrapped (continuous across turns).
        gamma_drive: Gimbal angle from the drive's motor encoder, rad (relative; for checks).
        gamma_dot: Gimbal rate from the drive's velocity estimate, rad/s.
        Omega: Rotor speed from the ESC, rad/s (mechanical).
        torque_meas: The drive's torque estimate converted to the gimbal side, N m.
        torque_target: The drive's torque target converted to the gimbal side, N m.
        iq_a: Measured motor current (Iq), A.
        bus_v: Drive bus voltage, V.
        bus_a: Drive bus current, A.
        esc_v: ESC input voltage, V.
        esc_current_a: Rotor motor current, A.
        theta: Pendulum angle (0 upright) if a pendulum encoder is fitted, rad.
        theta_dot: Pendulum rate if known (the encoder's angle differentiated and low-passed),
            rad/s.
        age_theta_s: Age of ``theta`` and ``theta_dot`` (inf: no pendulum encoder, or never
            read).
        theta_ok: False if the last pendulum encoder read failed (or there is none).
        theta_errors: Consecutive pendulum encoder read failures.
        age_encoder_s: Age of ``gamma``.
        age_drive_s: Age of ``gamma_dot``.
        age_esc_s: Age of ``Omega``.
        age_heartbeat_s: Age of the drive's last heartbeat.
        drive_armed: True while the drive's axis is in closed-loop control.
        drive_state: The axis state's name (``CLOSED_LOOP_CONTROL``, ``IDLE`` …; ``UNKNOWN``
            before the first heartbeat), for messages.
        drive_error: Active axis error bits (0 = none).
        drive_error_text: ``drive_error`` by name (``MOTOR_FAILED|…``; empty when none).
        esc_fault: ESC fault code (0 = none).
        esc_fault_text: ``esc_fault`` by name (empty when none).
        encoder_ok: False if the last encoder read failed (missing reply or check bits).
        encoder_errors: Consecutive encoder read failures.
        drive_link_ok: False once the CAN link failed (bus-off, adapter gone).
        esc_link_ok: False once the ESC's serial link failed.
        link_error: The last link failure, for the log (empty when none).
        drive_fet_c: The drive's FET temperature, °C (NaN: not reported; 0.6 firmware only).
        drive_motor_c: The gimbal motor's temperature from the drive, °C (NaN: none).
        esc_fet_c: The ESC's MOSFET temperature, °C (NaN until a poll asked for it).
        esc_motor_c: The rotor motor's temperature from the ESC, °C (NaN: as above).
        gamma_true: Mock only: the plant's gimbal angle, rad (NaN on hardware).
        gamma_dot_true: Mock only: the plant's gimbal rate, rad/s.
        Omega_true: Mock only: the plant's rotor speed, rad/s.
        M_true: Mock only: the plant's moment on the CMG along x, N m.
        theta_true: Mock only: the plant's pendulum angle, rad.
        theta_dot_true: Mock only: the plant's pendulum rate, rad/s.
    """

    t: float = 0.0
    gamma: float = NAN
    gamma_drive: float = NAN
    gamma_dot: float = NAN
    Omega: float = NAN
    torque_meas: float = NAN
    torque_target: float = NAN
    iq_a: float = NAN
    bus_v: float = NAN
    bus_a: float = NAN
    esc_v: float = NAN
    esc_current_a: float = NAN
    theta: float = 0.0
    theta_dot: float = 0.0
    age_theta_s: float = math.inf
    theta_ok: bool = False
    theta_errors: int = 0
    age_encoder_s: float = math.inf
    age_drive_s: float = math.inf
    age_esc_s: float = math.inf
    age_heartbeat_s: float = math.inf
    drive_armed: bool = False
    drive_state: str = "UNKNOWN"
    drive_error: int = 0
    drive_error_text: str = ""
    esc_fault: int = 0
    esc_fault_text: str = ""
    encoder_ok: bool = False
    encoder_errors: int = 0
    drive_link_ok: bool = True
    esc_link_ok: bool = True
    link_error: str = ""
    drive_fet_c: float = NAN
    drive_motor_c: float = NAN
    esc_fet_c: float = NAN
    esc_motor_c: float = NAN
    gamma_true: float = NAN
    gamma_dot_true: float = NAN
    Omega_true: float = NAN
    M_true: float = NAN
    theta_true: float = NAN
    theta_dot_true: float = NAN


RotorMode = Literal["speed", "brake", "coast", "current"]


@dataclass(slots=True)
class Command:
    """What the loop asks of the rig this tick (gimbal side, SI units).

    Attributes:
        gimbal_mode: ``torque`` (send ``gimbal_torque_nm``) or ``velocity`` (send
            ``gimbal_velocity_rad_s`` to the drive's velocity loop, with ``gimbal_torque_nm`` as
            feed-forward).
        gimbal_torque_nm: Gimbal torque setpoint (already within the limits).
        gimbal_velocity_rad_s: Gimbal velocity setpoint.
        rotor_mode: ``speed`` (hold ``rotor_speed_rad_s``), ``brake`` (brake current),
            ``coast``, or ``current`` (drive the rotor at ``rotor_current_a``: ``rig identify
            rotor``).
        rotor_speed_rad_s: Rotor speed setpoint for ``speed`` mode.
        rotor_current_a: Rotor motor current for ``current`` mode, A (negative: braking).
        drive_enabled: False idles the gimbal drive on this write (after a zero setpoint); the
            safe stop clears it once the zero torque has gone out. The drive stays idle for the
            rest of the run.
        pendulum_release: True opens the pendulum's release latch (from the start of the
            profile on; the latch does not close again during a run).
    """

    gimbal_mode: Literal["torque", "velocity"] = "torque"
    gimbal_torque_nm: float = 0.0
    gimbal_velocity_rad_s: float = 0.0
    rotor_mode: RotorMode = "coast"
    rotor_speed_rad_s: float = 0.0
    rotor_current_a: float = 0.0
    drive_enabled: bool = True
    pendulum_release: bool = False


@dataclass(slots=True)
class CheckResult:
    """One row of the preflight table.

    Attributes:
        device: Which device or link.
        check: What was checked.
        ok: Whether it passed.
        detail: The value seen (firmware version, voltage, error name, ...).
    """

    device: str
    check: str
    ok: bool
    detail: str = ""


@dataclass(slots=True)
class BackendInfo:
    """What the backend is, for the manifest and the banner."""

    kind: str
    description: str
    details: dict[str, str] = field(default_factory=dict)
    #: What the user should know about this backend as it runs (one line each; the run prints
    #: them as warnings once the backend is open).
    warnings: list[str] = field(default_factory=list)


class Backend(ABC):
    """The one interface the control loop talks to.

    The base class owns the lifecycle state; a backend implements the ``_do_*`` steps.
    """

    def __init__(self) -> None:
        self._state: Literal["new", "open", "configured", "armed", "closed"] = "new"

    @property
    def state(self) -> str:
        """Lifecycle state: new, open, configured, armed or closed."""
        return self._state

    @property
    @abstractmethod
    def info(self) -> BackendInfo:
        """What this backend is."""

    def open(self) -> None:
        """Open buses and ports (and start simulators for the mock)."""
        self._require("new", "open")
        try:
            self._do_open()
        except BaseException:
            self.close()
            raise
        self._state = "open"

    def configure(self) -> None:
        """Put every device in the configuration the run needs (modes, rates, watchdog)."""
        self._require("open", "configure")
        self._do_configure()
        self._state = "configured"

    def arm(self) -> None:
        """Enter closed-loop control on the gimbal drive (zero setpoint first)."""
        self._require("configured", "arm")
        self._do_arm()
        self._state = "armed"

    def disarm(self) -> None:
        """Zero the gimbal setpoint and idle the drive (the runner's last step, outside the loop).

        Safe to call in any open state. Inside the loop, a safe stop idles the drive through
        :meth:`write` instead (:attr:`Command.drive_enabled`).
        """
        if self._state in ("armed", "configured", "open"):
            self._do_disarm()
            if self._state == "armed":
                self._state = "configured"

    def close(self) -> None:
        """Release every bus and port. Idempotent."""
        if self._state == "closed":
            return
        self._state = "closed"
        self._do_close()

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _require(self, state: str, action: str) -> None:
        if self._state != state:
            raise HardwareError(f"cannot {action} the backend in state {self._state!r}")

    def emergency_stop(self) -> None:
        """Best effort when the loop itself has failed: zero torque, idle the drive, brake.

        Never raises. The default idles the drive through :meth:`disarm`; a backend with a
        rotor brakes it too.
        """
        try:
            self.disarm()
        except Exception:  # noqa: BLE001 - an emergency stop must not raise
            pass

    @abstractmethod
    def preflight(self) -> list[CheckResult]:
        """Check that every device answers and is healthy; one row per check."""

    @abstractmethod
    def read(self, m: Measurements) -> None:
        """Fill ``m`` with this tick's measurements (non-blocking beyond explicit timeouts).

        A failing device does not raise here: its link flag, ages and error counters in ``m``
        say what failed, so the caller decides (and a safe stop can go on without it).
        """

    @abstractmethod
    def write(self, cmd: Command) -> None:
        """Send this tick's command (and feed the drive watchdog).

        With ``cmd.drive_enabled`` False the drive is idled on this write (once) and stays idle.
        Like :meth:`read`, a failing link is recorded in the next measurements, not raised.
        """

    @abstractmethod
    def service(self) -> None:
        """Slow housekeeping between ticks' hot work (ESC keep-alive and polls); cheap."""

    @abstractmethod
    def _do_open(self) -> None: ...

    @abstractmethod
    def _do_configure(self) -> None: ...

    @abstractmethod
    def _do_arm(self) -> None: ...

    @abstractmethod
    def _do_disarm(self) -> None: ...

    @abstractmethod
    def _do_close(self) -> None: ...
