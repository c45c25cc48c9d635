"""The mock's cheaper paths give what the plain ones give, bit for bit."""

from __future__ import annotations

from drivers import amt21 as am
from rig.mock.amt21_sim import _position_reply


def test_position_reply_is_the_codecs_for_every_count() -> None:
    for bits in (12, 14):
        for count in range(1 << bits):
            assert _position_reply(count, bits) == am.encode_position_reply(count, bits)
