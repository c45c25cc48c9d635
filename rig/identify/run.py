"""``rig identify gimbal|rotor``: check, run, fit, show, write (the command's steps).

1. The options and the budget are checked before anything moves (:func:`check_budget`); a
   profile that is to be written is opened for editing then too (a shipped or unreadable one
   is refused at once).
2. The run: a procedure (:mod:`rig.identify.procedures`) through
   :func:`rig.bringup.procedure.run_procedure`, which ends in the usual safe stop and leaves a
   normal run folder.
3. The fit (:mod:`rig.identify.fit`) on the run's telemetry; its result (or why it failed) goes
   into the run's manifest under ``identification``, where ``rig report`` finds it.
4. The estimates with their standard errors and the residual; the change to the rig profile's
   ``[identified]`` as a diff, written with ``--yes`` or after the user confirms
   (:class:`~rig.config.editing.ProfileEdit`).

Every refusal is one line and exit code 2, with nothing written; a run that was stopped (a
fault, the angle budget left) is exit code 3, as for an experiment, with nothing written.
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from rig.bringup.commands import ProcedureAbortedError
from rig.bringup.procedure import run_procedure
from rig.config import RigProfile
from rig.config.editing import ProfileEdit
from rig.errors import ConfigError
from rig.experiments.states import Phase
from rig.identify.excitation import Chirp, check_budget
from rig.identify.fit import (
    FitResult,
    GimbalData,
    IdentificationError,
    RotorData,
    fit_gimbal,
    fit_rotor,
)
from rig.identify.procedures import ROTOR_SEGMENTS, IdentifyGimbal, IdentifyRotor
from rig.telemetry.run_folder import Run, load_manifest, load_run, write_manifest
from rig.terminal import Echo, Terminal

What = Literal["gimbal", "rotor"]


@dataclass
class IdentifyResult:
    """What ``rig identify`` did.

    Attributes:
        what: ``gimbal`` or ``rotor``.
        run_dir: The run folder.
        fit: The fit.
        diff: The change to the rig profile ("" when none was asked for).
        written: Whether the profile was written.
    """

    what: What
    run_dir: Path
    fit: FitResult
    diff: str
    written: bool


def _finite_positive(name: str, value: float | None, limit: float, unit: str) -> None:
    if value is not None and not (math.isfinite(value) and 0 < value <= limit):
        raise ConfigError(f"command line: {name} = {value:g}: allowed: 0 < value <= {limit:g} "
                          f"{unit}")


def identify(what: What, prof: RigProfile, path: Path, *, out: Path, echo: Echo | Terminal,
             torque: float | None = None, duration: float | None = None,
             current: float | None = None, write: bool = True, yes: bool = False,
             confirm: Callable[[str], bool] | None = None,
             lockstep: bool | None = None) -> IdentifyResult:
    """Identify the gimbal or the rotor of ``prof`` (see the module docstring).

    Args:
        what: ``gimbal`` or ``rotor``.
        prof: The rig profile (on the backend it is to run on).
        path: Its file (the one written).
        out: Parent folder of the run folder.
        echo: The console.
        torque: The chirp's amplitude (default ``identify.excitation_nm``).
        duration: The chirp's length (default ``identify.duration_s``).
        current: The rotor's spin-up current (default ``identify.rotor_current_a``).
        write: Offer to write ``[identified]`` (False: only report).
        yes: Write without asking.
        confirm: Asks the user (None and not ``yes``: nothing is written).
        lockstep: Virtual time on the mock (default).

    Raises:
        ConfigError: Bad options, an excitation beyond its budget, a profile that cannot be
            written (before anything moved), a fit that cannot be trusted or a profile that
            cannot be written (after the run): one line, nothing written.
        ProcedureAbortedError: The run was stopped (nothing written; exit code 3).
    """
    term = echo if isinstance(echo, Terminal) else Terminal(echo)
    ident = prof.identify
    proc: IdentifyGimbal | IdentifyRotor
    if what == "gimbal":
        _finite_positive("--torque", torque, ident.torque_nm, "N m (identify.torque_nm)")
        _finite_positive("--duration", duration, 600.0, "s")
        chirp = Chirp.from_profile(ident, torque, duration)
        source = f"{path}" if torque is None and duration is None else f"{path} with the options"
        pred = check_budget(prof, chirp, source)
        term.line(f"excitation: chirp {chirp.amplitude:g} N m, {chirp.f0:g} → {chirp.f1:g} Hz "
                  f"over {chirp.T:g} s; the model predicts ±{pred.angle_rad:.3f} rad, "
                  f"{pred.rate_rad_s:.2f} rad/s, {pred.torque_nm:.2f} N m (budget "
                  f"±{ident.angle_rad:g} rad, {ident.torque_nm:g} N m)")
        proc = IdentifyGimbal(chirp)
    else:
        _finite_positive("--current", current, ident.rotor_current_a,
                         "A (identify.rotor_current_a)")
        proc = IdentifyRotor(ident.rotor_current_a if current is None else current)
        term.line(f"rotor: spin-up at {proc.current_a:g} A to {ident.rotor_speed_rad_s:g} rad/s, "
                  f"coast {ident.coast_s:g} s, down at {-proc.current_a:g} A to "
                  f"{ident.rotor_low_rad_s:g} rad/s, coast {ident.coast_s:g} s, brake")
    edit = _open_edit(path) if write else None
    result = run_procedure(proc, prof, path, out=out, echo=term, lockstep=lockstep)
    if result.outcome != "completed":
        why = (result.reason or "").removeprefix(f"identify {what}: ")
        raise ProcedureAbortedError(f"identify {what}: the run was stopped: {why}; nothing "
                                    f"written (logs kept in {result.run_dir})")
    run = load_run(result.run_dir)
    try:
        if isinstance(proc, IdentifyGimbal):
            fit = fit_gimbal(gimbal_data(run, proc.window))
        else:
            fit = fit_rotor(rotor_data(run, proc.segments), ident.rotor_kt_nm_a)
    except IdentificationError as err:
        _record(result.run_dir, {"what": what, "error": str(err)})
        raise IdentificationError(f"{err}; nothing written (logs in {result.run_dir})") from err
    extra: dict[str, Any] = {"kt_nm_a": ident.rotor_kt_nm_a} if what == "rotor" else {}
    if isinstance(proc, IdentifyGimbal) and proc.window is not None:
        extra["window"] = list(proc.window)
    if isinstance(proc, IdentifyRotor):
        extra["segments"] = [[t, name] for t, name in proc.segments]
    _record(result.run_dir, {**fit.to_json(), **extra})
    for e in fit.estimates:
        term.line(f"  {e.describe()}")
    rows = "windows" if what == "gimbal" else "ESC samples"
    term.line(f"  fit: {fit.rows} {rows}, residual {fit.residual_rms:.3g} "
              f"({fit.residual_rel:.1%} of the signal), condition {fit.condition:.3g}"
              + (f", drive latency {fit.extra['latency_ticks']:.0f} ticks"
                 if "latency_ticks" in fit.extra else ""))
    if edit is None:
        return IdentifyResult(what, result.run_dir, fit, "", False)
    stamp = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    if "identified" not in edit.doc:  # a new table: say what it is above it
        first = fit.estimates[0]
        edit.set("identified", first.name, 0.0,
                 comment="What rig identify found (docs/hardware.md); a mock profile adopts it "
                         "([backend] plant_from)")
    for e in fit.estimates:
        # A friction within its noise of zero (check_physical let it through) is written as 0.
        edit.set("identified", e.name, round_to_se(max(0.0, e.value), e.se),
                 comment=f"± {e.se:.2g} (1 σ), rig identify {what} {stamp}, "
                         f"run {result.run_dir.name}")
    diff = edit.diff()
    term.line(diff.rstrip("\n") if diff else "(the profile already holds these values)")
    if not diff:
        return IdentifyResult(what, result.run_dir, fit, diff, False)
    if not yes and (confirm is None or not confirm(f"write [identified] into {path}?")):
        term.line("nothing written")
        return IdentifyResult(what, result.run_dir, fit, diff, False)
    edit.write()
    term.line(f"wrote [identified] into {path}", "ok")
    return IdentifyResult(what, result.run_dir, fit, diff, True)


def round_to_se(value: float, se: float) -> float:
    """``value`` to two digits of its standard error (0.04172705 ± 2.7e-05: 0.041727)."""
    if not (math.isfinite(se) and se > 0) or value == 0.0:
        return value
    return round(value, 1 - math.floor(math.log10(se)))


def _open_edit(path: Path) -> ProfileEdit:
    """The profile opened for editing before anything moves.

    A file that cannot be written is refused now (the check is repeated when it is written).
    """
    import os

    edit = ProfileEdit.open(path)
    if not os.access(path, os.W_OK) or not os.access(path.parent, os.W_OK):
        raise ConfigError(f"{path}: the profile cannot be written (read-only); nothing run, "
                          "nothing written (or use --no-write)")
    return edit


def _record(run_dir: Path, identification: dict[str, Any]) -> None:
    """Add the identification's result to the run's manifest."""
    manifest = load_manifest(run_dir)
    manifest["identification"] = identification
    try:
        write_manifest(run_dir, manifest)
    except OSError as err:
        raise ConfigError(f"{run_dir}: cannot add the fit to the manifest ({err.strerror}); "
                          "nothing written") from err


# ---------------------------------------------------------------------------------- data


def gimbal_data(run: Run, window: tuple[float, float] | None) -> GimbalData:
    """The excitation's ticks of an ``identify-gimbal`` run.

    Raises:
        IdentificationError: The run has no excitation (it never reached it).
    """
    c = run.columns
    if window is None:
        raise IdentificationError("identify gimbal: the run never reached the excitation")
    t = c["t"]
    sel = (c["phase"] == float(Phase.MOVE)) & (t >= window[0]) & (t <= window[1])
    rate = float(run.meta.get("rate_hz") or run.manifest.get("profiles", {}).get(
        "rig", {}).get("values", {}).get("loop", {}).get("rate_hz", 500.0))
    drive = c.get("gamma_drive")
    return GimbalData(gamma=c["gamma"][sel], gamma_dot=c["gamma_dot"][sel], u=c["u_cmd"][sel],
                      dt=1.0 / rate, gamma_drive=None if drive is None else drive[sel])


def rotor_data(run: Run, segments: list[tuple[float, str]]) -> RotorData:
    """The ESC's samples of an ``identify-rotor`` run, labelled by segment.

    A new sample is a row whose ESC sample age fell; its time is the tick's minus that age.
    """
    c = run.columns
    t, age = c["t"], c["age_esc_s"]
    move = c["phase"] == float(Phase.MOVE)
    prev = np.concatenate([[np.inf], age[:-1]])
    fresh = move & np.isfinite(age) & (age < prev) & np.isfinite(c["Omega"])
    ts = (t - age)[fresh]
    label = np.full(ts.size, -1, dtype=np.int64)
    for t0, name in segments:
        label[ts >= t0] = ROTOR_SEGMENTS.index(name)
    keep = label >= 0
    cur = c["esc_current_a"][fresh]
    return RotorData(t=ts[keep], omega=c["Omega"][fresh][keep],
                     current=np.nan_to_num(cur[keep], nan=0.0), segment=label[keep])
