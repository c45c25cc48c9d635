"""Reading a run folder back: the manifest and the telemetry table as numpy columns.

A run folder holds ``manifest.json`` (written by the runner), ``telemetry.parquet`` (written
when the telemetry writer closed), ``telemetry.arrows`` (the stream, always there), and
``recording.rrd``. After a kill the Parquet file (and possibly the manifest) is missing; the
table then comes from the stream, up to its last complete batch.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rig.telemetry.errors import RunFolderError
from rig.telemetry.files import ARROWS_NAME, MANIFEST_NAME, PARQUET_NAME, RRD_NAME
from rig.telemetry.ipc import decode_meta, read_arrow_stream
from rig.telemetry.ring import FloatArray

#: Headline metrics of a run, in the order reports show them (keys of ``manifest["metrics"]``).
METRIC_KEYS = (
    "escape_time_10_s",
    "escape_time_50_s",
    "rms_error_nm",
    "peak_u_nm",
    "peak_p_w",
    "energy_j",
    "t_saturation_s",
    "overshoot_rad",
    "gamma_dot_sign_changes_last_s",
    "m_est_p2p_last_s",
    "late_p50_s",
    "late_p99_s",
    "late_max_s",
    "overruns",
)


@dataclass(frozen=True)
class Run:
    """One run folder, read back.

    Attributes:
        path: The run folder.
        manifest: ``manifest.json`` ({} when it is missing, e.g. after a kill).
        meta: The ``meta`` the telemetry writer stored with the data.
        columns: Column name -> float64 array (SI units), all of the same length.
        source: Where the table came from: ``"parquet"``, or ``"arrows"`` (no Parquet file).
        complete: False when the table came from a stream that was never closed.
    """

    path: Path
    manifest: dict[str, Any]
    meta: dict[str, Any]
    columns: dict[str, FloatArray]
    source: Literal["parquet", "arrows"]
    complete: bool

    def __getitem__(self, name: str) -> FloatArray:
        return self.columns[name]

    def __contains__(self, name: object) -> bool:
        return name in self.columns

    def __iter__(self) -> Iterator[str]:
        return iter(self.columns)

    def get(self, name: str) -> FloatArray | None:
        """Column ``name``, or None when the run does not have it."""
        return self.columns.get(name)

    @property
    def n_rows(self) -> int:
        """Number of rows."""
        return len(next(iter(self.columns.values()))) if self.columns else 0

    @property
    def experiment(self) -> str:
        """``manifest["experiment"]`` (or ``"?"``)."""
        return str(self.manifest.get("experiment") or self.meta.get("experiment") or "?")

    @property
    def controller(self) -> str:
        """``manifest["controller"]`` (or ``"?"``)."""
        return str(self.manifest.get("controller") or self.meta.get("controller") or "?")

    @property
    def start_angle_rad(self) -> float | None:
        """``manifest["start_angle_rad"]`` (falling back to the meta), None if unknown."""
        for src in (self.manifest, self.meta):
            v = src.get("start_angle_rad")
            if isinstance(v, int | float) and math.isfinite(v):
                return float(v)
        return None

    @property
    def outcome(self) -> str:
        """``"completed"`` / ``"aborted"``, or ``"unknown"`` without a manifest."""
        return str(self.manifest.get("outcome") or "unknown")

    @property
    def metrics(self) -> dict[str, float | None]:
        """``manifest["metrics"]`` with every value a float or None."""
        raw = self.manifest.get("metrics") or {}
        out: dict[str, float | None] = {}
        if isinstance(raw, Mapping):
            for k, v in raw.items():
                out[str(k)] = float(v) if isinstance(v, int | float) else None
        return out

    @property
    def rrd_path(self) -> Path:
        """``<run>/recording.rrd`` (it may be missing)."""
        return self.path / RRD_NAME


def load_manifest(run_dir: Path) -> dict[str, Any]:
    """``manifest.json`` of a run folder ({} when absent).

    Raises:
        RunFolderError: The manifest exists but is not a JSON object.
    """
    path = Path(run_dir) / MANIFEST_NAME
    if not path.exists():
        return {}
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise RunFolderError(f"{path}: unreadable manifest ({err})") from err
    if not isinstance(value, dict):
        raise RunFolderError(f"{path}: the manifest is not a JSON object")
    return value


def _columns(table: pa.Table) -> dict[str, FloatArray]:
    out: dict[str, FloatArray] = {}
    for name in table.column_names:
        col = table.column(name)
        out[name] = np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.float64)
    return out


def load_run(path: Path) -> Run:
    """Read a run folder (or the ``recording.rrd``/``manifest.json`` inside one).

    Raises:
        RunFolderError: The folder does not exist, or has neither ``telemetry.parquet`` nor a
            readable ``telemetry.arrows``.
    """
    run_dir = Path(path)
    if run_dir.is_file():
        run_dir = run_dir.parent
    if not run_dir.is_dir():
        raise RunFolderError(f"{path}: no such run folder")
    manifest = load_manifest(run_dir)
    parquet = run_dir / PARQUET_NAME
    arrows = run_dir / ARROWS_NAME
    if parquet.exists():
        try:
            table = pq.read_table(parquet)
        except (OSError, pa.ArrowException) as err:
            if not arrows.exists():
                raise RunFolderError(f"{parquet}: unreadable ({err})") from err
        else:
            return Run(
                path=run_dir,
                manifest=manifest,
                meta=decode_meta(table.schema.metadata),
                columns=_columns(table),
                source="parquet",
                complete=True,
            )
    if not arrows.exists():
        raise RunFolderError(f"{run_dir}: no {PARQUET_NAME} or {ARROWS_NAME}: not a run folder?")
    contents = read_arrow_stream(arrows)
    return Run(
        path=run_dir,
        manifest=manifest,
        meta=contents.meta,
        columns=_columns(contents.table),
        source="arrows",
        complete=contents.complete,
    )
