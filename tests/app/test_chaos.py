"""The chaos script's short version: 20 lockstep runs with random faults and signals, seeded.

``benchmarks/chaos.py`` checks that every run ends within its time limits, with a final manifest,
zero torque from the fault's tick on, readable files, and a spinning rotor reported; the full
version (300 runs) is a benchmark. The faults and their times are the same on every run of the
suite (seed 1); a signal's tick depends on the machine's pace, but the rules hold for any tick.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_twenty_chaos_runs_end_truthfully(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "chaos.py"), "--runs", "20", "--seed", "1",
         "--jobs", "2", "--duration", "0.3", "--signals", "0.1", "--disk-full", "0",
         "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=900, cwd=ROOT, check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "20 passed, 0 failed" in done.stdout, done.stdout
