"""ODrive CAN Simple codec: golden ids, and every frame cross-checked with ODrive's official DBC."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from typing import Any

import can
import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import DriverError, ProtocolError
from drivers import odrive_can as od

from ._drivers_support import FEW, FUZZ

V5, V6 = od.Firmware.V0_5, od.Firmware.V0_6


def _dbc(version: str) -> Any:
    path = resources.files("odrive_can") / "dbc" / f"odrive-cansimple-{version}.dbc"
    return cantools.database.load_file(str(path))


DBC = {V6: _dbc("0.6.10"), V5: _dbc("0.5.6")}

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u32 = st.integers(0, 2**32 - 1)
u8 = st.integers(0, 255)
nodes = st.integers(0, 63)
four = st.binary(min_size=4, max_size=4)


def _f(x: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


@dataclass(frozen=True)
class Spec:
    """One message: how to build it with our codec and how its fields map onto DBC signals."""

    name: str  # DBC message name without the AxisN_ prefix
    cmd: int
    fw: od.Firmware
    record: st.SearchStrategy[Any]
    encode: Callable[[int, Any, od.Firmware], can.Message]
    decode: Callable[[can.Message, od.Firmware], Any]
    signals: Callable[[Any], dict[str, float | int]]  # record -> DBC signal values


def _specs() -> list[Spec]:
    specs: list[Spec] = []
    for fw in (V5, V6):
        specs += [
            Spec(
                "Set_Axis_State",
                od.Cmd.SET_AXIS_STATE,
                fw,
                st.builds(od.AxisStateRequest, u32),
                lambda n, r, fw: od.encode_set_axis_state(n, r.requested_state, fw=fw),
                lambda m, fw: od.decode_set_axis_state(m, fw=fw),
                lambda r: {"Axis_Requested_State": r.requested_state},
            ),
            Spec(
                "Get_Encoder_Estimates",
                od.Cmd.GET_ENCODER_ESTIMATES,
                fw,
                st.builds(od.EncoderEstimates, f32, f32),
                lambda n, r, fw: od.encode_encoder_estimates(n, r, fw=fw),
                lambda m, fw: od.decode_encoder_estimates(m, fw=fw),
                lambda r: {"Pos_Estimate": r.pos_rev, "Vel_Estimate": r.vel_rev_s},
            ),
            Spec(
                "Set_Controller_Mode",
                od.Cmd.SET_CONTROLLER_MODE,
                fw,
                st.builds(od.ControllerMode, u32, u32),
                lambda n, r, fw: od.encode_set_controller_mode(
                    n, r.control_mode, r.input_mode, fw=fw
                ),
                lambda m, fw: od.decode_set_controller_mode(m, fw=fw),
                lambda r: {"Control_Mode": r.control_mode, "Input_Mode": r.input_mode},
            ),
            Spec(
                "Set_Input_Vel",
                od.Cmd.SET_INPUT_VEL,
                fw,
                st.builds(od.InputVel, f32, f32),
                lambda n, r, fw: od.encode_set_input_vel(n, r.vel_rev_s, r.torque_ff_nm, fw=fw),
                lambda m, fw: od.decode_set_input_vel(m, fw=fw),
                lambda r: {"Input_Vel": r.vel_rev_s, "Input_Torque_FF": r.torque_ff_nm},
            ),
            Spec(
                "Set_Input_Torque",
                od.Cmd.SET_INPUT_TORQUE,
                fw,
                st.builds(od.InputTorque, f32),
                lambda n, r, fw: od.encode_set_input_torque(n, r.torque_nm, fw=fw),
                lambda m, fw: od.decode_set_input_torque(m, fw=fw),
                lambda r: {"Input_Torque": r.torque_nm},
            ),
            Spec(
                "Set_Limits",
                od.Cmd.SET_LIMITS,
                fw,
                st.builds(od.Limits, f32, f32),
                lambda n, r, fw: od.encode_set_limits(
                    n, r.vel_limit_rev_s, r.current_limit_a, fw=fw
                ),
                lambda m, fw: od.decode_set_limits(m, fw=fw),
                lambda r: {"Velocity_Limit": r.vel_limit_rev_s, "Current_Limit": r.current_limit_a},
            ),
            Spec(
                "Get_Iq",
                od.Cmd.GET_IQ,
                fw,
                st.builds(od.Iq, f32, f32),
                lambda n, r, fw: od.encode_iq(n, r, fw=fw),
                lambda m, fw: od.decode_iq(m, fw=fw),
                lambda r: {"Iq_Setpoint": r.iq_setpoint_a, "Iq_Measured": r.iq_measured_a},
            ),
            Spec(
                "Get_Bus_Voltage_Current",
                od.Cmd.GET_BUS_VOLTAGE_CURRENT,
                fw,
                st.builds(od.BusVoltageCurrent, f32, f32),
                lambda n, r, fw: od.encode_bus_voltage_current(n, r, fw=fw),
                lambda m, fw: od.decode_bus_voltage_current(m, fw=fw),
                lambda r: {"Bus_Voltage": r.bus_voltage_v, "Bus_Current": r.bus_current_a},
            ),
        ]
    specs += [
        Spec(
            "Get_Version",
            od.Cmd.GET_VERSION,
            V6,
            st.builds(od.Version, u8, u8, u8, u8, u8, u8, u8, u8),
            lambda n, r, fw: od.encode_version(n, r, fw=fw),
            lambda m, fw: od.decode_version(m, fw=fw),
            lambda r: {
                "Protocol_Version": r.protocol_version,
                "Hw_Version_Major": r.hw_version_major,
                "Hw_Version_Minor": r.hw_version_minor,
                "Hw_Version_Variant": r.hw_version_variant,
                "Fw_Version_Major": r.fw_version_major,
                "Fw_Version_Minor": r.fw_version_minor,
                "Fw_Version_Revision": r.fw_version_revision,
                "Fw_Version_Unreleased": r.fw_version_unreleased,
            },
        ),
        Spec(
            "Heartbeat",
            od.Cmd.HEARTBEAT,
            V6,
            st.builds(od.Heartbeat, u32, u8, u8, st.booleans()),
            lambda n, r, fw: od.encode_heartbeat(n, r, fw=fw),
            lambda m, fw: od.decode_heartbeat(m, fw=fw),
            lambda r: {
                "Axis_Error": r.axis_error,
                "Axis_State": r.axis_state,
                "Procedure_Result": r.procedure_result,
                "Trajectory_Done_Flag": int(r.trajectory_done),
            },
        ),
        Spec(
            "Heartbeat",
            od.Cmd.HEARTBEAT,
            V5,
            st.builds(
                od.Heartbeat,
                u32,
                u8,
                st.just(0),
                st.booleans(),
                st.booleans(),
                st.booleans(),
                st.booleans(),
            ),
            lambda n, r, fw: od.encode_heartbeat(n, r, fw=fw),
            lambda m, fw: od.decode_heartbeat(m, fw=fw),
            lambda r: {
                "Axis_Error": r.axis_error,
                "Axis_State": r.axis_state,
                "Motor_Error_Flag": int(r.motor_error_flag),
                "Encoder_Error_Flag": int(r.encoder_error_flag),
                "Controller_Error_Flag": int(r.controller_error_flag),
                "Trajectory_Done_Flag": int(r.trajectory_done),
            },
        ),
        Spec(
            "Get_Error",
            od.Cmd.GET_ERROR,
            V6,
            st.builds(od.ErrorStatus, u32, u32),
            lambda n, r, fw: od.encode_error_status(n, r, fw=fw),
            lambda m, fw: od.decode_error_status(m, fw=fw),
            lambda r: {"Active_Errors": r.active_errors, "Disarm_Reason": r.disarm_reason},
        ),
        Spec(
            "RxSdo",
            od.Cmd.RXSDO,
            V6,
            st.builds(od.SdoRequest, st.integers(0, 1), st.integers(0, 0xFFFF), four),
            lambda n, r, fw: od.encode_rxsdo(n, r.opcode, r.endpoint_id, r.value, fw=fw),
            lambda m, fw: od.decode_rxsdo(m, fw=fw),
            lambda r: {
                "Opcode": r.opcode,
                "Endpoint_ID": r.endpoint_id,
                "Reserved": 0,
                "Value": int.from_bytes(r.value, "little"),
            },
        ),
        Spec(
            "TxSdo",
            od.Cmd.TXSDO,
            V6,
            st.builds(od.SdoReply, st.integers(0, 0xFFFF), four),
            lambda n, r, fw: od.encode_txsdo(n, r, fw=fw),
            lambda m, fw: od.decode_txsdo(m, fw=fw),
            lambda r: {
                "Reserved0": 0,
                "Endpoint_ID": r.endpoint_id,
                "Reserved1": 0,
                "Value": int.from_bytes(r.value, "little"),
            },
        ),
        Spec(
            "Get_Temperature",
            od.Cmd.GET_TEMPERATURE,
            V6,
            st.builds(od.Temperature, f32, f32),
            lambda n, r, fw: od.encode_temperature(n, r, fw=fw),
            lambda m, fw: od.decode_temperature(m, fw=fw),
            lambda r: {
                "FET_Temperature": r.fet_temperature_c,
                "Motor_Temperature": r.motor_temperature_c,
            },
        ),
        Spec(
            "Reboot",
            od.Cmd.REBOOT,
            V6,
            st.builds(od.Reboot, st.integers(0, 3)),
            lambda n, r, fw: od.encode_reboot(n, r.action, fw=fw),
            lambda m, fw: od.decode_reboot(m, fw=fw),
            lambda r: {"Action": r.action},
        ),
        Spec(
            "Clear_Errors",
            od.Cmd.CLEAR_ERRORS,
            V6,
            st.builds(od.ClearErrors, st.booleans()),
            lambda n, r, fw: od.encode_clear_errors(n, r.identify, fw=fw),
            lambda m, fw: od.decode_clear_errors(m, fw=fw),
            lambda r: {"Identify": int(r.identify)},
        ),
        Spec(
            "Get_Torques",
            od.Cmd.GET_TORQUES,
            V6,
            st.builds(od.Torques, f32, f32),
            lambda n, r, fw: od.encode_torques(n, r, fw=fw),
            lambda m, fw: od.decode_torques(m, fw=fw),
            lambda r: {
                "Torque_Target": r.torque_target_nm,
                "Torque_Estimate": r.torque_estimate_nm,
            },
        ),
        Spec(
            "Get_Powers",
            od.Cmd.GET_POWERS,
            V6,
            st.builds(od.Powers, f32, f32),
            lambda n, r, fw: od.encode_powers(n, r, fw=fw),
            lambda m, fw: od.decode_powers(m, fw=fw),
            lambda r: {
                "Electrical_Power": r.electrical_power_w,
                "Mechanical_Power": r.mechanical_power_w,
            },
        ),
        Spec(
            "Estop",
            od.Cmd.ESTOP,
            V6,
            st.just(od.Estop()),
            lambda n, r, fw: od.encode_estop(n, fw=fw),
            lambda m, fw: od.decode_estop(m, fw=fw),
            lambda r: {},
        ),
        Spec(
            "Get_Motor_Error",
            od.Cmd05.GET_MOTOR_ERROR,
            V5,
            st.builds(od.MotorErrorReport, u32),  # the DBC declares 32 bits
            lambda n, r, fw: od.encode_motor_error(n, r, fw=fw),
            lambda m, fw: od.decode_motor_error(m, fw=fw),
            lambda r: {"Motor_Error": r.motor_error},
        ),
        Spec(
            "Get_Encoder_Error",
            od.Cmd05.GET_ENCODER_ERROR,
            V5,
            st.builds(od.EncoderErrorReport, u32),
            lambda n, r, fw: od.encode_encoder_error(n, r, fw=fw),
            lambda m, fw: od.decode_encoder_error(m, fw=fw),
            lambda r: {"Encoder_Error": r.encoder_error},
        ),
        Spec(
            "Get_Controller_Error",
            od.Cmd05.GET_CONTROLLER_ERROR,
            V5,
            st.builds(od.ControllerErrorReport, u32),
            lambda n, r, fw: od.encode_controller_error(n, r, fw=fw),
            lambda m, fw: od.decode_controller_error(m, fw=fw),
            lambda r: {"Controller_Error": r.controller_error},
        ),
        Spec(
            "Clear_Errors",
            od.Cmd.CLEAR_ERRORS,
            V5,
            st.just(od.ClearErrors(False)),
            lambda n, r, fw: od.encode_clear_errors(n, fw=fw),
            lambda m, fw: od.decode_clear_errors(m, fw=fw),
            lambda r: {},
        ),
        Spec(
            "Reboot",
            od.Cmd.REBOOT,
            V5,
            st.just(od.Reboot(0)),
            lambda n, r, fw: od.encode_reboot(n, fw=fw),
            lambda m, fw: od.decode_reboot(m, fw=fw),
            lambda r: {},
        ),
    ]
    return specs


SPECS = _specs()
IDS = [f"{s.fw.value}-{s.name}" for s in SPECS]


def _dbc_message(spec: Spec, node_id: int) -> Any:
    """The DBC message for (node, cmd): AxisN_ for nodes 0-7, Axis0_ (by cmd) above."""
    db = DBC[spec.fw]
    if node_id < 8:
        msg = db.get_message_by_frame_id(node_id << 5 | spec.cmd)
        assert msg.name == f"Axis{node_id}_{spec.name}"
    else:
        msg = db.get_message_by_frame_id(spec.cmd)
        assert msg.name == f"Axis0_{spec.name}"
    return msg


def _same(a: float | int, b: float | int) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return _f(float(a)) == _f(float(b)) or (math.isnan(a) and math.isnan(b))
    return a == b


def test_every_dbc_message_has_a_spec_or_is_out_of_scope() -> None:
    covered = {(s.fw, s.name) for s in SPECS}
    out_of_scope = {  # messages the rig never uses; no codec on purpose
        "Address",
        "Set_Input_Pos",
        "Set_Traj_Vel_Limit",
        "Set_Traj_Accel_Limits",
        "Set_Traj_Inertia",
        "Set_Absolute_Position",
        "Set_Pos_Gain",
        "Set_Vel_Gains",
        "Enter_DFU_Mode",
        "Get_Sensorless_Error",
        "Set_Axis_Node_ID",
        "Get_Encoder_Count",
        "Start_Anticogging",
        "Get_Sensorless_Estimates",
        "Set_Linear_Count",
        "Get_ADC_Voltage",
    }
    for fw, db in DBC.items():
        for m in db.messages:
            if m.frame_id < 32:
                name = m.name.removeprefix("Axis0_")
                assert (fw, name) in covered or name in out_of_scope, (fw, name)


@pytest.mark.parametrize("spec", SPECS, ids=IDS)
@FEW
@given(data=st.data())
def test_our_frames_decode_the_same_with_the_dbc(spec: Spec, data: st.DataObject) -> None:
    node = data.draw(nodes)
    record = data.draw(spec.record)
    msg = spec.encode(node, record, spec.fw)
    assert msg.arbitration_id == node << 5 | spec.cmd
    assert not msg.is_extended_id and not msg.is_remote_frame
    dbc_msg = _dbc_message(spec, node)
    assert msg.dlc == dbc_msg.length == len(msg.data)
    decoded = dbc_msg.decode(bytes(msg.data), decode_choices=False)
    expected = spec.signals(record)
    assert set(decoded) == set(expected)
    for k, v in expected.items():
        assert _same(decoded[k], v), (k, decoded[k], v)
    assert spec.decode(msg, spec.fw) == spec.decode(
        can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data), is_extended_id=False),
        spec.fw,
    )


@pytest.mark.parametrize("spec", SPECS, ids=IDS)
@FEW
@given(data=st.data())
def test_dbc_frames_decode_the_same_with_our_codec(spec: Spec, data: st.DataObject) -> None:
    node = data.draw(nodes)
    record = data.draw(spec.record)
    dbc_msg = _dbc_message(spec, node)
    payload = dbc_msg.encode(spec.signals(record), strict=True) if dbc_msg.signals else b""
    msg = can.Message(arbitration_id=node << 5 | spec.cmd, data=payload, is_extended_id=False)
    ours = spec.decode(msg, spec.fw)
    assert type(ours) is type(record)
    for k, v in vars_of(record).items():
        assert _same(getattr(ours, k), v), (k, getattr(ours, k), v)
    # and the generic dispatcher agrees
    node_id, rec = od.decode_message(msg, fw=spec.fw)
    assert node_id == node and rec == ours


def vars_of(record: Any) -> dict[str, Any]:
    return {k: getattr(record, k) for k in record.__slots__}


# -- golden ids and layouts ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("node", "cmd", "expected"),
    [
        (12, od.Cmd.SET_INPUT_TORQUE, 0x18E),  # PROTOCOLS.md, measured
        (0, od.Cmd.HEARTBEAT, 0x001),
        (1, od.Cmd.GET_ENCODER_ESTIMATES, 0x029),
        (63, od.Cmd.GET_POWERS, 0x7FD),
        (8, od.Cmd.SET_AXIS_STATE, 0x107),
    ],
)
def test_golden_arbitration_ids(node: int, cmd: int, expected: int) -> None:
    assert od.make_arbitration_id(node, cmd) == expected
    assert od.split_arbitration_id(expected) == (node, cmd)


def test_golden_set_input_torque_bytes() -> None:
    msg = od.encode_set_input_torque(12, 1.5)
    assert msg.arbitration_id == 0x18E
    assert bytes(msg.data) == bytes.fromhex("0000c03f00000000")


def test_golden_heartbeat_layouts() -> None:
    hb = od.Heartbeat(axis_error=0x01000000, axis_state=8, procedure_result=3, trajectory_done=True)
    assert bytes(od.encode_heartbeat(0, hb).data) == bytes.fromhex("0000000108030100")
    hb5 = od.Heartbeat(
        0x800, 8, trajectory_done=True, motor_error_flag=True, controller_error_flag=True
    )
    assert bytes(od.encode_heartbeat(0, hb5, fw=V5).data) == bytes.fromhex("0008000008010081")


def test_clear_errors_layouts_differ_by_firmware() -> None:
    assert bytes(od.encode_clear_errors(3, fw=V6).data) == b"\x00"
    assert bytes(od.encode_clear_errors(3, True, fw=V6).data) == b"\x01"
    assert bytes(od.encode_clear_errors(3, fw=V5).data) == b""
    with pytest.raises(ValueError, match="Identify"):
        od.encode_clear_errors(3, True, fw=V5)


def test_estop_0_5_has_no_payload_and_same_id() -> None:  # not in the 0.5.6 DBC
    msg = od.encode_estop(5, fw=V5)
    assert msg.arbitration_id == 5 << 5 | 2 and msg.dlc == 0
    assert od.decode_estop(msg, fw=V5) == od.Estop()


def test_rtr_request() -> None:
    msg = od.encode_request(12, od.Cmd.GET_IQ)
    assert msg.is_remote_frame and msg.arbitration_id == 12 << 5 | 0x14 and msg.dlc == 8
    assert od.decode_request(msg) == od.RtrRequest(od.Cmd.GET_IQ)
    assert od.decode_message(msg) == (12, od.RtrRequest(od.Cmd.GET_IQ))


def test_motor_error_u64() -> None:
    big = od.MotorErrorReport(od.MotorError05.UNBALANCED_PHASES | od.MotorError05.DRV_FAULT)
    assert od.decode_motor_error(od.encode_motor_error(1, big, fw=V5), fw=V5) == big


def test_sdo_values() -> None:
    assert od.pack_sdo_value(2, "I") == b"\x02\x00\x00\x00"
    assert od.unpack_sdo_value(od.pack_sdo_value(0.25, "f").ljust(4, b"\0"), "f") == 0.25
    msg = od.encode_rxsdo(4, od.SdoOpcode.WRITE, 0x1234, od.pack_sdo_value(2, "I"))
    assert bytes(msg.data) == bytes.fromhex("0134120002000000")
    with pytest.raises(ValueError):
        od.pack_sdo_value(1, "q")
    with pytest.raises(ValueError):
        od.pack_sdo_value(-1, "I")


@pytest.mark.parametrize(
    ("code", "names"),
    [
        (0, ["NONE"]),
        (0x01000000, ["WATCHDOG_TIMER_EXPIRED"]),
        (0x02000020, ["DRV_FAULT", "ESTOP_REQUESTED"]),
        (0x80, ["BIT_7"]),
    ],
)
def test_error_names(code: int, names: list[str]) -> None:
    assert od.error_names(code, od.ODriveError) == names


def test_0_6_only_messages_refused_for_0_5() -> None:
    with pytest.raises(ValueError, match="0.6"):
        od.encode_torques(0, od.Torques(0, 0), fw=V5)
    with pytest.raises(ValueError, match="not defined in firmware 0.5"):
        od.encode_request(0, od.Cmd.GET_VERSION, fw=V5)
    assert od.encode_request(0, od.Cmd05.GET_MOTOR_ERROR, fw=V5).is_remote_frame
    msg = od.encode_torques(0, od.Torques(1, 2))
    with pytest.raises(ProtocolError):
        od.decode_torques(msg, fw=V5)
    with pytest.raises(ProtocolError):
        od.decode_message(msg, fw=V5)  # 0x1C is Get_ADC_Voltage in 0.5: no decoder


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e39])
def test_host_setpoints_must_be_finite_f32(bad: float) -> None:
    with pytest.raises(ValueError):
        od.encode_set_input_torque(0, bad)
    with pytest.raises(ValueError):
        od.encode_set_input_vel(0, bad)


def test_device_side_may_report_nan() -> None:
    msg = od.encode_temperature(0, od.Temperature(math.nan, 40.0))
    assert math.isnan(od.decode_temperature(msg).fet_temperature_c)


@pytest.mark.parametrize("node", [-1, 64])
def test_node_id_range(node: int) -> None:
    with pytest.raises(ValueError, match="node_id"):
        od.encode_set_input_torque(node, 0.0)


def test_wrong_message_is_a_protocol_error() -> None:
    msg = od.encode_set_input_torque(1, 0.0)
    with pytest.raises(ProtocolError, match="cmd 0x0e"):
        od.decode_heartbeat(msg)
    short = can.Message(arbitration_id=0x009, data=b"\x00\x01", is_extended_id=False)
    with pytest.raises(ProtocolError, match="needs 8"):
        od.decode_encoder_estimates(short)
    ext = can.Message(arbitration_id=0x009, data=bytes(8), is_extended_id=True)
    with pytest.raises(ProtocolError, match="extended"):
        od.decode_message(ext)
    # Each check of the decoders' one-line fast path also has its own message.
    with pytest.raises(ProtocolError, match="extended"):
        od.decode_encoder_estimates(ext)
    rtr = can.Message(arbitration_id=0x009, data=bytes(8), is_extended_id=False,
                      is_remote_frame=True)
    with pytest.raises(ProtocolError, match="RTR"):
        od.decode_encoder_estimates(rtr)
    wide = can.Message(arbitration_id=0x809, data=bytes(8), is_extended_id=False)
    with pytest.raises(ProtocolError, match="11-bit"):
        od.decode_encoder_estimates(wide)
    assert od.decode_encoder_estimates(
        can.Message(arbitration_id=0x7E9, data=bytes(8), is_extended_id=False)
    ) == od.EncoderEstimates(0.0, 0.0)  # node 63


@FUZZ
@given(
    aid=st.integers(0, 0x7FF),
    data=st.binary(max_size=8),
    rtr=st.booleans(),
    ext=st.booleans(),
    fw=st.sampled_from([V5, V6]),
)
def test_fuzz_decode_message_raises_only_driver_errors(
    aid: int, data: bytes, rtr: bool, ext: bool, fw: od.Firmware
) -> None:
    msg = can.Message(
        arbitration_id=aid, data=b"" if rtr else data, is_remote_frame=rtr, is_extended_id=ext
    )
    try:
        od.decode_message(msg, fw=fw)
    except DriverError:
        pass


@pytest.mark.parametrize(
    ("fw", "message", "signal", "enum"),
    [
        (V6, "Axis0_Heartbeat", "Axis_Error", od.ODriveError),
        (V6, "Axis0_Get_Error", "Disarm_Reason", od.ODriveError),
        (V6, "Axis0_Heartbeat", "Axis_State", od.AxisState),
        (V6, "Axis0_Heartbeat", "Procedure_Result", od.ProcedureResult),
        (V6, "Axis0_Set_Controller_Mode", "Control_Mode", od.ControlMode),
        (V6, "Axis0_Set_Controller_Mode", "Input_Mode", od.InputMode),
        (V5, "Axis0_Heartbeat", "Axis_Error", od.AxisError05),
        (V5, "Axis0_Get_Motor_Error", "Motor_Error", od.MotorError05),
        (V5, "Axis0_Get_Encoder_Error", "Encoder_Error", od.EncoderError05),
        (V5, "Axis0_Get_Controller_Error", "Controller_Error", od.ControllerError05),
    ],
)
def test_enums_match_the_dbc_value_tables(
    fw: od.Firmware, message: str, signal: str, enum: Any
) -> None:
    choices = DBC[fw].get_message_by_name(message).get_signal_by_name(signal).choices
    table = {int(k): str(v) for k, v in choices.items()}
    ours = {int(m): str(m.name) for m in enum.__members__.values()}
    assert ours == table
