"""The paper's N = 2 simulation (Sec. V.A): two CMGs on a falling human, ``rig sim``.

- :mod:`rig.sim.human`: the plant, a 3-DOF inverted pendulum with the CMGs of eq. (1)-(3),
  as the pure function ``dynamics(t, x, u, params)``; attitude as a quaternion, Euler 3-2-3 out.
- :mod:`rig.sim.integrate`: RK4 with the input held over each control tick.
- :mod:`rig.sim.simulate`: the 500 Hz closed loop with an allocation law of :mod:`rig.control`.
- :mod:`rig.sim.backpack_metrics`: escape delays, overshoot, cross-axis error, power, energy,
  the fall.
- :mod:`rig.sim.backpack`: ``rig sim backpack`` (Fig. 5), run folders with telemetry.
- :mod:`rig.sim.fig3_measures`: ``rig sim measures`` (Fig. 3).
- :mod:`rig.sim.cli`: the typer app ``sim_app``.

Names are imported lazily (``import rig.sim.cli`` does not pull in matplotlib or rerun).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rig.sim.backpack import BackpackReport, run_backpack
    from rig.sim.fig3_measures import MeasuresReport, run_measures
    from rig.sim.simulate import SimConfig, SimResult, simulate

_WHERE = {
    "BackpackReport": "backpack",
    "run_backpack": "backpack",
    "MeasuresReport": "measures",
    "run_measures": "measures",
    "SimConfig": "simulate",
    "SimResult": "simulate",
    "simulate": "simulate",
}

__all__ = [
    "BackpackReport",
    "MeasuresReport",
    "SimConfig",
    "SimResult",
    "run_backpack",
    "run_measures",
    "simulate",
]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f"rig.sim.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'rig.sim' has no attribute {name!r}")
