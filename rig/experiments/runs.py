"""Run folders: naming, the manifest, and the listing behind ``rig logs``."""

from __future__ import annotations

import datetime as dt
import importlib.metadata
import json
import math
import os
import re
import subprocess
from pathlib import Path
from typing import Any

from rig.errors import ConfigError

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
    """Versions of the packages that shape a run's results."""
    out: dict[str, str] = {}
    for name in ("cmg-rig", "numpy", "python-can", "pyserial", "pydantic", "rerun-sdk",
                 "pyarrow", "typer"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def git_revision() -> str | None:
    """The git revision of the source tree (with ``-dirty``), or None outside a checkout."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=here, capture_output=True, text=True, timeout=5, check=True,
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
