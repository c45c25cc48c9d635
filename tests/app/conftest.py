"""Runs shared by the app tests: each reference case of the same-values test runs once.

``tests/app/test_same_values.py`` compares them with the recorded values and
``tests/app/test_experiments.py`` checks the paper's behaviour on the same runs (the suite would
otherwise run the π and π/2 experiments twice).
"""

from __future__ import annotations

import pytest

from rig.experiments.runner import RunResult
from tests.app.golden.record import CASES, case_key, run_case_result


@pytest.fixture(scope="session")
def reference_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, RunResult]:
    """Every case of :data:`tests.app.golden.record.CASES`, keyed ``pi/dsr`` etc."""
    out = tmp_path_factory.mktemp("reference-runs")
    return {case_key(*c): run_case_result(out, *c) for c in CASES}
