"""The timing model of the mock's links (rig.mock.timing): presets, delays, drift, loss, seeds."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from drivers import odrive_can as oc
from drivers.amt21 import encode_position_request
from rig.clock import Clock
from rig.config import load_rig
from rig.config.mock import LinkTiming, TimingParams
from rig.errors import ConfigError
from rig.hal.base import Command, Measurements
from rig.hal.mock_backend import MockBackend
from rig.mock import MockRigParams
from rig.mock.timing import DelayLine, LinkDelay

from ._mock_support import step

ROOT = Path(__file__).resolve().parents[2]
_ESTIMATES = int(oc.Cmd.GET_ENCODER_ESTIMATES)


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(timeout=0)) is not None:
        out.append(m)
    return out


# -- the parameters ---------------------------------------------------------------------------


def test_presets_and_a_table_that_overrides_one_field() -> None:
    assert TimingParams().ideal and MockRigParams().timing.ideal
    typ = MockRigParams(timing="typical").timing
    assert not typ.ideal and typ.preset == "typical"
    assert typ.can_to_host.usb_frame_s == 0.001 and typ.encoder_reply.jitter_s == 0.001
    worst = MockRigParams(timing="worst").timing
    assert worst.encoder_reply.jitter_s == 0.016  # the FTDI latency timer left at 16 ms
    mine = MockRigParams(timing={"preset": "typical", "can_to_host": {"latency_s": 0.005}})
    assert mine.timing.can_to_host.latency_s == 0.005
    assert mine.timing.can_to_host.usb_frame_s == 0.001  # the preset's other fields stay
    assert not MockRigParams(timing={"odrive_clock_ppm": 30}).timing.ideal


@pytest.mark.parametrize(("line", "message"), [
    ('timing = "fast"', "key backend.timing = 'fast': allowed: ideal, typical, worst, or a table"),
    ("timing = { preset = \"typical\", can_to_host = { loss = 0.9 } }",
     "key backend.timing.can_to_host.loss = 0.9"),
])
def test_a_bad_timing_names_the_field(tmp_path: Path, line: str, message: str) -> None:
    text = (ROOT / "profiles" / "rig-mock.toml").read_text(encoding="utf-8")
    path = tmp_path / "rig-bad.toml"
    assert '\ntiming = "ideal"' in text
    path.write_text(text.replace('\ntiming = "ideal"', f"\n{line}", 1), encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_rig(str(path))
    assert message in str(err.value) and str(path) in str(err.value)


# -- one link ---------------------------------------------------------------------------------


def test_a_link_delivers_in_usb_frames_in_order_and_loses_some() -> None:
    p = LinkTiming(latency_s=130e-6, jitter_s=0.003, usb_frame_s=0.001, loss=0.1)
    link = LinkDelay(p, np.random.default_rng(3))
    sent = np.arange(2000) * 0.002
    got = [(t, link.arrival(float(t))) for t in sent]
    arrived = [(t, a) for t, a in got if a is not None]
    assert 150 < link.lost < 250 and link.lost == len(got) - len(arrived)
    for t, a in arrived:
        assert a >= t + 130e-6 - 1e-12  # never before the wire is through
        k = (a - link.phase_s) / 0.001
        assert abs(k - round(k)) < 1e-6  # on a USB frame boundary
    times = [a for _, a in arrived]
    assert times == sorted(times)  # in order, even with 3 ms of jitter
    again = LinkDelay(p, np.random.default_rng(3))
    assert [again.arrival(float(t)) for t in sent] == [a for _, a in got]


def test_the_delay_line_releases_in_order_of_arrival() -> None:
    line: DelayLine[str] = DelayLine()
    line.put(0.003, "c")
    line.put(0.001, "a")
    line.put(0.003, "d")
    line.put(0.002, "b")
    assert line.due(0.0005) == [] and line.next_arrival() == 0.001
    assert line.due(0.002) == ["a", "b"] and line.due(1.0) == ["c", "d"] and not line


# -- the simulators ---------------------------------------------------------------------------


def _frames(make_rig: Any, timing: Any, seed: int = 1, ticks: int = 500) -> tuple[
        list[tuple[float, float, int, bytes]], Any]:
    rig = make_rig(MockRigParams(timing=timing), seed=seed)
    bus = make_rig.bus(rig)
    seen: list[tuple[float, float, int, bytes]] = []
    for _ in range(ticks):
        step(rig)
        seen += [(rig.t, m.timestamp, m.arbitration_id, bytes(m.data)) for m in _drain(bus)]
    return seen, rig


def test_ideal_frames_are_sampled_and_delivered_on_the_tick(make_rig: Any) -> None:
    seen, _ = _frames(make_rig, "ideal", ticks=50)
    assert seen and all(rx == stamp for rx, stamp, _, _ in seen)


def test_typical_frames_are_sampled_between_ticks_and_arrive_later(make_rig: Any) -> None:
    seen, rig = _frames(make_rig, "typical")
    est = [(rx, stamp) for rx, stamp, cmd, _ in seen if cmd & 0x1F == _ESTIMATES]
    assert 495 <= len(est) <= 505
    ages = np.array([rx - stamp for rx, stamp in est])
    assert ages.min() >= 130e-6 - 1e-9  # the wire, at least
    assert ages.max() <= 0.002 + 130e-6 + 100e-6 + 0.001 + 1e-9  # tick + wire + jitter + frame
    # On the drive's own clock: sampled at the plant's sub-steps, not only at the ticks.
    off_tick = [s for _, s in est if abs(s / 0.002 - round(s / 0.002)) > 1e-6]
    assert off_tick
    assert rig.odrive.frames_lost_to_host <= 3  # loss 1e-4 a frame: occasional


def test_same_seed_same_frames_other_seed_other_frames(make_rig: Any) -> None:
    a, _ = _frames(make_rig, "worst", seed=5, ticks=300)
    b, _ = _frames(make_rig, "worst", seed=5, ticks=300)
    c, _ = _frames(make_rig, "worst", seed=6, ticks=300)
    assert a == b
    assert [(r, s) for r, s, _, _ in a] != [(r, s) for r, s, _, _ in c]


def test_the_drives_clock_drifts_against_the_loops(make_rig: Any) -> None:
    ticks = 5000  # 10 s
    fast, _ = _frames(make_rig, {"odrive_clock_ppm": 1000}, ticks=ticks)
    slow, _ = _frames(make_rig, {"odrive_clock_ppm": -1000}, ticks=ticks)
    n_fast = sum(cmd & 0x1F == _ESTIMATES for _, _, cmd, _ in fast)
    n_slow = sum(cmd & 0x1F == _ESTIMATES for _, _, cmd, _ in slow)
    # 10 s at a 2 ms period is 5000 estimates; 1000 ppm is 5 more (or fewer).
    assert n_fast - n_slow in (9, 10, 11)
    assert abs(n_fast - 5005) <= 1


def test_lost_frames_are_counted_each_way(make_rig: Any) -> None:
    timing = {"can_to_host": {"loss": 0.5}, "can_to_device": {"loss": 0.5}}
    rig = make_rig(MockRigParams(timing=timing), seed=2)
    bus = make_rig.bus(rig)
    for _ in range(200):
        step(rig, before=lambda: bus.send(can.Message(
            arbitration_id=oc.make_arbitration_id(0, int(oc.Cmd.SET_INPUT_TORQUE)),
            is_extended_id=False, data=bytes(8))))
    od = rig.odrive
    assert 60 < od.frames_lost_to_device < 140
    assert 0.35 < od.frames_lost_to_host / (od.frames_sent + od.frames_lost_to_host) < 0.65


def test_a_late_encoder_reply_is_held_until_it_arrives(make_rig: Any) -> None:
    timing = {"encoder_reply": {"latency_s": 0.005}}
    rig = make_rig(MockRigParams(timing=timing))
    port = rig.open_port("encoder", baudrate=2_000_000, timeout=0)
    port.write(encode_position_request(0x54))
    waiting = []
    for _ in range(4):
        step(rig)
        rig.settle()  # the reply written at the tick is through the pty
        waiting.append(port.in_waiting)
    assert waiting == [0, 0, 2, 2]  # asked at 0, answered at 5 ms: readable at the 6 ms tick
    assert rig.encoders.replies_lost == 0


# -- real time: the plant integrates the time that passed ---------------------------------------


class _SetClock(Clock):
    """A real-time clock (``virtual`` False) whose time the test sets: no wall clock involved."""

    def __init__(self) -> None:
        super().__init__()
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline_s: float) -> None:
        for hook in self._hooks:
            hook(deadline_s)
        self.t = max(self.t, deadline_s)


@pytest.fixture
def realtime_backend() -> Iterator[tuple[MockBackend, _SetClock]]:
    clock = _SetClock()
    backend = MockBackend(load_rig("mock")[0], clock)
    backend.open()
    try:
        yield backend, clock
    finally:
        backend.close()


def test_a_late_realtime_tick_integrates_the_time_that_passed(
        realtime_backend: tuple[MockBackend, _SetClock]) -> None:
    backend, clock = realtime_backend
    mock = backend.mock
    assert mock is not None
    m, cmd = Measurements(), Command()
    for k in range(1, 6):  # on time: the hook advances to each deadline, nothing more
        clock.sleep_until(k * 0.002)
        backend.read(m)
        backend.write(cmd)
    assert backend.late_advances == 0 and mock.t == pytest.approx(0.010)
    clock.t = 0.0171  # the loop woke 7.1 ms late
    backend.read(m)
    assert mock.t == pytest.approx(0.0171) and backend.late_advances == 1
    assert m.t == pytest.approx(0.0171)
    clock.t = 0.0301  # a compute that stalled: the old setpoint was in force until now
    backend.write(cmd)
    assert mock.t == pytest.approx(0.0301) and backend.late_advances == 2
