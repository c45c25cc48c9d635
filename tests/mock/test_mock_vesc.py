"""The simulated VESC: golden frames, the speed loop, the timeout, replies, streaming decode."""

from __future__ import annotations

import binascii
import struct
from typing import Any

import pytest

from drivers import vesc_uart as vu
from rig.config.mock import InitialState, PlantParams, VescSimParams
from rig.mock import CountingSerial, MockRig, MockRigParams

from ._mock_support import step

GET_VALUES = bytes.fromhex("02 01 04 40 84 03")
ALIVE = bytes.fromhex("02 01 1e f3 ff 03")
SET_RPM_10000 = bytes.fromhex("02 05 08 00 00 27 10 8f 6d 03")


def _rig(make_rig: Any, omega: float = 0.0, **vesc: Any) -> tuple[MockRig, CountingSerial]:
    rig = make_rig(MockRigParams(plant=PlantParams(initial=InitialState(omega_rad_s=omega)),
                                 vesc=VescSimParams(**vesc)))
    port = rig.open_port("vesc", baudrate=115200, timeout=0)
    return rig, port


def _reply(rig: MockRig, port: CountingSerial, request: bytes) -> bytes:
    port.write(request)
    rig.settle()
    return bytes(port.read(port.in_waiting))


def test_golden_get_values_reply_layout(make_rig: Any) -> None:
    rig, port = _rig(make_rig, omega=419.0, erpm_noise=0.0, current_noise_a=0.0)
    raw = _reply(rig, port, GET_VALUES)
    # 0x02, length 74, payload (id 4 + 73 bytes of fields), CRC-16/XMODEM big-endian, 0x03.
    assert len(raw) == 79 and raw[0] == 0x02 and raw[1] == 74 and raw[-1] == 0x03
    payload = raw[2:-3]
    assert payload[0] == 4
    assert struct.unpack(">H", raw[-3:-1])[0] == binascii.crc_hqx(payload, 0)
    # By hand: temp_fet i16/10, temp_motor i16/10, 4 × i32/100 currents, duty i16/1000, rpm i32.
    temp_fet, temp_motor = struct.unpack_from(">hh", payload, 1)
    assert (temp_fet, temp_motor) == (320, 280)
    (erpm,) = struct.unpack_from(">i", payload, 1 + 4 + 16 + 2)
    assert erpm == round(419.0 * 60 / (2 * 3.141592653589793) * 7)
    (v_in,) = struct.unpack_from(">h", payload, 1 + 4 + 16 + 2 + 4)
    assert v_in == 240
    values = vu.decode_reply(payload)
    assert values.fault == 0 and values.status == 0 and values.controller_id == 0
    assert rig.vesc.commands == {4: 1}


def test_get_values_selective_echoes_the_mask(make_rig: Any) -> None:
    rig, port = _rig(make_rig, omega=100.0)
    mask = vu.ValuesField.RPM | vu.ValuesField.V_IN | vu.ValuesField.FAULT
    raw = _reply(rig, port, vu.encode_get_values_selective(mask))
    payload = vu.decode_frame(raw)
    assert payload[0] == 50 and struct.unpack_from(">I", payload, 1)[0] == mask
    assert len(payload) == 1 + 4 + 4 + 2 + 1  # id, mask, rpm i32, v_in i16, fault u8
    v = vu.decode_reply(payload)
    assert v.erpm is not None and abs(v.erpm - 6685) < 30 and v.current_motor_a is None


def test_golden_set_rpm_and_streaming_decode(make_rig: Any) -> None:
    rig, port = _rig(make_rig)
    # Garbage, then the frame split byte by byte, then ALIVE glued to GET_VALUES.
    port.write(b"\xff\x00\x03")
    for b in SET_RPM_10000:
        port.write(bytes((b,)))
    rig.settle()
    assert rig.vesc.target_erpm == 10000 and rig.vesc.mode == "rpm"
    raw = _reply(rig, port, ALIVE + GET_VALUES)
    assert vu.decode_frame(raw)[0] == 4
    assert rig.vesc.commands == {8: 1, 30: 1, 4: 1}
    assert rig.vesc.decoder.discarded_bytes >= 3


