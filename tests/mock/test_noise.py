"""The simulators' seeded noise: shared sources give the numbers of drawing block by block."""

from __future__ import annotations

import numpy as np

from rig.mock.noise import NoiseSource, NoiseStream, child_generators


def test_draws_do_not_depend_on_how_they_are_split() -> None:
    # What NoiseSource relies on: n draws in one call are the n draws of any split into calls.
    sizes = np.random.default_rng(3).integers(1, 3000, 40)
    for seed in range(5):
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        split = np.concatenate([a.standard_normal(int(n)) for n in sizes])
        assert split.tobytes() == b.standard_normal(int(sizes.sum())).tobytes()


def test_streams_on_a_shared_source_draw_what_they_drew_from_the_generator() -> None:
    # Two streams of one generator, as in the ODrive and VESC simulators, read in an uneven
    # interleaving across many refills; the reference draws each 512-block from the generator
    # when its stream runs dry (what NoiseStream did before its source took chunks).
    (gen,) = child_generators(11, 1)
    (ref_gen,) = child_generators(11, 1)
    source = NoiseSource(gen, chunk=1500)  # not a multiple of the block: refills straddle
    s1, s2 = NoiseStream(source, 0.3), NoiseStream(source, 2.0)
    bufs: dict[int, list[float]] = {1: [], 2: []}

    def ref(which: int, sigma: float) -> float:
        if not bufs[which]:
            bufs[which] = (ref_gen.standard_normal(512) * sigma).tolist()
        return bufs[which].pop(0)

    got, want = [], []
    for i in range(20_000):
        got.append(s1.sample())
        want.append(ref(1, 0.3))
        if i % 3 == 0:
            got.append(s2.sample())
            want.append(ref(2, 2.0))
    assert np.array(got).tobytes() == np.array(want).tobytes()
    assert NoiseStream(source, 0.0).sample() == 0.0  # sigma 0: zeros, nothing drawn
