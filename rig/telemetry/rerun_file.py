"""The rerun recording file of a run, ``<run_dir>/recording.rrd``: every row, nothing dropped.

:class:`RerunFileSink` logs on the writer thread (:class:`~rig.telemetry.writer.TelemetryWriter`)
with the same recording id as the live stream (:mod:`rig.telemetry.rerun_live`), so that the
viewer treats both as one recording. Its blueprint opens the plots on the moment profile's window
once the run has ended (:class:`~rig.telemetry.rerun_blueprint.WindowTracker`; the one written at
the start shows the whole run).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import rerun as rr

from rig.telemetry.pacer import TickPacer
from rig.telemetry.rerun_blueprint import APPLICATION_ID, WindowTracker, make_blueprint
from rig.telemetry.rerun_logger import RerunLogger
from rig.telemetry.ring import FloatArray


class RerunFileSink:
    """``<run_dir>/recording.rrd``: one :class:`rerun.RecordingStream` per run, every row.

    Args:
        path: The ``.rrd`` file (overwritten).
        columns: The run's columns.
        meta: The run's meta.
        recording_id: Shared with the live stream, so the viewer treats both as one recording.
        geometry_rate_hz: Rate of the 3D scene.
        pacer: Slices the logging between the control loop's ticks.
    """

    def __init__(
        self,
        path: Path,
        columns: Sequence[str],
        meta: Mapping[str, Any],
        *,
        recording_id: str,
        geometry_rate_hz: float = 50.0,
        pacer: TickPacer | None = None,
    ) -> None:
        self.path = Path(path)
        self.rec = rr.RecordingStream(
            application_id=APPLICATION_ID, recording_id=recording_id, send_properties=True
        )
        self.logger = RerunLogger(
            self.rec, columns, meta, geometry_rate_hz=geometry_rate_hz, pacer=pacer
        )
        self.rec.set_sinks(
            rr.FileSink(self.path),
            default_blueprint=make_blueprint(columns, with_geometry=self.logger.has_geometry),
        )
        self.logger.log_static()
        self.window = WindowTracker(columns, meta)
        self._closed = False

    def log_batch(self, rows: FloatArray, first_seq: int) -> None:
        """Log one batch (see :meth:`RerunLogger.log_batch`)."""
        self.logger.log_batch(rows, first_seq)
        self.window.update(rows)

    def close(self) -> None:
        """Write the profile window's blueprint (if a profile ran), finish the file; idempotent."""
        if self._closed:
            return
        self._closed = True
        window = self.window.window()
        if window is not None:
            self.rec.send_blueprint(make_blueprint(
                self.logger.columns, with_geometry=self.logger.has_geometry, window=window))
        self.rec.flush()
        self.rec.disconnect()
