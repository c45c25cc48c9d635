"""Telemetry: ring buffer (control thread) -> writer thread -> Arrow IPC, Parquet, rerun.

The control thread only touches :class:`TelemetryRing` (``push``) and
:meth:`TelemetryWriter.check`. Everything else runs on the writer thread, the live-viewer thread,
or after the run (``load_run``, ``write_report``, ``open_runs``). In real-time runs the writer and
live threads run in a child process (:class:`ProcessTelemetryWriter`). See ``docs/telemetry.md``.

Names are imported lazily, so ``import rig.telemetry.ring`` does not pull in rerun or matplotlib.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rig.telemetry.errors import (
        RunFolderError,
        TelemetryError,
        TelemetryOverflowError,
        TelemetryWriterError,
        ViewerUnavailableError,
    )
    from rig.telemetry.live_types import LiveOptions, LiveStats
    from rig.telemetry.process_writer import ProcessTelemetryWriter
    from rig.telemetry.report import write_report
    from rig.telemetry.rerun_blueprint import make_blueprint
    from rig.telemetry.rerun_live import LiveSink
    from rig.telemetry.ring import TelemetryRing
    from rig.telemetry.run_folder import Run, load_run
    from rig.telemetry.viewer import ViewerHandle, open_runs, serve_runs
    from rig.telemetry.writer import TelemetryWriter, WriterStats, rebuild_recording

_WHERE = {
    "RunFolderError": "errors",
    "TelemetryError": "errors",
    "TelemetryOverflowError": "errors",
    "TelemetryWriterError": "errors",
    "ViewerUnavailableError": "errors",
    "ProcessTelemetryWriter": "process_writer",
    "write_report": "report",
    "LiveOptions": "live_types",
    "LiveSink": "rerun_live",
    "LiveStats": "live_types",
    "make_blueprint": "rerun_blueprint",
    "TelemetryRing": "ring",
    "Run": "run_folder",
    "load_run": "run_folder",
    "ViewerHandle": "viewer",
    "open_runs": "viewer",
    "serve_runs": "viewer",
    "TelemetryWriter": "writer",
    "WriterStats": "writer",
    "rebuild_recording": "writer",
}

__all__ = [
    "LiveOptions",
    "LiveSink",
    "LiveStats",
    "ProcessTelemetryWriter",
    "Run",
    "RunFolderError",
    "TelemetryError",
    "TelemetryOverflowError",
    "TelemetryRing",
    "TelemetryWriter",
    "TelemetryWriterError",
    "ViewerHandle",
    "ViewerUnavailableError",
    "WriterStats",
    "load_run",
    "make_blueprint",
    "open_runs",
    "rebuild_recording",
    "serve_runs",
    "write_report",
]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f"rig.telemetry.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'rig.telemetry' has no attribute {name!r}")
