"""Simulated CUI AMT21 encoders sharing one RS-485 pty, speaking the protocol byte for byte.

Requests are decoded and replies built with the codec of :mod:`drivers.amt21`
(:func:`~drivers.amt21.decode_request`, :func:`~drivers.amt21.decode_extended_request`,
:func:`~drivers.amt21.encode_position_reply`, :func:`~drivers.amt21.encode_turns_reply`).

Each encoder answers only its own address. It measures the gimbal angle γ on the gimbal side
(after the gear, so backlash shows between it and the ODrive's motor-side estimate) or the
pendulum angle θ. The reading is ``direction·angle + offset_rad − zero`` quantised to 12 or
14 bits (floor, plus seeded noise in counts), with valid check bits; multi-turn parts answer the
turns command with the signed 14-bit turn count. Set-zero makes the present angle read 0;
after set-zero or reset the part is silent for ``restart_s`` (the datasheet's ~250 ms).
With ``echo`` (tied RS-485 lines) every request byte is echoed back before the reply, as the
transceiver does, whether or not an encoder answers.

Fault injection: ``encoder-checkbit`` corrupts K0 of the next N replies, ``encoder-missing``
silences the encoder(s) for a while.
"""

from __future__ import annotations

import math
import threading
from typing import Any

from drivers import amt21 as am
from drivers.errors import ProtocolError
from rig.config.mock import Amt21EncoderParams, Amt21SimParams
from rig.mock.dynamics import GAMMA, THETA, TWO_PI, State
from rig.mock.faults import FaultEdge, FaultSpec
from rig.mock.noise import NoiseSource, NoiseStream
from rig.mock.plant import Plant
from rig.mock.serial_sim import PtySim


def _position_reply(count: int, bits: int) -> bytes:
    """:func:`~drivers.amt21.encode_position_reply` for a count known to be in range.

    The same two bytes (the tests hold it to the codec), without the codec's checks and calls:
    the reply of every tick.
    """
    d = count << (14 - bits)
    k0 = 1 ^ ((d & 0x1555).bit_count() & 1)  # odd parity of the even data bits
    k1 = 1 ^ ((d & 0x2AAA).bit_count() & 1)  # of the odd ones
    word = d | (k0 << 14) | (k1 << 15)
    return bytes((word & 0xFF, word >> 8))


class _Encoder:
    """Runtime state of one encoder."""

    def __init__(self, p: Amt21EncoderParams, noise: NoiseStream) -> None:
        self.p = p
        # What every reply reads, as plain attributes (a pydantic field costs about four
        # times as much to read, in CPython 3.11).
        self.bits = p.bits
        self.gimbal = p.measures == "gimbal"
        self.direction = p.direction
        self.offset_rad = p.offset_rad
        self.noise = noise
        self.zero_rad = 0.0
        self.silent_until = -math.inf
        self.bad_checkbits = 0
        self.missing = False
        self.replies = 0


#: How far an ``encoder-jump`` fault shifts an encoder's reading, rad.
JUMP_RAD = 0.5


