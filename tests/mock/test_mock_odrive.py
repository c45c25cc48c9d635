"""The simulated ODrive: frames byte for byte (by hand and via the DBC), watchdog, rates."""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Callable
from importlib import resources
from typing import Any

import can
import cantools
import pytest

from drivers import odrive_can as oc
from rig.config.mock import CyclicRates, InitialState, OdriveSimParams, PlantParams
from rig.mock import MockRig, MockRigParams

from ._mock_support import step

ARMED = oc.AxisState.CLOSED_LOOP_CONTROL


def _dbc(version: str) -> Any:
    return cantools.database.load_file(
        str(resources.files("odrive_can") / "dbc" / f"odrive-cansimple-{version}.dbc"))


DBC = {"0.6": _dbc("0.6.10"), "0.5": _dbc("0.5.6")}


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(0)) is not None:
        out.append(m)
    return out


def frame(node: int, cmd: int, data: bytes = b"", rtr: bool = False) -> can.Message:
    return can.Message(arbitration_id=node << 5 | cmd, is_extended_id=False, data=data,
                       is_remote_frame=rtr, dlc=8 if rtr else len(data))


def rig_with(make_rig: Any, **odrive: Any) -> MockRig:
    rig: MockRig = make_rig(MockRigParams(odrive=OdriveSimParams(**odrive)))
    return rig


def arm(rig: MockRig, bus: can.BusABC, node: int = 0) -> None:
    bus.send(frame(node, 0x0E, struct.pack("<f", 0.0) + bytes(4)))
    bus.send(frame(node, 0x07, struct.pack("<I", 8) + bytes(4)))
    step(rig, 10, before=lambda: bus.send(frame(node, 0x0E, bytes(8))))
    assert rig.odrive.axis_state == ARMED


def test_hand_built_setpoint_and_heartbeat_bytes(make_rig: Any) -> None:
    rig = rig_with(make_rig, rates=CyclicRates(heartbeat_ms=2, encoder_ms=0, torques_ms=0,
                                               iq_ms=0, bus_voltage_ms=0, temperature_ms=0,
                                               error_ms=0))
    bus = make_rig.bus(rig)
    arm(rig, bus)
    bus.send(frame(0, 0x0E, bytes.fromhex("0000803f00000000")))  # Set_Input_Torque 1.0 N m
    assert rig.odrive.input_torque_nm == 1.0
    drain(bus)
    step(rig)
    (hb,) = drain(bus)
    assert hb.arbitration_id == 0x001 and not hb.is_remote_frame
    # u32 error 0, u8 state 8, u8 procedure result 0, bit 48 trajectory done, pad.
    assert bytes(hb.data) == bytes.fromhex("0000000008000100")


@pytest.mark.parametrize("fw", ["0.6", "0.5"])
@pytest.mark.parametrize("node", [0, 12, 63])
def test_every_get_message_answers_an_rtr_request(make_rig: Any, fw: str, node: int) -> None:
    rig = make_rig(MockRigParams(
        odrive=OdriveSimParams(node_id=node, firmware=fw, rates=CyclicRates(
            heartbeat_ms=0, encoder_ms=0, torques_ms=0, iq_ms=0, bus_voltage_ms=0,
            temperature_ms=0, error_ms=0)),
        plant=PlantParams(initial=InitialState(gamma_rad=1.0, omega_rad_s=100.0))))
    bus = make_rig.bus(rig)
    db = DBC[fw]
    cmds = sorted(oc.DEVICE_MESSAGES[oc.Firmware(fw)] - {oc.Cmd.TXSDO})
    for cmd in cmds:
        bus.send(frame(node, cmd, rtr=True))
        (reply,) = drain(bus)  # answered synchronously, on the same id
        assert reply.arbitration_id == node << 5 | cmd
        assert not reply.is_remote_frame and reply.dlc == 8
        # The independent reference: ODrive's DBC (Axis0 layout, id computed per node).
        msg = db.get_message_by_frame_id(cmd)
        decoded = msg.decode(bytes(reply.data))
        _, rec = oc.decode_message(reply, fw=oc.Firmware(fw))
        if cmd == oc.Cmd.GET_ENCODER_ESTIMATES:
            assert decoded["Pos_Estimate"] == pytest.approx(10 * 1.0 / (2 * math.pi), abs=1e-3)
        assert rec is not None
    # Frames for other nodes are ignored.
    bus.send(frame((node + 1) % 64, oc.Cmd.HEARTBEAT, rtr=True))
    assert drain(bus) == []


