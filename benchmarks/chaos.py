"""Chaos: many lockstep runs with random faults and signals; every one must end, and say truly how.

Each run is a ``rig run experiment pi`` process on the mock (lockstep), with one to three faults
drawn from every kind the mock knows, at random times of the run clock (so in random phases:
arming, the move, the spin-up, the profile, the arrest, the spin-down), and in some runs a
SIGINT or SIGTERM at a random moment, or (as root, where ``mount -t tmpfs`` works) a disk that
fills up. For each run it checks:

* the process ended, and the run clock ended within the profile's time plus the phases' time
  limits and the safe stop's (``[sequence]``);
* the manifest is final: ``completed``, or ``aborted`` with a reason (and the fault's tick when
  the loop saw it);
* the gimbal torque was zero from the tick that saw the fault on;
* every file of the run folder is readable (telemetry, CAN and serial logs, events);
* a rotor still spinning at the end is reported (``rotor_at_end`` and a warning; not checked on
  a full disk, where the telemetry stops early).

A signal that arrives after the run has ended (its manifest final, its reason not the operator's)
ends the process with the signal's exit code; that is not counted as a failure.

    python benchmarks/chaos.py [--runs 300] [--seed 1] [--jobs 2] [--duration 1.0]
                               [--signals 0.15] [--disk-full 0.05] [--out DIR] [--keep]

It prints the counts, and every run that broke a rule with the rule and its command line; the
exit code is 1 when any did. ``tests/app/test_chaos.py`` runs 20 of them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from rig.config import load_experiment, load_rig
from rig.config.faults import FAULT_KINDS, WINDOWED_KINDS
from rig.telemetry.run_folder import load_run

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Case:
    """One chaos run: its faults, its signal, its disk."""

    index: int
    controller: str
    faults: list[str]
    signal_after_s: float | None = None
    signum: int = signal.SIGINT
    disk_bytes: int | None = None

    def describe(self) -> str:
        """The run in one line (to repeat it by hand)."""
        parts = [f"--controller {self.controller}"] + [f"--fault {f}" for f in self.faults]
        if self.signal_after_s is not None:
            parts.append(f"({signal.Signals(self.signum).name} after {self.signal_after_s:.2f} s)")
        if self.disk_bytes is not None:
            parts.append(f"(disk of {self.disk_bytes // 1024} kB)")
        return " ".join(parts)


@dataclass
class Outcome:
    """What one run did, and which rules it broke."""

    case: Case
    outcome: str = "?"
    broken: list[str] = field(default_factory=list)
    coasting: bool = False


def fault_text(rng: random.Random, kind: str, t_max_s: float) -> str:
    """One random fault of ``kind`` in the mock's ``--fault`` grammar."""
    at = rng.uniform(0.3, t_max_s)
    text = f"{kind}@{at:.3f}"
    if kind in WINDOWED_KINDS and rng.random() < 0.5:
        text += f"+{rng.uniform(0.01, 3.0):.2f}"
    if kind == "encoder-checkbit":
        text += f"*{rng.randint(1, 15)}"
    if kind == "serial-disconnect":
        text += ":" + rng.choice(("vesc", "encoder"))
    return text


def make_cases(n: int, seed: int, signals: float, disk_full: float,
               t_max_s: float) -> list[Case]:
    """``n`` random cases, the same for the same seed."""
    rng = random.Random(seed)
    cases = []
    for i in range(n):
        kinds = rng.sample(FAULT_KINDS, rng.randint(1, 3))
        case = Case(i, rng.choice(("sw", "dsr")), [fault_text(rng, k, t_max_s) for k in kinds])
        if rng.random() < signals:
            case.signal_after_s = rng.uniform(0.5, 4.0)
            case.signum = rng.choice((signal.SIGINT, signal.SIGTERM))
        if rng.random() < disk_full:
            case.disk_bytes = rng.choice((2, 4, 6)) * 1024 * 1024
        cases.append(case)
    return cases


def time_limit_s(duration_s: float) -> float:
    """The latest run-clock time a run may end at: every phase's limit, then the safe stop's."""
    rig, _ = load_rig("mock")
    exp, _ = load_experiment("pi")
    seq = rig.sequence
    move = math.pi / exp.move_rate_rad_s + 0.2 + exp.settle_time_s
    spin_up = rig.cmg.Omega_rad_s / rig.esc.spin_up_rate_rad_s2
    return (1.0 + seq.arm_timeout_s + move + spin_up + seq.steady_timeout_s + duration_s
            + seq.arrest_timeout_s + seq.spin_down_timeout_s + seq.safe_stop_timeout_s)


