"""OdriveCan against a scripted ODrive on a virtual CAN bus."""

from __future__ import annotations

import errno
import time
from collections.abc import Iterator

import can
import pytest
from can.interfaces.virtual import VirtualBus

from drivers import DeviceFaultError, DeviceTimeoutError, DriverError, LinkLostError
from drivers import odrive_can as od

from ._drivers_support import FakeOdrive, Resources, wait_until


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def fake(can_pair: tuple[can.BusABC, can.BusABC]) -> Iterator[FakeOdrive]:
    f = FakeOdrive(can_pair[1], node_id=12)
    yield f
    f.stop()


def drain(odrv: od.OdriveCan, n: int) -> None:
    """Poll until ``n`` more frames were read (virtual-bus delivery is immediate, but be safe)."""
    got = 0

    def step() -> bool:
        nonlocal got
        got += odrv.poll()
        return got >= n

    wait_until(step)


def test_poll_keeps_latest_with_age_and_staleness(
    can_pair: tuple[can.BusABC, can.BusABC], clock: FakeClock
) -> None:
    bus, peer = can_pair
    with od.OdriveCan(bus, 12, time_fn=clock, stale_after_s=0.006) as odrv:
        assert odrv.latest_encoder() is None
        peer.send(od.encode_encoder_estimates(12, od.EncoderEstimates(1.0, 2.0)))
        peer.send(od.encode_encoder_estimates(12, od.EncoderEstimates(1.5, 2.5)))
        peer.send(od.encode_torques(12, od.Torques(0.1, 0.2)))
        drain(odrv, 3)
        s = odrv.latest_encoder()
        assert s is not None
        assert s.value == od.EncoderEstimates(1.5, 2.5)
        assert s.t_rx_s == 100.0 and s.age_s == 0.0 and not s.stale
        clock.t += 0.005
        s = odrv.latest_encoder()
        assert s is not None and not s.stale and s.age_s == pytest.approx(0.005)
        clock.t += 0.002
        s = odrv.latest_encoder()
        assert s is not None and s.stale
        torques = odrv.latest_torques()
        assert torques is not None and torques.value.torque_estimate_nm == pytest.approx(0.2)
        # The stored entry without a Sample: the same value and arrival time.
        st = odrv.latest_stamped(od.Cmd.GET_ENCODER_ESTIMATES)
        assert st is not None and (st.value, st.t_rx_s) == (s.value, s.t_rx_s)
        assert odrv.latest_stamped(od.Cmd.GET_IQ) is None
        assert odrv.poll() == 0


def test_other_nodes_and_bad_frames_are_ignored(can_pair: tuple[can.BusABC, can.BusABC]) -> None:
    bus, peer = can_pair
    with od.OdriveCan(bus, 12) as odrv:
        peer.send(od.encode_encoder_estimates(13, od.EncoderEstimates(9.0, 9.0)))  # other node
        peer.send(can.Message(arbitration_id=12 << 5 | 9, data=b"\x01", is_extended_id=False))
        peer.send(can.Message(arbitration_id=12 << 5 | 9, data=bytes(8), is_extended_id=True))
        peer.send(od.encode_set_input_torque(12, 3.0))  # another host's command: not a sample
        drain(odrv, 4)
        assert odrv.latest_encoder() is None
        assert odrv.rx_error_count == 1
        assert odrv.last_rx_error is not None and "needs 8" in str(odrv.last_rx_error)


def test_high_node_ids_work(resources: Resources) -> None:
    ch = resources.channel()
    bus, peer = resources.bus(ch), resources.bus(ch, peer=True)
    with od.OdriveCan(bus, 40) as odrv:
        odrv.set_input_torque(0.75)
        msg = peer.recv(timeout=1)
        assert msg is not None and msg.arbitration_id == 40 << 5 | 0x0E
        assert od.decode_set_input_torque(msg).torque_nm == 0.75
        peer.send(od.encode_heartbeat(40, od.Heartbeat(0, od.AxisState.IDLE)))
        assert odrv.wait_heartbeat(1.0).axis_state == od.AxisState.IDLE


