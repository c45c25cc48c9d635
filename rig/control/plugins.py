"""Allocation laws of your own: the law protocol, and finding a law by name (built-in or plugin).

A law is anything that satisfies :class:`LawProtocol`: it takes the measured state
(:class:`~rig.control.records.CmgState`) and the reference moment M_ref, and fills an
:class:`~rig.control.records.AllocationResult` with γ̇_ref (velocity mode), u (torque mode) and
its diagnostics. The built-in laws (:mod:`rig.control.laws`) are subclasses of
:class:`~rig.control.allocation.AllocationLaw`, which satisfies the protocol; a plugin may
subclass it too (and override its hooks), or implement the protocol from scratch.

A law is named in three ways (:func:`resolve_law`):

* a built-in name (:data:`~rig.control.laws.LAW_NAMES`: ``sw``, ``dsr``, ...);
* the name of an entry point in the group :data:`ENTRY_POINT_GROUP` (``cmg_rig.laws``) of an
  installed distribution, found with :mod:`importlib.metadata` (``rig list`` shows them);
* ``module:Class`` (``mypkg.laws:MyLaw``), imported as it is named.

What is named is a *law class*: ``cls(params, geometry)`` builds the law, or, if the class
declares its own parameters as a pydantic model in the class attribute ``Params``,
``cls(params, geometry, law_params)`` with a validated ``Params`` instance (from the experiment
profile's ``[controller.params.<law>]``). :func:`build_law` builds one and checks what it got;
every problem on the way is one :class:`~rig.errors.ConfigError` line (exit code 2).

The framework's guarantees around any law (the hard torque, power and rate limits, the checks
for NaN and inf, the safe stop when a law raises) are applied by the experiment runner
(``rig.experiments``), after the law: see ``docs/control.md``, "Your own law".
"""

from __future__ import annotations

import importlib
import importlib.metadata as md
import re
from dataclasses import dataclass
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel

from rig import __version__
from rig.control.geometry import CmgGeometry
from rig.control.laws import BUILTIN_LAWS, LAW_NAMES
from rig.control.params import ControlParams
from rig.control.records import AllocationResult, CmgState
from rig.errors import ConfigError

__all__ = [
    "ENTRY_POINT_GROUP",
    "LawProtocol",
    "LawSpec",
    "PluginEntry",
    "build_law",
    "installed_laws",
    "resolve_law",
]

FloatArray = npt.NDArray[np.float64]

#: The entry-point group plugin laws are registered in (``[project.entry-points."cmg_rig.laws"]``).
ENTRY_POINT_GROUP = "cmg_rig.laws"

#: ``module:Class``: a dotted module path, a colon, a dotted attribute path.
_TARGET = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")


@runtime_checkable
class LawProtocol(Protocol):
    """What the framework needs of an allocation law (stable: see ``docs/control.md``).

    Attributes:
        name: A short name, used in the law's own error messages.
        N: The number of CMGs the law was built for (1 on the rig).
        result: The law's own result record, the default ``out`` of :meth:`step`.
    """

    @property
    def name(self) -> str:
        """A short name, used in the law's own error messages."""
        ...

    @property
    def N(self) -> int:
        """The number of CMGs the law was built for."""
        ...

    @property
    def result(self) -> AllocationResult:
        """The law's own result record (``AllocationResult(N)``), reused every step."""
        ...

    def new_state(self) -> CmgState:
        """Return a state record for this law's N (the runner fills it every tick)."""
        ...

    def step(
        self, state: CmgState, M_ref: FloatArray, out: AllocationResult | None = None
    ) -> AllocationResult:
        """One step: from the measured state and M_ref (N·m, shape (3,)) to the commands.

        Args:
            state: Measured γ, γ̇, Ω (N,), ω, ω̇ (3,) and the profile time ``t``.
            M_ref: Reference moment on the CMG assembly, N·m, shape (3,).
            out: Record to fill; None: :attr:`result`.

        Returns:
            The filled record: at least ``gamma_dot_ref`` and ``u`` (the runner sends one of
            them, by the drive's mode), and whatever diagnostics the law has (the runner logs
            ``delta_O``, ``delta_sat``, ``delta_uns``, ``delta_SR``, ``w_sat_inv``, ``w_uns``
            and ``clipped``; NaN where a law has none).
        """
        ...


