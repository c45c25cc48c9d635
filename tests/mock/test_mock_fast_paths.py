"""The mock's cheaper paths give what the plain ones give, bit for bit."""

from __future__ import annotations

from collections.abc import Callable

import can
import pytest

from drivers import amt21 as am
from rig.config.mock import PlantParams
from rig.mock.amt21_sim import _position_reply
from rig.mock.plant import Plant
from rig.mock.virtual_can import DriverBus


def test_position_reply_is_the_codecs_for_every_count() -> None:
    for bits in (12, 14):
        for count in range(1 << bits):
            assert _position_reply(count, bits) == am.encode_position_reply(count, bits)


@pytest.mark.parametrize("locked", [False, True])
@pytest.mark.parametrize(("i_m", "i_r"), [(0.0, 0.0), (3.0, 40.0), (-60.0, -80.0), (0.5, 0.0)])
def test_plant_steps_equal_step_by_step(locked: bool, i_m: float, i_r: float) -> None:
    """Plant.steps (the held pendulum's sub-steps without step()'s dispatch) against step()."""
    a, b = Plant(PlantParams()), Plant(PlantParams())
    for p in (a, b):
        p.set_state(Omega=500.0, gamma_dot=0.4, gamma=0.3)
        p.rotor_locked = locked
    assert a._fast

    def motor(p: Plant) -> Callable[[float], float]:
        return lambda h: i_m * (1.0 + p.x[3])  # depends on the state, as the drive's does

    def rotor(p: Plant) -> Callable[[float], float]:
        return lambda h: i_r * (1.0 - 1e-3 * p.x[7]) + p.elec.bus_voltage_v * 1e-3

    for _ in range(200):
        a.steps(4, 0.0005, motor(a), rotor(a))
        for _ in range(4):
            b.step(0.0005, motor(b)(0.0005), rotor(b)(0.0005))
        assert a.t == b.t and a.x == b.x and a.elec == b.elec and a.last_input == b.last_input
        assert a.row_truth() == b.row_truth()


def test_driver_bus_poll_sees_filters_set_any_way() -> None:
    """DriverBus.recv's short way is taken only while no filter is set (however it was set)."""
    sender = can.Bus(interface="virtual", channel="fast-paths-filters")
    bus = DriverBus("fast-paths-filters", can_filters=[{"can_id": 0x10, "can_mask": 0x7FF}])
    try:
        sender.send(can.Message(arbitration_id=0x11, is_extended_id=False, data=b"\x01"))
        assert bus.recv(0) is None  # filtered out: python-can's own path
        bus.filters = None
        sender.send(can.Message(arbitration_id=0x11, is_extended_id=False, data=b"\x02"))
        msg = bus.recv(0)
        assert msg is not None and bytes(msg.data) == b"\x02"
        bus.filters = [{"can_id": 0x10, "can_mask": 0x7FF}]
        sender.send(can.Message(arbitration_id=0x11, is_extended_id=False, data=b"\x03"))
        assert bus.recv(0) is None
    finally:
        bus.shutdown()
        sender.shutdown()
