"""What the free pendulum adds to a tick: the pendulum encoder and the outer balance loop.

Two lockstep runs on the mock, side by side in the same process, in turn (A B A B …, after one
warm-up run of each that is not counted):

* ``pi``: ``rig run experiment pi --controller dsr`` on ``rig-mock`` (the clamped pendulum, one
  encoder on the bus, the ramp reference);
* ``fall``: ``rig run experiment fall --controller dsr`` on ``rig-mock-free`` (two encoders read
  every tick, θ̇ differentiated, the LQR balance loop giving M_ref, the pendulum checks).

Every call of ``Session.tick`` is timed with ``time.perf_counter`` (wall) and
``time.thread_time`` (the loop thread's CPU) and put in the phase the run logged for it. The
figures compared are the medians of STEADY (rotor at speed, gimbal held: the difference is the
second encoder's exchange and the pendulum checks) and of PROFILE (the law runs: the difference
adds the balance loop). The issue's budget: at most 20 µs more per tick. Two more figures time
the balance loop's step alone (``BalanceSource.evaluate``), and the AMT21 driver's own work for
one and for two encoders on an in-memory port (no syscalls): what is left of the difference is
the transport (a pty write and its settling on the mock; a USB-serial write on the rig).

Run: ``python benchmarks/bench_pendulum.py [--runs 3]``. The figures depend on the machine and
its load; nothing here is asserted by the tests.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from rig.config import load_experiment, load_rig
from rig.experiments.moment_source import BalanceSource
from rig.experiments.runner import RunRequest, run_request
from rig.experiments.session import Phase, Session

#: (phase before the tick, wall s, thread CPU s) of every timed call.
_TICKS: list[tuple[int, float, float]] = []


def _instrument() -> None:
    original: Callable[[Session, int, float, float], bool] = Session.tick

    def timed(self: Session, k: int, t_deadline: float, t_start: float) -> bool:
        phase = int(self.phase)
        w0, c0 = time.perf_counter(), time.thread_time()
        out = original(self, k, t_deadline, t_start)
        _TICKS.append((phase, time.perf_counter() - w0, time.thread_time() - c0))
        return out

    Session.tick = timed  # type: ignore[method-assign]


CASES = {"pi": ("pi", "mock"), "fall": ("fall", "mock-free")}


def one_run(case: str) -> dict[int, tuple[list[float], list[float]]]:
    """One lockstep run; per phase the tick times (wall, CPU), s."""
    experiment, rig = CASES[case]
    _TICKS.clear()
    with tempfile.TemporaryDirectory() as tmp:
        req = RunRequest.from_cli(experiment=experiment, controller="dsr", rig=rig,
                                  backend=None, lockstep=True, duration=None, seed=0,
                                  out=Path(tmp), view=False, serve=False, bind="127.0.0.1",
                                  faults=[])
        (res,) = run_request(req, echo=lambda s: None)
        phases = pq.read_table(res.run_dir / "telemetry.parquet",
                               columns=["phase"]).column("phase").to_numpy()
    if len(phases) != len(_TICKS):
        raise RuntimeError(f"{case}: {len(_TICKS)} timed ticks, {len(phases)} rows")
    out: dict[int, tuple[list[float], list[float]]] = {}
    for (_, wall, cpu), ph in zip(_TICKS, phases, strict=True):
        w, c = out.setdefault(int(ph), ([], []))
        w.append(wall)
        c.append(cpu)
    return out


def balance_step_us(n: int = 20000) -> float:
    """The balance loop's evaluate alone, µs per call (median of 5 rounds)."""
    rig, _ = load_rig("mock-free")
    exp, _ = load_experiment("fall")
    src = BalanceSource(rig, exp, np.array([1.0, 0.0, 0.0]))
    out = np.zeros(3)
    rounds = []
    for _ in range(5):
        t0 = time.perf_counter()
        for i in range(n):
            src.evaluate(i * 0.002, 3.0, 419.0, 0.05, 0.1, out)
        rounds.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(rounds)


def driver_us(n: int = 20000) -> tuple[float, float]:
    """The drivers' own work per tick without a transport: one encoder, two (µs, median of 5)."""
    from drivers.amt21 import Amt21Bus, EncoderSpec, encode_position_reply
    from rig.mock.answer_port import AnswerPort

    specs = [EncoderSpec(address=0x54, bits=14, name="gimbal"),
             EncoderSpec(address=0x58, bits=14, name="pendulum")]
    reply = encode_position_reply(1234)
    bus = Amt21Bus(AnswerPort({0x54: reply, 0x58: reply}), encoders=specs,
                   low_latency=False, timeout_s=1e-4)
    one, two = [], []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            bus.send_position_request(0x54)
            bus.receive_position(0x54)
        t1 = time.perf_counter()
        for _ in range(n):
            bus.send_position_request(0x58)
            bus.queue_position_request(0x54)
            bus.receive_all()
        t2 = time.perf_counter()
        one.append((t1 - t0) / n * 1e6)
        two.append((t2 - t1) / n * 1e6)
    return statistics.median(one), statistics.median(two)


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="counted runs per case")
    args = ap.parse_args()
    _instrument()
    for case in CASES:  # warm-up, not counted
        one_run(case)
    results: dict[str, list[dict[int, tuple[list[float], list[float]]]]] = {c: [] for c in CASES}
    for _ in range(args.runs):
        for case in CASES:
            results[case].append(one_run(case))

    def med(case: str, phase: Phase, which: int) -> float:
        xs = [x for r in results[case] for x in r.get(int(phase), ([], []))[which]]
        return statistics.median(xs) * 1e6 if xs else float("nan")

    def p99(case: str, phase: Phase, which: int) -> float:
        xs = [x for r in results[case] for x in r.get(int(phase), ([], []))[which]]
        return float(np.percentile(xs, 99)) * 1e6 if xs else float("nan")

    print(f"Session.tick, µs ({args.runs} runs per case, lockstep, DSR)")
    print(f"{'phase':<9} {'':>5} {'pi med':>8} {'fall med':>9} {'+':>7} "
          f"{'pi p99':>8} {'fall p99':>9}")
    for phase in (Phase.STEADY, Phase.PROFILE):
        for which, name in ((0, "wall"), (1, "cpu")):
            a, b = med("pi", phase, which), med("fall", phase, which)
            print(f"{phase.name:<9} {name:>5} {a:8.1f} {b:9.1f} {b - a:+7.1f} "
                  f"{p99('pi', phase, which):8.1f} {p99('fall', phase, which):9.1f}")
    print("paired: fall − pi of the runs done next to each other (median [lowest, highest]), µs")
    for phase in (Phase.STEADY, Phase.PROFILE):
        for which, name in ((0, "wall"), (1, "cpu")):
            diffs = []
            for r_pi, r_fall in zip(results["pi"], results["fall"], strict=True):
                xa = r_pi.get(int(phase), ([], []))[which]
                xb = r_fall.get(int(phase), ([], []))[which]
                if xa and xb:
                    diffs.append((statistics.median(xb) - statistics.median(xa)) * 1e6)
            if diffs:
                print(f"{phase.name:<9} {name:>5} {statistics.median(diffs):+7.1f} "
                      f"[{min(diffs):+.1f}, {max(diffs):+.1f}]")
    print(f"balance loop step alone: {balance_step_us():.2f} µs per call")
    one, two = driver_us()
    print(f"AMT21 driver, in-memory port: one encoder {one:.1f} µs, two {two:.1f} µs per tick "
          f"(+{two - one:.1f}; the rest of the difference above is the transport)")


if __name__ == "__main__":
    main()