def _driver(make_rig: Any, rig: MockRig, port: CountingSerial) -> vu.VescUart:
    clock = rig.clock
    assert clock is not None
    drv = vu.VescUart(port, pole_pairs=7, time_fn=clock.now)
    make_rig.close_later(drv.close)
    return drv


def test_spin_up_then_coast_after_the_timeout(make_rig: Any) -> None:
    rig, port = _rig(make_rig)
    drv = _driver(make_rig, rig, port)
    drv.send_speed_rad_s(150.0)
    step(rig, 2500, before=drv.service)  # 5 s with keep-alive
    tr = rig.truth()
    assert tr.Omega == pytest.approx(150.0, rel=0.01)
    drv.request_values_selective(vu.ValuesField.RPM | vu.ValuesField.STATUS)
    rig.settle()
    drv.poll()
    sample = drv.latest_values()
    assert sample is not None and sample.value.erpm is not None
    assert vu.rad_s_from_erpm(sample.value.erpm, 7) == pytest.approx(150.0, rel=0.01)
    assert sample.value.timeout_active is False
    # No more SET/ALIVE: GET_VALUES does not reset the timeout; after 1 s the rotor coasts.
    def poll_only() -> None:
        drv.poll()
        drv.request_values()

    drv.send_speed_rad_s(150.0)  # the last SET, at a known time
    step(rig, 490, before=poll_only)
    assert not rig.vesc.timed_out and rig.truth().rotor_current_a != 0
    step(rig, 20, before=poll_only)
    assert rig.vesc.timed_out and rig.truth().rotor_current_a == 0
    rig.settle()
    drv.poll()
    assert rig.vesc.overflow_bytes == 0 and drv.rx_error_count == 0
    omega_at_timeout = rig.truth().Omega
    step(rig, 250, before=poll_only)
    omega = rig.truth().Omega
    assert 0.95 * omega_at_timeout < omega < omega_at_timeout  # bearing friction only
    drv.request_values_selective(vu.ValuesField.STATUS | vu.ValuesField.CURRENT_MOTOR)
    rig.settle()
    drv.poll()
    sample = drv.latest_values()
    assert sample is not None and sample.value.timeout_active is True
    assert sample.value.current_motor_a == 0
    # A new SET command resumes control.
    drv.send_speed_rad_s(150.0)
    step(rig, 50, before=drv.service)
    assert not rig.vesc.timed_out and rig.truth().Omega > omega


def test_alive_keeps_the_esc_alive(make_rig: Any) -> None:
    rig, port = _rig(make_rig, omega=100.0)
    drv = _driver(make_rig, rig, port)
    drv.send_speed_rad_s(100.0)
    for _ in range(6):
        step(rig, 250)
        drv.send_alive()
    assert not rig.vesc.timed_out and rig.truth().Omega == pytest.approx(100.0, rel=0.01)


def test_brake_and_current_commands(make_rig: Any) -> None:
    rig, port = _rig(make_rig, omega=200.0)
    drv = _driver(make_rig, rig, port)
    drv.send_current_brake(10.0)
    step(rig, 50, before=drv.service)
    tr = rig.truth()
    assert tr.rotor_current_a == pytest.approx(-10.0, rel=1e-6)
    assert tr.Omega < 200.0 - 50 * 0.002 * 10 * 0.035 / 0.02 * 0.9
    drv.send_current(5.0)
    step(rig, 10, before=drv.service)
    assert rig.truth().rotor_current_a == pytest.approx(5.0, rel=1e-6)
    drv.release()
    step(rig, 1)
    assert rig.truth().rotor_current_a == 0.0 and rig.vesc.mode == "released"


def test_fw_version_reply(make_rig: Any) -> None:
    rig, port = _rig(make_rig)
    payload = vu.decode_frame(_reply(rig, port, vu.encode_frame(b"\x00")))
    assert payload[:3] == b"\x00\x06\x02" and payload[3:6] == b"60\x00"
