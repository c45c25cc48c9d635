"""The run list behind ``rig logs``: every run folder in a folder, newest first, damaged ones too.

A damaged run (an unreadable manifest, values of the wrong type, telemetry without a manifest)
is listed with the reason instead of stopping the listing; a run whose rotor was still spinning
at its end says so.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.errors import ConfigError
from rig.telemetry.errors import RunFolderError
from rig.telemetry.files import ARROWS_NAME, MANIFEST_NAME, PARQUET_NAME, RRD_NAME
from rig.telemetry.metric_defs import METRIC_KEYS as METRIC_KEYS  # re-exported: the readers' name
from rig.telemetry.metric_defs import metric_info
from rig.telemetry.run_folder import _is_number, _read_manifest

#: Names whose presence makes a folder a run folder (listed, if need be as damaged).
RUN_MARKERS = (MANIFEST_NAME, MANIFEST_NAME + ".tmp", ARROWS_NAME, PARQUET_NAME, RRD_NAME)


def _short(v: object) -> str:
    text = json.dumps(v) if isinstance(v, str | list | dict | bool) or v is None else repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


_STR_KEYS = ("experiment", "controller", "outcome", "reason", "backend", "clock", "started_utc",
             "ended_utc")  # fmt: skip
_NUMBER_KEYS = ("start_angle_rad", "duration_s")
_INT_KEYS = ("seed", "fault_tick")
ROTOR_STATES = ("stopped", "coasting", "unknown")


def manifest_problems(manifest: Mapping[str, Any]) -> list[str]:
    """What is wrong in a manifest that is a JSON object: values of the wrong type.

    Only the keys that ``rig logs`` and ``rig report`` read are checked; a missing key is no
    problem (older manifests, minimal ones). Each problem names the key and the value, e.g.
    ``metrics.rms_error_nm is "abc", not a number``.
    """
    out: list[str] = []
    for key in _STR_KEYS:
        v = manifest.get(key)
        if v is not None and not isinstance(v, str):
            out.append(f"{key} is {_short(v)}, not a string")
    for key in _NUMBER_KEYS:
        v = manifest.get(key)
        if v is not None and not _is_number(v):
            out.append(f"{key} is {_short(v)}, not a number")
    for key in _INT_KEYS:
        v = manifest.get(key)
        if v is not None and not (isinstance(v, int) and not isinstance(v, bool)):
            out.append(f"{key} is {_short(v)}, not an integer")
    metrics = manifest.get("metrics")
    if isinstance(metrics, Mapping):
        for k, v in metrics.items():
            if k == "metrics_error":
                continue
            if v is not None and not _is_number(v):
                out.append(f"metrics.{k} is {_short(v)}, not a number")
    elif metrics is not None:
        out.append(f"metrics is {_short(metrics)}, not an object")
    warnings = manifest.get("warnings")
    if warnings is not None and not (isinstance(warnings, list)
                                     and all(isinstance(w, str) for w in warnings)):
        out.append(f"warnings is {_short(warnings)}, not a list of strings")
    rotor = manifest.get("rotor_at_end")
    if isinstance(rotor, Mapping):
        state = rotor.get("state")
        if state not in ROTOR_STATES:
            out.append(f"rotor_at_end.state is {_short(state)}, not one of "
                       f"{', '.join(ROTOR_STATES)}")
        for k in ("speed_rad_s", "coast_time_s"):
            v = rotor.get(k)
            if v is not None and not _is_number(v):
                out.append(f"rotor_at_end.{k} is {_short(v)}, not a number")
    elif rotor is not None:
        out.append(f"rotor_at_end is {_short(rotor)}, not an object")
    return out


def _rotor_text(manifest: Mapping[str, Any]) -> str | None:
    """``ROTOR COASTING ~348 rad/s`` when the run ended with the rotor not known to be stopped."""
    rotor = manifest.get("rotor_at_end")
    if not isinstance(rotor, Mapping):
        return None
    state = rotor.get("state")
    if state == "stopped":
        return None
    text = f"ROTOR {state.upper()}" if isinstance(state, str) else "ROTOR STATE UNKNOWN"
    speed, coast = rotor.get("speed_rad_s"), rotor.get("coast_time_s")
    if _is_number(speed) and math.isfinite(speed):
        text += f" ~{speed:.0f} rad/s"
    if _is_number(coast) and math.isfinite(coast):
        text += f" (coast ~{coast:.0f} s)"
    return text


def _no_manifest_reason(run_dir: Path) -> str:
    if (run_dir / (MANIFEST_NAME + ".tmp")).exists():
        return (f"no {MANIFEST_NAME}, only {MANIFEST_NAME}.tmp: its first manifest write did "
                "not finish")
    return (f"no {MANIFEST_NAME} beside the telemetry: a partial copy, or not written by "
            "rig run")


#: The headline metrics of ``rig logs``: metric key, column name, unit (the metric's).
LOG_METRICS: tuple[tuple[str, str, str], ...] = tuple(
    (key, name, metric_info(key)[0]) for key, name in (
        ("escape_time_50_s", "escape 50 %"),
        ("rms_error_nm", "RMS error"),
        ("peak_u_nm", "peak |u|"),
        ("peak_p_w", "peak |p|"),
        ("overshoot_rad", "overshoot"),
    ))


@dataclass(frozen=True)
class LogRow:
    """One run in ``rig logs``: its folder, outcome, headline metrics and what else to know.

    Attributes:
        name: The run folder's name (it starts with the UTC start time).
        outcome: ``completed``, ``aborted``, ``running`` (no final manifest), ``damaged`` (no
            readable manifest) or ``?`` (not a string).
        metrics: One cell per :data:`LOG_METRICS`: three significant digits, ``-`` when missing
            or not finite, ``?`` when not a number.
        notes: The abort reason, the rotor left spinning, a minimal manifest, what is damaged;
            ``; ``-separated, empty when there is nothing to say.
    """

    name: str
    outcome: str
    metrics: tuple[str, ...]
    notes: str

    def cells(self) -> list[str]:
        """The row's cells, in the order of ``rig logs``' columns."""
        return [self.name, self.outcome, *self.metrics, self.notes]


def _damaged(name: str, reason: str) -> LogRow:
    return LogRow(name, "damaged", ("-",) * len(LOG_METRICS), reason)


def run_row(run_dir: Path) -> LogRow:
    """The ``rig logs`` row of one run folder: outcome and headline metrics, or why not.

    Never raises on a damaged folder: an unreadable manifest (not UTF-8, not JSON, not an
    object) or a missing one makes the outcome ``damaged`` with the reason in the notes;
    values of the wrong type add ``damaged (...)`` to the notes, and what can be read is
    still shown.
    """
    name = run_dir.name
    try:
        if not (run_dir / MANIFEST_NAME).exists():
            return _damaged(name, _no_manifest_reason(run_dir))
    except OSError as err:
        return _damaged(name, f"cannot read the folder: {err.strerror or err}")
    m = _read_manifest(run_dir / MANIFEST_NAME)
    if isinstance(m, str):
        return _damaged(name, f"{MANIFEST_NAME} is {m}")
    problems = manifest_problems(m)
    raw_metrics = m.get("metrics")
    met: Mapping[str, Any] = raw_metrics if isinstance(raw_metrics, Mapping) else {}

    def fmt(key: str) -> str:
        v = met.get(key)
        if v is not None and not _is_number(v):
            return "?"
        return f"{v:.3g}" if v is not None and math.isfinite(v) else "-"

    outcome = m.get("outcome")
    text = outcome if isinstance(outcome, str) and outcome else "?"
    notes: list[str] = []
    if text == "aborted":
        reason = m.get("reason")
        notes.append(reason if isinstance(reason, str) else "?")
    rotor = _rotor_text(m)
    if rotor:
        notes.append(rotor)
    if "minimal_manifest" in m:
        notes.append("minimal manifest: the full one did not fit")
    if problems:
        shown = "; ".join(problems[:3]) + (f"; {len(problems) - 3} more" if len(problems) > 3
                                           else "")
        notes.append(f"damaged ({MANIFEST_NAME}: {shown})")
    return LogRow(name, text, tuple(fmt(key) for key, _, _ in LOG_METRICS), "; ".join(notes))


def _is_run_folder(path: Path) -> bool:
    try:
        return path.is_dir() and any((path / n).exists() for n in RUN_MARKERS)
    except OSError:
        return True  # unreadable: list it, and run_line says why


def list_runs(out: Path, last: int) -> list[LogRow]:
    """One row per recent run, newest first: outcome, headline metrics (see :func:`run_row`).

    Args:
        out: The folder of the run folders.
        last: List at most this many runs, the most recent (by folder name, which starts with
            the UTC start time); at least 1.

    A run folder is a sub-folder with a manifest or telemetry files (:data:`RUN_MARKERS`);
    other folders (e.g. a report's ``report_.../``) are left out. Damaged runs are listed too.

    Raises:
        ConfigError: ``last`` is below 1, or ``out`` is not a folder.
        RunFolderError: ``out`` cannot be read.
    """
    if last < 1:
        raise ConfigError(f"-n {last}: must be at least 1 (the number of recent runs to list)")
    if not out.exists():
        return []
    if not out.is_dir():
        raise ConfigError(f"--out {out}: not a folder")
    try:
        dirs = sorted((p for p in out.iterdir() if _is_run_folder(p)), key=lambda p: p.name,
                      reverse=True)
    except OSError as err:
        raise RunFolderError(f"{out}: cannot list the run folders ({err.strerror or err})") from err
    return [run_row(d) for d in dirs[:last]]


