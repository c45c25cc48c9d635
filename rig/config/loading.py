"""Reading a profile file and validating it, with one-line errors.

A file is read within its limits (:data:`MAX_PROFILE_BYTES`, :data:`MAX_PROFILE_DEPTH`,
:data:`MAX_PROFILE_VALUES`) and validated against its model by :func:`validate`; the first
problem becomes one :class:`~rig.errors.ConfigError` line naming the file, the key, the value
and what is allowed (:func:`format_validation_error`).
"""

from __future__ import annotations

import difflib
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar, Union, get_args, get_origin

from pydantic import BaseModel, ValidationError

from rig.config.fields import FieldError

# Where profiles are found (a path, ./profiles, the user's folder, the shipped ones): finding.py.
from rig.config.finding import PROFILES_DIR as PROFILES_DIR
from rig.config.finding import list_profiles as list_profiles
from rig.config.finding import resolve_profile as resolve_profile
from rig.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


_FieldError = FieldError


def _field_error(field: str, value: Any, allowed: str) -> FieldError:
    return FieldError(field, value, allowed)


def _short(value: Any, limit: int = 120) -> str:
    """``repr(value)``, cut to ``limit`` characters (an error line stays one readable line)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 5] + " …" + text[-3:]


def _first_error(err: ValidationError, model: type[BaseModel]) -> tuple[str, Any, str]:
    """(key, value, what is allowed) of the first error.

    For an unknown or missing key the value is a marker and "allowed" the whole explanation.
    """
    e = err.errors(include_url=False)[0]
    raw = [str(p) for p in e.get("loc", ())]
    loc = _drop_tags(model, raw)
    inner = (e.get("ctx") or {}).get("error")
    if isinstance(inner, FieldError):
        return ".".join([*loc, inner.field]), inner.value, inner.allowed
    key = ".".join(loc) or "(top level)"
    kind = e.get("type", "")
    if kind == "missing":
        return key, _MISSING, "is missing (required)"
    if kind == "extra_forbidden":
        allowed = _allowed_keys(model, raw[:-1])
        hint = f" (allowed: {', '.join(allowed)})" if allowed else ""
        close = difflib.get_close_matches(raw[-1], allowed, n=1) if raw else []
        if close:
            hint += f"; did you mean {close[0]}?"
        return key, _UNKNOWN, hint
    msg = str(e.get("msg", "invalid")).removeprefix("Value error, ")
    return key, e.get("input"), msg


_MISSING = object()
_UNKNOWN = object()


def format_validation_error(source: str, err: ValidationError, model: type[BaseModel],
                            prefix: str = "") -> str:
    """Turn the first error of a pydantic ``ValidationError`` into one line.

    Args:
        source: The file (or "command line") the data came from.
        err: The validation error.
        model: The model that was validated, used to list the allowed keys of a section.
        prefix: Where the model's data sits in the file (``"gains.dsr."``), put before the key.

    Returns:
        ``"<source>: key <a.b.c> = <value>: <what is allowed>"``, ``"<source>: unknown key
        <a.b.c> (allowed: …)"`` or ``"<source>: key <a.b.c> is missing (required)"``.
    """
    key, value, allowed = _first_error(err, model)
    key = prefix + key
    if value is _MISSING:
        return f"{source}: key {key} {allowed}"
    if value is _UNKNOWN:
        return f"{source}: unknown key {key}{allowed}"
    return f"{source}: key {key} = {_short(value)}: {allowed}"


def _members(annotation: Any) -> list[Any]:
    """The types an annotation may hold: Annotated, unions, tuples and lists unwrapped."""
    origin = get_origin(annotation)
    if origin is typing.Annotated:
        return _members(get_args(annotation)[0])
    if origin in (Union, types.UnionType, tuple, list):
        return [m for a in get_args(annotation) if a is not Ellipsis for m in _members(a)]
    return [annotation]


def _step(current: Any, part: str) -> tuple[Any, bool]:
    """The model or annotation at ``part`` below ``current``.

    Returns:
        (it or None, whether ``part`` was a union's tag or an index rather than a key).
    """
    fields = getattr(current, "model_fields", None)
    if fields and part in fields:
        return fields[part].annotation, False
    models = [m for m in _members(current) if getattr(m, "model_fields", None)]
    if part.isdigit() and models:
        return current, True  # an index into a tuple or list of models
    for m in models:  # a discriminated union: pydantic puts the tag in the location
        kind = m.model_fields.get("kind")
        if kind is not None and kind.default == part:
            return m, True
    return None, False


def _resolve(current: Any) -> Any:
    models = [m for m in _members(current) if getattr(m, "model_fields", None)]
    return models[0] if len(models) == 1 else current


def _drop_tags(model: type[BaseModel], loc: list[str]) -> list[str]:
    """The location without the union tags pydantic inserts.

    ``backend.mock.seed`` → ``backend.seed``.
    """
    out: list[str] = []
    current: Any = model
    for part in loc:
        nxt, is_tag = _step(current, part) if current is not None else (None, False)
        if not (is_tag and not part.isdigit()):
            out.append(part)
        current = _resolve(nxt) if nxt is not None else None
    return out


def _allowed_keys(model: type[BaseModel], loc: list[str]) -> list[str]:
    current: Any = model
    for part in loc:
        nxt, _ = _step(current, part)
        if nxt is None:
            return []
        current = _resolve(nxt)
    fields = getattr(_resolve(current), "model_fields", None)
    return sorted(fields) if fields else []


#: Largest profile file: the shipped ones are under 8 kB; a profile with a thousand faults is
#: about 60 kB. (A 50 MB file took 73 s to load and wrote an 88 MB manifest.)
MAX_PROFILE_BYTES = 1 << 20
#: Deepest nesting of tables and arrays: the shipped profiles nest 4 deep
#: (``backend.encoders.encoders[0]``); deeper input made the parser or pydantic recurse until
#: Python's recursion limit.
MAX_PROFILE_DEPTH = 16
#: Most keys and array items in one profile (the shipped ones have about 120).
MAX_PROFILE_VALUES = 20_000


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, turning every problem into a :class:`ConfigError`.

    The file may be at most :data:`MAX_PROFILE_BYTES` long, nest tables and arrays at most
    :data:`MAX_PROFILE_DEPTH` deep and hold at most :data:`MAX_PROFILE_VALUES` keys and items.

    Raises:
        ConfigError: The file is missing, unreadable, too large, nested too deeply, or not
            valid TOML.
    """
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_PROFILE_BYTES + 1)
        if len(raw) > MAX_PROFILE_BYTES:
            raise ConfigError(f"{path}: file size > {MAX_PROFILE_BYTES} bytes: allowed: up to "
                              f"{MAX_PROFILE_BYTES} bytes (1 MiB) for a profile")
        data = tomllib.loads(raw.decode("utf-8"))
    except FileNotFoundError as err:
        raise ConfigError(f"{path}: no such profile") from err
    except OSError as err:
        raise ConfigError(f"{path}: cannot read ({err.strerror})") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML ({err})") from err
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not valid UTF-8 text") from err
    except RecursionError as err:  # arrays or inline tables hundreds deep: the parser recursed
        raise ConfigError(f"{path}: arrays or inline tables nested hundreds of levels deep: "
                          f"allowed: up to {MAX_PROFILE_DEPTH} levels") from err
    _check_shape(path, data)
    return data