@dataclass(frozen=True)
class LawSpec:
    """A law class found by :func:`resolve_law`, with where it came from.

    Attributes:
        name: The name it was asked for by (``dsr``, ``dls``, ``mypkg.laws:MyLaw``).
        cls: The law class.
        kind: ``built-in``, ``entry-point`` or ``module``.
        target: ``module:Class`` of the class.
        origin: Where it came from, one line (``built-in``, ``entry point 'dls' of
            cmg-rig-custom-law 0.1.0``, ``module mypkg.laws``).
        Params: The pydantic model of the law's own parameters, or None.
        version: The version of what ships it: cmg-rig's for a built-in, the distribution's
            for an entry point, the module's ``__version__`` (if any) for ``module:Class``.
    """

    name: str
    cls: type[Any]
    kind: Literal["built-in", "entry-point", "module"]
    target: str
    origin: str
    Params: type[BaseModel] | None
    version: str | None = None

    @property
    def description(self) -> str:
        """The first line of the class's docstring (``rig list``)."""
        doc = (self.cls.__doc__ or "").strip()
        return doc.splitlines()[0].strip().rstrip(".") if doc else "(no description)"

    def describe(self, law_params: BaseModel | None = None) -> dict[str, Any]:
        """The law for the run's manifest: name, kind, class, origin and its own parameters."""
        return {
            "name": self.name,
            "kind": self.kind,
            "class": self.target,
            "origin": self.origin,
            "version": self.version,
            "params": None if law_params is None else law_params.model_dump(mode="json"),
        }


@dataclass(frozen=True)
class PluginEntry:
    """One entry point of :data:`ENTRY_POINT_GROUP`, loaded or not (``rig list``).

    Attributes:
        name: The entry point's name (what ``--controller`` takes).
        value: Its ``module:Class``.
        dist: The distribution that declares it, ``name version`` (or ``?``).
        spec: The law, if it loaded and is a law class.
        error: Why not, one line, otherwise.
        shadowed: A built-in law has the same name (the built-in wins).
    """

    name: str
    value: str
    dist: str
    spec: LawSpec | None
    error: str | None
    shadowed: bool


