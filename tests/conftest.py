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

The suite runs on every CPU (pytest-xdist: ``-n auto --dist loadgroup`` in pyproject.toml;
``-n 0`` for one process, which ``--hardware`` always is: the operator answers on the terminal).
Tests are spread one by one, except those marked ``xdist_group(NAME)``, which run on one worker:

* ``reference-runs``: the tests that read the reference runs of tests/app/conftest.py (one
  worker runs each once);
* ``MODULE::FIXTURE``: the tests that share a module-scoped fixture (a run, a built wheel), so
  that it is made once; both kinds are marked here (:func:`pytest_collection_modifyitems`),
  a new test that uses such a fixture is grouped with the others by itself;
* ``wall-clock`` (marked in the test files): the tests paced by the wall clock (real-time
  runs, a signal or a kill sent to a child run at a moment, a browser rendering the viewer),
  so that no two of them compete for the CPUs; each still runs beside the other worker's
  lockstep tests, as on any busy machine.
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


#: Session-scoped fixtures that are worth making once (a group of their own under xdist).
SHARED_SESSION_FIXTURES = {"reference_run": "reference-runs", "reference_runs": "reference-runs"}


def _shared_fixtures(item: pytest.Item) -> list[str]:
    """The group keys of the shared fixtures ``item`` uses: ``MODULE::NAME`` for a module-scoped
    one (one instance per module), the group of a :data:`SHARED_SESSION_FIXTURES` one."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return []
    module = item.nodeid.split("::")[0]
    keys = []
    for name in info.names_closure:
        defs = info.name2fixturedefs.get(name)
        if not defs:
            continue
        if name in SHARED_SESSION_FIXTURES:
            keys.append(SHARED_SESSION_FIXTURES[name])
        elif defs[-1].scope == "module":
            keys.append(f"{module}::{name}")
    return keys


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test that shares a costly fixture with others ``xdist_group`` (see above).

    Tests linked through any shared fixture form one group (test A uses f, B uses f and g, C
    uses g: one group); a test with an ``xdist_group`` of its own keeps it and brings its
    fixtures' other tests into that group.
    """
    parent: dict[str, str] = {}

    def find(k: str) -> str:
        while parent.setdefault(k, k) != k:
            k = parent[k]
        return k

    plan = []
    for item in items:
        explicit = [str(m.args[0]) for m in item.iter_markers("xdist_group") if m.args]
        keys = [*explicit, *_shared_fixtures(item)]
        for k in keys[1:]:
            a, b = find(keys[0]), find(k)
            if a != b:
                parent[max(a, b)] = min(a, b)
        plan.append((item, bool(explicit), keys))
    # Each group is named after an explicit group in it, else its smallest key.
    named: dict[str, str] = {}
    for _, has_own, keys in plan:
        if has_own:
            named[find(keys[0])] = keys[0]
    for item, has_own, keys in plan:
        if keys and not has_own:
            root = find(keys[0])
            item.add_marker(pytest.mark.xdist_group(named.get(root, root)))


@pytest.hookimpl(tryfirst=True)
def pytest_cmdline_main(config: pytest.Config) -> None:
    """``--hardware`` runs in one process: the operator confirms each move at the terminal."""
    if config.getoption("--hardware") and getattr(config.option, "numprocesses", None):
        config.option.numprocesses = 0  # pytest-xdist then runs no workers ("-n 0")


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
