"""Run folders, both ways: making one (name, manifest) and reading one back.

The runner makes them; ``rig logs``, the reports and the viewer read them.

A run folder holds ``manifest.json`` (written by the runner: ``running`` before the loop starts,
the outcome after it), ``telemetry.parquet`` (written when the telemetry writer closed),
``telemetry.arrows`` (the stream, always there), ``recording.rrd`` and the traffic logs. After a
kill the Parquet file (and possibly the final manifest) is missing; the table then comes from
the stream, up to its last complete batch.
"""

from __future__ import annotations

import datetime as dt
import importlib.metadata
import json
import math
import os
import re
import subprocess
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rig.errors import ConfigError
from rig.telemetry.errors import RunFolderError
from rig.telemetry.files import ARROWS_NAME, MANIFEST_NAME, PARQUET_NAME, RRD_NAME
from rig.telemetry.ipc import decode_meta, read_arrow_stream
from rig.telemetry.ring import FloatArray

# ---------------------------------------------------------------------------------- writing

_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def sanitize(name: str) -> str:
    """Make a user-supplied name safe as one path component (no separators, no dot-dot)."""
    s = _SAFE.sub("-", name).strip(".-")
    return s[:64] or "run"


def utc_stamp(now: dt.datetime | None = None) -> str:
    """UTC time as ``20261213T195500Z``."""
    now = now or dt.datetime.now(dt.UTC)
    return now.strftime("%Y%m%dT%H%M%SZ")


def make_run_dir(out: Path, experiment: str, controller: str, stamp: str | None = None) -> Path:
    """Create ``<out>/<UTC time>_<experiment>_<controller>/`` (never reusing an existing one).

    Raises:
        ConfigError: ``out`` exists and is not a folder, or cannot be created.
    """
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out {out}: cannot create ({err.strerror})") from err
    base = f"{stamp or utc_stamp()}_{sanitize(experiment)}_{sanitize(controller)}"
    for i in range(1, 1000):
        candidate = out / (base if i == 1 else f"{base}-{i}")
        try:
            candidate.mkdir()
            return candidate
        except FileExistsError:
            continue
        except OSError as err:
            raise ConfigError(f"--out {out}: cannot create a run folder ({err.strerror})") from err
    raise ConfigError(f"--out {out}: too many run folders named {base}")


def package_versions() -> dict[str, str]:
    """Versions of the packages that shape a run's results.

    ``cmg-rig`` is always the running package's own version (``rig.__version__``, which the
    build's metadata takes too), also when it runs from a source tree that is not installed.
    """
    from rig import __version__

    out: dict[str, str] = {"cmg-rig": __version__}
    for name in ("numpy", "python-can", "pyserial", "pydantic", "rerun-sdk", "pyarrow", "typer"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def git_revision() -> str | None:
    """The git revision (with ``-dirty``) of the checkout the running package comes from.

    Only when the package runs from a git work tree: the folder that holds ``rig/`` must be
    the tree's top (a ``.git`` there). An installed package has none, even inside some other
    repository (a venv in a project folder) and whatever the working folder's repository is.

    Returns:
        ``git describe --always --dirty`` of that tree, or None.
    """
    root = Path(__file__).resolve().parent.parent.parent
    if not (root / ".git").exists():
        return None
    env = {k: v for k, v in os.environ.items() if not k.startswith("GIT_")}
    try:
        rev = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=root, env=env, capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return rev or None


def _json_safe(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x


def write_manifest(run_dir: Path, manifest: dict[str, Any]) -> Path:
    """Write ``manifest.json`` atomically (write a temporary file, then rename)."""
    path = run_dir / "manifest.json"
    tmp = run_dir / "manifest.json.tmp"
    with tmp.open("w", encoding="utf-8") as f:
        json.dump(_json_safe(manifest), f, indent=2, sort_keys=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)
    return path


def list_runs(out: Path, last: int) -> list[str]:
    """One line per recent run: folder, outcome, and headline metrics."""
    if not out.is_dir():
        return []
    rows = []
    dirs = sorted((p for p in out.iterdir() if (p / "manifest.json").exists()),
                  key=lambda p: p.name)[-last:]
    for d in dirs:
        try:
            m = json.loads((d / "manifest.json").read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            rows.append(f"{d.name}  (unreadable manifest)")
            continue
        met = m.get("metrics") or {}

        def fmt(key: str, unit: str, met: dict[str, Any] = met) -> str:
            v = met.get(key)
            return "-" if v is None else f"{v:.3g}{unit}"

        outcome = m.get("outcome", "?")
        if outcome == "aborted":
            outcome = f"aborted ({m.get('reason', '?')})"
        rows.append(
            f"{d.name}  {outcome}  escape50={fmt('escape_time_50_s', 's')} "
            f"rms={fmt('rms_error_nm', 'Nm')} peak_u={fmt('peak_u_nm', 'Nm')} "
            f"peak_p={fmt('peak_p_w', 'W')} overshoot={fmt('overshoot_rad', 'rad')}"
        )
    return rows


# ---------------------------------------------------------------------------------- reading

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
