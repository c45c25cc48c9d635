"""Run folders, both ways: making one (name, manifest) and reading one back.

The runner makes them; ``rig logs``, the reports and the viewer read them.

A run folder holds ``manifest.json`` (written by the runner: ``running`` before the loop starts,
the outcome after it), ``telemetry.parquet`` (written when the telemetry writer closed),
``telemetry.arrows`` (the stream, always there), ``recording.rrd`` and the traffic logs. After a
kill the Parquet file (and possibly the final manifest) is missing; the table then comes from
the stream, up to its last complete batch.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import errno
import functools
import importlib.metadata
import json
import math
import os
import re
import subprocess
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeGuard

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rig.errors import ConfigError
from rig.telemetry.errors import RunFolderError
from rig.telemetry.files import ARROWS_NAME, MANIFEST_NAME, PARQUET_NAME, RRD_NAME
from rig.telemetry.ipc import decode_meta, read_arrow_stream
from rig.telemetry.metric_defs import METRIC_KEYS as METRIC_KEYS  # re-exported: the readers' name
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
    Looked up once per process (the imported packages do not change under it; 30-140 ms on the
    development VM, for each run of a sweep before).
    """
    return dict(_package_versions())


@functools.cache
def _package_versions() -> dict[str, str]:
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

    Asked once per process: the code that runs is the code imported at its start, whatever
    is edited later (``git describe`` took 60-270 ms on the development VM, for each run of a
    sweep before).

    Returns:
        ``git describe --always --dirty`` of that tree, or None.
    """
    return _git_revision()


@functools.cache
def _git_revision() -> str | None:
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
    if isinstance(x, np.generic):  # numpy scalars (np.float32, np.int64, np.bool_) as Python's
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    if x is None or isinstance(x, str | int | float | bool):
        return x
    return str(x)  # a Path, an enum ...: its text rather than a manifest that cannot be written


def _manifest_text(manifest: Mapping[str, Any]) -> str:
    return json.dumps(_json_safe(dict(manifest)), indent=2, sort_keys=False) + "\n"


def _fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable (best effort: not every file system can)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through ``<path>.tmp``, fsync, rename; no tmp left on failure."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with tmp.open("w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(path)
    except BaseException:
        # A 0-byte or partial tmp helps nobody, and on a full disk it holds the space that the
        # next, smaller attempt needs.
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(path.parent)


def write_manifest(run_dir: Path, manifest: dict[str, Any]) -> Path:
    """Write ``manifest.json`` atomically (a temporary file, fsync, rename, fsync the folder).

    Either the new manifest is on the disk or the previous one is still there, whole; the
    temporary file is removed when the write fails.

    Raises:
        OSError: The file could not be written (e.g. ``ENOSPC``: the disk is full).
    """
    path = run_dir / MANIFEST_NAME
    _write_atomic(path, _manifest_text(manifest))
    return path


def write_start_manifest(run_dir: Path, manifest: dict[str, Any]) -> Path:
    """Write the first manifest (``outcome = running``) of a new run folder, before the run.

    A failure here is the ``--out`` folder's (full, read-only, over quota) and nothing has been
    started yet, so it is a :class:`~rig.errors.ConfigError`, like the other ``--out`` problems
    of :func:`make_run_dir`: the operator fixes it by freeing space or choosing another
    ``--out``. The run folder, still empty, is removed.

    Raises:
        ConfigError: The manifest could not be written.
    """
    try:
        return write_manifest(run_dir, manifest)
    except OSError as err:
        with contextlib.suppress(OSError):
            run_dir.rmdir()  # only if empty: never removes anything but the folder just made
        raise ConfigError(
            f"--out {run_dir.parent}: cannot write {run_dir / MANIFEST_NAME} "
            f"({err.strerror or err}); no run was started: free some space there or choose "
            "another --out"
        ) from err


#: Keys a minimal final manifest keeps (small scalars: they fit where the full one did not).
MINIMAL_KEYS = (
    "experiment", "controller", "start_angle_rad", "duration_s", "backend", "clock", "seed",
    "started_utc", "outcome", "reason", "fault_tick", "ended_utc", "rotor_at_end", "warnings",
)  # fmt: skip


@dataclass(frozen=True)
class FinalManifest:
    """What :func:`write_final_manifest` managed to write.

    Attributes:
        written: ``"full"``; ``"minimal"`` (outcome, reason, fault tick, end time, the run's
            identity); or ``"none"`` (the manifest on the disk is still the ``running`` one).
        path: ``manifest.json`` of the run folder.
        error: Why the full manifest could not be written (None when it was).
        saved_to: Where the full manifest was saved instead, if anywhere.
    """

    written: Literal["full", "minimal", "none"]
    path: Path
    error: str | None = None
    saved_to: Path | None = None

    def message(self) -> str | None:
        """One line for the console, or None when the full manifest was written."""
        if self.written == "full":
            return None
        if self.written == "minimal":
            head = (f"could not write the full {self.path} ({self.error}); wrote a minimal one "
                    "(outcome, reason, fault tick, end time)")
            rest = "the metrics and the rest"
        else:
            head = f"could not write {self.path} ({self.error}): it still says 'running'"
            rest = "the outcome, the metrics and the rest"
        if self.saved_to is not None:
            return f"{head}; the full manifest is in {self.saved_to}"
        return f"{head}; {rest} are only in this output"


def _minimal_manifest(manifest: Mapping[str, Any], error: str) -> dict[str, Any]:
    out = {k: manifest[k] for k in MINIMAL_KEYS if k in manifest}
    out["minimal_manifest"] = f"the full manifest could not be written ({error})"
    return out


def _overwrite_in_place(path: Path, text: str) -> None:
    """Write ``text`` over ``path``'s own blocks (no new block needed when it is no longer).

    Not atomic: the last resort on a disk with no block left, where even a small temporary file
    cannot be written. A crash in it may leave a damaged manifest (``rig logs`` shows it so).
    """
    data = text.encode("utf-8")
    fd = os.open(path, os.O_WRONLY)
    try:
        if os.fstat(fd).st_size < len(data):
            raise OSError(errno.ENOSPC, "the old manifest is smaller than the minimal one")
        os.pwrite(fd, data, 0)
        os.ftruncate(fd, len(data))
        os.fsync(fd)
    finally:
        os.close(fd)


def _save_elsewhere(run_dir: Path, text: str) -> Path | None:
    """The full manifest in the temporary folder (another file system, often), or None."""
    try:
        tmpdir = Path(tempfile.gettempdir())
        if tmpdir.stat().st_dev == run_dir.stat().st_dev:
            return None  # the same full disk
        path = tmpdir / f"{run_dir.name}.manifest.json"
        _write_atomic(path, text)
    except OSError:
        return None
    return path


def write_final_manifest(run_dir: Path, manifest: dict[str, Any]) -> FinalManifest:
    """Write the manifest at the end of a run, so that its final state reaches the disk.

    First the full manifest (atomically, as :func:`write_manifest`). If that fails (a full disk,
    a quota), a minimal one (:data:`MINIMAL_KEYS` and ``minimal_manifest``: why), first
    atomically, then, when not even a small temporary file fits, written over the ``running``
    manifest's own blocks. The full manifest is then also saved in the temporary folder, when
    that is on another file system. Never raises :class:`OSError`: the caller says what happened
    (:meth:`FinalManifest.message`).
    """
    path = run_dir / MANIFEST_NAME
    text = _manifest_text(manifest)
    try:
        _write_atomic(path, text)
        return FinalManifest("full", path)
    except OSError as err:
        error = str(err.strerror or err)
    saved_to = _save_elsewhere(run_dir, text)
    small = _manifest_text(_minimal_manifest(manifest, error))
    try:
        _write_atomic(path, small)
        return FinalManifest("minimal", path, error, saved_to)
    except OSError:
        pass
    try:
        _overwrite_in_place(path, small)
        return FinalManifest("minimal", path, error, saved_to)
    except OSError:
        return FinalManifest("none", path, error, saved_to)


def _is_number(v: object) -> TypeGuard[int | float]:
    """A JSON number (not true/false)."""
    return isinstance(v, int | float) and not isinstance(v, bool)


# ---------------------------------------------------------------------------------- reading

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
        manifest_error: Why the manifest could not be read (``load_run(...,
            strict_manifest=False)`` only; ``manifest`` is then {}), else None.
    """

    path: Path
    manifest: dict[str, Any]
    meta: dict[str, Any]
    columns: dict[str, FloatArray]
    source: Literal["parquet", "arrows"]
    complete: bool
    manifest_error: str | None = None

    def _text(self, key: str) -> str | None:
        for src in (self.manifest, self.meta):
            v = src.get(key)
            if isinstance(v, str) and v:
                return v
        return None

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
        return self._text("experiment") or "?"

    @property
    def controller(self) -> str:
        """``manifest["controller"]`` (or ``"?"``)."""
        return self._text("controller") or "?"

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
        """``"completed"`` / ``"aborted"``, or ``"unknown"`` without a manifest (or a string)."""
        v = self.manifest.get("outcome")
        return v if isinstance(v, str) and v else "unknown"

    @property
    def metrics(self) -> dict[str, float | None]:
        """``manifest["metrics"]`` with every value a float or None."""
        raw = self.manifest.get("metrics") or {}
        out: dict[str, float | None] = {}
        if isinstance(raw, Mapping):
            for k, v in raw.items():
                out[str(k)] = float(v) if _is_number(v) else None
        return out

    @property
    def rrd_path(self) -> Path:
        """``<run>/recording.rrd`` (it may be missing)."""
        return self.path / RRD_NAME


