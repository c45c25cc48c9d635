"""The phases of a run and how a run ends: the names every other module of a run shares.

A run goes ``ARM`` → ``MOVE`` → ``SPINUP`` → ``STEADY`` → ``PROFILE`` → ``ARREST`` →
``SPINDOWN`` → ``DONE`` (on the free pendulum ``PROFILE`` → ``LOWER`` → ``ARREST``: the
balance loop lowers the pendulum onto its end stop before the gimbal is arrested); any fault
switches to ``SAFE_STOP``, which ends in ``DONE`` too (:mod:`rig.experiments.phases` has one
handler per phase, :mod:`rig.experiments.safety` the checks that raise
:class:`FaultDetectedError`).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from rig.errors import RigError


class Phase(IntEnum):
    """Phases of a run (logged as the ``phase`` column; the names go in the file's metadata)."""

    ARM = 0
    MOVE = 1
    SPINUP = 2
    STEADY = 3
    PROFILE = 4
    ARREST = 5
    SPINDOWN = 6
    SAFE_STOP = 7
    DONE = 8
    #: The balance loop lowers the free pendulum onto its stop (after PROFILE; the codes
    #: before it are those of the runs logged before the free pendulum).
    LOWER = 9


#: What the console says when a phase begins.
PHASE_TEXT: dict[Phase, str] = {
    Phase.ARM: "arming the gimbal drive",
    Phase.MOVE: "moving the gimbal to the start angle",
    Phase.SPINUP: "spinning the rotor up",
    Phase.STEADY: "waiting for a steady rotor speed",
    Phase.PROFILE: "running the moment profile",
    Phase.ARREST: "arresting the gimbal",
    Phase.SPINDOWN: "spinning the rotor down",
    Phase.SAFE_STOP: "SAFE STOP: gimbal torque zero, rotor spinning down",
    Phase.DONE: "done",
    Phase.LOWER: "lowering the pendulum onto its end stop",
}


def phase_names() -> dict[str, str]:
    """``{"0": "ARM", …}``: the phase codes of the telemetry, for the file's metadata."""
    return {str(int(p)): p.name for p in Phase}


@dataclass(slots=True)
class Fault:
    """Why and when a run was stopped.

    Attributes:
        reason: One line: what failed, the value and the limit.
        tick: The tick at which it was seen.
        t: The run clock then, s.
    """

    reason: str
    tick: int
    t: float


class FaultDetectedError(RigError):
    """A check failed inside a tick; the session turns it into a :class:`Fault`.

    It never leaves the loop: the session catches it and runs the safe stop.
    """

    exit_code = 3


#: Short name used where a check raises.
Fail = FaultDetectedError
