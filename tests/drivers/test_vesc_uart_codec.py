"""VESC UART codec: golden frames, GET_VALUES layouts, streaming decoder robustness."""

from __future__ import annotations

import dataclasses
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import DriverError, ProtocolError
from drivers import vesc_uart as v

from ._drivers_support import FEW, FUZZ

# -- golden frames (PROTOCOLS.md, measured) -----------------------------------------------------


@pytest.mark.parametrize(
    ("frame", "golden"),
    [
        (v.encode_get_values(), "02 01 04 40 84 03"),
        (v.encode_alive(), "02 01 1e f3 ff 03"),
        (v.encode_set_rpm(10000), "02 05 08 00 00 27 10 8f 6d 03"),
    ],
)
def test_golden_frames(frame: bytes, golden: str) -> None:
    assert frame == bytes.fromhex(golden)
    assert v.decode_frame(frame) == frame[2:-3]


def test_crc_check_value() -> None:
    assert v.crc16(b"123456789") == 0x31C3


def test_command_payload_layouts() -> None:
    assert v.encode_set_current(12.5)[2:-3] == b"\x06" + struct.pack(">i", 12500)
    assert v.encode_set_current_brake(-3.0)[2:-3] == b"\x07" + struct.pack(">i", -3000)
    assert v.encode_set_duty(0.25)[2:-3] == b"\x05" + struct.pack(">i", 25000)
    assert v.encode_get_values_selective(0x84)[2:-3] == b"\x32\x00\x00\x00\x84"


@pytest.mark.parametrize(
    "command",
    [
        v.SetRpm(-25000),
        v.SetCurrent(1.234),
        v.SetCurrentBrake(10.0),
        v.SetDuty(-0.5),
        v.Alive(),
        v.GetValues(),
        v.GetValuesSelective(0x1234),
        v.Reboot(),
    ],
)
def test_commands_round_trip(command: v.VescCommand) -> None:
    assert v.decode_command(v.decode_frame(v.encode_command(command))) == command


def test_rpm_helpers() -> None:
    assert v.erpm_from_rad_s(419.0, 7) == round(419.0 * 60 / (2 * 3.141592653589793) * 7)
    assert v.rad_s_from_erpm(v.erpm_from_rad_s(419.0, 7), 7) == pytest.approx(419.0, abs=0.02)


def test_long_frame_form() -> None:
    payload = bytes(range(256)) + b"xyz"
    frame = v.encode_frame(payload)
    assert frame[:3] == bytes((3, 1, 3)) and frame[-1] == 3
    assert v.decode_frame(frame) == payload
    dec = v.FrameDecoder(max_payload_len=1024)
    assert dec.feed(frame) == [payload]


def test_long_form_with_short_length_is_rejected() -> None:
    payload = b"\x04"
    crc = v.crc16(payload)
    bogus = bytes((3, 0, 1)) + payload + bytes((crc >> 8, crc & 0xFF, 3))
    with pytest.raises(ProtocolError):
        v.decode_frame(bogus)
    dec = v.FrameDecoder()
    assert dec.feed(bogus) == []
    assert dec.framing_errors >= 1


def test_fault_codes() -> None:
    assert len(v.FaultCode) == 30
    assert v.FaultCode(29).name == "LV_OUTPUT_FAULT"
    assert v.fault_name(11) == "ENCODER_SPI"
    assert v.fault_name(77) == "UNKNOWN_77"


# -- GET_VALUES ---------------------------------------------------------------------------------

FULL = v.Values(
    temp_fet_c=41.3,
    temp_motor_c=55.0,
    current_motor_a=12.34,
    current_in_a=-3.21,
    id_a=0.5,
    iq_a=12.0,
    duty=0.512,
    erpm=175966,
    v_in_v=24.3,
    amp_hours=1.2345,
    amp_hours_charged=0.0012,
    watt_hours=30.5,
    watt_hours_charged=0.25,
    tachometer=-12345,
    tachometer_abs=987654,
    fault=v.FaultCode.OVER_TEMP_FET,
    pid_pos_deg=123.456789,
    controller_id=7,
    temp_mos1_c=40.1,
    temp_mos2_c=40.2,
    temp_mos3_c=40.3,
    vd_v=-1.5,
    vq_v=11.25,
    status=0b11,
)