def _kind(value: object) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true/false"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, str):
        return "a string"
    return "a number"


def _read_manifest(path: Path) -> dict[str, Any] | str:
    """The manifest at ``path`` as a dict, or why not: a phrase after "manifest.json is"."""
    try:
        data = path.read_bytes()
    except OSError as err:
        return f"unreadable: {err.strerror or err}"
    if not data.strip():
        return "empty"
    try:
        value = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as err:
        return f"not UTF-8: byte 0x{data[err.start]:02x} at offset {err.start}"
    except json.JSONDecodeError as err:
        return f"not JSON: {err.msg} at line {err.lineno} column {err.colno}"
    except (ValueError, RecursionError) as err:
        return f"not JSON: {type(err).__name__}"
    if not isinstance(value, dict):
        return f"not a JSON object: it is {_kind(value)}"
    return value


def load_manifest(run_dir: Path) -> dict[str, Any]:
    """``manifest.json`` of a run folder ({} when absent).

    Raises:
        RunFolderError: The manifest exists but is unreadable (not UTF-8, not JSON) or is not a
            JSON object.
    """
    path = Path(run_dir) / MANIFEST_NAME
    if not path.exists():
        return {}
    value = _read_manifest(path)
    if isinstance(value, str):
        raise RunFolderError(f"{path} is {value}")
    return value


