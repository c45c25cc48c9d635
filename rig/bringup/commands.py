"""The bring-up commands behind the CLI: ``rig check``, ``jog``, ``spin``, ``calibrate``.

Each takes the command line's values, checks them against the rig profile before anything
moves (one :class:`~rig.errors.ConfigError` line, exit code 2), says what it is about to move,
runs its procedure (:mod:`rig.bringup.procedure`: a run folder, the usual safe stop) and
reports. ``rig/cli.py`` only parses and calls these.
"""

from __future__ import annotations

import math
import queue
import threading
from collections.abc import Callable
from pathlib import Path

from rig.bringup.calibrate import (
    Answer,
    Asker,
    Calibration,
    CalibrationError,
    EncoderCalibration,
    GuidedMoves,
    check_step,
    solve,
)
from rig.bringup.jog import Jog, JogPlan, agreement
from rig.bringup.procedure import ProcedureResult, run_procedure
from rig.bringup.spin import Spin, SpinPlan
from rig.config import RigProfile, load_rig
from rig.config.editing import ProfileEdit
from rig.errors import ConfigError, RigError
from rig.experiments.request import CheckOptions
from rig.hal.base import CheckResult
from rig.terminal import Terminal

#: Asks the user a question; returns the answer (None: no terminal to ask at).
Ask = Callable[[str], str | None]


class ProcedureAbortedError(RigError):
    """A procedure's run ended in a safe stop (exit code 3, as an aborted run)."""

    exit_code = 3


def load(rig: str, backend: str | None) -> tuple[RigProfile, Path]:
    """The rig profile (on ``--backend`` if given) and its path.

    Raises:
        ConfigError: A bad option or profile.
    """
    opts = CheckOptions.parse(rig=rig, backend=backend)
    _, path = load_rig(rig)
    return opts.load_rig(), path


def _ended(result: ProcedureResult, what: str) -> None:
    if result.outcome != "completed":
        raise ProcedureAbortedError(f"{what}: stopped safely: {result.reason}; logs kept in "
                                    f"{result.run_dir}")


# ---------------------------------------------------------------------------------- rig check


def describe_backend(rig: RigProfile, rig_path: Path) -> list[str]:
    """What ``rig check`` says answered: the mock and its simulators, or the real devices."""
    if rig.backend_kind == "mock":
        from rig.hal.mock_backend import mock_params

        p = mock_params(rig)
        od, vesc = p.odrive, p.vesc
        fw = ".".join(str(x) for x in od.fw_version[:3])
        hw = ".".join(str(x) for x in od.hw_version[:2])
        pend = p.plant.pendulum
        encs = ", ".join(f"0x{e.address:02x} ({e.measures}, {e.bits}-bit)"
                         for e in p.encoders.encoders)
        return [
            f"backend: MOCK (no hardware): rig profile '{rig.name}' ({rig_path}) names the mock "
            "backend; what answered are simulators:",
            f"  simulated ODrive: CAN Simple {od.firmware}, node {od.node_id}, firmware {fw}, "
            f"hw {hw}, on a python-can virtual bus (rig.mock.odrive_sim)",
            f"  simulated VESC: firmware {vesc.fw_version[0]}.{vesc.fw_version[1]}, hw "
            f"'{vesc.hw_name}', on a serial pair (rig.mock.vesc_sim)",
            f"  simulated AMT21 encoders: {encs}, on a serial pair (rig.mock.amt21_sim)",
            f"  physics: CMG on a {'clamped' if pend.held else 'free'} pendulum "
            "(rig.mock.plant)",
        ]
    d, e, enc = rig.drive, rig.esc, rig.encoder
    return [
        f"backend: HARDWARE: rig profile '{rig.name}' ({rig_path})",
        f"  ODrive node {d.node_id} (CAN Simple {d.firmware}) on {d.interface}:{d.channel} at "
        f"{d.bitrate} bit/s",
        f"  VESC on {e.port} at {e.baudrate} baud",
        f"  AMT21 gimbal encoder 0x{enc.gimbal_address:02x}"
        + (f" and pendulum encoder 0x{enc.pendulum_address:02x}"
           if enc.pendulum_address is not None else "")
        + f" on {enc.port} at {enc.baudrate} baud",
    ]


def check_lines(rig: RigProfile, rows: list[CheckResult]) -> list[str]:
    """The rows of ``rig check``: ``ok``/``FAIL`` on hardware, ``sim``/``FAIL`` on the mock."""
    width = max((len(r.device) for r in rows), default=0)
    good = "sim " if rig.backend_kind == "mock" else "ok  "
    return [f"{good if r.ok else 'FAIL'} {r.device:<{width}}  {r.check:<28} {r.detail}"
            for r in rows]


# ---------------------------------------------------------------------------------- rig jog