def _full_payload_by_hand() -> bytes:
    """The GET_VALUES reply written out from PROTOCOLS.md, independent of VALUES_LAYOUT."""
    return struct.pack(
        ">BhhiiiihihiiiiiiBiBhhhiiB",
        4,
        413,
        550,
        1234,
        -321,
        50,
        1200,
        512,
        175966,
        243,
        12345,
        12,
        305000,
        2500,
        -12345,
        987654,
        5,
        123456789,
        7,
        401,
        402,
        403,
        -1500,
        11250,
        3,
    )


def test_full_get_values_reply_layout() -> None:
    frame = v.encode_get_values_reply(FULL)
    assert len(frame) == 79
    payload = v.decode_frame(frame)
    assert len(payload) == 74
    assert payload == _full_payload_by_hand()
    got = v.decode_reply(payload)
    assert got.mask == v.ALL_FIELDS
    for name in (f.name for f in dataclasses.fields(v.Values) if f.name != "mask"):
        want = getattr(FULL, name)
        assert getattr(got, name) == pytest.approx(want), name
    assert got.fault_name == "OVER_TEMP_FET"
    assert got.timeout_active and got.kill_switch_active


def test_full_reply_tolerates_newer_trailing_fields() -> None:
    payload = _full_payload_by_hand() + b"\x01\x02\x03"
    assert v.decode_get_values_reply(payload).erpm == 175966


def test_selective_reply_layout() -> None:
    mask = (
        v.ValuesField.CURRENT_MOTOR | v.ValuesField.RPM | v.ValuesField.V_IN | v.ValuesField.FAULT
    )
    frame = v.encode_get_values_selective_reply(FULL, mask)
    assert len(frame) == 21  # PROTOCOLS.md link budget: 21-byte reply
    payload = v.decode_frame(frame)
    assert payload == struct.pack(">BIiihB", 50, mask, 1234, 175966, 243, 5)
    got = v.decode_reply(payload)
    assert got.mask == mask
    assert got.current_motor_a == pytest.approx(12.34)
    assert got.erpm == 175966 and got.v_in_v == pytest.approx(24.3) and got.fault == 5
    assert got.temp_fet_c is None and got.status is None


def test_selective_temp_mos_group_carries_three_values() -> None:
    frame = v.encode_get_values_selective_reply(FULL, v.ValuesField.TEMP_MOS)
    payload = v.decode_frame(frame)
    assert payload == struct.pack(">BIhhh", 50, 1 << 18, 401, 402, 403)
    got = v.decode_reply(payload)
    assert (got.temp_mos1_c, got.temp_mos2_c, got.temp_mos3_c) == pytest.approx((40.1, 40.2, 40.3))


def test_selective_reply_with_unknown_high_bits() -> None:
    mask = v.ValuesField.RPM | (1 << 25)
    payload = struct.pack(">BIi", 50, mask, 1000) + b"\x00\x00"  # unknown field after known
    got = v.decode_reply(payload)
    assert got.erpm == 1000 and got.mask == mask


def test_short_replies_are_protocol_errors() -> None:
    with pytest.raises(ProtocolError, match="needs 74"):
        v.decode_reply(_full_payload_by_hand()[:-1])
    with pytest.raises(ProtocolError, match="mask"):
        v.decode_reply(b"\x32\x00\x00")
    with pytest.raises(ProtocolError, match="unsupported reply"):
        v.decode_reply(b"\x1e")


values_strategy = st.builds(
    v.Values,
    temp_fet_c=st.integers(-3000, 3000).map(lambda x: x / 10),
    erpm=st.integers(-(2**31), 2**31 - 1),
    current_motor_a=st.integers(-(10**8), 10**8).map(lambda x: x / 100),
    v_in_v=st.integers(0, 3000).map(lambda x: x / 10),
    duty=st.integers(-1000, 1000).map(lambda x: x / 1000),
    fault=st.integers(0, 255),
    tachometer=st.integers(-(2**31), 2**31 - 1),
    pid_pos_deg=st.integers(-(10**9), 10**9).map(lambda x: x / 1e6),
    status=st.integers(0, 3),
)


@FEW
@given(values=values_strategy, mask=st.integers(0, v.ALL_FIELDS))
def test_selective_round_trip(values: v.Values, mask: int) -> None:
    got = v.decode_reply(v.decode_frame(v.encode_get_values_selective_reply(values, mask)))
    assert got.mask == mask
    for bit, group in v.VALUES_LAYOUT:
        for attr, _, _ in group:
            want = getattr(values, attr)
            have = getattr(got, attr)
            if mask >> bit & 1:
                assert have == pytest.approx(0 if want is None else want, abs=1e-9), attr
            else:
                assert have is None


