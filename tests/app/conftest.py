"""Runs shared by the app tests: each reference case of the same-values test runs once.

``tests/app/test_same_values.py`` compares them with the recorded values,
``tests/app/test_experiments.py`` checks the paper's behaviour on the same runs,
``tests/app/test_docs_numbers.py`` the documents' numbers and ``tests/app/test_steady_start.py``
compares its steady starts with two of them (the suite would otherwise run the π and π/2
experiments several times). Under pytest-xdist the tests that use them are one group
(tests/conftest.py), so that one worker runs each case once.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from rig.experiments.runner import RunResult
from tests.app.golden.record import CASES, case_key, run_case_result


@pytest.fixture(scope="session")
def reference_run(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], RunResult]:
    """``reference_run("pi/dsr")``: one case of :data:`tests.app.golden.record.CASES`, run on
    first use and kept for the session (a module that needs two cases runs only those two)."""
    out = tmp_path_factory.mktemp("reference-runs")
    cases = {case_key(*c): c for c in CASES}
    done: dict[str, RunResult] = {}

    def get(key: str) -> RunResult:
        if key not in done:
            done[key] = run_case_result(out, *cases[key])
        return done[key]

    return get


@pytest.fixture(scope="session")
def reference_runs(reference_run: Callable[[str], RunResult]) -> dict[str, RunResult]:
    """Every case of :data:`tests.app.golden.record.CASES`, keyed ``pi/dsr`` etc."""
    return {case_key(*c): reference_run(case_key(*c)) for c in CASES}
