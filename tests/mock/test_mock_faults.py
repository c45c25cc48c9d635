"""Fault injection: the grammar, and that every kind has its effect through the real drivers."""

from __future__ import annotations

import math
from typing import Any

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import amt21 as am
from drivers import odrive_can as oc
from drivers import vesc_uart as vu
from drivers.errors import DeviceTimeoutError, LinkLostError, ProtocolError
from rig.config.mock import InitialState, PlantParams
from rig.errors import ConfigError
from rig.mock import FAULT_KINDS, FaultSchedule, FaultSpec, MockRig, MockRigParams, parse_fault

from ._mock_support import step

# -- grammar ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expect"),
    [
        ("encoder-missing@2.0", FaultSpec(kind="encoder-missing", at_s=2.0)),
        ("odrive-error@1.5:0x1000000",
         FaultSpec(kind="odrive-error", at_s=1.5, value=0x1000000)),
        ("can-drop@1.0+0.5", FaultSpec(kind="can-drop", at_s=1.0, duration_s=0.5)),
        ("can-delay@1+2:3", FaultSpec(kind="can-delay", at_s=1.0, duration_s=2.0, value=3)),
        ("encoder-checkbit@3*5", FaultSpec(kind="encoder-checkbit", at_s=3.0, count=5)),
        ("serial-disconnect@5:encoder",
         FaultSpec(kind="serial-disconnect", at_s=5.0, value="encoder")),
        ("vesc-fault@4:6", FaultSpec(kind="vesc-fault", at_s=4.0, value=6)),
        ("rotor-stall@6e0+1", FaultSpec(kind="rotor-stall", at_s=6.0, duration_s=1.0)),
    ],
)
def test_parse_examples(text: str, expect: FaultSpec) -> None:
    assert parse_fault(text) == expect


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("encoder-gone@1", "valid kinds: can-drop, can-delay"),
        ("encoder-missing", "expected KIND@AT_S"),
        ("odrive-disarm@1+2", "takes no duration"),
        ("can-drop@1*3", "takes no count"),
        ("serial-disconnect@1", "vesc, encoder"),
        ("vesc-fault@1:300", "1..255"),
        ("odrive-error@1:bad", "integer"),
        ("rotor-stall@1:5", "takes no value"),
    ],
)
def test_parse_errors_are_clear(text: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_fault(text)


def test_unknown_kind_lists_every_valid_kind() -> None:
    with pytest.raises(ConfigError) as info:
        parse_fault("bogus@1")
    assert all(k in str(info.value) for k in FAULT_KINDS)


_specs = st.one_of(
    st.builds(FaultSpec, kind=st.sampled_from(["can-drop", "encoder-missing", "rotor-stall"]),
              at_s=st.floats(0, 1e4), duration_s=st.none() | st.floats(1e-3, 1e3)),
    st.builds(FaultSpec, kind=st.just("can-delay"), at_s=st.floats(0, 1e4),
              duration_s=st.none() | st.floats(1e-3, 1e3), value=st.integers(1, 10_000)),
    st.builds(FaultSpec, kind=st.just("odrive-error"), at_s=st.floats(0, 1e4),
              value=st.integers(1, 0xFFFFFFFF)),
    st.builds(FaultSpec, kind=st.just("encoder-checkbit"), at_s=st.floats(0, 1e4),
              count=st.integers(1, 1000)),
    st.builds(FaultSpec, kind=st.just("serial-disconnect"), at_s=st.floats(0, 1e4),
              value=st.sampled_from(["vesc", "encoder"])),
)


@settings(derandomize=True, max_examples=200, deadline=None)
@given(_specs)
def test_cli_form_round_trips(spec: FaultSpec) -> None:
    assert parse_fault(spec.to_cli()) == spec


def test_schedule_yields_each_edge_once_in_order() -> None:
    s = FaultSchedule([parse_fault("can-drop@1+0.5"), parse_fault("odrive-disarm@0.2")])
    assert s.due(0.1) == []
    assert [(f.kind, e) for f, e in s.due(1.2)] == [("odrive-disarm", "start"),
                                                     ("can-drop", "start")]
    assert [(f.kind, e) for f, e in s.due(9.0)] == [("can-drop", "end")]
    assert s.due(10.0) == []


def test_profile_tables_and_strings_load() -> None:
    p = MockRigParams.model_validate(
        {"faults": ["can-drop@1+0.5", {"kind": "vesc-fault", "at_s": 2, "value": 4}]})
    assert [f.kind for f in p.faults] == ["can-drop", "vesc-fault"]
    with pytest.raises(ValueError, match="valid kinds"):
        MockRigParams.model_validate({"faults": [{"kind": "nope", "at_s": 1}]})


# -- effects ---------------------------------------------------------------------------------


class Drivers:
    """The three real drivers on a mock rig, closed by the rig factory."""

    def __init__(self, make_rig: Any, faults: list[str], **params: Any) -> None:
        p = MockRigParams(plant=PlantParams(initial=InitialState(omega_rad_s=200.0)), **params)
        self.rig: MockRig = make_rig(p, faults=faults)
        clock = self.rig.clock
        self.odrive = oc.OdriveCan(can.Bus(interface="virtual", channel=self.rig.can_channel),
                                   0, time_fn=clock.now)
        self.vesc = vu.VescUart(self.rig.open_port("vesc", baudrate=115200, timeout=0),
                                pole_pairs=7, time_fn=clock.now)
        # The reply's wait is on the wall clock (drivers/amt21.py polls in_waiting): on a pty
        # the kernel's tty worker delivers it, late on a loaded machine, so the limit is wide
        # (a missing reply just waits it out); no test here measures it.
        self.enc = am.Amt21Bus(self.rig.open_port("encoder", baudrate=2_000_000),
                               time_fn=clock.now, timeout_s=0.5)
        for d in (self.odrive, self.vesc, self.enc):
            make_rig.close_later(d.close)
        self.odrive.set_axis_state(oc.AxisState.CLOSED_LOOP_CONTROL)
        self.vesc.send_speed_rad_s(200.0)

    def tick(self) -> None:
        self.odrive.poll()
        self.odrive.set_input_torque(0.0)
        self.vesc.service()

    def run(self, ticks: int) -> None:
        step(self.rig, ticks, before=self.tick)

    def run_to(self, t: float) -> None:
        self.run(round((t - self.rig.t) / self.rig.params.tick_s))


def test_can_drop(make_rig: Any) -> None:
    d = Drivers(make_rig, ["can-drop@0.1+0.15"])
    d.run_to(0.1)
    d.odrive.poll()
    n0 = d.odrive._seq.get(oc.Cmd.GET_ENCODER_ESTIMATES, 0)
    d.run_to(0.248)  # the window is [0.1, 0.25)
    d.odrive.poll()
    assert d.odrive._seq.get(oc.Cmd.GET_ENCODER_ESTIMATES, 0) == n0  # nothing arrived
    assert d.rig.odrive.frames_dropped > 0
    # Setpoints were lost too: the 100 ms watchdog expired.
    assert d.rig.odrive.active_errors == oc.ODriveError.WATCHDOG_TIMER_EXPIRED
    d.run(5)
    d.odrive.poll()
    assert d.odrive._seq.get(oc.Cmd.GET_ENCODER_ESTIMATES, 0) > n0  # back after the window


def test_can_delay(make_rig: Any) -> None:
    d = Drivers(make_rig, ["can-delay@0.1+0.2:3"])
    d.run_to(0.15)
    # Frames sent now were made three ticks ago (their timestamp is the rig time they were made).
    frames = []
    bus = make_rig.bus(d.rig)
    step(d.rig, 1, before=d.tick)
    while (m := bus.recv(0)) is not None:
        frames.append(m)
    enc_frames = [m for m in frames if m.arbitration_id & 0x1F == oc.Cmd.GET_ENCODER_ESTIMATES]
    assert enc_frames and all(
        round((d.rig.t - m.timestamp) / 0.002) == 3 for m in enc_frames)


def test_odrive_error(make_rig: Any) -> None:
    d = Drivers(make_rig, ["odrive-error@0.1:0x1000"])
    d.run_to(0.3)
    d.odrive.poll()
    hb = d.odrive.latest_heartbeat()
    assert hb is not None
    assert hb.value.axis_state == oc.AxisState.IDLE
    assert hb.value.axis_error == oc.ODriveError.CURRENT_LIMIT_VIOLATION
    with pytest.raises(Exception, match="CURRENT_LIMIT_VIOLATION"):
        d.odrive.check_faults()


def test_odrive_disarm(make_rig: Any) -> None:
    d = Drivers(make_rig, ["odrive-disarm@0.1"])
    d.run_to(0.05)
    assert d.rig.odrive.axis_state == oc.AxisState.CLOSED_LOOP_CONTROL
    d.run_to(0.3)
    d.odrive.poll()
    hb = d.odrive.latest_heartbeat()
    assert hb is not None and hb.value.axis_state == oc.AxisState.IDLE
    assert hb.value.axis_error == 0


def test_encoder_checkbit(make_rig: Any) -> None:
    d = Drivers(make_rig, ["encoder-checkbit@0.1*3"])
    d.run_to(0.1)
    bad = 0
    for _ in range(5):
        try:
            d.enc.read_position()
        except ProtocolError:
            bad += 1
    assert bad == 3 and d.enc.rx_error_count == 3


def test_encoder_missing(make_rig: Any) -> None:
    d = Drivers(make_rig, ["encoder-missing@0.1+0.02"])
    d.run_to(0.1)
    with pytest.raises(DeviceTimeoutError):
        d.enc.read_position()
    d.run_to(0.12)
    assert d.enc.read_position().count >= 0


def test_encoder_jump(make_rig: Any) -> None:
    d = Drivers(make_rig, ["encoder-jump@0.1"])
    d.run_to(0.05)
    before = d.enc.read_position().rad
    d.run_to(0.12)
    after = d.enc.read_position().rad
    jump = (after - before + math.pi) % (2 * math.pi) - math.pi
    assert abs(jump - 0.5) < 0.01  # the reading shifted by 0.5 rad (and stays)
    d.run_to(0.2)
    assert abs((d.enc.read_position().rad - after + math.pi) % (2 * math.pi) - math.pi) < 0.01


def test_vesc_fault(make_rig: Any) -> None:
    d = Drivers(make_rig, ["vesc-fault@0.1:6"])
    d.run_to(0.2)
    d.vesc.request_values()
    d.rig.settle()
    d.vesc.poll()
    v = d.vesc.latest_values()
    assert v is not None and v.value.fault == 6 and v.value.fault_name == "OVER_TEMP_MOTOR"
    assert d.rig.truth().rotor_current_a == 0.0


def test_serial_disconnect(make_rig: Any) -> None:
    d = Drivers(make_rig, ["serial-disconnect@0.1:encoder", "serial-disconnect@0.1:vesc"])
    d.run_to(0.1)
    with pytest.raises(LinkLostError):
        d.enc.read_position()
    with pytest.raises(LinkLostError):
        for _ in range(3):
            d.vesc.request_values()
            d.vesc.poll()


def test_rotor_stall(make_rig: Any) -> None:
    d = Drivers(make_rig, ["rotor-stall@0.1+0.1"])
    d.run_to(0.15)
    tr = d.rig.truth()
    assert tr.Omega == 0.0 and tr.rotor_locked
    assert abs(d.rig.vesc.current_request_a) > 10  # the speed loop pushes against the lock
    d.run_to(0.3)
    assert d.rig.truth().Omega > 0.0 and not d.rig.truth().rotor_locked


def test_every_kind_is_covered() -> None:
    tested = {"can-drop", "can-delay", "odrive-error", "odrive-disarm", "encoder-checkbit",
              "encoder-missing", "encoder-jump", "vesc-fault", "serial-disconnect",
              "rotor-stall"}
    assert tested == set(FAULT_KINDS)
    assert math.isinf(FaultSpec(kind="can-drop", at_s=1).end_s)
