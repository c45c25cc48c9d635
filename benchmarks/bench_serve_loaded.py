"""A long real-time ``pi`` run with ``--serve`` while another process keeps one core busy.

Issue 19's goal: with one core kept busy by another process (a ``stress``-like load this script
starts: a pure-Python busy loop, ``--hogs`` of them), a 5-minute real-time ``rig run experiment
pi --serve`` completes without a stop. The run is the user's command (its own process, the
shipped mock profile, DSR), with ``--duration`` giving the moment profile's length; ``--no-linger``
ends it with the run. Printed: the outcome and reason, the loop's figures from the manifest
(lateness p50/p99/max, compute p50/p99/max, overruns), the wall time, the load average before
and after and the vCPU time the host took away meanwhile (``steal``).

    python benchmarks/bench_serve_loaded.py                       # 300 s profile, one hog
    python benchmarks/bench_serve_loaded.py --duration 60 --hogs 0
    python benchmarks/bench_serve_loaded.py -- --devices process  # extra `rig run` options

Nothing is asserted: the figures depend on the machine and on its other load.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import steal_s  # noqa: E402


def _hog() -> None:  # pragma: no cover - runs in the child
    """Keep one core busy until killed (``stress --cpu 1``)."""
    x = 0
    while True:
        x = (x + 1) & 0xFFFF


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=300.0, help="profile duration, s")
    ap.add_argument("--hogs", type=int, default=1, help="busy processes (default 1)")
    ap.add_argument("--controller", default="dsr")
    ap.add_argument("extra", nargs="*", help="more `rig run` options (after --)")
    args = ap.parse_args()

    hogs = [mp.get_context("spawn").Process(target=_hog, daemon=True) for _ in range(args.hogs)]
    for h in hogs:
        h.start()
    out = Path(tempfile.mkdtemp(prefix="bench-serve-"))
    cmd = [sys.executable, "-m", "rig", "run", "experiment", "pi", "--controller",
           args.controller, "--realtime", "--serve", "--no-linger", "--duration",
           str(args.duration), "--out", str(out), *args.extra]
    load0 = os.getloadavg()
    steal0 = steal_s()
    t0 = time.monotonic()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    finally:
        for h in hogs:
            h.kill()
    wall = time.monotonic() - t0
    steal = steal_s() - steal0
    manifests = sorted(out.glob("*/manifest.json"))
    print(f"rig run experiment pi --controller {args.controller} --realtime --serve, "
          f"{args.duration:g} s profile, {args.hogs} busy process(es) beside it "
          f"{' '.join(args.extra)}")
    print(f"load average before {load0[0]:.2f}, after {os.getloadavg()[0]:.2f}; "
          f"steal {steal:.2f} s of {wall:.0f} s wall")
    if not manifests:
        print(f"no run folder; exit {proc.returncode}\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}")
        raise SystemExit(1)
    m = json.loads(manifests[-1].read_text(encoding="utf-8"))
    mt = m["metrics"]

    def us(key: str) -> str:
        v = mt.get(key)
        return "n/a" if v is None else f"{v * 1e6:8.0f} µs"

    print(f"outcome: {m['outcome']}" + (f" ({m['reason']})" if m.get("reason") else "")
          + f"; exit code {proc.returncode}")
    print(f"lateness p50 {us('late_p50_s')}  p99 {us('late_p99_s')}  max {us('late_max_s')}")
    print(f"compute  p50 {us('compute_p50_s')}  p99 {us('compute_p99_s')}  "
          f"max {us('compute_max_s')}")
    print(f"overruns {mt.get('overruns')}; run folder {manifests[-1].parent}")
    print("loop: " + "; ".join(n for n in m.get("realtime", [])
                               if "SCHED_FIFO" in n or "busy-waiting" in n))
    for note in m.get("notes", []):  # e.g. the host's share of a stall (rig.experiments.steal)
        print(f"note at t={note['t']:.3f} s: {note['text']}")


if __name__ == "__main__":
    main()
