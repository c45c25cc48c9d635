"""Errors raised by the control core (subclasses of :class:`~rig.errors.RigError`)."""

from __future__ import annotations

from rig.errors import RigError

__all__ = ["ControlInputError"]


class ControlInputError(RigError, ValueError):
    """A state or reference fed to an allocation step is unusable (NaN, inf, or the wrong size).

    The step refuses it rather than command the gimbals from garbage; the runner should treat this
    as a reason for a safe stop.
    """
