"""Record the same-values reference: lockstep runs of every shipped experiment.

Run from the repository root (``python -m tests.app.golden.record``) only when a change is
*meant* to change what a run writes; the test ``tests/app/test_same_values.py`` compares every
column of fresh runs against the file this writes. The reference was first recorded from the
code before the architecture change (issue 16), so that change provably kept every value.

Stored per run: a SHA-256 of each column's float64 bytes (exact: NaN patterns included) and
every 25th row of each column (to show *where* a column went wrong when the hash differs).
``tick_compute_s`` (a timing column) is left out.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from rig.experiments.runner import RunRequest, RunResult, run_request
from rig.telemetry import schema

HERE = Path(__file__).resolve().parent
REFERENCE = HERE / "same_values.npz"
INDEX = HERE / "same_values.json"

#: (experiment, controller, faults) of every reference run.
CASES: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("pi", "sw", ()),
    ("pi", "dsr", ()),
    ("pi", "sr", ()),
    ("pi", "sda", ()),
    ("pi-half", "sw", ()),
    ("pi-half", "dsr", ()),
    ("pi-half", "sr", ()),
    ("pi-half", "sda", ()),
    ("pi", "dsr", ("encoder-missing@16",)),
)
#: Timing columns: the run clock in lockstep (0), wall time in real time; not compared.
UNSTABLE = ("tick_compute_s",)
#: Columns added after the reference was recorded (the free pendulum's): not in the reference;
#: test_same_values checks their fixed values on the clamped pendulum instead.
ADDED = schema.PENDULUM_COLUMNS + schema.IDENTIFY_COLUMNS
STRIDE = 25


def case_key(experiment: str, controller: str, faults: tuple[str, ...]) -> str:
    """A short name for one case (``pi/dsr``, ``pi/dsr+encoder-missing@16``)."""
    return f"{experiment}/{controller}" + "".join(f"+{f}" for f in faults)


def run_case_result(out: Path, experiment: str, controller: str,
                    faults: tuple[str, ...]) -> RunResult:
    """One lockstep run on the mock with seed 0."""
    req = RunRequest.from_cli(
        experiment=experiment, controller=controller, rig="mock", backend=None, lockstep=True,
        duration=None, seed=0, out=out, view=False, serve=False, bind="127.0.0.1",
        faults=list(faults),
    )
    (result,) = run_request(req, echo=lambda s: None)
    return result


def columns_of(run_dir: Path) -> dict[str, np.ndarray]:
    """A run's telemetry as float64 columns (the wall-clock ones left out)."""
    table = pq.read_table(run_dir / "telemetry.parquet")
    return {name: np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=np.float64)
            for name in table.column_names if name not in UNSTABLE and name not in ADDED}


def run_case(out: Path, experiment: str, controller: str,
             faults: tuple[str, ...]) -> dict[str, np.ndarray]:
    """One lockstep run on the mock with seed 0; its telemetry as float64 columns."""
    return columns_of(run_case_result(out, experiment, controller, faults).run_dir)


def digest(col: np.ndarray) -> str:
    """SHA-256 of a column's float64 bytes."""
    return hashlib.sha256(np.ascontiguousarray(col, dtype=np.float64).tobytes()).hexdigest()


def main() -> int:
    index: dict[str, dict[str, object]] = {}
    arrays: dict[str, np.ndarray] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for experiment, controller, faults in CASES:
            key = case_key(experiment, controller, faults)
            cols = run_case(Path(tmp), experiment, controller, faults)
            index[key] = {"rows": int(next(iter(cols.values())).size),
                          "sha256": {k: digest(v) for k, v in cols.items()}}
            for name, v in cols.items():
                arrays[f"{key}|{name}"] = v[::STRIDE]
            print(f"{key}: {index[key]['rows']} rows, {len(cols)} columns")
    np.savez_compressed(REFERENCE, **arrays)  # type: ignore[arg-type]  # the stub fears a key "allow_pickle"
    INDEX.write_text(json.dumps(index, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
