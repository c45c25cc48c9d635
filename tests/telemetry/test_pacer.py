from __future__ import annotations

import threading
import time

import numpy as np

from rig.telemetry.pacer import TickPacer
from rig.telemetry.ring import TelemetryRing


def test_wait_for_tick_returns_right_after_a_push():
    ring = TelemetryRing(["t"], 16)
    pacer = TickPacer(ring, max_wait_s=30.0)
    pushed_at: list[float] = []

    def producer() -> None:
        time.sleep(0.05)
        pushed_at.append(time.perf_counter())
        ring.push(np.zeros(1))

    th = threading.Thread(target=producer)
    th.start()
    pacer.wait_for_tick()
    returned = time.perf_counter()
    th.join()
    assert ring.rows_pushed == 1 and returned >= pushed_at[0]


def test_no_loop_no_wait_forever_and_stop_disables():
    ring = TelemetryRing(["t"], 16)
    pacer = TickPacer(ring, max_wait_s=0.01, slice_s=0.0)
    pacer.wait_for_tick()  # nobody pushes: gives up after max_wait_s
    pacer.checkpoint()  # slice 0: waits again
    assert pacer.waits == 2
    pacer.stop()
    pacer.wait_for_tick()
    pacer.checkpoint()
    assert pacer.waits == 2
    idle = TickPacer(None)
    idle.wait_for_tick()
    assert not idle.active and idle.waits == 0