def _columns(table: pa.Table, path: Path) -> dict[str, FloatArray]:
    """Every column as float64; a column that does not hold numbers makes the file damaged.

    Raises:
        RunFolderError: A column holds strings, lists, timestamps ... (named with its type).
    """
    out: dict[str, FloatArray] = {}
    for name in table.column_names:
        col = table.column(name)
        t = col.type
        if not (pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_boolean(t)
                or pa.types.is_null(t) or pa.types.is_decimal(t)):
            raise RunFolderError(f"{path}: column {name!r} holds {t}, not numbers: a damaged "
                                 "run")
        try:
            values = col.cast(pa.float64()).to_numpy(zero_copy_only=False)
        except pa.ArrowException as err:
            raise RunFolderError(f"{path}: column {name!r} ({t}) does not convert to float64 "
                                 f"({err})") from err
        out[name] = np.asarray(values, dtype=np.float64)
    return out


def _meta(schema: pa.Schema, path: Path) -> dict[str, Any]:
    try:
        return decode_meta(schema.metadata)
    except ValueError as err:  # not UTF-8 / not JSON
        raise RunFolderError(f"{path}: unreadable run meta in the schema ({err})") from err


def load_run(path: Path, *, strict_manifest: bool = True) -> Run:
    """Read a run folder (or the ``recording.rrd``/``manifest.json`` inside one).

    ``telemetry.parquet`` first; when it is missing, unreadable or damaged (a column that does
    not hold numbers), ``telemetry.arrows``.

    Args:
        path: The run folder, or a file in it.
        strict_manifest: False: an unreadable manifest does not raise; the run is read without
            it (``manifest`` {}) and ``manifest_error`` says why.

    Raises:
        RunFolderError: The folder does not exist, has neither a readable ``telemetry.parquet``
            nor a readable ``telemetry.arrows``, a telemetry column does not hold numbers, or
            (with ``strict_manifest``) the manifest is unreadable.
    """
    run_dir = Path(path)
    if run_dir.is_file():
        run_dir = run_dir.parent
    if not run_dir.is_dir():
        raise RunFolderError(f"{path}: no such run folder")
    manifest_error: str | None = None
    try:
        manifest = load_manifest(run_dir)
    except RunFolderError as err:
        if strict_manifest:
            raise
        manifest, manifest_error = {}, str(err)
    parquet = run_dir / PARQUET_NAME
    arrows = run_dir / ARROWS_NAME
    parquet_error: str | None = None
    if parquet.exists():
        try:
            table = pq.read_table(parquet)
            columns = _columns(table, parquet)
            meta = _meta(table.schema, parquet)
        except RunFolderError as err:
            parquet_error = str(err)
        except (OSError, pa.ArrowException) as err:
            parquet_error = f"{parquet}: unreadable ({err})"
        else:
            return Run(path=run_dir, manifest=manifest, meta=meta, columns=columns,
                       source="parquet", complete=True, manifest_error=manifest_error)
        if not arrows.exists():
            raise RunFolderError(parquet_error)
    if not arrows.exists():
        raise RunFolderError(f"{run_dir}: no {PARQUET_NAME} or {ARROWS_NAME}: not a run folder?")
    try:
        contents = read_arrow_stream(arrows)
        columns = _columns(contents.table, arrows)
    except RunFolderError as err:
        raise RunFolderError(str(err) + (f"; and {parquet_error}" if parquet_error else "")) \
            from err
    except ValueError as err:  # the stream's meta: not UTF-8 / not JSON
        raise RunFolderError(f"{arrows}: unreadable run meta in the schema ({err})") from err
    return Run(
        path=run_dir,
        manifest=manifest,
        meta=contents.meta,
        columns=columns,
        source="arrows",
        complete=contents.complete,
        manifest_error=manifest_error,
    )