def _dist_of(ep: md.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return "?"
    return f"{dist.metadata['Name'] or dist.name} {dist.version}"


def _entry_points() -> list[md.EntryPoint]:
    return sorted(md.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name)


def _check_class(obj: object, name: str, origin: str) -> tuple[type[Any], type[BaseModel] | None]:
    """``obj`` as a law class and its ``Params`` model, or one ConfigError line."""
    if not isinstance(obj, type):
        raise ConfigError(f"law {name!r} ({origin}): {obj!r} is not a class (a law is a class "
                          "built as cls(params, geometry[, law_params]); see docs/control.md)")
    missing = [m for m in ("step", "new_state") if not callable(getattr(obj, m, None))]
    if missing:
        raise ConfigError(f"law {name!r} ({origin}): class {obj.__qualname__} has no "
                          f"{' and no '.join(missing)} method: it does not implement the law "
                          "protocol (rig.control.plugins.LawProtocol)")
    params = getattr(obj, "Params", None)
    if params is not None and not (isinstance(params, type) and issubclass(params, BaseModel)):
        raise ConfigError(f"law {name!r} ({origin}): {obj.__qualname__}.Params = {params!r} is "
                          "not a pydantic model (declare class Params(pydantic.BaseModel))")
    return obj, params


def _load(ep: md.EntryPoint) -> LawSpec:
    origin = f"entry point {ep.name!r} = {ep.value} of {_dist_of(ep)}"
    try:
        obj = ep.load()
    except Exception as err:  # noqa: BLE001 - a broken plugin is one line, never a traceback
        raise ConfigError(f"law {ep.name!r} ({origin}): cannot be loaded: "
                          f"{type(err).__name__}: {err}") from err
    cls, params = _check_class(obj, ep.name, origin)
    dist = getattr(ep, "dist", None)
    return LawSpec(ep.name, cls, "entry-point", f"{cls.__module__}:{cls.__qualname__}", origin,
                   params, None if dist is None else dist.version)


def _import_target(name: str) -> LawSpec:
    module, _, attr = name.partition(":")
    origin = f"module {module}"
    try:
        obj: Any = importlib.import_module(module)
    except ModuleNotFoundError as err:
        raise ConfigError(f"law {name!r}: cannot import module {module!r} ({err}); is its "
                          "package installed, or its folder on PYTHONPATH?") from err
    except Exception as err:  # noqa: BLE001 - the module itself is broken
        raise ConfigError(f"law {name!r}: importing module {module!r} failed: "
                          f"{type(err).__name__}: {err}") from err
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"law {name!r}: module {module!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    cls, params = _check_class(obj, name, origin)
    version = getattr(importlib.import_module(module), "__version__", None)
    return LawSpec(name, cls, "module", f"{cls.__module__}:{cls.__qualname__}", origin, params,
                   version if isinstance(version, str) else None)


def installed_laws() -> list[PluginEntry]:
    """Every entry point of :data:`ENTRY_POINT_GROUP`, each loaded (or why it did not load)."""
    out = []
    for ep in _entry_points():
        try:
            spec: LawSpec | None = _load(ep)
            error = None
        except ConfigError as err:
            spec, error = None, str(err)
        out.append(PluginEntry(ep.name, ep.value, _dist_of(ep), spec, error,
                               ep.name in BUILTIN_LAWS))
    return out


def allowed_text() -> str:
    """What a law's name may be, for an error line: the built-ins, the plugins, module:Class."""
    plugins = sorted({ep.name for ep in _entry_points()} - set(LAW_NAMES))
    found = f"an installed plugin law ({', '.join(plugins)})" if plugins else (
        f"an installed plugin law (none installed in {ENTRY_POINT_GROUP!r})")
    return f"{', '.join(LAW_NAMES)}, {found}, or module:Class"


def resolve_law(name: str) -> LawSpec:
    """Find the law class ``name``: a built-in, an entry point, or ``module:Class``.

    Built-in names win over an entry point of the same name; a name with a colon is always
    ``module:Class``. Nothing is built here (see :func:`build_law`).

    Args:
        name: ``dsr``, an entry point's name, or ``module:Class``.

    Raises:
        ConfigError: One line: the name is unknown (the line lists what is allowed), the module
            cannot be imported, the entry point cannot be loaded, or what it names is not a law
            class.
    """
    if name in BUILTIN_LAWS:
        cls = BUILTIN_LAWS[name]
        return LawSpec(name, cls, "built-in", f"{cls.__module__}:{cls.__qualname__}",
                       "built-in", None, __version__)
    if ":" in name:
        if not _TARGET.fullmatch(name):
            raise ConfigError(f"law {name!r}: not module:Class (e.g. mypkg.laws:MyLaw)")
        return _import_target(name)
    eps = [ep for ep in _entry_points() if ep.name == name]
    if not eps:
        raise ConfigError(f"unknown allocation law {name!r}; allowed: {allowed_text()}")
    if len({ep.value for ep in eps}) > 1:
        raise ConfigError(f"law {name!r}: {len(eps)} installed entry points in "
                          f"{ENTRY_POINT_GROUP!r} have that name ("
                          + "; ".join(f"{ep.value} of {_dist_of(ep)}" for ep in eps)
                          + "): uninstall one, or name the law as module:Class")
    return _load(eps[0])


def build_law(spec: LawSpec, params: ControlParams, geometry: CmgGeometry,
              law_params: BaseModel | None = None, *, probe: bool = False) -> LawProtocol:
    """Build the law and check that it is one.

    Args:
        spec: From :func:`resolve_law`.
        params: The control parameters (Table I with the rig's physics, limits and the
            experiment's ``[gains.<law>]``).
        geometry: The CMG geometry.
        law_params: An instance of ``spec.Params`` (required if the class declares one).
        probe: Also step the new law once, at rest with M_ref = 0, and check its record.

    Returns:
        The law.

    Raises:
        ConfigError: One line: the class raised when built (or on the probe step), or what it
            built does not implement :class:`LawProtocol` for ``geometry.N``.
    """
    where = f"law {spec.name!r} ({spec.origin})"
    try:
        if spec.Params is None:
            law = spec.cls(params, geometry)
        else:
            if not isinstance(law_params, spec.Params):
                raise ConfigError(f"{where}: its parameters were not validated against "
                                  f"{spec.Params.__qualname__}")
            law = spec.cls(params, geometry, law_params)
    except ConfigError:
        raise
    except Exception as err:  # noqa: BLE001 - a broken plugin is one line, never a traceback
        raise ConfigError(f"{where}: cannot be built: {type(err).__name__}: {err}") from err
    if not isinstance(law, LawProtocol):
        missing = [m for m in ("name", "N", "result", "new_state", "step")
                   if not hasattr(law, m)]
        raise ConfigError(f"{where}: the object it builds lacks {', '.join(missing)}: it does "
                          "not implement the law protocol (rig.control.plugins.LawProtocol)")
    if law.N != geometry.N:
        raise ConfigError(f"{where}: built for N = {law.N} CMGs, the geometry has N = "
                          f"{geometry.N}")
    if probe:
        try:
            state = law.new_state()
            res = law.step(state, np.zeros(3))
        except Exception as err:  # noqa: BLE001 - reported as one line
            raise ConfigError(f"{where}: its first step (at rest, M_ref = 0) failed: "
                              f"{type(err).__name__}: {err}") from err
        if not isinstance(state, CmgState) or state.n != geometry.N:
            raise ConfigError(f"{where}: new_state() must return a CmgState for N = "
                              f"{geometry.N}, not {state!r}")
        if not isinstance(res, AllocationResult) or res.n != geometry.N:
            raise ConfigError(f"{where}: step() must return an AllocationResult for N = "
                              f"{geometry.N}, not {type(res).__name__}")
    return law
