"""Suite-wide test settings.

Hypothesis runs derandomized (examples derived from each test, not from a random seed), so the
suite is deterministic: the same code gives the same examples on every run and every machine.
Set ``HYPOTHESIS_PROFILE=explore`` to search with fresh random examples locally.

Tests marked ``hardware`` drive a rig and are skipped unless asked for::

    pytest --hardware --rig PROFILE tests/hardware

``--rig`` names the rig profile, a name in ``profiles/`` or a path, resolved by
:func:`rig.config.load_rig` (default ``mock``, which runs them on the mock backend); the tests
get it from the ``rig_profile`` fixture and open the backend it names.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import pytest
from hypothesis import settings

if TYPE_CHECKING:
    from rig.config import RigProfile

# rerun's Rust side logs to stderr when a test's deliberately unreachable viewer is abandoned at
# interpreter exit ("Failed to connect within 5.0s during shutdown"); the tests assert on the
# drop counters instead, so keep that noise out of the suite's output.
os.environ.setdefault("RUST_LOG", "off")

settings.register_profile("deterministic", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("explore", derandomize=False, deadline=None, max_examples=500)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))

HARDWARE_SKIP_REASON = "needs the rig: pytest --hardware --rig PROFILE"


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("rig", "acceptance tests on a rig")
    group.addoption("--hardware", action="store_true", default=False,
                    help="run the tests marked hardware, on the rig named by --rig")
    group.addoption("--rig", default="mock", metavar="PROFILE",
                    help="rig profile for the hardware tests: a name in profiles/ or a path "
                         "(default: mock)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--hardware"):
        return
    skip = pytest.mark.skip(reason=HARDWARE_SKIP_REASON)
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def rig_profile(pytestconfig: pytest.Config) -> RigProfile:
    """The rig profile named by ``--rig``, validated."""
    from rig.config import load_rig
    from rig.errors import ConfigError

    name = pytestconfig.getoption("--rig")
    try:
        profile, _ = load_rig(name)
    except ConfigError as err:
        pytest.fail(f"--rig {name}: {err}", pytrace=False)
    return profile