def _mount(size: int) -> Path | None:
    """A tmpfs of ``size`` bytes (None when this machine does not allow it)."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0 or shutil.which("mount") is None:
        return None
    where = Path(tempfile.mkdtemp(prefix="chaos-disk-"))
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                          capture_output=True, check=False)
    if done.returncode != 0:
        where.rmdir()
        return None
    return where


def _umount(where: Path) -> None:
    subprocess.run(["umount", str(where)], capture_output=True, check=False)
    shutil.rmtree(where, ignore_errors=True)


def run_in_process(controller: str, faults: list[str], duration_s: float,
                   logs: Path) -> tuple[int, str]:
    """One run in this (worker) process, as the CLI would do it; (exit code, console output)."""
    from typer.testing import CliRunner

    from rig.cli import app

    args = ["run", "experiment", "pi", "--controller", controller, "--duration",
            f"{duration_s:g}", "--out", str(logs)]
    for f in faults:
        args += ["--fault", f]
    done = CliRunner().invoke(app, args)
    # A run that completes exits 0: CliRunner then keeps exc_info (SystemExit(0)) but sets
    # exception to None, which is no failure.
    failed = done.exception is not None and not isinstance(done.exception, SystemExit)
    return done.exit_code, done.output + ("Traceback" if failed else "")


def run_case(case: Case, out: Path, duration_s: float, limit_s: float, wall_limit_s: float,
             pool: ProcessPoolExecutor) -> Outcome:
    """Run one case and check the rules.

    A signalled run is a ``rig`` process of its own, signalled a random time after its run
    folder appeared; the others run in a worker process of ``pool`` (no interpreter start-up).
    """
    result = Outcome(case)
    disk = _mount(case.disk_bytes) if case.disk_bytes is not None else None
    logs = (disk if disk is not None else out) / f"run-{case.index:04d}"
    try:
        if case.signal_after_s is None:
            code, output = pool.submit(run_in_process, case.controller, case.faults, duration_s,
                                       logs).result(timeout=wall_limit_s)
        else:
            code, output = _signalled(case, logs, duration_s, wall_limit_s, result)
        if "Traceback" in output:
            result.broken.append("printed a traceback")
        _check_folder(result, logs, limit_s, code, output, disk_full=disk is not None)
    finally:
        if disk is not None:
            _umount(disk)
    return result


def _signalled(case: Case, logs: Path, duration_s: float, wall_limit_s: float,
               result: Outcome) -> tuple[int, str]:
    cmd = [sys.executable, "-c", "from rig.cli import main; main()", "run", "experiment", "pi",
           "--controller", case.controller, "--duration", f"{duration_s:g}", "--out", str(logs)]
    for f in case.faults:
        cmd += ["--fault", f]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=ROOT)
    t_end = time.monotonic() + wall_limit_s
    # The signal goes to a run that has begun (its manifest exists), not to an interpreter
    # still importing (that one just exits with "interrupted", before any run folder).
    while proc.poll() is None and time.monotonic() < t_end:
        if any(logs.glob("*/manifest.json")):
            break
        time.sleep(0.02)
    try:
        proc.wait(timeout=case.signal_after_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(case.signum)
    try:
        output, _ = proc.communicate(timeout=max(1.0, t_end - time.monotonic()))
    except subprocess.TimeoutExpired:
        proc.kill()
        output, _ = proc.communicate()
        result.broken.append(f"did not end within {wall_limit_s:g} s of wall time")
    return proc.returncode, output


def _check_folder(result: Outcome, logs: Path, limit_s: float, code: int | None, output: str,
                  disk_full: bool) -> None:
    folders = sorted(p for p in logs.iterdir() if p.is_dir()) if logs.is_dir() else []
    if len(folders) != 1:
        result.broken.append(f"{len(folders)} run folders (expected 1); exit code {code}")
        return
    run_dir = folders[0]
    try:
        manifest = json.loads((run_dir / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        result.broken.append(f"manifest unreadable: {err}")
        return
    result.outcome = str(manifest.get("outcome"))
    if disk_full and result.outcome == "running":
        # A disk too full for the final manifest: the console must have said so.
        if "could not write" not in output:
            result.broken.append("manifest left 'running' without a word on the console")
        return
    if result.outcome not in ("completed", "aborted"):
        result.broken.append(f"manifest outcome {result.outcome!r}")
        return
    late_signal = (result.case.signal_after_s is not None
                   and not str(manifest.get("reason") or "").startswith("operator: ")
                   and code in (-signal.SIGINT, -signal.SIGTERM, 130, 143))
    if late_signal:
        pass  # it came after the run had ended (its manifest is final) and ended the process
    elif (code == 0) != (result.outcome == "completed") or code not in (0, 3):
        result.broken.append(f"exit code {code} for outcome {result.outcome}")
    if result.outcome == "aborted" and not manifest.get("reason"):
        result.broken.append("aborted without a reason")
    phases = manifest.get("phases") or []
    if phases and phases[-1].get("phase") != "DONE":
        result.broken.append(f"last phase {phases[-1].get('phase')}, not DONE")
    if phases and float(phases[-1].get("t", 0.0)) > limit_s:
        result.broken.append(f"ended at {phases[-1]['t']:.1f} s of run time (limit {limit_s:g} s)")
    try:
        run = load_run(run_dir)
    except Exception as err:  # noqa: BLE001 - any failure to read is what this checks
        if not disk_full:
            result.broken.append(f"telemetry unreadable: {type(err).__name__}: {err}")
        return
    tick, u_cmd, omega = run["tick"], run["u_cmd"], run["Omega"]
    fault_tick = manifest.get("fault_tick")
    if fault_tick is not None:
        after = tick >= int(fault_tick)
        if after.any() and np.any(u_cmd[after] != 0.0):
            first = int(tick[after][np.flatnonzero(u_cmd[after] != 0.0)[0]])
            result.broken.append(f"torque not zero after the fault (tick {first}, fault at "
                                 f"{fault_tick})")
    if not disk_full:
        for name in ("can.asc", "serial.log", "events.jsonl"):
            path = run_dir / name
            if not path.exists():
                result.broken.append(f"{name} missing")
        try:
            for _ in can.LogReader(str(run_dir / "can.asc")):
                pass
            for line in (run_dir / "events.jsonl").read_text(encoding="utf-8").splitlines():
                json.loads(line)
            (run_dir / "serial.log").read_text(encoding="utf-8")
        except Exception as err:  # noqa: BLE001
            result.broken.append(f"a log is unreadable: {type(err).__name__}: {err}")
    if disk_full:
        return  # the telemetry stops where the disk filled: its last Ω is not the run's last
    rig, _ = load_rig("mock")
    stopped = max(rig.sequence.rotor_stopped_min_rad_s,
                  rig.sequence.rotor_stopped_fraction * rig.cmg.Omega_rad_s)
    finite = omega[np.isfinite(omega)]
    rotor = manifest.get("rotor_at_end") or {}
    if finite.size and finite[-1] >= stopped:
        result.coasting = True
        if rotor.get("state") != "coasting":
            result.broken.append(f"rotor at {finite[-1]:.0f} rad/s at the end, reported "
                                 f"{rotor.get('state')!r}")
        elif not any("still spinning" in w for w in manifest.get("warnings", [])):
            result.broken.append("a spinning rotor without a warning")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=max(1, min(2, os.cpu_count() or 1)))
    ap.add_argument("--duration", type=float, default=1.0, help="profile duration, s")
    ap.add_argument("--signals", type=float, default=0.15, help="share of runs signalled")
    ap.add_argument("--disk-full", type=float, default=0.05, help="share on a small tmpfs")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--keep", action="store_true", help="keep the run folders")
    args = ap.parse_args(argv)
    limit = time_limit_s(args.duration)
    cases = make_cases(args.runs, args.seed, args.signals, args.disk_full, t_max_s=22.0)
    out = args.out or Path(tempfile.mkdtemp(prefix="chaos-"))
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with ProcessPoolExecutor(max_workers=args.jobs) as workers, \
            ThreadPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(
            lambda c: run_case(c, out, args.duration, limit, 600.0, workers), cases))
    wall = time.monotonic() - t0
    outcomes = Counter(r.outcome for r in results)
    broken = [r for r in results if r.broken]
    print(f"chaos: {len(results)} runs (seed {args.seed}) in {wall:.0f} s: "
          + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items()))
          + f"; rotor left coasting (reported) {sum(r.coasting for r in results)}; "
          f"signalled {sum(c.signal_after_s is not None for c in cases)}; "
          f"full disk {sum(c.disk_bytes is not None for c in cases)}")
    for r in broken:
        print(f"  run {r.case.index}: {r.case.describe()}")
        for b in r.broken:
            print(f"    {b}")
    ok = len(results) - len(broken)
    print(f"{ok} passed, {len(broken)} failed")
    if not args.keep and args.out is None:
        shutil.rmtree(out, ignore_errors=True)
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())

