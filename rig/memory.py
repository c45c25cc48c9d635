"""Memory the control loop writes into, made resident before the loop starts.

The loop writes one row a tick into arrays allocated once (the telemetry ring, the lateness
statistics). Allocated with ``np.zeros``, their pages are only promised: the kernel maps each one
on its first write. With transparent huge pages (NumPy asks for them with
``madvise(MADV_HUGEPAGE)`` for arrays of 4 MB and more; a kernel set to ``always`` gives them to
any large mapping) that first write makes the kernel zero a whole 2 MiB page inside that tick.
Measured on the development VM (docs/performance-notes.md, "Huge pages, touched in the tick"):
0.18 ms when the guest had used the memory before, **2.5-2.8 ms** when it comes fresh from the
host; a row of the run's telemetry (46 columns) crosses into a new huge page every 11.4 s at
500 Hz, the 2 kHz benchmark's every 3.7 s. At 2 kHz each such tick made the next one an overrun;
at 500 Hz, fresh from the host, it started about a millisecond late.

:func:`resident_zeros` writes every page once when the array is made, before the loop arms, so no
tick pays for it. (``mlockall`` would also keep them from being swapped out, but it locks every
mapping of the process, including the large virtual reservations of the libraries around it,
and needs a privilege an ordinary lab account lacks.)
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def resident_zeros(shape: int | tuple[int, ...]) -> npt.NDArray[np.float64]:
    """``np.zeros(shape)`` with every page already mapped (written once, here)."""
    out = np.zeros(shape, dtype=np.float64)
    out.fill(0.0)  # a write to every page: the kernel maps (and zeroes) them now
    return out
