"""Benchmark: the mock rig in lockstep, driven through the real drivers by a do-nothing controller.

Each 2 ms tick (500 Hz): advance the lockstep clock (plant sub-steps, cyclic CAN frames), poll the
ODrive (drain the virtual bus), read the gimbal encoder (request → pty → simulator thread →
reply), send a zero torque; every 10 ticks (50 Hz) send a selective VESC poll, settle, and decode
the reply. Prints simulated seconds per wall second and the per-tick cost of each part.

    python benchmarks/bench_mock.py [--seconds 10] [--substeps 4] [--free] [--repeat 3] [--profile]
                                     [--timing ideal|typical|worst]
    python benchmarks/bench_mock.py --baseline PATH [--repeat 6] [--seconds 10]

Two modes, side by side: ``threads`` (each serial simulator answers on its own reader thread, the
encoder read is a blocking round trip) and ``pump`` (what the mock backend of ``rig run`` uses: no
simulator threads, the clock's hook handles the serial traffic before advancing the plant, the
encoder reply is collected one tick after its request). Wall-clock figures depend on the
machine's load; compare runs on a quiet machine. The best run is the least disturbed estimate of
what the code costs (as ``timeit`` reports its minimum); the median shows what a busy machine
gives.

``--baseline PATH`` times another checkout of the project (PATH is its root, e.g. made with
``git worktree add /tmp/old <rev>``) in the same run: a worker process runs this script with
``PYTHONPATH=PATH`` (it checks that its ``rig`` and ``drivers`` came from PATH) and does the same
runs as this process, in turn with it (per mode, A B B A …, after one short warm-up run per side
and mode), so that the host's load weighs on both alike. For each mode and figure it prints the
new and the old median over the runs, new/old of the medians, and the median, lowest and highest
new/old of the pairs of runs done next to each other (the figure to trust on a loaded machine).
It also prints Ω at the end of every run: the same value on both sides says both simulated the
same thing. The import of the models falls back to their places before they moved to
``rig.config.mock``, so that revisions from before the move can be measured.
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import math
import os
import pstats
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import rig as rig_package
from drivers.amt21 import Amt21Bus
from drivers.errors import DriverError
from drivers.odrive_can import AxisState, OdriveCan
from drivers.vesc_uart import ValuesField, VescUart
from rig.clock import LockstepClock
from rig.mock import MockRig

try:
    from rig.config.mock import InitialState, MockRigParams, PendulumParams, PlantParams
except ImportError:
    # Only for ``--baseline`` against a revision before the models moved to rig.config.mock
    # (there rig.config is a module and the models live in rig.mock and rig.mock.plant).
    from rig.mock import MockRigParams
    from rig.mock.plant import (  # type: ignore[no-redef, attr-defined]
        InitialState,
        PendulumParams,
        PlantParams,
    )

sys.path.insert(0, str(Path(__file__).resolve().parent))
from baseline import Baseline, order, ratios, serve  # noqa: E402
from machine import steal_s  # noqa: E402

MASK = ValuesField.RPM | ValuesField.CURRENT_MOTOR | ValuesField.V_IN | ValuesField.FAULT


def run(seconds: float, substeps: int | None, free: bool,
        threads: bool = True, timing: str = "ideal") -> dict[str, float]:
    tick = 0.002
    extra: dict[str, Any] = {} if timing == "ideal" else {"timing": timing}
    params = MockRigParams(
        plant=PlantParams(initial=InitialState(omega_rad_s=419.0, gamma_rad=3.14159),
                          pendulum=PendulumParams(held=not free)),
        substeps=substeps, **extra,
    )
    # Timed links: a reply arrives when the clock gets there, so the encoder is read one tick
    # after its request in both modes (a late reply counts as a miss, as in rig run).
    pipelined = not threads or timing != "ideal"
    misses = 0
    clock = LockstepClock()
    if threads:
        rig = MockRig(params, seed=1, clock=clock).start()
    else:
        # The mode the mock backend uses: no simulator threads; the clock's hook handles the
        # serial traffic, then advances the plant (rig.hal.mock_backend).
        rig = MockRig(params, seed=1, clock=None, serial_threads=False).start()

        clock.add_hook(rig.step_to)  # as the backend's lockstep hook
    bus = rig.open_can_bus()  # python-can's virtual interface (rig.mock.virtual_can.DriverBus)
    odrive = OdriveCan(bus, 0, time_fn=clock.now)
    vesc = VescUart(rig.open_port("vesc", baudrate=115200, timeout=0), pole_pairs=7,
                    time_fn=clock.now)
    # A generous reply timeout: on a loaded machine the simulator's thread (threads mode) can
    # wait for a core longer than 0.2 s; the timeout only bounds a wait, it costs nothing.
    enc = Amt21Bus(rig.open_port("encoder", baudrate=2_000_000), time_fn=clock.now,
                   timeout_s=2.0)
    try:
        odrive.set_input_torque(0.0)
        odrive.set_axis_state(AxisState.CLOSED_LOOP_CONTROL)
        vesc.send_speed_rad_s(419.0)
        n = round(seconds / tick)
        t_adv = t_can = t_enc = t_vesc = 0.0
        per_tick: list[float] = []
        # As rig run's loop (rig.loop.realtime_section, lockstep runs too): the objects so far
        # frozen out of the collector's reach, the collector off while the ticks run.
        gc.collect()
        gc.freeze()
        gc_was_enabled = gc.isenabled()
        gc.disable()
        pc = time.perf_counter
        stolen = steal_s()
        cpu_start = time.process_time()
        w_start = pc()
        t = 0.0
        for k in range(n):
            w0 = pc()
            t = (k + 1) * tick
            clock.sleep_until(t)
            w1 = pc()
            odrive.poll()
            odrive.set_input_torque(0.0)
            w2 = pc()
            if not pipelined:
                enc.read_position()
            else:  # request at the end of a tick, reply collected at the next (as the backend)
                if k:
                    try:
                        enc.receive_position(timeout_s=1e-4)
                    except DriverError:
                        misses += 1
                enc.send_position_request()
            w3 = pc()
            if k % 10 == 0:
                if threads:
                    vesc.request_values_selective(MASK)
                    rig.settle()
                    vesc.poll()
                else:
                    if vesc.awaiting_reply:
                        vesc.poll()
                    vesc.request_values_selective(MASK)
            vesc.service()
            w4 = pc()
            t_adv += w1 - w0
            t_can += w2 - w1
            t_enc += w3 - w2
            t_vesc += w4 - w3
            per_tick.append(w4 - w0)
        wall = pc() - w_start
        cpu = time.process_time() - cpu_start
        stolen = steal_s() - stolen
        gc.unfreeze()
        if gc_was_enabled:
            gc.enable()
        truth = rig.truth()
        rig.check()
        us = 1e6 / n
        return {
            "ticks": n,
            "sim_s": n * tick,
            "wall_s": wall,
            "realtime_factor": n * tick / wall,
            "cpu_factor": n * tick / cpu,
            "cpu_us_per_tick": cpu * us,
            "tick_us_mean": wall * us,
            "tick_us_p50": statistics.median(per_tick) * 1e6,
            "tick_us_p99": sorted(per_tick)[int(0.99 * n)] * 1e6,
            "advance_us": t_adv * us,
            "  plant_us": rig.time_plant_s * us,
            "  devices_us": rig.time_devices_s * us,
            "  settle_us": rig.time_settle_s * us,
            "can_us": t_can * us,
            "encoder_us": t_enc * us,
            "vesc_us": t_vesc * us,
            "odrive_frames_per_tick": rig.odrive.frames_sent / n,
            "Omega_end": truth.Omega,
            "encoder_misses": float(misses),
            "steal_ms": stolen * 1e3,
        }
    finally:
        odrive.close()
        vesc.close()
        enc.close()
        rig.close()


#: Figures of a run compared with the old code's (all per tick but the real time factor).
COMPARED = ("realtime_factor", "cpu_us_per_tick", "tick_us_mean", "tick_us_p50", "tick_us_p99",
            "advance_us", "  plant_us", "  devices_us", "  settle_us", "can_us", "encoder_us",
            "vesc_us")
MODES = (("threads", True), ("pump", False))


def worker_request(cmd: dict[str, Any]) -> dict[str, float]:
    """The worker's answer to one ``run`` request: the figures of one run of this tree."""
    return run(cmd["seconds"], cmd["substeps"], cmd["free"], cmd["threads"])


