"""What the machine itself does to a benchmark: the vCPU time its host takes away."""

from __future__ import annotations

import os


def steal_s() -> float:
    """Time the host took the machine's vCPUs away so far, summed over them [s].

    Linux: the ``steal`` column of ``/proc/stat`` (NaN where there is none). A stolen vCPU runs
    nothing: a loop on it is stalled for as long, whatever the program does. Counted in the
    kernel's clock ticks, so short runs see it in steps of 1/``SC_CLK_TCK`` s. The runs' own
    reader is :func:`rig.experiments.steal.read_steal_s`; this copy stays so that
    ``bench_mock.py --baseline`` can time a checkout that has no such module.
    """
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")
