"""The base of every profile model: what a number in a profile may be.

:class:`ProfileModel` is the base of the models of :mod:`rig.config` and :mod:`rig.config.mock`.
Besides pydantic's own checks (unknown keys forbidden, ranges) it holds the rules a researcher
would expect of a profile and that pydantic's lax mode does not:

* **No booleans for numbers.** ``start_angle_rad = true`` is an error, not 1.0 rad (pydantic
  turns ``true`` into 1 or 1.0 wherever a number is meant): in every field whose type is a
  number, a tuple or list of numbers, or a ``Literal`` of numbers.
* **Every float finite** (``allow_inf_nan=False``), unless its field says otherwise in its
  docs and sets ``allow_inf_nan=True`` itself (the simulated ODrive's ``motor_temperature_c``:
  NaN = no thermistor).
* **Integers are integers.** An integral float (``25.0``) is still read as 25; one beyond the
  field's range (``overruns_max = 1e23``) gets the field's range in the message instead of
  pydantic's "unable to parse input string".

A violation is a :class:`~rig.errors.FieldError`, which the one-line formatter of
:mod:`rig.config` reports as ``<file>: key <section.key> = <value>: <allowed>``.
"""

from __future__ import annotations

import functools
import math
import types
import typing
from typing import Any, Literal, Union, get_args, get_origin

import annotated_types
from pydantic import BaseModel, ConfigDict, ValidationError, model_validator
from pydantic.fields import FieldInfo

from rig.errors import FieldError

__all__ = ["FieldError", "ProfileModel", "allowed_range", "check_numbers", "first_error"]


def _kinds(annotation: Any) -> set[type]:
    """The scalar types ``bool``, ``int`` and ``float`` that ``annotation`` may hold."""
    out: set[type] = set()
    if annotation in (bool, int, float):
        out.add(annotation)
        return out
    origin = get_origin(annotation)
    if origin is Literal:
        out.update(type(a) for a in get_args(annotation) if type(a) in (bool, int, float))
        return out
    if origin is typing.Annotated:
        return _kinds(get_args(annotation)[0])
    if origin in (Union, types.UnionType, tuple, list):
        for a in get_args(annotation):
            if a is not Ellipsis:
                out |= _kinds(a)
    return out


@functools.cache
def _numeric_fields(cls: type[BaseModel]) -> tuple[frozenset[str], frozenset[str]]:
    """(fields that hold numbers and never booleans, of those the integer-only ones)."""
    numbers: set[str] = set()
    ints: set[str] = set()
    for name, info in cls.model_fields.items():
        kinds = _kinds(info.annotation)
        if bool in kinds or not kinds & {int, float}:
            continue
        numbers.add(name)
        if float not in kinds:
            ints.add(name)
    return frozenset(numbers), frozenset(ints)


def allowed_range(info: FieldInfo | None) -> str:
    """``"allowed: above 0 up to 100"`` from a field's bounds (``"a number"`` without bounds)."""
    parts: list[str] = []
    for m in info.metadata if info is not None else ():
        if isinstance(m, annotated_types.Gt):
            parts.append(f"above {m.gt:g}")
        elif isinstance(m, annotated_types.Ge):
            parts.append(f"from {m.ge:g}")
        elif isinstance(m, annotated_types.Lt):
            parts.append(f"below {m.lt:g}")
        elif isinstance(m, annotated_types.Le):
            parts.append(f"up to {m.le:g}")
    return "allowed: " + (" ".join(parts) if parts else "a number")


def check_numbers(cls: type[BaseModel], data: Any) -> Any:
    """Refuse booleans where ``cls`` wants a number, and integers beyond any range.

    Args:
        cls: The model about to validate ``data``.
        data: Its input (only a dict is looked at; pydantic reports anything else).

    Returns:
        ``data`` unchanged.

    Raises:
        FieldError: A boolean for a number (also inside an array of numbers), or an integral
            float too large to be an integer, naming the key and the field's range.
    """
    if not isinstance(data, dict):
        return data
    numbers, ints = _numeric_fields(cls)
    for name in numbers & data.keys():
        v = data[name]
        items = v if isinstance(v, list | tuple) else (v,)
        if any(isinstance(x, bool) for x in items):
            raise FieldError(name, v, "a number is needed, not a boolean (true/false); "
                             + allowed_range(cls.model_fields[name]))
        if (name in ints and isinstance(v, float) and math.isfinite(v) and v.is_integer()
                and abs(v) >= 2.0**63):
            raise FieldError(name, v, allowed_range(cls.model_fields[name]))
    return data


def first_error(err: ValidationError) -> tuple[str, Any, str]:
    """(dotted key, value, message) of a validation error's first error, for one line.

    A :class:`~rig.errors.FieldError` raised by a validator adds its own key to the location;
    pydantic's "Value error, " prefix is dropped.
    """
    e = err.errors(include_url=False)[0]
    loc = [str(p) for p in e.get("loc", ())]
    inner = (e.get("ctx") or {}).get("error")
    if isinstance(inner, FieldError):
        return ".".join([*loc, inner.field]), inner.value, inner.allowed
    return ".".join(loc), e.get("input"), str(e.get("msg", "invalid")).removeprefix(
        "Value error, ")


class ProfileModel(BaseModel):
    """Base of the profile models: unknown keys forbidden, frozen, finite, no bool numbers."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True,
                              allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _numbers(cls, data: Any) -> Any:
        return check_numbers(cls, data)