class Amt21Sim(PtySim):
    """AMT21 encoders on one pty (see the module docstring).

    Args:
        params: The encoders and the bus.
        plant: The plant (γ, θ).
        lock: The rig lock.
        noise_rng: Generator for the readings' noise.
        link: The serial link, ``pty`` or ``socket`` (:class:`~rig.mock.serial_sim.PtySim`).
    """

    def __init__(self, params: Amt21SimParams, plant: Plant, *, lock: threading.RLock,
                 noise_rng: Any, link: str = "pty") -> None:
        super().__init__("amt21", lock, link)
        self.params = params
        self._echo = params.echo  # a plain attribute: read for every request
        self.plant = plant
        noise = NoiseSource(noise_rng)  # the encoders share the generator
        self.encoders = {e.address: _Encoder(e, NoiseStream(noise, e.noise_counts))
                         for e in params.encoders}
        #: Encoders by their position-request byte (address | POSITION), for :meth:`handle`.
        self._by_position_request = {a | am.Command.POSITION: e for a, e in self.encoders.items()}
        self._pending_ext: int | None = None
        self.requests = 0
        self.bad_requests = 0
        #: (t, state) the requests are answered from while latched (see :meth:`latch`).
        self._latched: tuple[float, State] | None = None

    def latch(self) -> None:
        """Answer the requests handled from now on as at the plant's present time and state.

        The lockstep rig latches before it advances the plant and handles the requests written
        before the advance after it: while the plant integrates, the request bytes cross the
        pty, and the replies are the same as if they had been handled first.
        """
        self._latched = (self.plant.t, self.plant.x)

    def request_times(self) -> tuple[float, float]:
        """(The latched time, or the plant's, the plant's time) [s] (see :class:`PtySim`)."""
        lt = self._latched
        t = self.plant.t
        return (t if lt is None else lt[0]), t

    def release(self) -> None:
        """Answer from the live plant again."""
        self._latched = None

    def after_advance(self, t: float) -> None:
        """Nothing is time-driven on the bus itself (silence windows are times)."""

    def apply_fault(self, spec: FaultSpec, edge: FaultEdge) -> None:
        """Start or end an encoder fault (checkbit, missing, jump; VALUE: the address)."""
        targets = list(self.encoders.values())
        if spec.value is not None:
            targets = [e for e in targets if e.p.address == int(spec.value)]
        for enc in targets:
            if spec.kind == "encoder-checkbit" and edge == "start":
                enc.bad_checkbits += spec.count or 1
            elif spec.kind == "encoder-missing":
                enc.missing = edge == "start"
            elif spec.kind == "encoder-jump" and edge == "start":
                enc.zero_rad -= JUMP_RAD  # a slipped coupling: the reading shifts and stays

    def _angle(self, enc: _Encoder) -> float:
        x = self.plant.x if self._latched is None else self._latched[1]
        raw = x[GAMMA] if enc.p.measures == "gimbal" else x[THETA]
        return enc.p.direction * raw + enc.p.offset_rad - enc.zero_rad

    def _position_count(self, enc: _Encoder) -> int:
        """The position count of the present reading (``_counts(enc)[0]``, the same number)."""
        x = self.plant.x if self._latched is None else self._latched[1]
        raw = x[GAMMA] if enc.gimbal else x[THETA]
        n = 1 << enc.bits
        c = ((enc.direction * raw + enc.offset_rad - enc.zero_rad) / TWO_PI * n
             + enc.noise.sample())
        return math.floor(c) % n

    def _counts(self, enc: _Encoder) -> tuple[int, int]:
        """(position count, turns) of the present reading."""
        n = 1 << enc.p.bits
        c = self._angle(enc) / TWO_PI * n + enc.noise.sample()
        total = math.floor(c)
        return total % n, total // n

    def handle(self, data: bytes) -> bytes:
        """Answer the requests in ``data`` (echo first, if the lines are tied)."""
        t = self.plant.t if self._latched is None else self._latched[0]
        if len(data) == 1 and self._pending_ext is None and not self._echo:
            # The request of every tick: one encoder's position, answered without the loop.
            enc = self._by_position_request.get(data[0])
            if (enc is not None and not enc.missing and t >= enc.silent_until
                    and enc.bad_checkbits == 0):
                self.requests += 1
                enc.replies += 1
                return _position_reply(self._position_count(enc), enc.bits)
        out = bytearray()
        for b in data:
            if self.params.echo:
                out.append(b)
            if self._pending_ext is not None:
                first, self._pending_ext = self._pending_ext, None
                try:
                    req = am.decode_extended_request(bytes((first, b)))
                except ProtocolError:
                    self.bad_requests += 1
                    continue
                enc = self.encoders.get(req.address)
                if enc is not None and not enc.missing and t >= enc.silent_until:
                    if req.extended == am.ExtendedCommand.SET_ZERO:
                        enc.zero_rad += self._angle(enc)
                    enc.silent_until = t + self.params.restart_s
                continue
            try:
                req = am.decode_request(b)
            except ProtocolError:
                self.bad_requests += 1
                continue
            self.requests += 1
            if req.command == am.Command.EXTENDED:
                self._pending_ext = b
                continue
            enc = self.encoders.get(req.address)
            if enc is None or enc.missing or t < enc.silent_until:
                continue
            if req.command == am.Command.TURNS and not enc.p.multi_turn:
                continue
            pos, turns = self._counts(enc)
            if req.command == am.Command.POSITION:
                reply = am.encode_position_reply(pos, enc.p.bits)
            else:
                wrapped = (turns + (1 << 13)) % (1 << 14) - (1 << 13)
                reply = am.encode_turns_reply(wrapped)
            if enc.bad_checkbits > 0:
                enc.bad_checkbits -= 1
                reply = bytes((reply[0], reply[1] ^ 0x40))  # flip K0: the check fails
            enc.replies += 1
            out += reply
        return bytes(out)
