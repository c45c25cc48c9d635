"""Suite-wide test settings.

Hypothesis runs derandomized (examples derived from each test, not from a random seed), so the
suite is deterministic: the same code gives the same examples on every run and every machine.
Set ``HYPOTHESIS_PROFILE=explore`` to search with fresh random examples locally.
"""

from __future__ import annotations

import os

from hypothesis import settings

# rerun's Rust side logs to stderr when a test's deliberately unreachable viewer is abandoned at
# interpreter exit ("Failed to connect within 5.0s during shutdown"); the tests assert on the
# drop counters instead, so keep that noise out of the suite's output.
os.environ.setdefault("RUST_LOG", "off")

settings.register_profile("deterministic", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("explore", derandomize=False, deadline=None, max_examples=500)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))