def jog(rig: str, backend: str | None, *, to_deg: float | None, by_deg: float | None,
        rate_deg_s: float | None, for_s: float | None, out: Path, term: Terminal) -> Jog:
    """``rig jog``: check, say what moves, run, compare the encoder with the drive.

    Raises:
        ConfigError: A bad option or profile (nothing moved).
        ProcedureAbortedError: The jog ended in a safe stop.
    """
    prof, path = load(rig, backend)
    plan = JogPlan.from_options(prof, to_deg=to_deg, by_deg=by_deg, rate_deg_s=rate_deg_s,
                                for_s=for_s)
    if plan.for_s is not None:
        what = f"at {math.degrees(plan.rate_rad_s):+.3g}°/s for {plan.for_s:g} s"
    elif plan.to_rad is not None:
        what = f"to γ = {math.degrees(plan.to_rad):+.3g}° (by the encoder)"
    else:
        what = f"by {math.degrees(plan.by_rad or 0.0):+.3g}° (by the drive)"
    vmax = math.degrees(prof.limits.gimbal_rate_max_rad_s)
    term.line(f"jog: the gimbal moves {what}, peak rate {math.degrees(plan.rate_rad_s):.3g}°/s, "
              f"in the drive's velocity mode (limits: {vmax:.4g}°/s, {prof.limits.u_max_nm:g} "
              "N m); the rotor stays at rest")
    proc = Jog(plan)
    result = run_procedure(proc, prof, path, out=out, echo=term)
    _ended(result, "jog")
    term.line(f"encoder and drive: {agreement(*proc.moved())}",
              "ok" if agreement(*proc.moved()).startswith("agree") else "warning")
    return proc


# ---------------------------------------------------------------------------------- rig spin


def spin(rig: str, backend: str | None, *, omega: float | None, hold_s: float, out: Path,
         term: Terminal) -> Spin:
    """``rig spin``: check, say what moves, run.

    Raises:
        ConfigError: A bad option or profile (nothing moved).
        ProcedureAbortedError: The spin ended in a safe stop.
    """
    prof, path = load(rig, backend)
    plan = SpinPlan.from_options(prof, omega=omega, hold_s=hold_s)
    term.line(f"spin: the rotor spins up to {plan.omega_rad_s:g} rad/s at "
              f"{prof.esc.spin_up_rate_rad_s2:g} rad/s², is held {plan.hold_s:g} s, and is "
              f"spun down ({prof.esc.spin_down}); the gimbal is held where it is")
    proc = Spin(plan)
    result = run_procedure(proc, prof, path, out=out, echo=term)
    _ended(result, "spin")
    return proc


# ---------------------------------------------------------------------------------- calibrate


def calibrate_encoder(rig: str, backend: str | None, *, step_deg: float,
                      rate_deg_s: float | None, mark_reached: bool, yes: bool, out: Path,
                      term: Terminal, ask: Ask | None) -> ProfileEdit:
    """``rig calibrate encoder`` (:mod:`rig.bringup.calibrate`).

    Raises:
        ConfigError: A bad option, a shipped, read-only or changed profile (nothing written).
        CalibrationError: The calibration cannot converge (nothing written).
        ProcedureAbortedError: A run ended in a safe stop (nothing written).
    """
    prof, path = load(rig, backend)
    edit = ProfileEdit.open(path)  # a shipped profile is refused before anything moves
    edit.check_writable()
    step_rad, rate = check_step(prof, step_deg, rate_deg_s)
    if not mark_reached and ask is None:
        raise ConfigError("command line: rig calibrate encoder needs --mark-reached when it is "
                          "not run at a terminal (nobody to ask for the jogs); nothing written")
    mock = prof.backend_kind == "mock"
    guided: GuidedMoves | None = None
    asker: Asker | None = None
    if not mark_reached and ask is not None:
        answers: queue.Queue[Answer] = queue.Queue()
        idle = threading.Event()
        guided = GuidedMoves(answers, idle, rate, wait=mock)
        asker = Asker(ask, term.line, guided)
        term.line("calibrate: once the drive is armed, jog the gimbal until the rotor's spin axis "
                  "is on the γ = 0 mark (docs/hardware.md): each answer is a jog by that many "
                  "degrees on the drive, the gimbal held in between")
    elif mock:
        term.line("--mark-reached on the mock: the mock stands in for you and jogs to its own "
                  "true γ = 0 (the plant's), which the rig profile does not know")
    term.line(f"calibrate: at the mark the gimbal is held, moved {step_deg:+g}° on the drive "
              f"and back, at up to {math.degrees(rate):.3g}°/s; the rotor stays at rest")
    proc = EncoderCalibration(step_rad, rate, seek_true_mark=mock and mark_reached,
                              guided=guided)
    if asker is not None:
        asker.start()
    try:
        result = run_procedure(proc, prof, path, out=out, echo=term)
    finally:
        if asker is not None:
            asker.done.set()
    if result.outcome != "completed" and result.reason is not None and (
            "stopped by the user" in result.reason):
        raise ConfigError(f"{result.reason}; nothing written (the rig stopped safely; logs in "
                          f"{result.run_dir})")
    if result.outcome != "completed":
        raise ProcedureAbortedError(f"calibration: stopped safely: {result.reason}; nothing "
                                    f"written; logs kept in {result.run_dir}")
    cal = solve(prof, proc.mark, proc.stepped, step_rad)
    sign = "agree" if cal.ratio > 0 else "DISAGREE (the direction is flipped)"
    term.line(f"at the mark the encoder read γ = {math.degrees(cal.at_mark_rad):+.3f}° (it should "
              f"read 0); on the step encoder and drive {sign} (ratio {cal.ratio:+.4f})")
    return write_calibration(edit, path, cal, yes=yes, term=term, ask=ask)


