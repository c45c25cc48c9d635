"""Suite-wide test settings.

Hypothesis runs derandomized (examples derived from each test, not from a random seed), so the
suite is deterministic: the same code gives the same examples on every run and every machine.
Set ``HYPOTHESIS_PROFILE=explore`` to search with fresh random examples locally.

Tests marked ``hardware`` are the acceptance checklist of a rig (tests/hardware)::

    pytest --hardware --rig PROFILE tests/hardware          # at the rig: confirms each move
    pytest --hardware --rig PROFILE --yes tests/hardware    # ... without asking

``--rig`` names the rig profile, a name in ``profiles/`` or a path, resolved by
:func:`rig.config.load_rig` (default ``mock``); the tests get it from the ``rig_profile``
fixture and open the backend it names. Without ``--hardware`` they run on the mock (CI runs
them there, so they can fail) and are skipped for a profile whose backend is the hardware: a
real rig moves only when asked with ``--hardware``. Before each move a test says what it is
about to move (:func:`confirm`) and, on hardware without ``--yes``, waits for the operator.
"""

from __future__ import annotations

import os
from collections.abc import Callable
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

HARDWARE_SKIP_REASON = ("a hardware rig profile moves a real rig only when asked: "
                        "pytest --hardware --rig PROFILE")


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("rig", "acceptance tests on a rig")
    group.addoption("--hardware", action="store_true", default=False,
                    help="run the tests marked hardware, on the rig named by --rig")
    group.addoption("--rig", default="mock", metavar="PROFILE",
                    help="rig profile for the hardware tests: a name in profiles/ or a path "
                         "(default: mock)")
    group.addoption("--yes", action="store_true", default=False,
                    help="hardware tests: do not wait for confirmation before each move")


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
    if profile.backend_kind == "hardware" and not pytestconfig.getoption("--hardware"):
        pytest.skip(HARDWARE_SKIP_REASON)
    return profile


@pytest.fixture(scope="session")
def confirm(pytestconfig: pytest.Config, rig_profile: RigProfile) -> Callable[[str], None]:
    """``confirm(what)``: say what is about to move; on hardware wait for the operator.

    On the mock, or with ``--yes``, it only says it. On hardware it asks on the terminal
    (output capture suspended) and an answer other than ``y`` skips the test.
    """
    capture = pytestconfig.pluginmanager.getplugin("capturemanager")
    ask = rig_profile.backend_kind == "hardware" and not pytestconfig.getoption("--yes")

    def say(what: str) -> None:
        line = f"\n[{rig_profile.name}] about to move: {what}"
        if capture is not None:
            capture.suspend_global_capture(in_=True)
        try:
            print(line, flush=True)
            if ask:
                answer = input("go ahead? [y/N] ").strip().lower()
                if answer not in ("y", "yes"):
                    pytest.skip(f"not confirmed: {what}")
        finally:
            if capture is not None:
                capture.resume_global_capture()

    return say
