"""Fault injection for the mock rig: what goes wrong, when, for how long.

A fault is a :class:`FaultSpec`, named in a rig profile (``[[mock.faults]]`` tables) or on the
command line as a short string::

    spec     := KIND "@" AT_S [ "+" DURATION_S ] [ "*" COUNT ] [ ":" VALUE ]
    AT_S, DURATION_S := decimal seconds of mock-rig time (e.g. 2, 1.5, 0.25)
    COUNT    := positive integer
    VALUE    := integer (decimal or 0x hex), decimal number, or a word

Examples: ``encoder-missing@2.0+0.5`` (no encoder replies from 2.0 s to 2.5 s),
``odrive-error@1.5:0x1000000`` (the ODrive reports that error and disarms at 1.5 s),
``can-drop@1.0+0.5`` (every CAN frame to and from the ODrive lost for 0.5 s),
``can-delay@1+2:3`` (frames delayed by 3 ticks for 2 s), ``encoder-checkbit@3*5`` (the next
5 encoder replies after 3 s have bad check bits), ``vesc-fault@4:6`` (VESC fault code 6,
OVER_TEMP_MOTOR), ``serial-disconnect@5:encoder`` (the encoder port's pty master closes),
``rotor-stall@6+1`` (the rotor is locked for 1 s).

Kinds (:data:`FAULT_KINDS`), with what DURATION, COUNT and VALUE mean for each:

==================  ==========================================================================
kind                effect
==================  ==========================================================================
can-drop            CAN frames to and from the ODrive are lost. Duration (default: forever).
can-delay           CAN frames to and from the ODrive are delivered VALUE ticks late
                    (default 1). Duration (default: forever).
odrive-error        The ODrive sets axis error VALUE (default 0x20 DRV_FAULT in 0.6,
                    0x40 MOTOR_FAILED in 0.5) and disarms; cleared by Clear_Errors.
odrive-disarm       The ODrive axis drops to IDLE without an error.
encoder-checkbit    The next COUNT (default 1) encoder replies carry wrong check bits.
                    VALUE: the encoder's address (default: every encoder).
encoder-missing     The encoders do not answer. Duration (default: forever). VALUE: address.
vesc-fault          The VESC reports fault code VALUE (default 4, ABS_OVER_CURRENT) and
                    releases the motor. Duration (default: latched until the rig closes).
serial-disconnect   The pty master of VALUE (``vesc`` or ``encoder``, required) is closed: the
                    driver's next read or write fails. Permanent.
rotor-stall         The rotor is mechanically locked (Ω = 0). Duration (default: forever).
==================  ==========================================================================

Times are the mock rig's time (the clock the rig advances with), not the experiment's.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from typing import Literal, Self, get_args

from pydantic import BaseModel, ConfigDict, Field, model_validator

from rig.errors import ConfigError

FaultKind = Literal[
    "can-drop",
    "can-delay",
    "odrive-error",
    "odrive-disarm",
    "encoder-checkbit",
    "encoder-missing",
    "vesc-fault",
    "serial-disconnect",
    "rotor-stall",
]

#: Every valid fault kind, in the documented order.
FAULT_KINDS: tuple[str, ...] = get_args(FaultKind)

#: Kinds that last for a duration (the others are one-shot events).
WINDOWED_KINDS = frozenset({"can-drop", "can-delay", "encoder-missing", "vesc-fault",
                            "rotor-stall"})

_SERIAL_TARGETS = ("vesc", "encoder")

_NUM = r"[0-9]+(?:\.[0-9]*)?(?:[eE][-+]?[0-9]+)?"
_SPEC_RE = re.compile(
    rf"^(?P<kind>[A-Za-z][A-Za-z0-9_-]*)@(?P<at>{_NUM})(?:\+(?P<dur>{_NUM}))?"
    rf"(?:\*(?P<count>[0-9]+))?(?::(?P<value>[^\s]+))?$"
)


def _valid_kinds() -> str:
    return ", ".join(FAULT_KINDS)


class FaultSpec(BaseModel):
    """One injected fault.

    Attributes:
        kind: What goes wrong (:data:`FAULT_KINDS`; see the module docstring).
        at_s: When it starts, mock-rig time, s.
        duration_s: How long it lasts (windowed kinds; None = until the rig closes).
        count: How many events (``encoder-checkbit``).
        value: Kind-specific: error code, fault code, delay in ticks, address or port name.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: str
    at_s: float = Field(ge=0, allow_inf_nan=False)
    duration_s: float | None = Field(None, gt=0, allow_inf_nan=False)
    count: int | None = Field(None, ge=1)
    value: int | float | str | None = None

    @model_validator(mode="after")
    def _check_kind(self) -> Self:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r}; valid kinds: {_valid_kinds()}")
        k = self.kind
        if self.duration_s is not None and k not in WINDOWED_KINDS:
            raise ValueError(f"fault {k!r} takes no duration (it is a one-shot event)")
        if self.count is not None and k != "encoder-checkbit":
            raise ValueError(f"fault {k!r} takes no count (only encoder-checkbit does)")
        v = self.value
        if k == "serial-disconnect":
            if v not in _SERIAL_TARGETS:
                raise ValueError(f"serial-disconnect needs the port as value: one of "
                                 f"{', '.join(_SERIAL_TARGETS)} (got {v!r})")
        elif k in ("odrive-error", "vesc-fault", "can-delay", "encoder-checkbit",
                   "encoder-missing"):
            if v is not None and (isinstance(v, str) or isinstance(v, bool) or v != int(v)):
                raise ValueError(f"fault {k!r} needs an integer value, got {v!r}")
            if v is not None and int(v) < 0:
                raise ValueError(f"fault {k!r} needs a non-negative value, got {v!r}")
            if k == "vesc-fault" and v is not None and not 1 <= int(v) <= 255:
                raise ValueError(f"vesc-fault code must be 1..255 (mc_fault_code), got {v!r}")
            if k == "odrive-error" and v is not None and not 1 <= int(v) <= 0xFFFFFFFF:
                raise ValueError(f"odrive-error code must be a non-zero u32, got {v!r}")
            if k == "can-delay" and v is not None and not 1 <= int(v) <= 10_000:
                raise ValueError(f"can-delay needs 1..10000 ticks, got {v!r}")
        elif v is not None:
            raise ValueError(f"fault {k!r} takes no value, got {v!r}")
        return self

    @property
    def end_s(self) -> float:
        """When a windowed fault ends (``inf`` if it lasts until the rig closes)."""
        return math.inf if self.duration_s is None else self.at_s + self.duration_s

    def int_value(self, default: int) -> int:
        """The value as an integer, or ``default`` if none was given."""
        return default if self.value is None else int(self.value)

    def to_cli(self) -> str:
        """The command-line form of this spec (parses back to an equal spec)."""
        out = f"{self.kind}@{self.at_s!r}"
        if self.duration_s is not None:
            out += f"+{self.duration_s!r}"
        if self.count is not None:
            out += f"*{self.count}"
        if self.value is not None:
            v = self.value
            out += f":{v!r}" if isinstance(v, float) else f":{v}"
        return out


