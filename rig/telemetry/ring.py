"""Lock-free single-producer / single-consumer ring of float64 telemetry rows.

The control thread (producer) calls :meth:`TelemetryRing.push` once per tick; the writer thread
(consumer) calls :meth:`TelemetryRing.drain` every flush period. Neither takes a lock and ``push``
never blocks or allocates.

Why this is safe under CPython threads without a lock:

- Each counter has exactly one writer: ``_write`` (rows accepted) is stored only by the producer,
  ``_read`` (rows consumed) only by the consumer. Storing an ``int`` attribute is atomic under
  the GIL, so the other side sees either the old or the new value, never a torn one.
- The producer copies the row into its slot first and publishes ``_write`` afterwards (a separate
  statement), so a consumer that sees the new ``_write`` also sees the row's data.
- The consumer copies the rows ``[_read, _write)`` first and publishes ``_read`` afterwards, so
  the producer never reuses a slot that is still being copied. A stale ``_read`` only makes the
  ring look fuller than it is, which is safe.

This relies on the GIL's sequential consistency between Python statements; the free-threaded
build (PEP 703) is not supported.

Overflow policy: files must never lose data silently, so a full ring does **not** overwrite the
oldest unread rows. ``push`` rejects the new row, returns ``False`` and counts it in
:attr:`TelemetryRing.overflow_rows`; :meth:`rig.telemetry.writer.TelemetryWriter.check` (called
every tick) then raises :class:`~rig.telemetry.errors.TelemetryOverflowError` so the runner can
safe-stop. The files hold every accepted row, in order, without duplicates; the rejected rows show
as a gap in ``t``. Size the ring for seconds of data (see :meth:`TelemetryRing.for_duration`) so
that this only happens when the writer is stuck.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from rig.memory import resident_zeros

FloatArray = npt.NDArray[np.float64]


class TelemetryRing:
    """A preallocated ring of ``capacity_rows`` rows of ``len(columns)`` float64 values.

    Args:
        columns: Channel names, one per column, fixed for the run (e.g. ``("t", "gamma", ...)``).
        capacity_rows: How many rows the ring holds before the producer is refused (>= 2).
        resident: Map every page of the ring now (:func:`rig.memory.resident_zeros`), so that
            no :meth:`push` maps one: for a real-time loop. ``False`` (a lockstep run, a
            simulation) leaves that to the first push into each page.

    Raises:
        ValueError: ``columns`` is empty or has duplicates or non-string names, or
            ``capacity_rows`` < 2.
    """

    __slots__ = (
        "_buf",
        "_capacity",
        "_columns",
        "_first_overflow_at",
        "_index",
        "_ncols",
        "_overflow_rows",
        "_read",
        "_shape",
        "_write",
    )

    def __init__(self, columns: Sequence[str], capacity_rows: int, *,
                 resident: bool = True) -> None:
        cols = tuple(columns)
        if not cols:
            raise ValueError("TelemetryRing: columns is empty")
        if not all(isinstance(c, str) and c for c in cols):
            raise ValueError(f"TelemetryRing: column names must be non-empty strings: {cols!r}")
        if len(set(cols)) != len(cols):
            dups = sorted({c for c in cols if cols.count(c) > 1})
            raise ValueError(f"TelemetryRing: duplicate column names {dups}")
        if int(capacity_rows) < 2:
            raise ValueError(f"TelemetryRing: capacity_rows={capacity_rows} must be >= 2")
        self._columns = cols
        self._index: Mapping[str, int] = MappingProxyType({c: i for i, c in enumerate(cols)})
        self._capacity = int(capacity_rows)
        self._shape = (len(cols),)
        self._ncols = len(cols)
        shape = (self._capacity, len(cols))
        self._buf: FloatArray = (resident_zeros(shape) if resident
                                 else np.zeros(shape, dtype=np.float64))
        self._write = 0  # rows accepted; stored by the producer only, after the copy
        self._read = 0  # rows consumed; stored by the consumer only, after the copy
        self._overflow_rows = 0  # producer only
        self._first_overflow_at = -1  # value of _write when the first row was refused

    @classmethod
    def for_duration(
        cls, columns: Sequence[str], *, rate_hz: float, seconds: float = 10.0
    ) -> TelemetryRing:
        """A ring that holds ``seconds`` of rows at ``rate_hz`` (rounded up)."""
        return cls(columns, max(2, math.ceil(rate_hz * seconds)))

    # --- description -------------------------------------------------------------------------

    @property
    def columns(self) -> tuple[str, ...]:
        """Channel names, in column order."""
        return self._columns

    @property
    def index(self) -> Mapping[str, int]:
        """Column index of each channel name (read-only)."""
        return self._index

    @property
    def capacity_rows(self) -> int:
        """How many unread rows the ring can hold."""
        return self._capacity

    def new_row(self) -> FloatArray:
        """A zeroed row of the right shape, for the producer to fill and push every tick."""
        return np.zeros(self._shape, dtype=np.float64)

    # --- producer side (control thread) --------------------------------------------------------

    def push(self, row: FloatArray) -> bool:
        """Copy one row into the ring; never blocks, never allocates.

        Args:
            row: Shape ``(len(columns),)``; converted to float64 by the copy.

        Returns:
            True when the row was stored; False when the ring was full (the row is dropped,
            counted in :attr:`overflow_rows`, and no unread row is overwritten).

        Raises:
            ValueError: ``row`` does not have ``len(columns)`` values (a 2-D row of the right
                length fails in the copy).
        """
        # len() allocates nothing (row.shape would build a tuple every tick); a row of the
        # wrong length would otherwise broadcast silently (a (1,) row fills every column)
        if len(row) != self._ncols:
            raise ValueError(f"TelemetryRing.push: row shape {row.shape} != {self._shape}")
        w = self._write
        if w - self._read >= self._capacity:
            if self._overflow_rows == 0:
                self._first_overflow_at = w
            self._overflow_rows += 1
            return False
        self._buf[w % self._capacity] = row  # numpy's integer-index fast path, no temporary
        self._write = w + 1  # publish only after the copy
        return True

    # --- consumer side (writer thread) ---------------------------------------------------------

    def drain(self, max_rows: int | None = None) -> FloatArray:
        """Take the unread rows (oldest first) as a new ``(n, len(columns))`` array.

        Args:
            max_rows: Take at most this many rows (None: all that are available).
        """
        r = self._read
        n = self._write - r
        if max_rows is not None:
            n = min(n, max_rows)
        if n <= 0:
            return np.empty((0, len(self._columns)), dtype=np.float64)
        i0 = r % self._capacity
        i1 = i0 + n
        if i1 <= self._capacity:
            out = self._buf[i0:i1].copy()
        else:
            out = np.concatenate((self._buf[i0:], self._buf[: i1 - self._capacity]))
        self._read = r + n  # publish only after the copy
        return out

    # --- counters (any thread; a snapshot) -----------------------------------------------------

    @property
    def rows_pushed(self) -> int:
        """Rows accepted by :meth:`push` so far."""
        return self._write

    @property
    def rows_drained(self) -> int:
        """Rows taken by :meth:`drain` so far (the sequence number of the next drained row)."""
        return self._read

    @property
    def pending_rows(self) -> int:
        """Rows pushed but not drained yet."""
        return self._write - self._read

    @property
    def overflow_rows(self) -> int:
        """Rows refused because the ring was full (0 in a healthy run)."""
        return self._overflow_rows

    @property
    def first_overflow_at(self) -> int | None:
        """Sequence number (``rows_pushed``) at which the first row was refused, if any."""
        return None if self._overflow_rows == 0 else self._first_overflow_at
