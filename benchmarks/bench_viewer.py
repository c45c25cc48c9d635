"""What ``rig view RUN --serve`` costs while idle, with no browser attached: CPU share of a core.

Two ways to serve the same recorded run, side by side:

- **files on the command line** (before): ``rerun --serve-web ... recording.rrd``, the server
  reading the file itself. In rerun-sdk 0.41 one of its threads then polls the finished file
  source without sleeping (``LogReceiverSet::recv`` in ``perf``), ~100 % of a core for as long
  as it runs; ``--server-memory-limit`` changes nothing.
- **pushed over gRPC** (now, what ``rig view --serve`` does): the server starts empty and this
  process sends it the recordings (:func:`rig.telemetry.viewer.serve_runs`).

For each, the server is started, given ``--settle`` seconds to take the data in, then its CPU
time (user + system, from ``/proc/PID/stat``) is read over ``--seconds`` of idle; for the second
way the ``rig view`` process itself is measured too (it only waits on the server). The run
comes from ``rig run experiment pi --lockstep --controller sw`` unless ``--run`` names one.

Run: ``python benchmarks/bench_viewer.py [--seconds 20] [--settle 5] [--run RUN_FOLDER]``. The
figures depend on the machine and on its other load (a shared VM here); nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rig.telemetry._process import RerunProcess, free_port
from rig.telemetry.viewer import recording_path

_TICK = os.sysconf("SC_CLK_TCK")
_URL = re.compile(r"web viewer: (http://\S+)")


def cpu_s(pid: int) -> float:
    """CPU time (user + system) of process ``pid`` so far, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICK


def share(pids: list[int], seconds: float) -> list[float]:
    """Each process's CPU share of one core over ``seconds``."""
    before = [cpu_s(p) for p in pids]
    t0 = time.monotonic()
    time.sleep(seconds)
    dt = time.monotonic() - t0
    return [(cpu_s(p) - b) / dt for p, b in zip(pids, before, strict=True)]


def children(pid: int) -> list[int]:
    """Direct children of ``pid``."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(c) for c in text]
    return out


def files_on_command_line(rrd: Path, settle_s: float, seconds: float) -> float:
    """The server reading the recording itself (how ``rig view --serve`` served before)."""
    grpc, web = free_port("127.0.0.1"), free_port("127.0.0.1")
    proc = RerunProcess(["--serve-web", "--bind", "127.0.0.1", "--port", str(grpc),
                         "--web-viewer-port", str(web), str(rrd)])  # fmt: skip
    try:
        time.sleep(settle_s)
        return share([proc.pid], seconds)[0]
    finally:
        proc.stop()
        proc.log_path.unlink(missing_ok=True)


def rig_view_serve(run: Path, settle_s: float, seconds: float) -> tuple[float, float]:
    """``rig view RUN --serve`` as a user runs it: (rerun server, rig process) shares."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig", "view", str(run), "--serve"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if not _URL.search(line):
            raise SystemExit(f"rig view --serve did not start: {line.strip()}")
        time.sleep(settle_s)
        (server,) = children(proc.pid)
        rerun_share, rig_share = share([server, proc.pid], seconds)
        return rerun_share, rig_share
    finally:
        proc.terminate()
        proc.wait(10)


def make_run(folder: Path) -> Path:
    """A recorded lockstep run of ``pi`` with SW (about 10 s here)."""
    subprocess.run([sys.executable, "-m", "rig", "run", "experiment", "pi", "--lockstep",
                    "--controller", "sw", "--out", str(folder)],
                   check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    (run,) = folder.iterdir()
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="idle time measured, s")
    ap.add_argument("--settle", type=float, default=5.0, help="time to load the data first, s")
    ap.add_argument("--run", type=Path, default=None, help="a run folder (default: record one)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-viewer-") as tmp:
        run = args.run or make_run(Path(tmp) / "logs")
        rrd = recording_path(run)
        print(f"run: {run} ({rrd.stat().st_size / 1e6:.1f} MB recording); idle {args.seconds:g} s "
              f"after {args.settle:g} s to load; CPU share of one core")
        before = files_on_command_line(rrd, args.settle, args.seconds)
        print(f"  files on rerun's command line (before): rerun {before:6.1%}")
        server, rig = rig_view_serve(run, args.settle, args.seconds)
        print(f"  pushed over gRPC, `rig view --serve`:   rerun {server:6.1%}, rig {rig:6.1%}, "
              f"total {server + rig:6.1%} (goal <= 5 %)")


if __name__ == "__main__":
    main()