def test_cyclic_rates_are_respected(make_rig: Any) -> None:
    rig = rig_with(make_rig)
    bus = make_rig.bus(rig)
    arm(rig, bus)
    drain(bus)
    t0 = rig.t
    seen: list[can.Message] = []
    for _ in range(500):  # 1 s
        step(rig, before=lambda: bus.send(frame(0, 0x0E, bytes(8))))
        seen += drain(bus)
    counts = Counter(m.arbitration_id & 0x1F for m in seen)
    r = CyclicRates()
    expect = {oc.Cmd.GET_ENCODER_ESTIMATES: r.encoder_ms, oc.Cmd.GET_TORQUES: r.torques_ms,
              oc.Cmd.GET_IQ: r.iq_ms, oc.Cmd.GET_BUS_VOLTAGE_CURRENT: r.bus_voltage_ms,
              oc.Cmd.HEARTBEAT: r.heartbeat_ms, oc.Cmd.GET_TEMPERATURE: r.temperature_ms,
              oc.Cmd.GET_ERROR: r.error_ms}
    for cmd, ms in expect.items():
        assert counts[cmd] == round(1000 / ms), cmd
        stamps = [m.timestamp for m in seen if m.arbitration_id & 0x1F == cmd]
        gaps = {round((b - a) * 1e6) for a, b in zip(stamps, stamps[1:], strict=False)}
        assert gaps == {ms * 1000}, cmd
    assert oc.Cmd.GET_POWERS not in counts  # rate 0: off
    assert all(t0 < m.timestamp <= rig.t + 1e-12 for m in seen)


def test_watchdog_disarms_when_setpoints_stop(make_rig: Any) -> None:
    rig = rig_with(make_rig, watchdog_timeout_s=0.05)
    bus = make_rig.bus(rig)
    arm(rig, bus)
    step(rig, 100, before=lambda: bus.send(frame(0, 0x0E, bytes(8))))  # fed: stays armed
    assert rig.odrive.axis_state == ARMED
    # Stop feeding; RTR requests do not feed the 0.6 watchdog.
    # The last feed was at the start of the last tick: 25 ticks later it is 50 ms old.
    step(rig, 24, before=lambda: bus.send(frame(0, oc.Cmd.GET_IQ, rtr=True)))
    assert rig.odrive.axis_state == ARMED  # 50 ms: not yet expired
    step(rig, 2)
    assert rig.odrive.axis_state == oc.AxisState.IDLE
    drain(bus)
    bus.send(frame(0, oc.Cmd.HEARTBEAT, rtr=True))
    (hb,) = drain(bus)
    beat = oc.decode_heartbeat(hb)
    assert beat.axis_state == oc.AxisState.IDLE
    assert beat.axis_error == oc.ODriveError.WATCHDOG_TIMER_EXPIRED
    assert int(oc.ODriveError.WATCHDOG_TIMER_EXPIRED) == 0x1000000
    bus.send(frame(0, oc.Cmd.GET_ERROR, rtr=True))
    (err,) = drain(bus)
    assert oc.decode_error_status(err).disarm_reason == 0x1000000
    # Arming is refused until the error is cleared.
    bus.send(frame(0, 0x07, struct.pack("<I", 8) + bytes(4)))
    step(rig, 10)
    assert rig.odrive.axis_state == oc.AxisState.IDLE
    bus.send(frame(0, oc.Cmd.CLEAR_ERRORS, b"\x00"))
    assert rig.odrive.active_errors == 0
    arm(rig, bus)


def test_watchdog_is_fed_by_any_frame_in_05(make_rig: Any) -> None:
    rig = rig_with(make_rig, firmware="0.5", watchdog_timeout_s=0.05)
    bus = make_rig.bus(rig)
    arm(rig, bus)
    step(rig, 100, before=lambda: bus.send(frame(0, oc.Cmd.GET_IQ, rtr=True)))
    assert rig.odrive.axis_state == ARMED
    step(rig, 30)
    assert rig.odrive.axis_state == oc.AxisState.IDLE
    assert rig.odrive.active_errors == oc.AxisError05.WATCHDOG_TIMER_EXPIRED


def test_estop_and_position_mode_disarm(make_rig: Any) -> None:
    rig = rig_with(make_rig)
    bus = make_rig.bus(rig)
    arm(rig, bus)
    bus.send(frame(0, oc.Cmd.ESTOP))
    assert rig.odrive.axis_state == oc.AxisState.IDLE
    assert rig.odrive.disarm_reason == oc.ODriveError.ESTOP_REQUESTED
    bus.send(frame(0, oc.Cmd.CLEAR_ERRORS, b"\x00"))
    arm(rig, bus)
    bus.send(oc.encode_set_controller_mode(0, oc.ControlMode.POSITION_CONTROL))
    assert rig.odrive.axis_state == oc.AxisState.IDLE
    assert rig.odrive.active_errors == oc.ODriveError.BAD_CONFIG


def test_malformed_frames_are_counted_not_fatal(make_rig: Any) -> None:
    rig = rig_with(make_rig)
    bus = make_rig.bus(rig)
    bus.send(frame(0, 0x0E, b"\x00"))  # Set_Input_Torque with one byte
    bus.send(frame(0, 0x1B, b"\x00\x00"))  # Set_Vel_Gains too short
    assert rig.odrive.rx_errors == 2


def _driver(make_rig: Any, rig: MockRig, **kw: Any) -> oc.OdriveCan:
    clock = rig.clock
    assert clock is not None
    drv = oc.OdriveCan(can.Bus(interface="virtual", channel=rig.can_channel),
                       rig.params.odrive.node_id, time_fn=clock.now, **kw)
    make_rig.close_later(drv.close)
    return drv


