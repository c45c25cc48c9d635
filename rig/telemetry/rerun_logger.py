"""Logging one run's telemetry batches to one rerun recording stream (file or live).

:class:`RerunLogger` turns the rows the writer drains from the ring into ``send_columns`` calls:
one scalar series per column (:mod:`rig.telemetry.rerun_blueprint`) and the 3D scene
(:mod:`rig.telemetry.rerun_scene`). It owns no stream: the file sink
(:mod:`rig.telemetry.rerun_file`) and the live sink (:mod:`rig.telemetry.rerun_live`) open
theirs and hand it over.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import rerun as rr

from rig.telemetry.channels import channel
from rig.telemetry.pacer import TickPacer
from rig.telemetry.rerun_blueprint import TICK_TIMELINE, TIMELINE, entity_path, series_color
from rig.telemetry.rerun_scene import CmgScene
from rig.telemetry.ring import FloatArray


class RerunLogger:
    """Logs a run's telemetry batches to one :class:`rerun.RecordingStream` with ``send_columns``.

    Args:
        rec: The stream (file or live).
        columns: The run's columns (``t`` becomes the ``time`` timeline).
        meta: The run's meta (``rate_hz`` and the geometry keys of
            :class:`~rig.telemetry.rerun_scene.SceneGeometry`).
        geometry_rate_hz: Rate of the 3D scene (decimated by row number).
        pacer: Slices the logging between the control loop's ticks (default: no pacing).
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        columns: Sequence[str],
        meta: Mapping[str, Any],
        *,
        geometry_rate_hz: float = 50.0,
        pacer: TickPacer | None = None,
    ) -> None:
        self.rec = rec
        self.pacer = pacer or TickPacer(None)
        self.columns = tuple(columns)
        idx = {c: j for j, c in enumerate(self.columns)}
        self._t = idx.get("t")
        self._rate_hz = float(meta.get("rate_hz", 500.0))
        self._signals = [(j, entity_path(c)) for j, c in enumerate(self.columns) if c != "t"]
        self.scene = CmgScene.for_run(
            self.columns, meta, every=max(1, round(self._rate_hz / geometry_rate_hz))
        )

    @property
    def has_geometry(self) -> bool:
        """True when the 3D scene is logged."""
        return self.scene is not None

    def log_static(self) -> None:
        """Series names and colours, and the fixed parts of the 3D scene (log once, first)."""
        rec = self.rec
        for j, path in self._signals:
            col = self.columns[j]
            style = rr.SeriesLines(
                names=[channel(col).label], colors=[series_color(col)], widths=[1.5]
            )
            rec.log(path, style, static=True)
        if self.scene is not None:
            self.scene.log_static(rec)

    def log_batch(self, rows: FloatArray, first_seq: int) -> None:
        """Log ``rows`` (row ``k`` has sequence number ``first_seq + k``).

        Raises:
            Exception: Whatever rerun raises (strict mode); the caller decides what it means.
        """
        n = rows.shape[0]
        if n == 0:
            return
        seq = np.arange(first_seq, first_seq + n, dtype=np.int64)
        t = rows[:, self._t] if self._t is not None else seq / self._rate_hz
        indexes = [rr.TimeColumn(TIMELINE, duration=t), rr.TimeColumn(TICK_TIMELINE, sequence=seq)]
        for j, path in self._signals:
            self.rec.send_columns(
                path, indexes=indexes, columns=rr.Scalars.columns(scalars=rows[:, j]), strict=True
            )
            self.pacer.checkpoint()  # each call holds the GIL for ~50-100 µs
        if self.scene is not None:
            self.scene.log_batch(self.rec, rows, t, seq, self.pacer)
