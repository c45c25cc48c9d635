"""The drivers' cheaper paths give what the plain ones give: records, check bits, frames."""

from __future__ import annotations

import dataclasses
from typing import Any

import can
import pytest

from drivers import ProtocolError
from drivers import amt21 as a
from drivers import odrive_can as oc
from drivers.base import Sample, Stamped, record_maker


@pytest.mark.parametrize(("cls", "values"), [
    (oc.EncoderEstimates, (1.5, -2.25)),
    (oc.Torques, (0.5, 0.25)),
    (a.Position, (0x54, 1234, 14)),
    (Sample, ("x", 1.0, 0.5, True)),
])
def test_record_maker_builds_the_same_record(cls: Any, values: tuple[object, ...]) -> None:
    first = dataclasses.fields(cls)[0].name
    made: object = record_maker(cls)(*values)
    plain = cls(*values)
    assert type(made) is cls
    assert made == plain and hash(made) == hash(plain) and repr(made) == repr(plain)
    with pytest.raises(dataclasses.FrozenInstanceError):
        made.__setattr__(first, values[0])


def test_record_maker_refuses_what_it_cannot_build() -> None:
    @dataclasses.dataclass(frozen=True)
    class NoSlots:
        a: int
        b: int

    @dataclasses.dataclass(frozen=True, slots=True)
    class One:
        a: int

    with pytest.raises(TypeError, match="slotted dataclass"):
        record_maker(NoSlots)
    with pytest.raises(TypeError, match="1 fields"):
        record_maker(One)


def test_stamped_sample_is_a_plain_sample() -> None:
    s = Stamped(oc.Iq(1.0, 2.0), 10.0).sample(10.5, 0.25)
    assert s == Sample(oc.Iq(1.0, 2.0), 10.0, 0.5, True)


def test_decode_word_agrees_with_check_bits_on_every_word() -> None:
    for word in range(1 << 16):
        data = bytes((word & 0xFF, word >> 8))
        if a.check_bits_ok(word):
            assert a.decode_word(data) == word & 0x3FFF
            assert a.decode_position_reply(data, 14) == word & 0x3FFF
            assert a.decode_position_reply(data, 12) == (word & 0x3FFF) >> 2
        else:
            with pytest.raises(ProtocolError, match="check-bit"):
                a.decode_word(data)


def test_positional_frames_equal_keyword_frames() -> None:
    msg = oc.encode_set_input_torque(3, 0.125)
    ref = can.Message(arbitration_id=oc.make_arbitration_id(3, oc.Cmd.SET_INPUT_TORQUE),
                      is_extended_id=False, data=msg.data, dlc=8)
    assert msg.equals(ref, timestamp_delta=None)
    assert type(msg.arbitration_id) is int and msg.dlc == 8 and not msg.is_remote_frame
