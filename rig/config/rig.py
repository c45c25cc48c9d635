"""The rig profile: its sections put together, and the backend (``[backend]``).

``kind = "hardware"`` (the real buses of the sections) or ``kind = "mock"`` (the mock's plant and
simulators, :mod:`rig.config.mock`, with what the rest of the profile says filled in).
"""

from __future__ import annotations

import copy
import math
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import Field, ValidationError, model_validator

from rig.config.fields import FieldError
from rig.config.identify import IdentifiedSection, IdentifySection
from rig.config.loading import _field_error, _first_error, validate
from rig.config.mock import EncoderMount, MockRigParams
from rig.config.sections import (
    CmgSection,
    DriveSection,
    EncoderSection,
    EscSection,
    LimitsSection,
    LoopSection,
    PendulumSection,
    SequenceSection,
    _Model,
)
from rig.errors import ConfigError

if TYPE_CHECKING:
    from rig.config.experiment import BalanceSection


class HardwareConfig(_Model):
    """``[backend] kind = "hardware"``: the real buses and ports of the other sections.

    Attributes:
        kind: The discriminator.
    """

    kind: Literal["hardware"] = "hardware"


#: Where the profile's mock differs from the simulators' own defaults (``MockRigParams()``, the
#: paper's rig): the gimbal friction of ``rig-mock.toml``. A geared gimbal drive has friction of a
#: few per cent of its rated torque; with 0.15 N m SW at rest on the anti-saturation singularity
#: stays there under sensor noise, as the paper's SW run did (Fig. 6).
MOCK_PROFILE_DEFAULTS: dict[str, Any] = {
    "plant": {"gimbal": {"coulomb_nm": 0.15, "viscous_nm_s_rad": 0.02}},
}