def _check_shape(path: Path, data: dict[str, Any]) -> None:
    """Refuse data nested deeper than :data:`MAX_PROFILE_DEPTH` or with too many values.

    Iterative (an explicit stack), so the check itself cannot recurse too deeply.
    """
    count = 0
    stack: list[tuple[Any, tuple[str, ...]]] = [(data, ())]
    while stack:
        node, where = stack.pop()
        items = (node.items() if isinstance(node, dict)
                 else ((str(i), v) for i, v in enumerate(node)))
        for k, v in items:
            count += 1
            if count > MAX_PROFILE_VALUES:
                raise ConfigError(f"{path}: more than {MAX_PROFILE_VALUES} keys and array items: "
                                  f"allowed: up to {MAX_PROFILE_VALUES} in a profile")
            if isinstance(v, dict | list):
                key = (*where, str(k))
                if len(key) > MAX_PROFILE_DEPTH:
                    shown = ".".join(key[:4]) + ".…"
                    raise ConfigError(f"{path}: key {shown} nests more than {MAX_PROFILE_DEPTH} "
                                      f"tables or arrays deep: allowed: up to "
                                      f"{MAX_PROFILE_DEPTH} levels")
                stack.append((v, key))


def validate(model: type[M], data: Any, source: str, prefix: str = "") -> M:
    """Validate ``data`` against ``model``; errors become one-line :class:`ConfigError`.

    Args:
        model: The model.
        data: Its input.
        source: The file (or "command line") named by an error.
        prefix: Where ``data`` sits in the file (``"gains.dsr."``), put before an error's key.

    Raises:
        ConfigError: The data does not fit the model.
    """
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(source, err, model, prefix)) from err
    except FieldError as err:  # raised outside pydantic's wrapping (should not happen)
        raise ConfigError(f"{source}: key {prefix}{err.field} = {_short(err.value)}: "
                          f"{err.allowed}") from err


