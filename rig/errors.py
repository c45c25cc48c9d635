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


class HardwareError(RigError):
    """A device or link failed, or a preflight check did not pass."""
