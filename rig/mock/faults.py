"""Fault injection for the mock rig: what goes wrong, when, for how long.

A fault is a :class:`FaultSpec`, named in a rig profile (``[[mock.faults]]`` tables) or on the
command line as a short string::

    spec     := KIND "@" AT_S [ "+" DURATION_S ] [ "*" COUNT ] [ ":" VALUE ]
    AT_S, DURATION_S := decimal seconds of mock-rig time (e.g. 2, 1.5, 0.25)
    COUNT    := positive integer
    VALUE    := integer (decimal or 0x hex), decimal number, or a word

Examples: ``encoder-missing@2.0+0.5`` (no encoder replies from 2.0 s to 2.5 s),
``odrive-error@1.5:0x1000000`` (the ODrive reports that error and disarms at 1.5 s),
``can-drop@1.0+0.5`` (every CAN frame to and from the ODrive lost for 0.5 s),
``can-delay@1+2:3`` (frames delayed by 3 ticks for 2 s), ``encoder-checkbit@3*5`` (the next
5 encoder replies after 3 s have bad check bits), ``vesc-fault@4:6`` (VESC fault code 6,
OVER_TEMP_MOTOR), ``serial-disconnect@5:encoder`` (the encoder port's pty master closes),
``rotor-stall@6+1`` (the rotor is locked for 1 s).

Kinds (:data:`FAULT_KINDS`), with what DURATION, COUNT and VALUE mean for each:

==================  ==========================================================================
kind                effect
==================  ==========================================================================
can-drop            CAN frames to and from the ODrive are lost. Duration (default: forever).
can-delay           CAN frames to and from the ODrive are delivered VALUE ticks late
                    (default 1). Duration (default: forever).
odrive-error        The ODrive sets axis error VALUE (default 0x20 DRV_FAULT in 0.6,
                    0x40 MOTOR_FAILED in 0.5) and disarms; cleared by Clear_Errors.
odrive-disarm       The ODrive axis drops to IDLE without an error.
encoder-checkbit    The next COUNT (default 1) encoder replies carry wrong check bits.
                    VALUE: the encoder's address (default: every encoder).
encoder-missing     The encoders do not answer. Duration (default: forever). VALUE: address.
encoder-jump        The encoders' readings jump by 0.5 rad and stay there (a coupling that
                    slipped). VALUE: the encoder's address (default: every encoder).
vesc-fault          The VESC reports fault code VALUE (default 4, ABS_OVER_CURRENT) and
                    releases the motor. Duration (default: latched until the rig closes).
serial-disconnect   The pty master of VALUE (``vesc`` or ``encoder``, required) is closed: the
                    driver's next read or write fails. Permanent.
rotor-stall         The rotor is mechanically locked (Ω = 0). Duration (default: forever).
==================  ==========================================================================

Times are the mock rig's time (the clock the rig advances with), not the experiment's.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Literal

# The specs and their parser are configuration (rig.config.mock); re-exported for the mock.
from rig.config.faults import (
    FAULT_KINDS,
    WINDOWED_KINDS,
    FaultKind,
    FaultSpec,
    parse_fault,
    parse_faults,
)

__all__ = [
    "FAULT_KINDS",
    "WINDOWED_KINDS",
    "FaultEdge",
    "FaultKind",
    "FaultSchedule",
    "FaultSpec",
    "parse_fault",
    "parse_faults",
]

FaultEdge = Literal["start", "end"]


class FaultSchedule:
    """The faults of one run and which have started or ended by a given time.

    :meth:`due` returns each start once (and, for windowed faults, each end once), in time
    order, as the rig's time passes them; the mock rig hands each edge to the simulator it
    concerns.

    Args:
        specs: The faults.
    """

    def __init__(self, specs: Iterable[FaultSpec] = ()) -> None:
        self.specs = sorted(specs, key=lambda s: s.at_s)
        edges: list[tuple[float, int, FaultEdge, FaultSpec]] = []
        for i, s in enumerate(self.specs):
            edges.append((s.at_s, i, "start", s))
            if s.kind in WINDOWED_KINDS and math.isfinite(s.end_s):
                edges.append((s.end_s, i, "end", s))
        edges.sort(key=lambda e: (e[0], e[1], e[2] == "start"))
        self._edges = edges
        self._next = 0
        #: When the next edge :meth:`due` will return falls (inf: none left); a caller that
        #: asks every tick skips the call while ``next_t <= t + 1e-12`` is false.
        self.next_t = edges[0][0] if edges else math.inf

    def due(self, t: float) -> list[tuple[FaultSpec, FaultEdge]]:
        """Edges whose time is ≤ ``t`` and that were not returned before, in time order."""
        out: list[tuple[FaultSpec, FaultEdge]] = []
        edges = self._edges
        while self._next < len(edges) and edges[self._next][0] <= t + 1e-12:
            _, _, edge, spec = edges[self._next]
            out.append((spec, edge))
            self._next += 1
        self.next_t = edges[self._next][0] if self._next < len(edges) else math.inf
        return out

    def __len__(self) -> int:
        return len(self.specs)
