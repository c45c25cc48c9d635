"""Exceptions of the application, from one root :class:`RigError`.

The command line turns every :class:`RigError` into one line and a non-zero exit code.
"""

from __future__ import annotations


class RigError(Exception):
    """Root of every error the application raises on purpose."""

    exit_code: int = 1


class ConfigError(RigError, ValueError):
    """A profile or command-line value is invalid (exit code 2)."""

    exit_code = 2


class FieldError(ConfigError):
    """A validator's error that names its own key: ``<field> = <value>: <allowed>``.

    Raised inside a pydantic validator (it is a ``ValueError``, so pydantic wraps it), where
    pydantic's own location would name the model instead of the key; the one-line formatter of
    :mod:`rig.config` puts ``field`` after the location.

    Attributes:
        field: The key, relative to the model that raised (``J_Ts``, ``faults.2``).
        value: The offending value.
        allowed: What is allowed, e.g. ``"allowed: 0 to 100"`` or ``"must be below x = 3"``.
    """

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field} = {value!r}: {allowed}")


class HardwareError(RigError):
    """A device or link failed, or a preflight check did not pass."""
