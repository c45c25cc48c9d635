"""The hardware abstraction: what the control loop talks to, whatever is behind it.

Backends are chosen by name (the rig profile's ``backend`` or ``--backend``) from a registry that
imports lazily, so the mock's simulators are never imported on a real rig.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from typing import Any

from rig.clock import Clock
from rig.config import RigProfile
from rig.errors import ConfigError
from rig.hal.base import Backend, Command, Measurements
from rig.telemetry.traffic import TrafficLog

#: Backend name → "module:class".
BACKENDS = {
    "hardware": "rig.hal.rig_backend:DriverBackend",
    "mock": "rig.hal.mock_backend:MockBackend",
}

__all__ = ["BACKENDS", "Backend", "Command", "Measurements", "make_backend"]


def make_backend(kind: str, profile: RigProfile, clock: Clock, traffic: TrafficLog | None, *,
                 seed: int = 0, faults: Sequence[Any] = (), lockstep: bool = False) -> Backend:
    """Build the backend called ``kind``.

    Raises:
        ConfigError: Unknown backend name (the message lists the valid ones).
    """
    target = BACKENDS.get(kind)
    if target is None:
        raise ConfigError(f"backend {kind!r}: allowed: {', '.join(sorted(BACKENDS))}")
    module, cls_name = target.split(":")
    cls = getattr(importlib.import_module(module), cls_name)
    if kind == "mock":
        backend: Backend = cls(profile, clock, traffic, seed=seed, faults=list(faults),
                               lockstep=lockstep)
    else:
        backend = cls(profile, clock, traffic)
    return backend
