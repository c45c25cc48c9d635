"""The simulated AMT21 bus: replies byte for byte, resolutions, turns, echo, set-zero."""

from __future__ import annotations

import math
from typing import Any

import pytest

from drivers import amt21 as am
from rig.config.mock import (
    Amt21EncoderParams,
    Amt21SimParams,
    GimbalDriveParams,
    InitialState,
    PendulumParams,
    PlantParams,
)
from rig.mock import CountingSerial, MockRig, MockRigParams

from ._mock_support import step


def _rig(make_rig: Any, encoders: tuple[Amt21EncoderParams, ...] = (),
         echo: bool = False, gamma: float = 1.0, **plant: Any) -> tuple[MockRig, CountingSerial]:
    encs = encoders or (Amt21EncoderParams(noise_counts=0.0),)
    p = MockRigParams(encoders=Amt21SimParams(encoders=encs, echo=echo),
                      plant=PlantParams(initial=InitialState(gamma_rad=gamma), **plant))
    rig = make_rig(p)
    return rig, rig.open_port("encoder", baudrate=2_000_000, timeout=0)


def _ask(rig: MockRig, port: CountingSerial, request: bytes) -> bytes:
    port.write(request)
    rig.settle()
    return bytes(port.read(port.in_waiting))


def test_position_reply_bytes(make_rig: Any) -> None:
    gamma = 1.0
    rig, port = _rig(make_rig, gamma=gamma)
    reply = _ask(rig, port, b"\x54")
    count = math.floor(gamma / (2 * math.pi) * 16384)
    assert count == 0x0A2F
    # By hand: 14 data bits, K0 = odd parity of the even bits, K1 of the odd bits, low byte first.
    even = bin(count & 0x1555).count("1") % 2
    odd = bin(count & 0x2AAA).count("1") % 2
    word = count | (1 - even) << 14 | (1 - odd) << 15
    assert reply == bytes((word & 0xFF, word >> 8))
    assert am.decode_position_reply(reply) == count


def test_12_bit_part_and_unknown_address(make_rig: Any) -> None:
    rig, port = _rig(make_rig, (Amt21EncoderParams(bits=12, noise_counts=0.0),), gamma=4.0)
    reply = _ask(rig, port, b"\x54")
    word = reply[0] | reply[1] << 8
    assert am.check_bits_ok(word) and word & 0x3 == 0
    assert am.decode_position_reply(reply, bits=12) == math.floor(4.0 / (2 * math.pi) * 4096)
    assert _ask(rig, port, b"\x58") == b""  # nobody at 0x58
    assert _ask(rig, port, b"\x57") == b""  # undefined command 3
    assert rig.encoders.bad_requests == 1


def test_gimbal_and_pendulum_encoders_share_the_bus(make_rig: Any) -> None:
    encs = (Amt21EncoderParams(noise_counts=0.0),
            Amt21EncoderParams(address=0x58, measures="pendulum", noise_counts=0.0,
                               offset_rad=math.pi))
    rig, port = _rig(make_rig, encs, gamma=0.5,
                     pendulum=PendulumParams(held=True, theta0_rad=0.25))
    g = am.decode_position_reply(_ask(rig, port, b"\x54"))
    th = am.decode_position_reply(_ask(rig, port, b"\x58"))
    assert g == math.floor(0.5 / (2 * math.pi) * 16384)
    assert th == math.floor((0.25 + math.pi) / (2 * math.pi) * 16384)


def test_turns_of_a_multi_turn_part(make_rig: Any) -> None:
    encs = (Amt21EncoderParams(multi_turn=True, noise_counts=0.0),)
    rig, port = _rig(make_rig, encs, gamma=-2.5 * 2 * math.pi)
    assert am.decode_turns_reply(_ask(rig, port, b"\x55")) == -3
    assert am.decode_position_reply(_ask(rig, port, b"\x54")) == 8192
    single, port2 = _rig(make_rig, gamma=1.0)
    assert _ask(single, port2, b"\x55") == b""  # a single-turn part ignores it


def test_echo_of_tied_lines(make_rig: Any) -> None:
    rig, port = _rig(make_rig, echo=True)
    reply = _ask(rig, port, b"\x54")
    assert reply[:1] == b"\x54" and len(reply) == 3
    assert _ask(rig, port, b"\x58") == b"\x58"  # the echo comes even if nobody answers


def test_set_zero_then_silent_while_restarting(make_rig: Any) -> None:
    rig, port = _rig(make_rig, gamma=2.0)
    assert _ask(rig, port, am.encode_set_zero()) == b""
    assert _ask(rig, port, b"\x54") == b""  # restarting (250 ms)
    step(rig, 125)
    assert am.decode_position_reply(_ask(rig, port, b"\x54")) == 0


def test_encoder_is_on_the_gimbal_side_of_the_gear(make_rig: Any) -> None:
    gimbal = GimbalDriveParams(backlash_rad=0.05)
    rig, port = _rig(make_rig, gamma=0.0, gimbal=gimbal)
    rig.set_state(gamma_motor=0.02)  # inside the play: the gimbal does not move
    step(rig, 1)
    assert am.decode_position_reply(_ask(rig, port, b"\x54")) == 0
    assert rig.truth().gamma_motor != rig.truth().gamma


def test_driver_reads_the_truth_with_noise(make_rig: Any) -> None:
    p = MockRigParams(plant=PlantParams(initial=InitialState(gamma_rad=3.0)))
    rig = make_rig(p)
    clock = rig.clock
    drv = am.Amt21Bus(rig.open_port("encoder", baudrate=2_000_000), time_fn=clock.now,
                      timeout_s=0.5)
    make_rig.close_later(drv.close)
    counts = [drv.read_position().count for _ in range(200)]
    exact = 3.0 / (2 * math.pi) * 16384
    assert min(counts) >= math.floor(exact) - 3 and max(counts) <= math.floor(exact) + 3
    assert len(set(counts)) > 1  # noise (0.3 counts) flips the last bit now and then
    assert drv.rx_error_count == 0 and drv.timeout_count == 0


@pytest.mark.parametrize("bad", [0x55, 0x01])
def test_encoder_params_validate_addresses(bad: int) -> None:
    with pytest.raises(ValueError, match="two low bits"):
        Amt21EncoderParams(address=bad)
