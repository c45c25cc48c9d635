"""What telemetry costs the control thread per tick: the ring against one ``rr.log`` per signal.

Both paths run a 500 Hz loop (sleep, then spin the last 0.3 ms, like ``RealtimeClock``) that fills a
24-column row per tick and hands it to telemetry:

- **ring**: ``TelemetryRing.push(row)`` + ``TelemetryWriter.check()`` on the control thread, with
  the writer thread running (Arrow IPC stream, ``recording.rrd``, every 50 ms) and a live viewer
  connected (a served web viewer: ``rerun --serve-web --bind 127.0.0.1``, fed via ``GrpcSink``).
- **rr.log**: one ``rec.log(entity, rr.Scalars(value))`` per signal per tick (23 calls) on the
  control thread, to a recording stream with a file sink and the same live viewer.

Printed per path: the time spent in telemetry on the control thread per tick (median, p99, max)
and the loop's lateness while it runs (what the other threads cost the loop through the GIL).
Two references put them in context: the same loop calling an empty function (the floor: code
that runs once every 2 ms finds the interpreter's caches cold, so even a no-op call costs about
a microsecond there), and ``push`` in a tight loop (warm caches).

Run: ``python benchmarks/bench_telemetry.py [--seconds 5] [--no-live]``. The figures depend on
the machine and its load; nothing here is asserted by the tests.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import rerun as rr

from rig.telemetry.rerun_blueprint import entity_path
from rig.telemetry.rerun_live import LiveSink
from rig.telemetry.ring import TelemetryRing
from rig.telemetry.writer import TelemetryWriter

COLUMNS = (
    "t", "M_ref", "M_est", "gamma", "gamma_dot", "gamma_dot_ref", "gamma_ddot_f", "u_est",
    "u_cmd", "u_meas", "p_est", "Omega", "delta_O", "delta_sat", "delta_uns", "delta_SR",
    "tick_late_s", "tick_compute_s", "w_sat", "w_uns", "enc_age_s", "iq_a", "vbus_v", "seq",
)  # fmt: skip
META = {"rate_hz": 500.0, "gimbal_axes": [[0, 0, 1]], "spin_axes0": [[1, 0, 0]], "J_Ws": 0.02}
PERIOD_S = 0.002
SPIN_S = 0.0003


def loop(ticks: int, telemetry: Callable[[np.ndarray, int], None]) -> tuple[np.ndarray, np.ndarray]:
    """Run ``ticks`` ticks at 500 Hz; return (telemetry cost, lateness) per tick in seconds."""
    row = np.zeros(len(COLUMNS))
    cost = np.zeros(ticks)
    late = np.zeros(ticks)
    perf = time.perf_counter
    deadline = perf() + PERIOD_S
    for k in range(ticks):
        rem = deadline - perf()
        if rem > SPIN_S:
            time.sleep(rem - SPIN_S)
        while perf() < deadline:
            pass
        start = perf()
        late[k] = start - deadline
        # the "control work": fill the row in place (not timed)
        t = k * PERIOD_S
        row[0] = t
        row[1:23] = np.sin(t + np.arange(22, dtype=float))
        row[23] = k
        t0 = perf()
        telemetry(row, k)
        cost[k] = perf() - t0
        deadline += PERIOD_S
        if deadline < perf():  # overran: skip the missed deadlines instead of bursting
            deadline = perf() + PERIOD_S
    return cost, late


def thread_cpu_s() -> dict[str, float]:
    """CPU time of this process's Python threads by name (Linux: /proc/self/task/*/stat)."""
    names = {t.native_id: t.name for t in threading.enumerate()}
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for tid, name in names.items():
        try:
            fields = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[name] = (int(fields[11]) + int(fields[12])) / tick  # utime + stime
    return out


def stats_us(x: np.ndarray) -> str:
    us = x * 1e6
    return f"{np.median(us):8.2f} {np.percentile(us, 99):8.2f} {us.max():9.1f}"