def side_by_side(args: argparse.Namespace, root: Path) -> None:
    """Run new and old in turn (A B B A per mode), then print both medians and the ratios."""
    old = Baseline(__file__, root)
    new_runs: dict[str, list[dict[str, float]]] = {label: [] for label, _ in MODES}
    old_runs: dict[str, list[dict[str, float]]] = {label: [] for label, _ in MODES}
    try:
        print(f"new: {rig_package.__file__}")
        print(f"old: {old.rig_file}")
        for _, threads in MODES:  # warm-up, not counted
            run(1.0, args.substeps, args.free, threads)
            old.ask({"cmd": "run", "seconds": 1.0, "substeps": args.substeps, "free": args.free,
                     "threads": threads})
        for _, sides in order(max(1, args.repeat)):
            for label, threads in MODES:
                for side in sides:
                    if side == "new":
                        new_runs[label].append(run(args.seconds, args.substeps, args.free,
                                                   threads))
                    else:
                        old_runs[label].append(old.ask({
                            "cmd": "run", "seconds": args.seconds, "substeps": args.substeps,
                            "free": args.free, "threads": threads}))
    finally:
        old.close()
    mode = "free pendulum" if args.free else "held pendulum"
    substeps = args.substeps or math.ceil(0.002 / MockRigParams().max_step_s - 1e-9)
    print(f"mock rig, lockstep, 500 Hz, {substeps} RK4 sub-steps/tick, {mode}, "
          f"{args.seconds:g} s simulated per run, {len(new_runs['pump'])} runs per side and mode "
          f"({os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the end)")
    for label, _ in MODES:
        news, olds = new_runs[label], old_runs[label]
        print(f"  {label:<22}{'new':>10}{'old':>10}{'new/old':>9}"
              f"{'per round: median [min-max]':>30}")
        for key in COMPARED:
            a = [x[key] for x in news]
            b = [x[key] for x in olds]
            name = "real time factor (x)" if key == "realtime_factor" else key + " (us)"
            ma, mb = statistics.median(a), statistics.median(b)
            print(f"  {name:<22}{ma:>10.1f}{mb:>10.1f}{ma / mb:>9.3f}{ratios(a, b):>30}")
        print("    host steal per run (ms, both vCPUs): new "
              + ", ".join(f"{x['steal_ms']:.0f}" for x in news) + "; old "
              + ", ".join(f"{x['steal_ms']:.0f}" for x in olds))
        ends = {round(x["Omega_end"], 6) for x in news + olds}
        print("    Omega at the end (rad/s), every run of both: "
              + ", ".join(f"{v:.6f}" for v in sorted(ends)))
    print("(medians over the runs; 'per round': new/old of the runs next to each other. Times "
          "per tick: new/old > 1 is slower; real time factor: new/old < 1 is slower)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds")
    ap.add_argument("--substeps", type=int, default=None,
                    help="RK4 sub-steps per 2 ms tick (default: the mock's, steps of at most "
                         "max_step_s = 0.5 ms, i.e. 4)")
    ap.add_argument("--free", action="store_true", help="free pendulum (general RK4 path)")
    ap.add_argument("--timing", default="ideal", choices=("ideal", "typical", "worst"),
                    help="the links' timing preset (rig.mock.timing; default ideal)")
    ap.add_argument("--repeat", type=int, default=3, help="runs; the median run is shown")
    ap.add_argument("--profile", action="store_true", help="cProfile the run")
    ap.add_argument("--baseline", type=Path, metavar="PATH",
                    help="root of another checkout whose mock to time side by side")
    ap.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        serve(args.worker, worker_request)
        return
    if args.baseline is not None:
        side_by_side(args, args.baseline)
        return
    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
    results = {}
    for label, threads in MODES:
        runs = [run(args.seconds, args.substeps, args.free, threads, args.timing)
                for _ in range(max(1, args.repeat))]
        runs.sort(key=lambda x: x["realtime_factor"])
        results[label] = (runs[len(runs) // 2], runs)
    if args.profile:
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(25)
    mode = "free pendulum" if args.free else "held pendulum"
    load = os.getloadavg()[0]
    substeps = args.substeps or math.ceil(0.002 / MockRigParams().max_step_s - 1e-9)
    print(f"mock rig, lockstep, 500 Hz, {substeps} RK4 sub-steps/tick, {mode}, "
          f"timing {args.timing} "
          f"({os.cpu_count()} CPUs, load average {load:.1f} at the end); goal >= 10x real time")
    print(f"  {'':<28}{'threads':>12}{'pump (rig run)':>16}")
    rt, rp = results["threads"][0], results["pump"][0]
    def row(name: str, a: str, b: str) -> None:
        print(f"  {name:<28}{a:>12}{b:>16}")
    row("real time factor (median)", f"{rt['realtime_factor']:.1f}x",
        f"{rp['realtime_factor']:.1f}x")
    row("real time factor (best)", f"{results['threads'][1][-1]['realtime_factor']:.1f}x",
        f"{results['pump'][1][-1]['realtime_factor']:.1f}x")
    for label in ("threads", "pump"):
        print(f"    all runs, {label}: "
              + ", ".join(f"{x['realtime_factor']:.1f}" for x in results[label][1]))
    row("CPU us per tick", f"{rt['cpu_us_per_tick']:.0f}", f"{rp['cpu_us_per_tick']:.0f}")
    row("real time per CPU second", f"{rt['cpu_factor']:.1f}x", f"{rp['cpu_factor']:.1f}x")
    for key in ("tick_us_mean", "tick_us_p50", "tick_us_p99", "advance_us", "  plant_us",
                "  devices_us", "  settle_us", "can_us", "encoder_us", "vesc_us"):
        row(key + " (us)", f"{rt[key]:.1f}", f"{rp[key]:.1f}")
    for label in ("threads", "pump"):
        print(f"    host steal per run, {label} (ms, both vCPUs): "
              + ", ".join(f"{x['steal_ms']:.0f}" for x in results[label][1]))
    if args.timing != "ideal":
        print(f"  encoder replies missed (late): {rt['encoder_misses']:.0f} / "
              f"{rp['encoder_misses']:.0f} of {round(args.seconds / 0.002)} ticks")
    print(f"  ratio pump/threads: {rp['realtime_factor'] / rt['realtime_factor']:.2f}; "
          f"Omega at the end {rt['Omega_end']:.1f} / {rp['Omega_end']:.1f} rad/s")


if __name__ == "__main__":
    main()
