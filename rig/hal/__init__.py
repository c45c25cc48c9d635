"""The hardware abstraction: what the control loop talks to, whatever is behind it.

Backends are chosen by the rig profile's ``[backend] kind`` (``--backend`` overrides it) from a
registry that imports lazily, so the mock's simulators are never imported on a real rig. Every
backend is built the same way: ``cls(profile, clock, traffic)``; what a backend needs beyond
that (the mock's seed, faults and plant) is in its typed section of the profile.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from rig.clock import Clock
from rig.config import RigProfile
from rig.errors import ConfigError
from rig.hal.base import Backend, Command, Measurements
from rig.telemetry.traffic import TrafficLog

#: Backend kind → "module:class".
BACKENDS = {
    "hardware": "rig.hal.rig_backend:DriverBackend",
    "mock": "rig.hal.mock_backend:MockBackend",
}

#: The mock with ``[backend] devices = "process"``.
PROCESS_MOCK = "rig.hal.mock_process:ProcessMockBackend"

#: What every backend class is: built from the profile, the run's clock and the traffic log.
BackendFactory = Callable[[RigProfile, Clock, TrafficLog | None], Backend]

__all__ = ["BACKENDS", "Backend", "BackendFactory", "Command", "Measurements", "make_backend"]


def make_backend(profile: RigProfile, clock: Clock, traffic: TrafficLog | None) -> Backend:
    """Build the backend that ``profile.backend.kind`` names.

    Raises:
        ConfigError: Unknown backend kind (the message lists the valid ones), or the backend's
            section of the profile is invalid.
    """
    kind = profile.backend.kind
    target = BACKENDS.get(kind)
    if kind == "mock" and getattr(profile.backend, "devices", "inprocess") == "process":
        target = PROCESS_MOCK  # the devices in a child process (rig.hal.mock_process)
    if target is None:
        raise ConfigError(f"backend {kind!r}: allowed: {', '.join(sorted(BACKENDS))}")
    module, cls_name = target.split(":")
    factory: BackendFactory = getattr(importlib.import_module(module), cls_name)
    return factory(profile, clock, traffic)
