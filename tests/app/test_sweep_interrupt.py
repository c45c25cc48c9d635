"""``rig sweep``: Ctrl-C or SIGTERM in the middle of a sweep; the same command again resumes it.

The sweep runs as a user runs it: the ``rig`` command in its own process group, its worker
pool under it, and the stop is a signal to the whole group: SIGINT, as a terminal's Ctrl-C
sends it, SIGTERM, as a batch scheduler ending the job (``scancel``) sends it, or SIGHUP, as
the terminal's closing sends it (here without a terminal: the output is a pipe). The signal
goes out once the first run's row is on disk, with most of the sweep still to run (every run is
a lockstep run, so what each run computes does not depend on when the signal lands; only how
many runs finished before it does, and the test asserts no number there).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest

POINTS = 5
ARGS = ["sweep", "pi", "--controller", "dsr", "--set",
        f"mock.plant.gimbal.coulomb_nm=0:0.25:{POINTS}", "-j", "1", "--keep", "metrics",
        "--steady-start", "--duration", "0.3"]


def _rig(out: Path) -> list[str]:
    return [sys.executable, "-m", "rig", *ARGS, "--out", str(out)]


def _rows(folder: Path) -> list[dict[str, Any]]:
    log = folder / "rows.jsonl"
    if not log.is_file():
        return []
    return [json.loads(line) for line in log.read_text(encoding="utf-8").splitlines()
            if line.endswith("}")]


@pytest.mark.parametrize(("signum", "code", "said"), [
    (signal.SIGINT, 130, "interrupted"),       # Ctrl-C at the terminal
    (signal.SIGTERM, 143, "terminated (SIGTERM)"),  # kill, timeout, a batch scheduler
    (signal.SIGHUP, 129, "terminated (SIGHUP)"),  # the terminal closed
], ids=["ctrl-c", "sigterm", "sighup"])
def test_a_stop_then_the_same_command_resumes(tmp_path: Path, signum: int, code: int,
                                              said: str) -> None:
    env = {**os.environ, "NO_COLOR": "1"}
    env.pop("RIG_LOGS", None)
    proc = subprocess.Popen(_rig(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env, start_new_session=True)
    try:
        deadline = time.monotonic() + 300.0
        folder: Path | None = None
        while time.monotonic() < deadline and proc.poll() is None:
            found = [p for p in tmp_path.glob("*/rows.jsonl") if _rows(p.parent)]
            if found:
                folder = found[0].parent
                break
            time.sleep(0.02)
        assert folder is not None, "no run finished"
        os.killpg(proc.pid, signum)  # the whole group: the command and its workers
        out, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == code, out
    assert said in out and "resumes" in out
    assert "Traceback" not in out
    first = _rows(folder)
    done_first = {r["index"] for r in first}
    assert 1 <= len(done_first) < POINTS, out
    assert len(first) == len(done_first)  # one row per run
    assert all(r["outcome"] == "completed" for r in first)
    # The table written at the interrupt holds the finished runs.
    assert pq.read_table(folder / "sweep.parquet").num_rows == len(done_first)

    again = subprocess.run(_rig(tmp_path), capture_output=True, text=True, env=env,
                           timeout=600, check=False)
    assert again.returncode == 0, again.stdout + again.stderr
    assert f"{len(done_first)} done earlier (resuming)" in again.stdout
    assert f"{POINTS - len(done_first)} ran now" in again.stdout
    rows = _rows(folder)
    assert sorted(r["index"] for r in rows) == list(range(POINTS))  # none twice, none lost
    table = pq.read_table(folder / "sweep.parquet").to_pylist()
    assert [r["index"] for r in table] == list(range(POINTS))
    assert [r["outcome"] for r in table] == ["completed"] * POINTS
    # The runs finished before the interrupt were not run again: their rows are unchanged.
    by_index = {r["index"]: r for r in first}
    for r in table:
        if r["index"] in by_index:
            assert r["rms_error_nm"] == by_index[r["index"]]["rms_error_nm"]
            assert r["run_dir"] == by_index[r["index"]]["run_dir"]
