"""Seeded sensor noise for the simulators.

Each simulator owns a :class:`NoiseStream` built from a child of the rig's seeded
:class:`numpy.random.Generator`, so the noise sequence of one device does not depend on how
often another device was read, and two runs with the same seed see the same noise.
"""

from __future__ import annotations

import numpy as np


class NoiseStream:
    """Gaussian samples N(0, sigma²), drawn from the generator in blocks (cheap per sample).

    Args:
        rng: The generator (owned from now on).
        sigma: Standard deviation; 0 gives exact zeros without drawing.
        block: Samples drawn per refill.
    """

    def __init__(self, rng: np.random.Generator, sigma: float, block: int = 512) -> None:
        self.rng = rng
        self.sigma = float(sigma)
        self._block = block
        self._buf: list[float] = []
        self._i = 0

    def sample(self) -> float:
        """Return the next sample."""
        if self.sigma == 0.0:
            return 0.0
        if self._i >= len(self._buf):
            self._buf = (self.rng.standard_normal(self._block) * self.sigma).tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return v


def child_generators(seed: int | None, n: int) -> list[np.random.Generator]:
    """``n`` independent generators spawned from one seed (same seed → same generators)."""
    ss = np.random.SeedSequence(seed)
    return [np.random.Generator(np.random.PCG64(s)) for s in ss.spawn(n)]
