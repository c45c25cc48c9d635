"""The timing of the mock's links: when a frame or a serial reply reaches the other end.

Real links are not instantaneous. A USB-CAN adapter (candleLight, gs_usb) hands received frames
to the host in full-speed USB frames of 1 ms; an FTDI USB-serial adapter holds a short reply
until its latency timer expires (16 ms by default, 1 ms when set); the VESC answers after its
UART thread has handled the packet and the reply has crossed the wire; the ODrive sends its
cyclic messages on its own crystal, which runs tens of ppm off the host's. The figures of the
presets and their sources are in ``docs/hardware.md`` ("Timing of the links");
:class:`~rig.config.mock.TimingParams` holds them.

:class:`LinkDelay` is one direction of one link: :meth:`LinkDelay.arrival` gives the time a
frame sent at ``t`` is delivered, or None when it is lost, from the link's own seeded generator
(a child of the rig's seed), so a lockstep run stays deterministic with the seed and one link's
draws do not depend on another's traffic. :class:`DelayLine` holds what is in flight, in order
of arrival, until the simulated time reaches it.

The ``ideal`` timing (every link zero, no drift) uses none of this: the simulators deliver at
once, as they did before the model existed, bit for bit.

Where the delays act (:mod:`rig.mock.rig`, :mod:`rig.mock.odrive_sim`,
:mod:`rig.mock.serial_sim`): the ODrive simulator's frames to the host go through a delay line
released between the plant's sub-steps and at the end of every advance; the host's frames to the
ODrive are applied at the sub-step in which they arrive; the cyclic messages are sampled at the
sub-step in which they fall due on the ODrive's clock; a serial reply stays in the simulator until
its arrival time, when it is written to the port. The drivers see frames and replies later and
less regularly, so the ages the HAL reports (from when a sample was taken off the bus or the
port) show the gaps, the lost frames and the late replies; a constant part of the latency is
invisible to the host, as on the rig, and is given beside the ages in docs/experiments.md.
"""

from __future__ import annotations

import heapq
import math
from typing import Generic, TypeVar

import numpy as np

from rig.config.mock import LinkTiming

T = TypeVar("T")

_BLOCK = 256


class LinkDelay:
    """One direction of one link: the delivery time of what is sent at ``t``.

    Args:
        params: The link's timing.
        rng: Its own generator (owned from now on).

    Attributes:
        sent: Frames (replies) offered to the link.
        lost: How many of them were lost.
    """

    def __init__(self, params: LinkTiming, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        frame = params.usb_frame_s
        #: The phase of the adapter's USB frames against the loop's clock (drawn once per run).
        self.phase_s = float(rng.uniform(0.0, frame)) if frame > 0 else 0.0
        self._u: list[float] = []
        self._i = 0
        self.sent = 0
        self.lost = 0
        self._last = -math.inf  # a link delivers in order (a UART, an adapter's queue)
        # The timing's figures, read once (``arrival`` runs for every frame).
        self._loss = params.loss
        self._latency_s = params.latency_s
        self._jitter_s = params.jitter_s
        self._frame_s = frame

    def _uniform(self) -> float:
        i = self._i
        u = self._u
        if i >= len(u):
            u = self._u = self._rng.random(_BLOCK).tolist()
            i = 0
        self._i = i + 1
        return u[i]

    def arrival(self, t: float) -> float | None:
        """When a frame sent at ``t`` [s] arrives, or None when the link loses it.

        Never before an earlier frame's arrival: the link keeps the order of what it carries.
        The link's uniform draws are taken in turn: one for the loss (when it can lose), then one
        for the jitter (when it has some).
        """
        self.sent += 1
        loss = self._loss
        if loss and self._uniform() < loss:
            self.lost += 1
            return None
        a = t + self._latency_s
        jitter = self._jitter_s
        if jitter:
            a += jitter * self._uniform()
        frame = self._frame_s
        if frame > 0:
            phase = self.phase_s
            a = phase + math.ceil((a - phase) / frame - 1e-9) * frame
        if a < self._last:
            a = self._last
        self._last = a
        return a


class DelayLine(Generic[T]):
    """Items in flight, released in order of arrival (ties in order of sending).

    Attributes:
        earliest: The earliest arrival in flight [s] (inf when none): what the simulators test
            against the present at every plant sub-step, without a call.
    """

    __slots__ = ("_heap", "_n", "earliest")

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, T]] = []
        self._n = 0
        self.earliest = math.inf

    def __len__(self) -> int:
        return len(self._heap)

    def put(self, arrival: float, item: T) -> None:
        """Add ``item``, to be released at ``arrival`` [s]."""
        heapq.heappush(self._heap, (arrival, self._n, item))
        self._n += 1
        if arrival < self.earliest:
            self.earliest = arrival

    def next_arrival(self) -> float:
        """The earliest arrival in flight (inf when none)."""
        return self.earliest

    def due(self, t: float) -> list[T]:
        """Remove and return every item that has arrived by ``t`` [s], in order."""
        heap = self._heap
        out: list[T] = []
        limit = t + 1e-12
        while heap and heap[0][0] <= limit:
            out.append(heapq.heappop(heap)[2])
        self.earliest = heap[0][0] if heap else math.inf
        return out