def _parse_value(text: str) -> int | float | str:
    if re.fullmatch(r"0[xX][0-9a-fA-F]+", text):
        return int(text, 16)
    if re.fullmatch(r"[0-9]+", text):
        return int(text)
    try:
        f = float(text)
    except ValueError:
        return text
    return f if math.isfinite(f) else text


def parse_fault(text: str) -> FaultSpec:
    """Parse one command-line fault string (grammar in the module docstring).

    Raises:
        ConfigError: Bad syntax, an unknown kind (the message lists the valid ones), or a
            duration/count/value the kind does not take.
    """
    m = _SPEC_RE.fullmatch(text.strip())
    if m is None:
        raise ConfigError(
            f"fault {text!r}: expected KIND@AT_S[+DURATION_S][*COUNT][:VALUE], e.g. "
            f"'encoder-missing@2.0+0.5' or 'odrive-error@1.5:0x1000000'; kinds: {_valid_kinds()}"
        )
    kind = m["kind"]
    if kind not in FAULT_KINDS:
        raise ConfigError(f"fault {text!r}: unknown kind {kind!r}; valid kinds: {_valid_kinds()}")
    try:
        return FaultSpec(
            kind=kind,
            at_s=float(m["at"]),
            duration_s=float(m["dur"]) if m["dur"] is not None else None,
            count=int(m["count"]) if m["count"] is not None else None,
            value=_parse_value(m["value"]) if m["value"] is not None else None,
        )
    except ValueError as err:  # pydantic's ValidationError is a ValueError
        msgs = "; ".join(e["msg"] for e in getattr(err, "errors", lambda: [])()) or str(err)
        raise ConfigError(f"fault {text!r}: {msgs}") from err


def parse_faults(items: Iterable[str | FaultSpec | dict[str, object]]) -> list[FaultSpec]:
    """Turn a mix of CLI strings, dicts (profile tables) and specs into specs.

    Raises:
        ConfigError: Any item is invalid.
    """
    out: list[FaultSpec] = []
    for item in items:
        if isinstance(item, FaultSpec):
            out.append(item)
        elif isinstance(item, str):
            out.append(parse_fault(item))
        else:
            try:
                out.append(FaultSpec.model_validate(item))
            except ValueError as err:
                raise ConfigError(f"fault {item!r}: {err}") from err
    return out


FaultEdge = Literal["start", "end"]


class FaultSchedule:
    """The faults of one run and which have started or ended by a given time.

    :meth:`due` returns each start once (and, for windowed faults, each end once), in time
    order, as the rig's time passes them; the mock rig hands each edge to the simulator it
    concerns.

    Args:
        specs: The faults.
    """

    def __init__(self, specs: Iterable[FaultSpec] = ()) -> None:
        self.specs = sorted(specs, key=lambda s: s.at_s)
        edges: list[tuple[float, int, FaultEdge, FaultSpec]] = []
        for i, s in enumerate(self.specs):
            edges.append((s.at_s, i, "start", s))
            if s.kind in WINDOWED_KINDS and math.isfinite(s.end_s):
                edges.append((s.end_s, i, "end", s))
        edges.sort(key=lambda e: (e[0], e[1], e[2] == "start"))
        self._edges = edges
        self._next = 0

    def due(self, t: float) -> list[tuple[FaultSpec, FaultEdge]]:
        """Edges whose time is ≤ ``t`` and that were not returned before, in time order."""
        out: list[tuple[FaultSpec, FaultEdge]] = []
        edges = self._edges
        while self._next < len(edges) and edges[self._next][0] <= t + 1e-12:
            _, _, edge, spec = edges[self._next]
            out.append((spec, edge))
            self._next += 1
        return out

    def __len__(self) -> int:
        return len(self.specs)
