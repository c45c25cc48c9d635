"""What ``rig run experiment`` and ``rig check`` were asked for: the options, validated once.

:class:`RunOptions` and :class:`CheckOptions` are the command line's options as one model each
(the ``--backend`` check is written once, in :class:`_BackendOptions`); every bad value becomes
one :class:`~rig.errors.ConfigError` line ``command line: --option = value: allowed: …`` (exit
code 2). :class:`RunRequest` is what the runner needs: the loaded profiles, the rig profile
already on the chosen backend, with the mock's seed and faults from the command line.
"""

from __future__ import annotations

import ipaddress
import math
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Self

from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from rig.config import (
    BACKEND_KINDS,
    CONTROLLERS,
    ExperimentProfile,
    RigProfile,
    load_experiment,
    load_rig,
)
from rig.config.experiment import law_name_ok, laws_allowed
from rig.errors import ConfigError
from rig.telemetry.linger import lingers

BackendKind = Literal["hardware", "mock"]


class _OptionError(ValueError):
    """An option's value is not allowed (the message is the whole line after "command line: ")."""


#: What ``--bind`` takes, for its error line.
BIND_ALLOWED = ("allowed: a loopback address (127.0.0.1, ::1, localhost), 0.0.0.0 or :: (every "
                "interface), or an IP address of one of this machine's interfaces")


def bind_address(value: str) -> str:
    """The IP address ``--bind value`` names (``localhost`` is 127.0.0.1).

    rerun's ``--bind`` takes an IP address only, and binding to an address this machine does
    not have fails once the run has begun; both are checked here, before any run. An address
    other than loopback or a wildcard must be one the OS lets us bind to (a socket on port 0).

    Raises:
        ValueError: One line naming the value and what is allowed (an ``_OptionError``).
    """
    text = value.strip()
    if not text:
        raise _OptionError(f"--bind = {value!r}: give an address, e.g. 127.0.0.1")
    if text.lower() in ("localhost", "localhost."):
        return "127.0.0.1"  # what `localhost` means to a user; rerun would refuse the name
    try:
        addr = ipaddress.ip_address(text)
    except ValueError:
        raise _OptionError(f"--bind = {value!r}: not an IP address; {BIND_ALLOWED}") from None
    if addr.is_loopback or addr.is_unspecified:
        return str(addr)
    if addr.is_multicast:
        raise _OptionError(f"--bind = {value!r}: a multicast address; {BIND_ALLOWED}")
    family = socket.AF_INET6 if addr.version == 6 else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.bind((str(addr), 0))
    except OSError as err:
        raise _OptionError(f"--bind = {value!r}: not an address of this machine "
                           f"({err.strerror}); {BIND_ALLOWED}") from None
    return str(addr)


def view_address(bind: str, port: int | None) -> str:
    """``rig view``'s ``--bind`` and ``--port``, checked as ``rig run``'s ``--bind`` is.

    Raises:
        ConfigError: One line naming the option, its value and what is allowed (exit 2).
    """
    try:
        address = bind_address(bind)
    except _OptionError as err:
        raise ConfigError(f"command line: {err}") from None
    if port is not None and not 1 <= port <= 65535:
        raise ConfigError(f"command line: --port = {port}: allowed: 1 <= port <= 65535")
    return address


def bind_warning(bind: str) -> str | None:
    """What to tell the user about a viewer listening on ``bind``; None on loopback.

    Args:
        bind: An address :func:`bind_address` accepted.
    """
    text = bind.strip()
    if text.lower() in ("localhost", "localhost."):
        return None
    try:
        addr: ipaddress.IPv4Address | ipaddress.IPv6Address | None = ipaddress.ip_address(text)
    except ValueError:
        addr = None
    if addr is not None and addr.is_loopback:
        return None
    where = ("every network interface: anyone who can reach this machine"
             if addr is not None and addr.is_unspecified
             else "not loopback: anyone who can reach that address")
    return (f"the live viewer listens on {bind} ({where} can watch the run and read its data, "
            "with no password); the default --bind 127.0.0.1 keeps it on this machine")