def bench_ring(ticks: int, live: LiveSink | None, folder: Path) -> tuple[np.ndarray, np.ndarray]:
    ring = TelemetryRing.for_duration(COLUMNS, rate_hz=500.0, seconds=10.0)
    writer = TelemetryWriter(ring, folder / "ring", meta=META, flush_period_s=0.05, live=live)
    writer.start()
    push, check = ring.push, writer.check

    def telemetry(row: np.ndarray, _k: int) -> None:
        push(row)
        check()

    before = thread_cpu_s()
    t0 = time.perf_counter()
    try:
        cost, late = loop(ticks, telemetry)
    finally:
        wall = time.perf_counter() - t0
        after = thread_cpu_s()
        stats = writer.close()
    cpu = {n: (after.get(n, 0.0) - before.get(n, 0.0)) / wall * 100 for n in after}
    print(
        "  CPU while the loop ran: "
        + ", ".join(f"{n} {p:.1f} %" for n, p in sorted(cpu.items()) if n.startswith("telemetry"))
        + f" (of one core; the control thread itself {cpu.get('MainThread', 0.0):.0f} %, "
        "mostly its spin-wait)"
    )
    dropped = stats.live.dropped_batches if stats.live else 0
    sent = stats.live.sent_batches if stats.live else 0
    print(
        f"  writer: {stats.rows_written} rows, {stats.batches_written} batches, longest flush "
        f"{stats.max_flush_s * 1e3:.1f} ms, ring overflow {stats.ring_overflow_rows}; live: "
        f"{sent} batches sent, {dropped} dropped"
    )
    return cost, late


def bench_rr_log(ticks: int, live: LiveSink | None, folder: Path) -> tuple[np.ndarray, np.ndarray]:
    rec = rr.RecordingStream(application_id="cmg-rig-bench")
    sinks: list[rr.FileSink | rr.GrpcSink] = [rr.FileSink(folder / "rr_log.rrd")]
    if live is not None:
        sinks.append(rr.GrpcSink(live.url))
    rec.set_sinks(*sinks)
    paths = [entity_path(c) for c in COLUMNS[1:]]

    def telemetry(row: np.ndarray, k: int) -> None:
        rec.set_time("time", duration=row[0])
        rec.set_time("tick", sequence=k)
        for j, path in enumerate(paths, start=1):
            rec.log(path, rr.Scalars(row[j]))

    try:
        return loop(ticks, telemetry)
    finally:
        rec.flush()
        rec.disconnect()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="length of the ring run")
    ap.add_argument("--baseline-seconds", type=float, default=2.0, help="length of the rr.log run")
    ap.add_argument("--no-live", action="store_true", help="no live viewer")
    args = ap.parse_args()
    live = None if args.no_live else LiveSink.serve_web(bind="127.0.0.1")
    print(f"python {sys.version.split()[0]}, rerun-sdk {rr.__version__}, "
          f"switch interval {sys.getswitchinterval() * 1e3:.1f} ms, {len(COLUMNS)} columns, "
          f"live viewer: {live.describe() if live else 'none'}")  # fmt: skip
    try:
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp)
            floor_cost, floor_late = loop(int(1.0 / PERIOD_S), lambda _row, _k: None)
            warm = TelemetryRing(COLUMNS, 10_000)
            row = warm.new_row()
            t0 = time.perf_counter()
            for _ in range(9_000):
                warm.push(row)
            warm_push = (time.perf_counter() - t0) / 9_000
            print("ring.push + writer.check, writer thread and live viewer running:")
            ring_cost, ring_late = bench_ring(int(args.seconds / PERIOD_S), live, folder)
            print(f"rr.log x {len(COLUMNS) - 1} signals per tick on the control thread:")
            log_cost, log_late = bench_rr_log(int(args.baseline_seconds / PERIOD_S), live, folder)
    finally:
        if live is not None:
            live.close()
    print()
    print(f"{'per tick [µs]':34s} {'median':>8s} {'p99':>8s} {'max':>9s}")
    print(f"{'empty call (floor), no threads':34s} {stats_us(floor_cost)}")
    print(f"{'telemetry cost, ring':34s} {stats_us(ring_cost)}")
    print(f"{'telemetry cost, rr.log per signal':34s} {stats_us(log_cost)}")
    print(f"{'loop lateness, no threads':34s} {stats_us(floor_late)}")
    print(f"{'loop lateness, ring':34s} {stats_us(ring_late)}")
    print(f"{'loop lateness, rr.log per signal':34s} {stats_us(log_late)}")
    print(f"{'ring.push in a tight loop (warm)':34s} {warm_push * 1e6:8.2f}")
    ratio = np.median(log_cost) / np.median(ring_cost)
    verdict = "met" if np.median(ring_cost) <= 5e-6 else "NOT met"
    print(f"\nrr.log per signal costs {ratio:.0f}x the ring per tick (medians); "
          f"goal for the ring <= 5 µs per tick: {verdict}")  # fmt: skip


if __name__ == "__main__":
    main()