def test_commands_reach_the_device(
    fake: FakeOdrive, can_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    with od.OdriveCan(can_pair[0], 12) as odrv:
        odrv.set_controller_mode(od.ControlMode.VELOCITY_CONTROL, od.InputMode.VEL_RAMP)
        odrv.set_input_vel(2.5, 0.1)
        odrv.set_limits(10.0, 20.0)
        odrv.clear_errors()
        odrv.estop()
        wait_until(lambda: len(fake.commands(od.Cmd.ESTOP)) == 1)
        (mode,) = fake.commands(od.Cmd.SET_CONTROLLER_MODE)
        assert od.decode_set_controller_mode(mode) == od.ControllerMode(2, 2)
        (vel,) = fake.commands(od.Cmd.SET_INPUT_VEL)
        assert od.decode_set_input_vel(vel).vel_rev_s == 2.5
        (lim,) = fake.commands(od.Cmd.SET_LIMITS)
        assert od.decode_set_limits(lim) == od.Limits(10.0, 20.0)
        assert len(fake.commands(od.Cmd.CLEAR_ERRORS)) == 1


def test_request_rtr_and_timeout(fake: FakeOdrive, can_pair: tuple[can.BusABC, can.BusABC]) -> None:
    fake.replies[od.Cmd.GET_IQ] = lambda: od.encode_iq(12, od.Iq(1.0, 0.5))
    fake.replies[od.Cmd.GET_VERSION] = lambda: od.encode_version(
        12, od.Version(2, 4, 4, 58, 0, 6, 10, 0)
    )
    with od.OdriveCan(can_pair[0], 12) as odrv:
        assert odrv.request(od.Cmd.GET_IQ, 1.0) == od.Iq(1.0, 0.5)
        iq = odrv.latest_iq()
        assert iq is not None and iq.value.iq_measured_a == 0.5
        assert odrv.get_version(1.0).fw_version_minor == 6
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeoutError, match="GET_POWERS"):
            odrv.request(od.Cmd.GET_POWERS, 0.05)
        assert time.monotonic() - t0 < 0.5
        with pytest.raises(ValueError, match="not a message"):
            odrv.request(od.Cmd.SET_INPUT_TORQUE, 0.05)


def test_wait_heartbeat_timeout(can_pair: tuple[can.BusABC, can.BusABC]) -> None:
    with od.OdriveCan(can_pair[0], 12) as odrv:
        with pytest.raises(DeviceTimeoutError, match="no heartbeat"):
            odrv.wait_heartbeat(0.02)


