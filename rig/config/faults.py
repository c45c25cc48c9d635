"""The mock's injected faults as profile data: the kinds, the ``--fault`` grammar, the spec model.

What each kind does is the mock's (:mod:`rig.mock.faults`); this module only parses and
validates, so that a profile or the command line is checked before anything runs.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from typing import Literal, Self, get_args

from pydantic import Field, ValidationError, model_validator

from rig.config.fields import ProfileModel, first_error
from rig.errors import ConfigError


class _Model(ProfileModel):
    """Base of the fault models."""




FaultKind = Literal[
    "can-drop",
    "can-delay",
    "odrive-error",
    "odrive-disarm",
    "encoder-checkbit",
    "encoder-missing",
    "encoder-jump",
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


class FaultSpec(_Model):
    """One injected fault.

    Attributes:
        kind: What goes wrong (:data:`FAULT_KINDS`; see :mod:`rig.mock.faults`).
        at_s: When it starts, mock-rig time, s (up to a day: no run is longer).
        duration_s: How long it lasts (windowed kinds; None = until the rig closes; up to a
            day).
        count: How many events (``encoder-checkbit``; up to a million, more ticks than a
            600 s profile has at 1 kHz).
        value: Kind-specific: error code, fault code, delay in ticks, address or port name
            (not a boolean).
    """

    kind: str = Field(max_length=64)
    at_s: float = Field(ge=0, le=86_400)
    duration_s: float | None = Field(None, gt=0, le=86_400)
    count: int | None = Field(None, ge=1, le=1_000_000)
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
                   "encoder-missing", "encoder-jump"):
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
    """Parse one command-line fault string (grammar in :mod:`rig.mock.faults`).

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
    except ValidationError as err:
        raise ConfigError(f"fault {text!r}: {_one_line(err)}") from err


def _one_line(err: ValidationError) -> str:
    """The first error of a fault's validation as one line (no pydantic URL, no input dict)."""
    loc, value, msg = first_error(err)
    return f"{loc} = {value!r}: {msg}" if loc else msg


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
            except ValidationError as err:
                raise ConfigError(f"fault {item!r}: {_one_line(err)}") from err
    return out