#: The mock's gimbal motor inertia when its table does not say (``GimbalDriveParams``).
_DEFAULT_MOTOR_INERTIA = MockRigParams().plant.gimbal.motor_inertia_kg_m2


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``extra`` on top, tables merged key by key (``extra`` wins)."""
    out = copy.deepcopy(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


class MockConfig(MockRigParams):
    """``[backend] kind = "mock"``: the device simulators and the physics of the mock.

    The fields of :class:`~rig.config.mock.MockRigParams` (plant, ODrive, VESC, encoders,
    serial links, faults …) plus the seed, with :data:`MOCK_PROFILE_DEFAULTS` where the shipped
    mock differs from the simulators' defaults. What the rest of the rig profile already says
    (Table I inertias, gear ratio, node id, firmware, pole pairs, encoder addresses, the loop
    period) is filled in from it (:meth:`RigProfile.mock_rig_params`); a value given here wins.

    Attributes:
        kind: The discriminator.
        seed: Seed of the simulators' noise (``--seed`` overrides it).
        plant_from: ``profile`` (the plant of this table and the profile's sections),
            ``identified`` (the rig profile's ``[identified]`` values, ``rig identify``'s, win
            over both, so the mock becomes a twin of the identified rig:
            :meth:`~rig.config.identify.IdentifiedSection.plant_overrides`; an error without
            ``[identified]``), or ``auto``: ``identified`` when the profile has the section,
            else ``profile`` (so ``--backend mock`` on an identified hardware profile runs its
            twin).
        encoder_mount: How the simulated gimbal encoder is really mounted (its reading at the
            plant's γ = 0 and its sign), whatever ``[encoder]`` believes.
        steady_start: The plant starts at the rotor's steady speed (``cmg.Omega_rad_s``) and
            the experiment's start angle, so the run skips the spin-up (``rig sweep
            --steady-start``; set by :meth:`RigProfile.with_steady_start`, recorded in the
            manifest with the rest of the profile). Mock only.
        steady_start_hold_s: With the steady start, how much longer than the experiment's
            settle time the gimbal is held at the start angle before the profile. A full
            spin-up holds it there for ~8 s, which lets it settle into its friction; SW at the
            anti-saturation singularity stays locked after that, and after a 3 s hold, but
            escapes after 0.3 s (the gimbal still creeping at 2e-4 rad/s).
        devices: Where the simulators and the plant run: ``inprocess`` (in the control
            process: the clock's hook advances them) or ``process`` (a child process of their
            own, real time only: :mod:`rig.mock.process`; ``rig run --devices``).
    """

    kind: Literal["mock"] = "mock"
    seed: int = Field(0, ge=0, lt=2**32)
    plant_from: Literal["auto", "profile", "identified"] = "auto"
    encoder_mount: EncoderMount = EncoderMount()
    steady_start: bool = False
    steady_start_hold_s: float = Field(3.0, ge=0, le=60)
    devices: Literal["inprocess", "process"] = "inprocess"

    @model_validator(mode="before")
    @classmethod
    def _profile_defaults(cls, data: Any) -> Any:
        if isinstance(data, dict):
            plant = data.get("plant", {})
            if isinstance(plant, dict) and isinstance(plant.get("gimbal", {}), dict):
                return _merge(MOCK_PROFILE_DEFAULTS, data)
        return data


BackendConfig = Annotated[HardwareConfig | MockConfig, Field(discriminator="kind")]
#: The backends a rig profile can name.
BACKEND_KINDS = ("hardware", "mock")


class RigProfile(_Model):
    """A rig profile: everything about the hardware (or the mock of it).

    Attributes:
        name: A short name shown in logs (:func:`load_rig`: the file's name without ``rig-``
            when the profile does not say).
        backend: ``mock`` (device simulators and a plant) or ``hardware`` (real buses).
        cmg: Table I physical parameters.
        limits: Hard limits.
        drive: The gimbal drive (ODrive, CAN).
        esc: The rotor ESC (VESC, UART).
        encoder: The absolute encoder(s) (AMT21, RS-485).
        loop: The control loop.
        sequence: Time limits and thresholds of the run's phases.
        pendulum: The pendulum: clamped or free, its parameters, its encoder, its limits.
        identify: The budget of ``rig identify`` (:mod:`rig.config.identify`).
        identified: What ``rig identify`` found (None: nothing yet).
        backend: Which backend, and its settings (``kind`` = ``hardware`` or ``mock``).
    """

    name: str = Field("mock", min_length=1, max_length=64)
    backend: BackendConfig = MockConfig()
    cmg: CmgSection = CmgSection()
    limits: LimitsSection = LimitsSection()
    drive: DriveSection = DriveSection()
    esc: EscSection = EscSection()
    encoder: EncoderSection = EncoderSection()
    loop: LoopSection = LoopSection()
    sequence: SequenceSection = SequenceSection()
    pendulum: PendulumSection = PendulumSection()
    identify: IdentifySection = IdentifySection()
    identified: IdentifiedSection | None = None

    @model_validator(mode="before")
    @classmethod
    def _old_backend_shape(cls, data: Any) -> Any:
        # Profiles written before the backend became a table: say how to write it now.
        if isinstance(data, dict):
            if isinstance(data.get("backend"), str):
                raise _field_error("backend", data["backend"],
                                   f'the backend is a table now: write [backend] with kind = '
                                   f'"{data["backend"]}" (see profiles/rig-mock.toml)')
            if "mock" in data:
                raise _field_error("mock", "{...}", 'the mock\'s settings moved to [backend] '
                                   '(kind = "mock"): rename [mock] to [backend] and [mock.x] to '
                                   '[backend.x]')
        return data

    @property
    def backend_kind(self) -> Literal["hardware", "mock"]:
        """``hardware`` or ``mock``."""
        return self.backend.kind

    def with_backend(self, kind: Literal["hardware", "mock"],
                     source: str = "command line: --backend mock") -> RigProfile:
        """This profile on another backend (``--backend``): that backend's defaults.

        Raises:
            ConfigError: The profile's other sections make no valid mock (names ``source``).
        """
        if kind == self.backend.kind:
            return self
        new = self.model_copy(update={"backend": MockConfig() if kind == "mock"
                                      else HardwareConfig()})
        new.mock_rig_params(source)
        return new

    def with_mock_run(self, seed: int | None, faults: list[str]) -> RigProfile:
        """This (mock) profile with the command line's seed and extra faults.

        Raises:
            ConfigError: A fault is invalid (the message names it).
        """
        b = self.backend
        if not isinstance(b, MockConfig) or (seed is None and not faults):
            return self
        data = b.model_dump(exclude_unset=True)
        if seed is not None:
            data["seed"] = seed
        if faults:
            data["faults"] = [*b.faults, *faults]
        new = self.model_copy(update={"backend": validate(MockConfig, data, "command line")})
        new.mock_rig_params("command line")
        return new

    def with_pendulum_experiment(self, balance: BalanceSection | None,
                                 source: str = "experiment profile",
                                 duration_s: float = math.inf) -> RigProfile:
        """This profile for an experiment on the free pendulum (``balance``: its table).

        On the mock, the release angle and the pushes go to the plant (the latch holds it at
        θ0; the pushes are timed from the release); a push that would begin after the profile
        (``duration_s``, e.g. shortened by ``--duration``) is left out.

        Raises:
            ConfigError: The pendulum is clamped or has no encoder (one line, before anything
                moves), or the merged mock parameters are invalid.
        """
        if balance is None:
            return self
        if not self.pendulum.free:
            raise ConfigError(f"{source}: needs a free pendulum, and rig profile {self.name!r} "
                              "has it clamped ([pendulum] free = false); use a rig profile with "
                              "free = true and its end stops fitted (e.g. rig-mock-free)")
        if self.encoder.pendulum_address is None:
            raise ConfigError(f"{source}: needs the pendulum encoder, and rig profile "
                              f"{self.name!r} has none ([encoder] pendulum_address)")
        b = self.backend
        if not isinstance(b, MockConfig):
            return self
        data = b.model_dump(exclude_unset=True)
        pend = data.setdefault("plant", {}).setdefault("pendulum", {})
        pend["theta0_rad"] = balance.release_angle_rad
        pend["pushes"] = [p.model_dump() for p in balance.pushes if p.at_s < duration_s]
        new = self.model_copy(update={"backend": validate(MockConfig, data, source)})
        new.mock_rig_params(source)
        return new

    def with_steady_start(self, start_angle_rad: float,
                          source: str = "command line: --steady-start") -> RigProfile:
        """This (mock) profile with the plant at the steady rotor speed and the start angle.

        The mock's initial state becomes γ = ``start_angle_rad`` at rest and Ω =
        ``cmg.Omega_rad_s``; the session then finds the rotor steady and skips the spin-up's
        ramp (``backend.steady_start``, which the manifest records).

        Raises:
            ConfigError: The profile is not on the mock, or the merged parameters are invalid.
        """
        b = self.backend
        if not isinstance(b, MockConfig):
            raise ConfigError(f"{source}: the steady start is the mock's only (rig profile "
                              f"{self.name!r} is on kind = {b.kind!r})")
        data = b.model_dump(exclude_unset=True)
        data["steady_start"] = True
        initial = data.setdefault("plant", {}).setdefault("initial", {})
        initial.update(gamma_rad=start_angle_rad, gamma_dot_rad_s=0.0,
                       omega_rad_s=self.cmg.Omega_rad_s)
        new = self.model_copy(update={"backend": validate(MockConfig, data, source)})
        new.mock_rig_params(source)
        return new

    def drive_torque_constant_nm_a(self) -> float | None:
        """The drive's motor torque constant: the profile's, else on the mock its motor's."""
        if self.drive.torque_constant_nm_a is not None:
            return self.drive.torque_constant_nm_a
        if isinstance(self.backend, MockConfig):
            return self._merged_mock().plant.gimbal.motor_kt_nm_a
        return None

    def mock_rig_params(self, source: str = "rig profile") -> MockRigParams:
        """The mock rig's parameters: the ``[backend]`` table tied to the rest of the profile.

        What the profile's sections say (Table I inertias, gear ratio, the drive's torque limit,
        node id, firmware, watchdog, pole pairs, encoder addresses, resolution and echo, the
        pendulum encoder's offset, the loop period) is filled in, so that the two cannot
        disagree, unless the table says otherwise (the gimbal encoder's mounting is the mock's
        own: ``encoder_mount``). Checked when the profile is validated, so a bad merge is a
        load error.

        Args:
            source: The file (or "command line") named by an error.

        Raises:
            ConfigError: The backend is not the mock, or the merged parameters are invalid
                (one line naming ``backend.<key>``).
        """
        try:
            return self._merged_mock()
        except FieldError as err:
            raise ConfigError(f"{source}: key {err.field} = {err.value!r}: {err.allowed}") from err

    def _merged_mock(self) -> MockRigParams:
        p, b = self, self.backend
        if not isinstance(b, MockConfig):
            raise FieldError("backend.kind", b.kind, "the mock's parameters need kind = "
                             '"mock"')
        derived: dict[str, Any] = {
            "tick_s": 1.0 / p.loop.rate_hz,
            "plant": {
                "cmg": {"J_Ws": p.cmg.J_Ws, "J_Ts": p.cmg.J_Ts, "J_Tt": p.cmg.J_Tt,
                        "J_Tg": p.cmg.J_Tg},
                "gimbal": {"gear_ratio": p.drive.gear_ratio} | (
                    {} if p.drive.torque_constant_nm_a is None
                    else {"motor_kt_nm_a": p.drive.torque_constant_nm_a}),
                "rotor": {"pole_pairs": p.esc.pole_pairs, "coulomb_nm": p.cmg.rotor_coulomb_nm,
                          "viscous_nm_s_rad": p.cmg.rotor_viscous_nm_s_rad,
                          "kt_nm_a": p.identify.rotor_kt_nm_a},
                "pendulum": _pendulum_params(p.pendulum),
            },
            "odrive": {"node_id": p.drive.node_id, "firmware": p.drive.firmware,
                       "torque_limit_nm": p.drive.motor_torque_max_nm,
                       "watchdog_timeout_s": p.drive.watchdog_timeout_s},
            "encoders": {
                "echo": p.encoder.echo,
                "encoders": [{"address": p.encoder.gimbal_address, "bits": p.encoder.bits,
                              "measures": "gimbal",
                              # The part as mounted, not as the profile believes it is.
                              "offset_rad": b.encoder_mount.offset_rad,
                              "direction": b.encoder_mount.direction}]
                + ([{"address": p.encoder.pendulum_address, "bits": p.encoder.bits,
                     "measures": "pendulum",
                     "offset_rad": -p.pendulum.encoder_direction * p.pendulum.encoder_offset_rad,
                     "direction": p.pendulum.encoder_direction}]
                   if p.encoder.pendulum_address is not None else []),
            },
        }
        # The [backend] table wins where it says something (e.g. a different initial state),
        # except that it cannot clamp a pendulum the rig profile says is free. (It may free the
        # mock's pendulum from t = 0 for the plant's own tests; the experiments on the free
        # pendulum go by [pendulum] free.)
        extra = b.model_dump(exclude_unset=True,
                             exclude={"kind", "seed", "plant_from", "encoder_mount",
                                      "steady_start", "steady_start_hold_s", "devices"})
        held = extra.get("plant", {}).get("pendulum", {}).get("held")
        if held is True and p.pendulum.free:
            raise FieldError("backend.plant.pendulum.held", held,
                             "contradicts pendulum.free = true: say whether the pendulum is "
                             "free in [pendulum] free")
        data = _merge(derived, extra)
        if b.plant_from == "identified" or (b.plant_from == "auto"
                                            and p.identified is not None):
            if p.identified is None:
                raise FieldError("backend.plant_from", b.plant_from,
                                 "needs an [identified] section (run rig identify gimbal|rotor "
                                 'first), or plant_from = "profile"')
            gim = data["plant"].get("gimbal", {})
            data = _merge(data, {"plant": p.identified.plant_overrides(
                float(gim.get("gear_ratio", p.drive.gear_ratio)),
                float(gim.get("motor_inertia_kg_m2", _DEFAULT_MOTOR_INERTIA)))})
        try:
            return MockRigParams.model_validate(data)
        except ValidationError as err:
            key, value, allowed = _first_error(err, MockRigParams)
            raise FieldError(f"backend.{key}", value, allowed) from None

    @model_validator(mode="after")
    def _cross(self) -> RigProfile:
        drive_max = self.drive.gear_ratio * self.drive.motor_torque_max_nm
        if self.limits.u_max_nm > drive_max + 1e-9:
            raise _field_error(
                "limits.u_max_nm", self.limits.u_max_nm,
                f"is above what the drive allows: gear_ratio × motor_torque_max_nm = "
                f"{drive_max:g} N m",
            )
        if (self.drive.control_mode == "velocity" and self.drive.torque_constant_nm_a is None
                and self.backend.kind == "hardware"):
            raise _field_error(
                "drive.torque_constant_nm_a", None,
                "must be set (N m/A, as configured on the drive) with control_mode = "
                "\"velocity\": the drive's current limit is what holds limits.u_max_nm there")
        ticks = self.loop.rate_hz / self.esc.poll_rate_hz
        if abs(ticks - round(ticks)) > 1e-9:
            raise _field_error("esc.poll_rate_hz", self.esc.poll_rate_hz,
                               f"must divide loop.rate_hz = {self.loop.rate_hz:g}")
        if not (self.limits.rotor_speed_min_rad_s < self.cmg.Omega_rad_s
                < self.limits.rotor_speed_max_rad_s):
            raise _field_error(
                "cmg.Omega_rad_s", self.cmg.Omega_rad_s,
                f"must lie inside the rotor speed window ({self.limits.rotor_speed_min_rad_s:g}, "
                f"{self.limits.rotor_speed_max_rad_s:g}) rad/s",
            )
        if self.loop.stall_max_s >= self.drive.watchdog_timeout_s:
            raise _field_error("loop.stall_max_s", self.loop.stall_max_s,
                               f"must be below drive.watchdog_timeout_s = "
                               f"{self.drive.watchdog_timeout_s:g} s (a stall stops the run "
                               "before the drive's watchdog idles the axis)")
        if self.loop.stall_max_s < 1.0 / self.loop.rate_hz:
            raise _field_error("loop.stall_max_s", self.loop.stall_max_s,
                               f"must be at least one loop period ({1.0 / self.loop.rate_hz:g} s)")
        if self.drive.stale_after_s < 1.0 / self.loop.rate_hz:
            raise _field_error("drive.stale_after_s", self.drive.stale_after_s,
                               f"must be at least one loop period ({1.0 / self.loop.rate_hz:g} s)")
        if self.identify.torque_nm > self.limits.u_max_nm + 1e-9:
            raise _field_error("identify.torque_nm", self.identify.torque_nm,
                               f"must be at most limits.u_max_nm = {self.limits.u_max_nm:g}")
        if self.identify.rotor_speed_rad_s > self.limits.rotor_speed_max_rad_s:
            raise _field_error("identify.rotor_speed_rad_s", self.identify.rotor_speed_rad_s,
                               "must be at most limits.rotor_speed_max_rad_s = "
                               f"{self.limits.rotor_speed_max_rad_s:g}")
        if isinstance(self.backend, MockConfig):
            self._merged_mock()  # the backend's parameters, checked now, not at the run
        return self


def _pendulum_params(p: PendulumSection) -> dict[str, Any]:
    """The mock plant's pendulum from the rig profile's ``[pendulum]``.

    A clamped pendulum keeps the mock's held pendulum (the values do not enter its physics); a
    free one waits on the release latch at its start angle until the run releases it.
    """
    out: dict[str, Any] = {"held": not p.free, "mass_kg": p.mass_kg, "com_m": p.com_m,
                           "inertia_kg_m2": p.inertia_kg_m2,
                           "viscous_nm_s_rad": p.viscous_nm_s_rad}
    if p.free:
        out.update(latched=True, stop_rad=p.stop_rad)
    return out