def test_torque_mode_through_the_driver(make_rig: Any) -> None:
    rig = make_rig(MockRigParams(plant=PlantParams(initial=InitialState(gamma_rad=0.5))))
    drv = _driver(make_rig, rig)
    version = drv.request(oc.Cmd.GET_VERSION, 0.1)
    assert isinstance(version, oc.Version) and version.fw_version_minor == 6
    drv.set_controller_mode(oc.ControlMode.TORQUE_CONTROL)
    drv.set_axis_state(ARMED)
    step(rig, 60, before=lambda: drv.set_input_torque(0.0))
    drv.poll()
    hb = drv.latest_heartbeat()
    assert hb is not None and hb.value.axis_state == ARMED
    step(rig, 25, before=lambda: drv.set_input_torque(0.5))  # 5 N m at the gimbal for 50 ms
    drv.poll()
    tr = rig.truth()
    assert tr.gimbal_torque_nm == pytest.approx(5.0, rel=1e-6)
    assert tr.gamma_dot > 4.0
    est = drv.latest_encoder()
    tq = drv.latest_torques()
    assert est is not None and tq is not None and not est.stale
    # Motor-side turns: gear_ratio · γ / 2π (14-bit motor encoder, noisy velocity).
    assert est.value.pos_rev == pytest.approx(10 * tr.gamma / (2 * math.pi), abs=1e-3)
    assert est.value.vel_rev_s == pytest.approx(10 * tr.gamma_dot / (2 * math.pi), abs=0.02)
    assert tq.value.torque_target_nm == pytest.approx(0.5, rel=1e-6)


def test_velocity_mode_tracks_with_its_own_loop(make_rig: Any) -> None:
    rig = make_rig()
    drv = _driver(make_rig, rig)
    drv.set_controller_mode(oc.ControlMode.VELOCITY_CONTROL)
    drv.set_axis_state(ARMED)
    target = 10 * 2.0 / (2 * math.pi)  # γ̇ = 2 rad/s in motor rev/s
    step(rig, 200, before=lambda: drv.set_input_vel(target))
    assert rig.truth().gamma_dot == pytest.approx(2.0, rel=0.01)
    # The torque limit binds: asking for a huge step saturates at 1.2 N m motor side.
    drv.set_input_vel(-15.0)
    step(rig, 1)
    assert rig.truth().motor_torque_nm == pytest.approx(-1.2, rel=1e-6)
    # Set_Limits lowers the current limit and with it the torque (Kt = 0.08 N m/A).
    drv.set_limits(20.0, 5.0)
    step(rig, 1, before=lambda: drv.set_input_vel(-15.0))
    assert rig.truth().motor_torque_nm == pytest.approx(-0.4, rel=1e-6)


def test_arm_delay_and_idle(make_rig: Any) -> None:
    rig = rig_with(make_rig, arm_delay_s=0.02)
    bus = make_rig.bus(rig)
    bus.send(frame(0, 0x07, struct.pack("<I", 8) + bytes(4)))
    step(rig, 9)
    assert rig.odrive.axis_state == oc.AxisState.IDLE
    step(rig, 1)
    assert rig.odrive.axis_state == ARMED
    bus.send(frame(0, 0x07, struct.pack("<I", 1) + bytes(4)))
    assert rig.odrive.axis_state == oc.AxisState.IDLE


def test_hot_cyclic_messages_match_the_codec_and_saturate_to_inf(make_rig: Any) -> None:
    """The simulator packs its four float pairs itself: the codec's bytes, ±inf past float32."""
    rig = rig_with(make_rig)
    sim = rig.odrive
    codec: dict[oc.Cmd, Callable[[float, float], can.Message]] = {
        oc.Cmd.GET_ENCODER_ESTIMATES: lambda a, b: oc.encode_encoder_estimates(
            0, oc.EncoderEstimates(a, b)),
        oc.Cmd.GET_TORQUES: lambda a, b: oc.encode_torques(0, oc.Torques(a, b)),
        oc.Cmd.GET_IQ: lambda a, b: oc.encode_iq(0, oc.Iq(a, b)),
        oc.Cmd.GET_BUS_VOLTAGE_CURRENT: lambda a, b: oc.encode_bus_voltage_current(
            0, oc.BusVoltageCurrent(a, b)),
    }
    for cmd, encode in codec.items():
        mine, theirs = sim._f32_pair(int(cmd), 1.25, -3.1e-3), encode(1.25, -3.1e-3)
        assert bytes(mine.data) == bytes(theirs.data)
        assert (mine.arbitration_id, mine.dlc, mine.is_extended_id) == \
            (theirs.arbitration_id, theirs.dlc, theirs.is_extended_id)
        with pytest.raises(ValueError):
            encode(1e39, 0.0)  # the host-side codec refuses; the device saturates
        assert struct.unpack("<ff", sim._f32_pair(int(cmd), 1e39, -1e40).data) == \
            (math.inf, -math.inf)