def calibrate_encoder_measured(rig: str, backend: str | None, *, amplitude_deg: float,
                               period_s: float, cycles: int, yes: bool, out: Path,
                               term: Terminal, ask: Ask | None) -> ProfileEdit:
    """``rig calibrate encoder --measured`` (:mod:`rig.bringup.measured`).

    Raises:
        ConfigError: A bad option, no pendulum encoder, a shipped, read-only or changed profile
            (nothing written).
        CalibrationError: The fit cannot converge (nothing written).
        ProcedureAbortedError: The run ended in a safe stop (nothing written).
    """
    import json

    from rig.bringup.measured import MeasuredCalibration, SweepPlan, fit_offset
    from rig.bringup.measured import solve as solve_measured
    from rig.telemetry.run_folder import load_run

    prof, path = load(rig, backend)
    edit = ProfileEdit.open(path)  # a shipped profile is refused before anything moves
    edit.check_writable()
    plan = SweepPlan.from_options(prof, amplitude_deg=amplitude_deg, period_s=period_s,
                                  cycles=cycles)
    term.line(f"calibrate (measured): the rotor spins up to {plan.omega_rad_s:g} rad/s, the "
              f"gimbal sweeps ±{amplitude_deg:g}° about where it stands ({cycles} periods of "
              f"{period_s:g} s, up to {math.degrees(plan.peak_rate_rad_s):.3g}°/s) and the "
              "pendulum's response gives the offset; the pendulum must be free to swing a little")
    proc = MeasuredCalibration(plan)
    result = run_procedure(proc, prof, path, out=out, echo=term)
    if result.outcome != "completed":
        raise ProcedureAbortedError(f"calibration: stopped safely: {result.reason}; nothing "
                                    f"written; logs kept in {result.run_dir}")
    try:
        fit = fit_offset(load_run(result.run_dir), proc.sweep_window, plan.omega_rad_s)
    except CalibrationError as err:
        raise CalibrationError(f"{err} (logs in {result.run_dir})") from err
    (result.run_dir / "calibration.json").write_text(
        json.dumps(fit.to_json(), indent=2) + "\n", encoding="utf-8")
    cal = solve_measured(prof, fit)
    sign = "agree" if fit.sign > 0 else "DISAGREE (the direction is flipped)"
    term.line(f"the pendulum's response puts the true γ = 0 at γ = "
              f"{math.degrees(fit.delta_rad):+.3f}° ± {math.degrees(fit.delta_se_rad):.3f}° "
              f"(1 σ; the window's halves agree within {math.degrees(fit.halves_rad):.2f}°) "
              f"by the present calibration (pendulum swing "
              f"{math.degrees(fit.theta_swing_rad):.2f}°, {fit.response_snr:.0f} σ); on the sweep "
              f"encoder and drive {sign} (slope {fit.ratio:+.4f})")
    return write_calibration(edit, path, cal, yes=yes, term=term, ask=ask)


def write_calibration(edit: ProfileEdit, path: Path, cal: Calibration, *, yes: bool,
                      term: Terminal, ask: Ask | None) -> ProfileEdit:
    """Show the change to ``[encoder]`` as a diff and write it (after ``--yes`` or a yes).

    Raises:
        ConfigError: Not confirmed, or the profile changed on disk or cannot be written.
    """
    edit.set("encoder", "angle_offset_rad", round(cal.angle_offset_rad, 6))
    edit.set("encoder", "direction", cal.direction)
    diff = edit.diff()
    if not diff:
        term.line(f"{path}: already calibrated; nothing to write", "ok")
        return edit
    term.line(f"the change to {path}:")
    for line in diff.splitlines():
        term.line(line, "dim")
    if not yes:
        answer = None if ask is None else ask("write this change? [y/N] ")
        if answer is None or answer.strip().lower() not in ("y", "yes"):
            raise ConfigError(f"{path}: not confirmed; nothing written (--yes writes without "
                              "asking)")
    edit.write()
    term.line(f"wrote {path}: [encoder] angle_offset_rad = {cal.angle_offset_rad:.6f}, "
              f"direction = {cal.direction:+d}", "ok")
    return edit


__all__ = ["Ask", "CalibrationError", "ProcedureAbortedError", "calibrate_encoder",
           "calibrate_encoder_measured", "write_calibration",
           "check_lines", "describe_backend", "jog", "load", "spin"]
