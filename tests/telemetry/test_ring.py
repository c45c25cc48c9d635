from __future__ import annotations

import sys
import threading
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.telemetry.ring import TelemetryRing


def _row(ring: TelemetryRing, seq: int) -> np.ndarray:
    # every column depends on seq, so a torn row (half old, half new) cannot pass unnoticed
    return np.arange(1, len(ring.columns) + 1, dtype=float) * seq


def test_push_then_drain_returns_rows_in_order_as_a_copy():
    ring = TelemetryRing(["a", "b", "c"], 8)
    for k in range(5):
        assert ring.push(_row(ring, k))
    out = ring.drain()
    np.testing.assert_array_equal(out[:, 0], np.arange(5))
    np.testing.assert_array_equal(out[:, 2], 3 * np.arange(5))
    out[:] = -1  # a copy: the ring is not affected
    assert ring.drain().shape == (0, 3)
    assert (ring.rows_pushed, ring.rows_drained, ring.pending_rows) == (5, 5, 0)


def test_wrap_around_keeps_order():
    ring = TelemetryRing(["a", "b"], 4)
    got = []
    for k in range(11):
        assert ring.push(_row(ring, k))
        if k % 3 == 2:
            got.append(ring.drain())
    got.append(ring.drain())
    np.testing.assert_array_equal(np.concatenate(got)[:, 0], np.arange(11))


def test_drain_max_rows():
    ring = TelemetryRing(["a"], 8)
    for k in range(6):
        ring.push(np.array([float(k)]))
    np.testing.assert_array_equal(ring.drain(max_rows=4)[:, 0], [0, 1, 2, 3])
    np.testing.assert_array_equal(ring.drain()[:, 0], [4, 5])


def test_full_ring_refuses_and_counts_but_never_overwrites_unread_rows():
    ring = TelemetryRing(["a", "b"], 4)
    for k in range(4):
        assert ring.push(_row(ring, k))
    assert ring.first_overflow_at is None
    assert not ring.push(_row(ring, 99))
    assert not ring.push(_row(ring, 100))
    assert ring.overflow_rows == 2
    assert ring.first_overflow_at == 4
    np.testing.assert_array_equal(ring.drain()[:, 0], [0, 1, 2, 3])  # oldest rows intact
    assert ring.push(_row(ring, 4))  # room again after the drain
    np.testing.assert_array_equal(ring.drain()[:, 0], [4])


def test_row_shape_is_checked():
    ring = TelemetryRing(["a", "b"], 4)
    with pytest.raises(ValueError, match="shape"):
        ring.push(np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        ring.push(np.zeros(1))  # would otherwise broadcast silently


@pytest.mark.parametrize(
    ("columns", "capacity", "match"),
    [
        ([], 4, "empty"),
        (["a", "a"], 4, "duplicate"),
        (["a", ""], 4, "non-empty"),
        (["a"], 1, ">= 2"),
    ],
)
def test_constructor_validates(columns, capacity, match):
    with pytest.raises(ValueError, match=match):
        TelemetryRing(columns, capacity)


def test_index_new_row_and_for_duration():
    ring = TelemetryRing.for_duration(["t", "gamma"], rate_hz=500, seconds=10)
    assert ring.capacity_rows == 5000
    assert ring.index["gamma"] == 1
    row = ring.new_row()
    assert row.shape == (2,) and row.dtype == np.float64
    with pytest.raises(TypeError):
        ring.index["x"] = 3  # type: ignore[index]


@settings(max_examples=200, deadline=None)
@given(
    capacity=st.integers(2, 9),
    ops=st.lists(st.one_of(st.integers(1, 12), st.just(0), st.integers(-5, -1)), max_size=60),
)
def test_ring_matches_a_fifo_model(capacity, ops):
    """Random pushes (k > 0: push k rows), drains (0: all; -m: at most m) against a deque."""
    ring = TelemetryRing(["a", "b"], capacity)
    model: deque[int] = deque()
    seq = refused = 0
    for op in ops:
        if op > 0:
            for _ in range(op):
                ok = ring.push(_row(ring, seq))
                assert ok == (len(model) < capacity)
                if ok:
                    model.append(seq)
                else:
                    refused += 1
                seq += 1
        else:
            limit = None if op == 0 else -op
            out = ring.drain(max_rows=limit)
            take = len(model) if limit is None else min(limit, len(model))
            want = [model.popleft() for _ in range(take)]
            np.testing.assert_array_equal(out[:, 0], want)
            np.testing.assert_array_equal(out[:, 1], 2 * np.asarray(want, dtype=float))
    assert ring.overflow_rows == refused
    assert ring.pending_rows == len(model)


def test_concurrent_producer_consumer_loses_and_duplicates_nothing():
    """A producer thread and a consumer thread, no locks, a tiny ring that wraps thousands of
    times and is often full, with a switch interval of 1 µs so that threads interleave
    between almost every bytecode: every row arrives once, in order, untorn."""
    n = 40_000
    ring = TelemetryRing([f"c{j}" for j in range(24)], 16)
    chunks: list[np.ndarray] = []
    refused = 0
    done = threading.Event()

    def produce() -> None:
        nonlocal refused
        row = ring.new_row()
        weights = np.arange(1, 25, dtype=float)
        for seq in range(n):
            np.multiply(weights, seq, out=row)
            while not ring.push(row):
                refused += 1  # full: the caller decides; here we wait for the consumer
        done.set()

    def consume() -> None:
        while not done.is_set() or ring.pending_rows:
            out = ring.drain()
            if out.shape[0]:
                chunks.append(out)

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        threads = [threading.Thread(target=produce), threading.Thread(target=consume)]
        for th in threads:
            th.start()
        for th in threads:
            th.join(60)
    finally:
        sys.setswitchinterval(old)
    rows = np.concatenate(chunks)
    np.testing.assert_array_equal(rows[:, 0], np.arange(n))  # no loss, no duplicate, in order
    np.testing.assert_array_equal(rows, np.outer(np.arange(n), np.arange(1, 25)))  # no torn row
    assert ring.overflow_rows == refused
    assert len(chunks) > 1000  # the two threads really did interleave