class _BackendOptions(BaseModel):
    """Options every command that opens a backend has.

    Attributes:
        rig: Rig profile name or path.
        backend: ``mock`` or ``hardware`` (overrides the profile), or None.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    rig: str = "mock"
    backend: str | None = None

    @model_validator(mode="after")
    def _backend_known(self) -> Self:
        if self.backend is not None and self.backend not in BACKEND_KINDS:
            raise _OptionError(f"--backend = {self.backend!r}: allowed: "
                               f"{', '.join(sorted(BACKEND_KINDS))}")
        return self

    @classmethod
    def parse(cls, **values: Any) -> Self:
        """Validate the options.

        Raises:
            ConfigError: One line naming the option, its value and what is allowed.
        """
        try:
            return cls(**values)
        except ValidationError as err:
            e = err.errors(include_url=False)[0]
            inner = (e.get("ctx") or {}).get("error")
            if isinstance(inner, _OptionError):
                raise ConfigError(f"command line: {inner}") from err
            loc = ".".join(str(p) for p in e.get("loc", ()))
            raise ConfigError(f"command line: --{loc.replace('_', '-')} = {e.get('input')!r}: "
                              f"{e.get('msg', 'invalid')}") from err

    def load_rig(self) -> RigProfile:
        """The rig profile, on the backend ``--backend`` names (else the profile's own).

        Raises:
            ConfigError: The profile is missing or invalid.
        """
        prof, path = load_rig(self.rig)
        if self.backend is None:
            return prof
        kind: BackendKind = "mock" if self.backend == "mock" else "hardware"
        return prof.with_backend(kind, f"{path} with --backend {kind}")


class CheckOptions(_BackendOptions):
    """``rig check``'s options."""


class RunOptions(_BackendOptions):
    """``rig run experiment``'s options (see ``rig run experiment --help``).

    Attributes:
        experiment: Experiment profile name or path.
        controller: A law (built-in, a plugin's entry-point name, or ``module:Class``),
            ``all`` (the built-in laws), or None (the profile's list).
        lockstep: True/False (``--lockstep``/``--realtime``), or None (lockstep unless a live
            viewer is asked for).
        duration: Profile duration, s, or None (the profile's).
        seed: The mock's seed, or None (the profile's).
        out: Parent folder of the run folders.
        view: The native live viewer.
        serve: The served web viewer.
        bind: The address the live viewer listens on (see :func:`bind_address`).
        faults: Faults to inject on the mock (``kind@t[:value]``).
        linger: ``--linger``/``--no-linger``: keep serving after the runs (None: only on a
            terminal, :func:`rig.telemetry.linger.lingers`).
        devices: ``--devices``: the mock's devices in the control process or in their own
            (None: the rig profile's ``[backend] devices``).
    """

    experiment: str
    controller: str | None = None
    lockstep: bool | None = None
    duration: float | None = None
    seed: int | None = None
    out: Path = Path("logs")
    view: bool = False
    serve: bool = False
    bind: str = "127.0.0.1"
    faults: tuple[str, ...] = ()
    linger: bool | None = None
    devices: Literal["inprocess", "process"] | None = None

    @model_validator(mode="after")
    def _values(self) -> Self:
        c = self.controller
        if c is not None and c != "all" and not law_name_ok(c):
            raise _OptionError(f"--controller = {c!r}: {laws_allowed('all')}")
        if c is not None and c != "all" and c not in CONTROLLERS:
            from rig.control.plugins import resolve_law

            try:
                resolve_law(c)  # a plugin that does not load: one line, before anything
            except ConfigError as err:
                raise _OptionError(f"--controller = {c!r}: {err}") from err
        d = self.duration
        if d is not None and (math.isnan(d) or not 0 < d <= 600):
            raise _OptionError(f"--duration = {d}: allowed: 0 < duration <= 600 s")
        if self.seed is not None and not 0 <= self.seed < 2**32:
            raise _OptionError(f"--seed = {self.seed}: allowed: 0 <= seed < 2**32")
        if self.view and self.serve:
            raise _OptionError("--view and --serve: choose one")
        if self.linger is not None and not self.serve:
            raise _OptionError(f"--{'' if self.linger else 'no-'}linger: only with --serve (the "
                               "native viewer of --view stays open by itself)")
        bind_address(self.bind)
        return self

    def controllers(self, exp: ExperimentProfile) -> list[str]:
        """The laws to run, in order."""
        if self.controller is None:
            return list(exp.controllers)
        if self.controller == "all":
            return list(CONTROLLERS)
        return [self.controller]


def _with_devices(prof: RigProfile, devices: str | None, lockstep: bool | None) -> RigProfile:
    """The profile with ``--devices``; a process of their own only with a real-time clock.

    Raises:
        ConfigError: ``--devices`` on hardware, or devices in a process with ``--lockstep``.
    """
    b = prof.backend
    if devices is not None:
        if b.kind != "mock":
            raise ConfigError(f"command line: --devices = {devices!r}: only the mock backend "
                              "has simulated devices")
        prof = prof.model_copy(update={"backend": b.model_copy(update={"devices": devices})})
    if lockstep and getattr(prof.backend, "devices", "inprocess") == "process":
        where = ("command line: --devices = 'process'" if devices is not None
                 else f"rig profile {prof.name!r}: backend.devices = 'process'")
        raise ConfigError(f"{where} with --lockstep: devices in their own process run in real "
                          "time only; use --realtime, or --devices inprocess for lockstep")
    return prof


@dataclass
class RunRequest:
    """Everything one ``rig run experiment`` needs, validated.

    Attributes:
        experiment: The experiment profile.
        experiment_path: Where it came from.
        rig: The rig profile, on the chosen backend (the mock's seed and faults included).
        rig_path: Where it came from.
        controllers: The laws to run, in order.
        backend: The backend's kind.
        lockstep: Virtual time (mock only).
        duration_s: The profile's duration.
        seed: The mock's seed (recorded on hardware too, where nothing uses it).
        out: Parent folder of the run folders.
        view: Native live viewer.
        serve: Served web viewer.
        bind: Its address, an IP address (``localhost`` already 127.0.0.1).
        faults: The command line's faults (also in ``rig.backend.faults``).
        linger: Keep the served viewer serving after the runs, until Ctrl-C.
        keep: ``metrics``: the run folder gets only what its metrics and manifest need
            (``telemetry.arrows``, ``events.jsonl``): no ``recording.rrd``, no
            ``telemetry.parquet`` and no traffic logs (a sweep's ``--keep metrics``, which
            deletes the rest; lockstep only).
    """

    experiment: ExperimentProfile
    experiment_path: Path
    rig: RigProfile
    rig_path: Path
    controllers: list[str]
    backend: BackendKind
    lockstep: bool
    duration_s: float
    seed: int
    out: Path
    view: bool = False
    serve: bool = False
    bind: str = "127.0.0.1"
    faults: tuple[str, ...] = ()
    linger: bool = False
    keep: Literal["all", "metrics"] = "all"

    @classmethod
    def from_options(cls, opts: RunOptions) -> RunRequest:
        """Load the profiles and combine them with the options.

        Raises:
            ConfigError: A bad profile, or an option the chosen backend cannot take.
        """
        exp, exp_path = load_experiment(opts.experiment)
        _, rig_path = load_rig(opts.rig)
        rig_prof = opts.load_rig()
        kind = rig_prof.backend_kind
        if kind == "hardware" and opts.lockstep:
            raise ConfigError("command line: --lockstep: only the mock backend has virtual time")
        if kind == "hardware" and opts.faults:
            raise ConfigError("command line: --fault: fault injection needs the mock backend")
        from rig.config.faults import parse_fault

        for text in opts.faults:
            try:
                parse_fault(text)
            except ValueError as err:
                raise ConfigError(f"command line: --fault = {text!r}: {err}") from err
        rig_prof = rig_prof.with_mock_run(opts.seed, list(opts.faults))
        rig_prof = _with_devices(rig_prof, opts.devices, opts.lockstep)
        # fall / balance: a free pendulum with its encoder, or one line and exit 2, here.
        rig_prof = rig_prof.with_pendulum_experiment(
            exp.balance, f"experiment {str(exp_path)!r}",
            opts.duration if opts.duration is not None else exp.duration_s)
        controllers = opts.controllers(exp)
        from rig.experiments.law_adapter import check_gains

        check_gains(exp, rig_prof, str(exp_path), controllers)
        process = getattr(rig_prof.backend, "devices", "inprocess") == "process"
        lockstep = kind == "mock" and (opts.lockstep if opts.lockstep is not None
                                       else not (opts.view or opts.serve or process))
        seed = getattr(rig_prof.backend, "seed", 0) if opts.seed is None else opts.seed
        return cls(
            experiment=exp, experiment_path=exp_path, rig=rig_prof, rig_path=rig_path,
            controllers=controllers, backend=kind, lockstep=lockstep,
            duration_s=opts.duration if opts.duration is not None else exp.duration_s,
            seed=seed, out=opts.out, view=opts.view, serve=opts.serve,
            bind=bind_address(opts.bind),
            faults=opts.faults, linger=lingers(opts.linger, serve=opts.serve),
        )

    @classmethod
    def from_cli(cls, **options: Any) -> RunRequest:
        """:meth:`from_options` of :meth:`RunOptions.parse` (``faults`` may be a list).

        Raises:
            ConfigError: A bad option or profile.
        """
        if "faults" in options and options["faults"] is not None:
            options["faults"] = tuple(options["faults"])
        return cls.from_options(RunOptions.parse(**options))