def test_arm_seeds_zero_and_waits_for_closed_loop(
    fake: FakeOdrive, can_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    with od.OdriveCan(can_pair[0], 12) as odrv:
        hb = odrv.arm(1.0)
        assert hb.axis_state == od.AxisState.CLOSED_LOOP_CONTROL
        torque = fake.commands(od.Cmd.SET_INPUT_TORQUE)
        state = fake.commands(od.Cmd.SET_AXIS_STATE)
        assert torque and od.decode_set_input_torque(torque[0]).torque_nm == 0.0
        assert fake.received.index(torque[0]) < fake.received.index(state[0])
        odrv.check_faults()  # healthy
        assert odrv.idle(1.0).axis_state == od.AxisState.IDLE


def test_arm_failure_raises_fault_with_name(
    fake: FakeOdrive, can_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    fake.arm_error = od.ODriveError.DRV_FAULT | od.ODriveError.DC_BUS_UNDER_VOLTAGE
    with od.OdriveCan(can_pair[0], 12) as odrv:
        with pytest.raises(DeviceFaultError, match="DRV_FAULT") as info:
            odrv.arm(1.0)
        assert info.value.code == 0x220
        assert "DC_BUS_UNDER_VOLTAGE" in info.value.name


def test_arm_timeout_when_state_never_changes(
    fake: FakeOdrive, can_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    fake.silent = True
    with od.OdriveCan(can_pair[0], 12) as odrv:
        with pytest.raises(DeviceTimeoutError, match="CLOSED_LOOP_CONTROL"):
            odrv.arm(0.05, feed_period_s=0.01)


def test_check_faults_06_names_error_and_disarm_reason(
    can_pair: tuple[can.BusABC, can.BusABC],
) -> None:
    bus, peer = can_pair
    with od.OdriveCan(bus, 12) as odrv:
        wd = od.ODriveError.WATCHDOG_TIMER_EXPIRED
        peer.send(od.encode_heartbeat(12, od.Heartbeat(wd, od.AxisState.IDLE)))
        peer.send(od.encode_error_status(12, od.ErrorStatus(0, wd)))
        drain(odrv, 2)
        with pytest.raises(DeviceFaultError) as info:
            odrv.check_faults()
        msg = str(info.value)
        assert "WATCHDOG_TIMER_EXPIRED" in msg and "disarm reason WATCHDOG_TIMER_EXPIRED" in msg
        assert "odrive node 12" in msg and info.value.code == 0x01000000


def test_check_faults_05_flags(resources: Resources) -> None:
    ch = resources.channel()
    bus, peer = resources.bus(ch), resources.bus(ch, peer=True)
    fw = od.Firmware.V0_5
    with od.OdriveCan(bus, 3, firmware=fw) as odrv:
        hb = od.Heartbeat(od.AxisError05.MOTOR_FAILED, od.AxisState.IDLE, motor_error_flag=True)
        peer.send(od.encode_heartbeat(3, hb, fw=fw))
        rep = od.MotorErrorReport(od.MotorError05.DRV_FAULT)
        peer.send(od.encode_motor_error(3, rep, fw=fw))
        drain(odrv, 2)
        with pytest.raises(DeviceFaultError, match="MOTOR_FAILED") as info:
            odrv.check_faults()
        assert "motor error DRV_FAULT" in str(info.value)
        with pytest.raises(ValueError, match="0.6"):
            odrv.set_cyclic_rate_ms(123, 2)


def test_sdo_read_and_cyclic_rate(
    fake: FakeOdrive, can_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    with od.OdriveCan(can_pair[0], 12) as odrv:
        assert odrv.sdo_read(321, "I", 1.0) == 10
        odrv.set_cyclic_rate_ms(400, 2)
        wait_until(lambda: len(fake.commands(od.Cmd.RXSDO)) == 2)
        write = od.decode_rxsdo(fake.commands(od.Cmd.RXSDO)[1])
        assert write == od.SdoRequest(od.SdoOpcode.WRITE, 400, b"\x02\x00\x00\x00")


def test_tap_sees_tx_and_rx(can_pair: tuple[can.BusABC, can.BusABC]) -> None:
    bus, peer = can_pair
    seen: list[tuple[str, object]] = []
    with od.OdriveCan(bus, 12, tap=lambda d, m: seen.append((d, m))) as odrv:
        odrv.set_input_torque(1.0)
        peer.send(od.encode_encoder_estimates(12, od.EncoderEstimates(0.0, 0.0)))
        drain(odrv, 1)
    assert [d for d, _ in seen] == ["tx", "rx"]


class FlakyBus(VirtualBus):
    """A virtual bus whose send/recv can be made to fail."""

    send_error: can.CanError | None = None
    recv_error: can.CanError | None = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.send_error is not None:
            raise self.send_error
        super().send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.recv_error is not None:
            raise self.recv_error
        result: tuple[can.Message | None, bool] = super()._recv_internal(timeout)
        return result


@pytest.fixture
def flaky(resources: Resources) -> FlakyBus:
    bus = FlakyBus(channel=resources.channel())
    resources.buses.append(bus)
    return bus


def test_send_failure_is_link_lost(flaky: FlakyBus) -> None:
    with od.OdriveCan(flaky, 1) as odrv:
        flaky.send_error = can.CanOperationError("Network is down", error_code=errno.ENETDOWN)
        with pytest.raises(LinkLostError, match="Network is down") as info:
            odrv.set_input_torque(0.0)
        assert isinstance(info.value.__cause__, can.CanOperationError)


def test_full_tx_queue_is_transient_not_link_lost(flaky: FlakyBus) -> None:
    with od.OdriveCan(flaky, 1) as odrv:
        flaky.send_error = can.CanOperationError("No buffer space", error_code=errno.ENOBUFS)
        with pytest.raises(DriverError, match="txqueuelen") as info:
            odrv.set_input_torque(0.0)
        assert not isinstance(info.value, LinkLostError)


def test_recv_failure_is_link_lost(flaky: FlakyBus) -> None:
    with od.OdriveCan(flaky, 1) as odrv:
        flaky.recv_error = can.CanOperationError("bus off")
        with pytest.raises(LinkLostError, match="bus off"):
            odrv.poll()


def test_close_is_idempotent_and_shuts_the_bus(can_pair: tuple[can.BusABC, can.BusABC]) -> None:
    bus, _ = can_pair
    odrv = od.OdriveCan(bus, 1)
    odrv.close()
    odrv.close()
    assert odrv.closed and bus._is_shutdown
    with pytest.raises(LinkLostError, match="after close"):
        odrv.set_input_torque(0.0)


def test_bad_node_id_refused(can_pair: tuple[can.BusABC, can.BusABC]) -> None:
    with pytest.raises(ValueError, match="node_id"):
        od.OdriveCan(can_pair[0], 64)
