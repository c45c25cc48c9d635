"""Acceptance on the rig named by ``--rig``: the preflight passes and the samples are fresh.

Run with ``pytest --hardware --rig PROFILE tests/hardware`` (``--rig mock`` runs them on the
mock backend). The backend is built as ``rig check`` and ``rig run`` build it: the profile's
``[backend]``, a lockstep clock for the mock and the loop's real-time clock otherwise. Nothing is
armed: the gimbal drive stays idle and the rotor is left coasting.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from rig.clock import Clock, LockstepClock, RealtimeClock
from rig.config import RigProfile
from rig.hal import Backend, Command, Measurements, make_backend
from rig.loop import FixedRateLoop

pytestmark = pytest.mark.hardware

TICKS = 50
#: How long the samples may take to arrive after configure (the session's arming timeout).
WARM_UP_S = 2.0


@dataclass
class OpenRig:
    """An opened backend and the clock it runs on."""

    backend: Backend
    clock: Clock


@pytest.fixture
def rig(rig_profile: RigProfile) -> Iterator[OpenRig]:
    """The backend the profile names, opened; closed afterwards."""
    loop = rig_profile.loop
    clock: Clock = (LockstepClock() if rig_profile.backend_kind == "mock"
                    else RealtimeClock.for_loop(loop.rate_hz, spin_s=loop.spin_s))
    backend = make_backend(rig_profile, clock, None)
    backend.open()
    try:
        yield OpenRig(backend, clock)
    finally:
        backend.close()


def _failed_checks(backend: Backend) -> list[str]:
    return [f"{r.device} {r.check}: {r.detail}" for r in backend.preflight() if not r.ok]


def _stale(m: Measurements, profile: RigProfile) -> list[str]:
    """What in ``m`` is not fresh: ages beyond the profile's limits, failed reads, lost links."""
    period_s = 1.0 / profile.loop.rate_hz
    limits = [
        # The encoder is asked every tick: its reading must be this tick's.
        ("encoder", m.age_encoder_s, period_s),
        ("drive estimates", m.age_drive_s, profile.drive.stale_after_s),
        ("drive heartbeat", m.age_heartbeat_s, profile.drive.heartbeat_lost_s),
        ("ESC values", m.age_esc_s, profile.esc.stale_after_s),
    ]
    out = [f"{name} {age * 1e3:.1f} ms old (limit {limit * 1e3:.1f} ms)"
           for name, age, limit in limits if not age <= limit]
    if not m.encoder_ok:
        out.append(f"encoder read failed ({m.encoder_errors} in a row: {m.link_error})")
    if not (m.drive_link_ok and m.esc_link_ok):
        out.append(f"link lost: {m.link_error}")
    return out


def test_preflight_passes(rig: OpenRig) -> None:
    assert _failed_checks(rig.backend) == []


def test_measurements_are_fresh_without_arming(rig: OpenRig, rig_profile: RigProfile) -> None:
    """50 ticks of reads after open, preflight and configure, each with every sample fresh.

    Each tick reads and then writes the zero command (no gimbal torque to the idle drive, rotor
    coasting), as the loop does: the write asks the encoder for the next reading and polls the
    ESC at its poll rate.
    """
    backend = rig.backend
    assert _failed_checks(backend) == []
    backend.configure()
    m = Measurements()
    cmd = Command()
    stale: list[list[str]] = []

    def tick(k: int, deadline: float, t_start: float) -> bool:
        backend.read(m)
        backend.write(cmd)
        backend.service()
        stale.append(_stale(m, rig_profile))
        return True

    def until_fresh(k: int, deadline: float, t_start: float) -> bool:
        tick(k, deadline, t_start)
        return bool(stale[-1])

    loop = FixedRateLoop(rig.clock, rig_profile.loop.rate_hz)
    loop.run(until_fresh, max_ticks=math.ceil(WARM_UP_S * rig_profile.loop.rate_hz))
    assert not stale[-1], f"not fresh {WARM_UP_S} s after configure: {stale[-1]}"
    stale.clear()
    assert loop.run(tick, max_ticks=TICKS) == TICKS
    late = [(k, what) for k, what in enumerate(stale) if what]
    assert late == [], f"stale samples at ticks {late}"
    assert backend.state == "configured"  # never armed
