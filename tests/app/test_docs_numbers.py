"""The numbers in docs/experiments.md and docs/reproduction.md are those of a fresh run.

``docs/regenerate.py`` writes them (between ``<!-- regen:NAME -->`` markers); this test renders
the same blocks from the suite's own lockstep runs (:func:`tests.app.conftest.reference_runs`:
pi and pi-half with SW and DSR, seed 0) and from a fresh backpack simulation, and compares
every number within the script's tolerance (1 % or one unit in the last printed digit). The
sensitivity table (26 more simulations) is left to ``python docs/regenerate.py --check
--sensitivity``.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from rig.experiments.runner import RunResult

_SCRIPT = Path(__file__).resolve().parents[2] / "docs" / "regenerate.py"


def _regen() -> ModuleType:
    spec = importlib.util.spec_from_file_location("docs_regenerate", _SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


regen = _regen()


@pytest.fixture(scope="module")
def rig_values(reference_runs: dict[str, RunResult]) -> dict[str, dict[str, Any]]:
    return {f"{e}/{c}": {**reference_runs[f"{e}/{c}"].metrics,
                         **regen.profile_stats(reference_runs[f"{e}/{c}"].run_dir)}
            for e, c in regen.RIG_CASES}  # fmt: skip


def test_experiments_md_numbers_are_a_fresh_runs(rig_values):
    assert regen.check(regen.render(rig_values, None)) == []


def test_reproduction_md_numbers_are_a_fresh_simulations():
    assert regen.check(regen.render(None, regen.sim_values())) == []


def test_a_number_off_by_more_than_the_tolerance_is_found():
    fresh = "SW 11 sign changes, 0.178 rad, 92.92 N m, 1.61e-05"
    assert regen.differences(fresh, fresh) == []
    assert regen.differences("SW 11 sign changes, 0.179 rad, 92.93 N m, 1.62e-05", fresh) == []
    assert regen.differences("SW 5 sign changes, 0.178 rad, 92.92 N m, 1.61e-05", fresh) == [
        "number 1: the doc says 5, a fresh run 11"]
    assert regen.differences("SW 11 sign changes, 0.17 rad", fresh) == [
        "2 numbers in the doc, 4 in a fresh run: regenerate the block"]
    doc = "<!-- regen:pi-table -->\nold 1\n<!-- /regen -->\nkept 2\n"
    assert regen.fill(doc, {"pi-table": "new 3\n"}) == (
        "<!-- regen:pi-table -->\nnew 3\n<!-- /regen -->\nkept 2\n")
