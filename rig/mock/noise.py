"""Seeded sensor noise for the simulators.

Each simulator owns a :class:`NoiseStream` built from a child of the rig's seeded
:class:`numpy.random.Generator`, so the noise sequence of one device does not depend on how
often another device was read, and two runs with the same seed see the same noise.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


class NoiseSource:
    """A generator's standard normal draws, taken from it in large chunks.

    :meth:`take` hands them out in the order they are asked for, so the numbers are those of
    ``rng.standard_normal(n)`` called for each request in turn (the generator's draws do not
    depend on how they are split into calls; a test holds it), with one call into numpy, which
    releases the interpreter lock, per ``chunk`` draws instead of per request: in a lockstep
    run each release handed the lock to the writer's threads for up to the switch interval.
    Streams that share a generator share its source.

    Args:
        rng: The generator (owned from now on).
        chunk: Draws taken from the generator at a time.
    """

    def __init__(self, rng: np.random.Generator, chunk: int = 16384) -> None:
        self.rng = rng
        self._chunk = chunk
        self._buf: npt.NDArray[np.float64] = np.empty(0)
        self._i = 0

    def take(self, n: int) -> npt.NDArray[np.float64]:
        """The next ``n`` standard normal draws (a view: read it before the next call)."""
        i = self._i
        if i + n > self._buf.size:
            rest = self._buf[i:]
            self._buf = np.concatenate((rest, self.rng.standard_normal(max(self._chunk, n))))
            i = 0
        self._i = i + n
        return self._buf[i:i + n]


class NoiseStream:
    """Gaussian samples N(0, sigma²), drawn from the generator in blocks (cheap per sample).

    Args:
        rng: The generator (owned from now on), or the source of a generator that other streams
            share (:class:`NoiseSource`; the same numbers as passing them all the generator).
        sigma: Standard deviation; 0 gives exact zeros without drawing.
        block: Samples drawn per refill.
    """

    def __init__(self, rng: np.random.Generator | NoiseSource, sigma: float,
                 block: int = 512) -> None:
        self._source = rng if isinstance(rng, NoiseSource) else NoiseSource(rng)
        self.rng = self._source.rng
        self.sigma = float(sigma)
        self._block = block
        self._buf: list[float] = []
        self._i = 0

    def sample(self) -> float:
        """Return the next sample."""
        if self.sigma == 0.0:
            return 0.0
        if self._i >= len(self._buf):
            self._buf = (self._source.take(self._block) * self.sigma).tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return v


def child_generators(seed: int | None, n: int) -> list[np.random.Generator]:
    """``n`` independent generators spawned from one seed (same seed → same generators)."""
    ss = np.random.SeedSequence(seed)
    return [np.random.Generator(np.random.PCG64(s)) for s in ss.spawn(n)]
