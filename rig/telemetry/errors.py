"""Errors of the telemetry package, all under :class:`rig.errors.RigError`."""

from __future__ import annotations

from rig.errors import RigError


class TelemetryError(RigError):
    """Root of the telemetry errors: recording, reading back, viewing."""


class TelemetryOverflowError(TelemetryError):
    """The telemetry ring was full: the writer fell behind and rows could not be stored.

    Rows are never overwritten, so the files hold a gap-free prefix of the run up to the first
    rejected row (and whatever the ring accepted again later). The runner should safe-stop.
    """


class TelemetryWriterError(TelemetryError):
    """The telemetry writer thread failed (disk full, a rerun error, ...); see ``__cause__``."""


class RunFolderError(TelemetryError, ValueError):
    """A run folder (or a file in it) is missing or unreadable."""


class ViewerUnavailableError(TelemetryError):
    """The rerun viewer cannot be shown here (no display, no ``rerun`` binary, failed start)."""