# -- streaming decoder --------------------------------------------------------------------------

frame_payloads = st.lists(st.binary(min_size=1, max_size=80), min_size=1, max_size=8)


def _split(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    chunks, last = [], 0
    for p in points + [len(data)]:
        chunks.append(data[last:p])
        last = p
    return chunks


@FUZZ
@given(payloads=frame_payloads, cuts=st.lists(st.integers(0, 10_000), max_size=12))
def test_random_splits_recover_every_frame(payloads: list[bytes], cuts: list[int]) -> None:
    stream = b"".join(v.encode_frame(p) for p in payloads)
    dec = v.FrameDecoder()
    out: list[bytes] = []
    for chunk in _split(stream, cuts):
        out += dec.feed(chunk)
    assert out == payloads
    assert dec.errors == 0 and dec.discarded_bytes == 0 and dec.pending == 0


@FUZZ
@given(
    payloads=frame_payloads,
    garbage=st.lists(st.binary(max_size=40), min_size=9, max_size=9),
    cuts=st.lists(st.integers(0, 10_000), max_size=12),
)
def test_frames_embedded_in_garbage_are_all_recovered(
    payloads: list[bytes], garbage: list[bytes], cuts: list[int]
) -> None:
    stream = garbage[0]
    for p, g in zip(payloads, garbage[1:], strict=False):
        stream += v.encode_frame(p) + g
    dec = v.FrameDecoder()
    out: list[bytes] = []
    for chunk in _split(stream, cuts):
        out += dec.feed(chunk)
    assert out == payloads


@FUZZ
@given(data=st.binary(max_size=600), cuts=st.lists(st.integers(0, 10_000), max_size=8))
def test_random_bytes_never_raise(data: bytes, cuts: list[int]) -> None:
    dec = v.FrameDecoder()
    for chunk in _split(data, cuts):
        for payload in dec.feed(chunk):
            assert len(payload) >= 1
    assert dec.pending <= dec.max_payload_len + 6


@FUZZ
@given(payload=st.binary(max_size=100))
def test_payload_decoders_raise_only_driver_errors(payload: bytes) -> None:
    for fn in (v.decode_reply, v.decode_command, v.decode_frame):
        try:
            fn(payload)
        except DriverError:
            pass


def test_corrupt_crc_is_counted_and_next_frame_recovered() -> None:
    good = v.encode_set_rpm(1234)
    bad = bytearray(v.encode_alive())
    bad[3] ^= 0xFF
    dec = v.FrameDecoder()
    assert dec.feed(bytes(bad) + good) == [good[2:-3]]
    assert dec.crc_errors == 1


def test_corrupted_length_does_not_stall_reception() -> None:
    dec = v.FrameDecoder()
    # A start byte with a large declared length, then a complete valid frame: the look-ahead
    # finds the frame at once instead of waiting for 200 more bytes.
    assert dec.feed(b"\x02\xc8\x11" + v.encode_alive()) == [b"\x1e"]
    assert dec.framing_errors == 1 and dec.pending == 0


def test_declared_length_above_max_is_garbage() -> None:
    dec = v.FrameDecoder(max_payload_len=16)
    assert dec.feed(b"\x02\x20" + v.encode_alive()) == [b"\x1e"]
    assert dec.framing_errors == 1


def test_decode_frame_strictness() -> None:
    with pytest.raises(ProtocolError, match="trailing"):
        v.decode_frame(v.encode_alive() + b"\x00")
    with pytest.raises(ProtocolError, match="truncated"):
        v.decode_frame(v.encode_alive()[:-1])
    with pytest.raises(ValueError):
        v.encode_frame(b"")


def test_fw_version_request_and_reply() -> None:
    from drivers.vesc_uart import FwVersion, decode_fw_version_reply, encode_get_fw_version

    assert encode_get_fw_version() == bytes.fromhex("02 01 00 00 00 03")
    # COMM_FW_VERSION, 6.2, "60" NUL, a 12-byte UUID, pairing, test version, hw type, configs.
    uuid = bytes(range(1, 13))
    payload = bytes((0, 6, 2)) + b"60\x00" + uuid + bytes((0, 0, 0, 0))
    assert decode_fw_version_reply(payload) == FwVersion(6, 2, "60", uuid)
    with pytest.raises(ProtocolError):
        decode_fw_version_reply(bytes((0, 6, 2)) + b"60\x00" + uuid[:5])
    with pytest.raises(ProtocolError):
        decode_fw_version_reply(bytes((4, 6, 2, 0)))
