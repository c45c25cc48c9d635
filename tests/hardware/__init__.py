"""Acceptance tests on a rig: run with ``pytest --hardware --rig PROFILE``."""
