"""Same seed, same values: every column of nine lockstep runs against the recorded reference.

The reference (``tests/app/golden/``) was recorded from the code before the architecture change
of issue 16 (the commit that added it says so), by ``python -m tests.app.golden.record``. A run
here must give every column bit for bit (a SHA-256 of its float64 values); when one differs,
the stored every-25th row shows where. Re-record only for a change that is meant to change what
a run writes, and say so in its commit.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from rig.experiments.runner import RunResult
from rig.telemetry import schema
from tests.app.golden.record import (
    ADDED,
    CASES,
    INDEX,
    REFERENCE,
    STRIDE,
    UNSTABLE,
    case_key,
    columns_of,
    digest,
)

_INDEX = json.loads(INDEX.read_text(encoding="utf-8"))


def test_reference_covers_every_column() -> None:
    for key, entry in _INDEX.items():
        assert set(entry["sha256"]) == set(schema.NAMES) - set(UNSTABLE) - set(ADDED), key


@pytest.mark.parametrize(("experiment", "controller", "faults"), CASES,
                         ids=[case_key(*c) for c in CASES])
def test_same_values(reference_runs: dict[str, RunResult], experiment: str, controller: str,
                     faults: tuple[str, ...]) -> None:
    key = case_key(experiment, controller, faults)
    ref = _INDEX[key]
    cols = columns_of(reference_runs[key].run_dir)
    assert list(cols) == [n for n in schema.NAMES if n not in UNSTABLE and n not in ADDED]
    assert next(iter(cols.values())).size == ref["rows"], key
    stored = np.load(REFERENCE)
    wrong = []
    for name, values in cols.items():
        if digest(values) != ref["sha256"][name]:
            sample = stored[f"{key}|{name}"]
            mine = values[::STRIDE]
            n = min(sample.size, mine.size)
            bad = np.flatnonzero(~((sample[:n] == mine[:n])
                                   | (np.isnan(sample[:n]) & np.isnan(mine[:n]))))
            where = f"first stored row differing: {bad[0] * STRIDE}" if bad.size else \
                "differs between the stored rows"
            wrong.append(f"{name} ({where})")
    assert not wrong, f"{key}: columns not the same as recorded: {', '.join(wrong)}"


#: What the free pendulum's columns hold on the clamped pendulum without an encoder.
_CLAMPED = {"theta": 0.0, "theta_dot": 0.0, "age_theta_s": np.inf, "theta_true": 0.0,
            "theta_dot_true": 0.0, "M_demand": np.nan, "M_avail": np.nan, "h_x": np.nan,
            "unmet": np.nan}


def test_added_columns_on_the_clamped_pendulum(reference_runs: dict[str, RunResult]) -> None:
    import pyarrow.parquet as pq

    assert set(_CLAMPED) | set(schema.IDENTIFY_COLUMNS) == set(ADDED)
    for key, result in reference_runs.items():
        table = pq.read_table(result.run_dir / "telemetry.parquet")
        for name, value in _CLAMPED.items():
            col = np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=float)
            assert np.array_equal(col, np.full(col.size, value), equal_nan=True), (key, name)
        for name in schema.IDENTIFY_COLUMNS:  # the drive's angle and the ESC's current: read
            col = np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=float)
            assert np.isfinite(col[col.size // 2:]).all(), (key, name)
