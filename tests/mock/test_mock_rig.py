"""MockRig: lifecycle, lockstep determinism, real-time advance, settle, background errors."""

from __future__ import annotations

import math
import os
import re
import time
from typing import Any

import can
import numpy as np
import pytest

from drivers import amt21 as am
from drivers import odrive_can as oc
from drivers import vesc_uart as vu
from drivers.errors import DeviceTimeoutError, ProtocolError
from rig.clock import LockstepClock, RealtimeClock
from rig.config.mock import InitialState, PlantParams
from rig.errors import HardwareError
from rig.mock import MockRig, MockRigParams, SettleTimeoutError

from ._mock_support import step


def test_start_and_close_are_idempotent(make_rig: Any) -> None:
    rig = make_rig()
    assert rig.start() is rig
    paths = (rig.vesc_port_path, rig.encoder_port_path)
    prefix = "/dev/pts/" if rig.serial_link == "pty" else "socket:"
    assert all(p.startswith(prefix) for p in paths) and paths[0] != paths[1]
    rig.close()
    rig.close()
    assert rig.closed
    rig.advance_to(1.0)  # no-op after close
    with pytest.raises(HardwareError, match="after close"):
        rig.start()


def test_channels_are_unique_and_released() -> None:
    with MockRig(seed=1) as a, MockRig(seed=1) as b:
        assert a.can_channel != b.can_channel
        assert a.can_channel in can.interfaces.virtual.channels
    assert a.can_channel not in can.interfaces.virtual.channels


def _run(make_rig: Any, seed: int, ticks: int = 300) -> tuple[np.ndarray, list[bytes]]:
    """A small closed loop through all three drivers; returns truth rows and received bytes."""
    p = MockRigParams(plant=PlantParams(initial=InitialState(omega_rad_s=300.0, gamma_rad=1.0)))
    rig: MockRig = make_rig(p, seed=seed, faults=["encoder-checkbit@0.2*2"])
    clock = rig.clock
    assert clock is not None
    rx: list[bytes] = []

    def tap(direction: str, obj: object) -> None:
        if direction == "rx":
            assert isinstance(obj, can.Message | bytes | bytearray)
            rx.append(bytes(obj.data) if isinstance(obj, can.Message) else bytes(obj))

    odrive = oc.OdriveCan(can.Bus(interface="virtual", channel=rig.can_channel), 0,
                          time_fn=clock.now, tap=tap)
    vesc = vu.VescUart(rig.open_port("vesc", baudrate=115200, timeout=0), pole_pairs=7,
                       time_fn=clock.now, tap=tap)
    enc = am.Amt21Bus(rig.open_port("encoder", baudrate=2_000_000), time_fn=clock.now,
                      timeout_s=0.5, tap=tap)
    for d in (odrive, vesc, enc):
        make_rig.close_later(d.close)
    odrive.set_controller_mode(oc.ControlMode.VELOCITY_CONTROL)
    odrive.set_axis_state(oc.AxisState.CLOSED_LOOP_CONTROL)
    vesc.send_speed_rad_s(300.0)
    rows = []
    k = 0

    def tick() -> None:
        nonlocal k
        odrive.poll()
        try:
            gamma = enc.read_position().rad
        except (ProtocolError, DeviceTimeoutError):
            gamma = 0.0
        odrive.set_input_vel(0.5 * np.sin(gamma + 0.01 * k))  # feedback from measurements
        if k % 10 == 0:
            vesc.request_values_selective(vu.ValuesField.RPM | vu.ValuesField.CURRENT_MOTOR)
            rig.settle()
            vesc.poll()
        vesc.service()
        tr = rig.truth()
        rows.append([tr.t, tr.gamma, tr.gamma_dot, tr.Omega, tr.motor_torque_nm,
                     tr.rotor_current_a, tr.moment_nm[0]])
        k += 1

    step(rig, ticks, before=tick)
    rig.check()
    return np.array(rows), rx


def test_lockstep_is_deterministic(make_rig: Any) -> None:
    a_rows, a_rx = _run(make_rig, seed=7)
    b_rows, b_rx = _run(make_rig, seed=7)
    c_rows, c_rx = _run(make_rig, seed=8)
    assert np.ptp(a_rows[:, 2]) > 0.1  # the gimbal moved
    np.testing.assert_array_equal(a_rows, b_rows)  # bit for bit
    assert a_rx == b_rx
    assert c_rx != a_rx  # other noise in the bytes ...
    assert not np.array_equal(c_rows, a_rows)  # ... and so another trajectory


def test_realtime_thread_advances_and_reports_errors(make_rig: Any) -> None:
    rig = make_rig(clock=RealtimeClock())
    deadline = time.monotonic() + 5.0
    while rig.t < 0.02 and time.monotonic() < deadline:
        time.sleep(0.005)
    assert rig.t >= 0.02
    rig.check()

    def boom(*_: object) -> None:
        raise RuntimeError("plant exploded")

    rig.plant.step = boom
    while rig._error is None and time.monotonic() < deadline:
        time.sleep(0.005)
    with pytest.raises(HardwareError, match="plant exploded"):
        rig.check()


def test_settle_times_out_with_a_clear_message(make_rig: Any) -> None:
    rig = make_rig()
    port = rig.open_port("encoder", baudrate=2_000_000, timeout=0)
    with rig.lock:  # the simulator thread cannot handle the request while we hold the lock
        port.write(b"\x54")
        with pytest.raises(SettleTimeoutError, match=r"driver wrote 1 B, simulator consumed 0 B"):
            rig.settle(timeout_s=0.05)
    rig.settle()
    assert len(port.read(2)) == 2


def test_serial_thread_error_is_raised_by_check(make_rig: Any) -> None:
    rig = make_rig()
    port = rig.open_port("vesc", baudrate=115200, timeout=0)

    def broken(data: bytes) -> bytes:
        raise ValueError("decoder bug")

    rig.vesc.handle = broken
    port.write(vu.encode_alive())
    with pytest.raises(HardwareError, match="decoder bug"):
        rig.settle(timeout_s=2.0)
    with pytest.raises(HardwareError, match="vesc simulator"):
        rig.check()


def test_lockstep_hook_settles_before_stepping(make_rig: Any) -> None:
    rig = make_rig()
    port = rig.open_port("vesc", baudrate=115200, timeout=0)
    port.write(vu.encode_set_current(5.0))
    step(rig, 1)  # the command is handled before the plant moves: it acts in this very tick
    assert rig.truth().rotor_current_a == pytest.approx(5.0)


def test_manual_advance_without_a_clock() -> None:
    rig = MockRig(seed=1, clock=None).start()
    try:
        rig.advance_to(0.0105)  # not a whole number of ticks: sub-steps adapt
        assert rig.t == 0.0105
        rig.advance_to(0.001)  # earlier: ignored
        assert rig.t == 0.0105
    finally:
        rig.close()


def test_truth_fault_log_and_state_override(make_rig: Any) -> None:
    rig = make_rig(faults=["odrive-disarm@0.004"])
    rig.set_state(Omega=100.0, gamma=2.0)
    step(rig, 3)
    tr = rig.truth()
    assert tr.gamma == 2.0 and tr.Omega < 100.0 and rig.rotor_speed_rad_s == tr.Omega
    assert [(round(t, 6), s.kind, e) for t, s, e in rig.fault_log] == [
        (0.004, "odrive-disarm", "start")]


def test_params_forbid_unknown_keys() -> None:
    with pytest.raises(ValueError, match="extra"):
        MockRigParams.model_validate({"plant": {"gimbal": {"gear_ration": 10}}})
    p = MockRigParams.model_validate({"plant": {"gimbal": {"gear_ratio": 12}}, "substeps": 4})
    assert p.plant.gimbal.gear_ratio == 12 and p.substeps == 4


def test_register_port_needs_a_counting_serial(make_rig: Any) -> None:
    rig = make_rig()
    with pytest.raises(ValueError, match="valid: vesc, encoder"):
        rig.open_port("odrive")
    import serial

    plain = serial.serial_for_url("loop://")
    try:
        with pytest.raises(ValueError, match="CountingSerial"):
            rig.register_port("vesc", plain)
    finally:
        plain.close()


def test_lockstep_clock_hook_is_registered() -> None:
    clock = LockstepClock()
    rig = MockRig(seed=1, clock=clock).start()
    try:
        clock.sleep_until(0.01)
        assert rig.t == 0.01
    finally:
        rig.close()
    clock.sleep_until(0.02)  # the hook of a closed rig does nothing
    assert rig.t == 0.01


def test_thread_free_serial_mode_answers_through_pump() -> None:
    """serial_threads=False: nothing answers until pump(); then every reply is readable."""
    p = MockRigParams(plant=PlantParams(initial=InitialState(omega_rad_s=200.0, gamma_rad=0.5)))
    with MockRig(p, seed=3, serial_threads=False) as rig:
        vesc = vu.VescUart(rig.open_port("vesc", baudrate=115200, timeout=0), pole_pairs=7)
        enc = am.Amt21Bus(rig.open_port("encoder", baudrate=2_000_000), timeout_s=0.02)
        with vesc, enc:
            enc.send_position_request()
            with pytest.raises(DeviceTimeoutError):
                enc.receive_position(timeout_s=0.02)  # no thread: no answer by itself
            enc.send_position_request()
            vesc.request_values()
            rig.pump(1.0, strict=True)  # handles both requests, waits until both replies are in
            pos = enc.receive_position(timeout_s=0.0001)
            assert abs(pos.rad - 0.5) < 2e-3
            assert vesc.poll() == 1
            values = vesc.latest_values()
            assert values is not None and values.value.erpm is not None
            assert abs(vu.rad_s_from_erpm(values.value.erpm, 7) - 200.0) < 5.0
            rig.pump(0.001, strict=False)  # nothing pending: returns at once


def test_after_step_to_the_ports_wait_for_the_replies_when_read() -> None:
    """step_to returns while a reply crosses the pty; the port's in_waiting waits for it (and
    then counts it without asking the kernel), and one that never comes is a clear error."""
    p = MockRigParams(plant=PlantParams(initial=InitialState(gamma_rad=0.5)))
    with MockRig(p, seed=3, serial_threads=False) as rig:
        port = rig.open_port("encoder", baudrate=2_000_000, timeout=0)
        vesc_port = rig.open_port("vesc", baudrate=115200, timeout=0)
        with port, vesc_port:
            port.write(am.encode_position_request(0x54))
            rig.step_to(0.002)
            assert port.in_waiting == 2  # the whole reply, whenever the kernel delivers it
            reply = port.read(2)
            assert abs(am.decode_position_reply(reply) * 2 * math.pi / 2**14 - 0.5) < 2e-3
            assert port.in_waiting == 0 and port.read(2) == b""
            assert vesc_port.in_waiting == 0  # registered before the first step too
            # A request written after the step is not waited for (it is handled at the next).
            port.write(am.encode_position_request(0x54))
            assert port.in_waiting == 0
            rig.step_to(0.004)
            assert port.in_waiting == 2
            port.reset_input_buffer()  # discards the counted bytes
            assert port.discarded_count == 2 and port.in_waiting == 0
            # A read without a look at in_waiting first waits for the reply as well.
            port.write(am.encode_position_request(0x54))
            rig.step_to(0.006)
            assert len(port.read(2)) == 2
            # Bytes the simulator counts but that never arrive: the wait ends, naming the port.
            port.settle_on_read(rig.encoders, 0.05)
            rig.encoders.produced += 2
            try:
                with pytest.raises(SettleTimeoutError, match="not settled within 0.05 s"):
                    _ = port.in_waiting
            finally:
                rig.encoders.produced -= 2


def test_pump_without_replies_returns_once_the_requests_are_handled() -> None:
    """replies=False: every request is handled; a second pump() waits for the reply itself."""
    p = MockRigParams(plant=PlantParams(initial=InitialState(omega_rad_s=200.0, gamma_rad=0.5)))
    with MockRig(p, seed=3, serial_threads=False) as rig:
        port = rig.open_port("encoder", baudrate=2_000_000)
        enc = am.Amt21Bus(port, timeout_s=0.02)
        with enc:
            sim = rig._sim("encoder")
            enc.send_position_request()
            rig.pump(1.0, strict=True, replies=False)
            assert sim.requests_handled(port) and sim.consumed == port.write_count
            rig.pump(1.0, strict=True)
            assert sim.settled_with(port)
            assert abs(enc.receive_position(timeout_s=0.0001).rad - 0.5) < 2e-3


def test_pump_reads_only_when_a_request_is_outstanding(monkeypatch: pytest.MonkeyPatch) -> None:
    """No read system call for a settled port; in real time, no read of bytes not yet arrived
    (a pty read waits for the kernel's worker), while lockstep waits for them."""
    p = MockRigParams(plant=PlantParams(initial=InitialState(omega_rad_s=200.0, gamma_rad=0.5)))
    with MockRig(p, seed=3, serial_threads=False) as rig:
        port = rig.open_port("encoder", baudrate=2_000_000)
        enc = am.Amt21Bus(port, timeout_s=0.02)
        with enc:
            sim = rig._sim("encoder")
            reads: list[int] = []
            real_read = os.read

            def counting_read(fd: int, n: int) -> bytes:
                if fd == sim._master:
                    reads.append(fd)
                return real_read(fd, n)

            monkeypatch.setattr("rig.mock.serial_sim.os.read", counting_read)
            enc.send_position_request()
            rig.pump(1.0, strict=True)
            assert reads and sim.settled_with(port)
            assert abs(enc.receive_position().rad - 0.5) < 2e-3
            reads.clear()
            rig.pump(1.0, strict=True)
            rig.pump(1e-3, strict=False, replies=False)
            assert reads == []  # settled: nothing to read
            port.write_count += 1  # a request byte counted but not (yet) in the pty
            rig.pump(1e-3, strict=False, replies=False)  # real time: returns, no read
            assert reads == []
            with pytest.raises(SettleTimeoutError, match="driver wrote"):
                rig.pump(0.01, strict=True)  # lockstep: waits for it, then says so
            assert reads


def _readings_thread_free(seed: int, hook: str, ticks: int = 150) -> list[object]:
    """Drive a thread-free rig as the lockstep backend does, with one of the two hook forms."""
    p = MockRigParams(plant=PlantParams(initial=InitialState(omega_rad_s=300.0, gamma_rad=0.5,
                                                             gamma_dot_rad_s=3.0)))
    clock = LockstepClock()
    rig = MockRig(p, seed=seed, serial_threads=False, faults=["encoder-checkbit@0.1*2"]).start()
    if hook == "step_to":
        clock.add_hook(rig.step_to)
    else:
        def advance(t: float) -> None:
            rig.pump(replies=False)
            rig.advance_to(t)
            rig.pump()

        clock.add_hook(advance)
    out: list[object] = []
    vesc = vu.VescUart(rig.open_port("vesc", baudrate=115200, timeout=0), pole_pairs=7,
                       time_fn=clock.now)
    enc = am.Amt21Bus(rig.open_port("encoder", baudrate=2_000_000), time_fn=clock.now,
                      timeout_s=1e-4)
    try:
        vesc.send_speed_rad_s(300.0)
        for k in range(ticks):
            clock.sleep_until((k + 1) * 0.002)
            if k:
                try:
                    out.append(enc.receive_position().count)
                except ProtocolError as err:
                    # The pty's name is whichever the OS had free (other processes open ptys
                    # too): compared without it.
                    out.append(re.sub(r"/dev/pts/\d+", "/dev/pts/N", str(err)))
            enc.send_position_request()
            if k % 10 == 0:
                if vesc.awaiting_reply:
                    vesc.poll()
                    values = vesc.latest_values()
                    out.append(None if values is None else values.value)
                vesc.request_values()
        truth = rig.truth()
        out.append((truth.gamma, truth.gamma_dot, truth.Omega))
    finally:
        vesc.close()
        enc.close()
        rig.close()
    return out


def test_step_to_gives_what_pump_advance_pump_gives() -> None:
    """MockRig.step_to answers the encoder after integrating, from the state latched before:
    every reading (and the check-bit fault's) is the same as handling the requests first."""
    a = _readings_thread_free(5, "step_to")
    b = _readings_thread_free(5, "pump-advance-pump")
    assert a == b
    assert sum(isinstance(x, str) and "check-bit" in x for x in a) == 2
    counts = [x for x in a if isinstance(x, int)]
    # The gimbal turns at 3 rad/s (16 counts per tick): a reading from the state after the
    # integration instead of before would differ from these.
    assert len(set(counts)) > 100


def _closed_loop_truth(substeps: int | None, seconds: float = 3.0,
                      tick: float = 0.002) -> np.ndarray:
    """The rig's plant with both drives' own controllers in the loop (ODrive torque mode with
    a varying set point, the VESC's speed loop spinning the rotor up), sampled every tick.
    ``substeps`` per tick, or None for the default (``max_step_s``)."""
    p = MockRigParams(tick_s=tick, substeps=substeps,
                      plant=PlantParams(initial=InitialState(gamma_rad=0.5, omega_rad_s=0.0)))
    out = []
    with MockRig(p, seed=0, serial_threads=False) as rig:
        od, ve = rig.odrive, rig.vesc
        od.axis_state = oc.AxisState.CLOSED_LOOP_CONTROL
        ve.mode, ve.target_erpm = "rpm", 419.0 * ve._erpm_per_rad_s
        for k in range(round(seconds / tick)):
            t = (k + 1) * tick
            od._last_feed = ve.last_reset_s = t  # the set points keep coming
            od.input_torque_nm = 0.05 * math.sin(7.0 * t) + (0.03 if (k // 100) % 2 else -0.03)
            rig.advance_to(t)
            tr = rig.truth()
            out.append((tr.gamma, tr.gamma_dot, tr.Omega))
    return np.array(out)


@pytest.mark.parametrize("tick", [0.002, 0.0005])
def test_the_default_sub_steps_are_as_good_as_fine_ones(tick: float) -> None:
    """The default sub-step (at most 0.5 ms: 4 per 2 ms tick at 500 Hz, 1 per tick at 2 kHz)
    stays within a tenth of an encoder count (14 bits) of 32 sub-steps per 2 ms, with the
    drives' own control loops running at the sub-step rate, over a spin-up and a torque
    profile with steps. (Measured at 500 Hz: 0.011 counts; 2 sub-steps give 0.57 counts, 1
    gives 4.3, after 3 s.)"""
    assert MockRigParams().max_step_s == 0.0005 and MockRigParams().substeps is None
    coarse = _closed_loop_truth(None, tick=tick)
    fine = _closed_loop_truth(round(32 * tick / 0.002), tick=tick)
    count = 2 * math.pi / 2**14
    assert np.max(np.abs(coarse[:, 0] - fine[:, 0])) < 0.1 * count
    assert np.max(np.abs(coarse[:, 1] - fine[:, 1])) < 0.01  # rad/s
    assert fine[-1, 2] > 200.0  # the rotor is spinning up (256 rad/s after 3 s)
    assert np.max(np.abs(coarse[:, 2] - fine[:, 2])) < 0.01 * fine[-1, 2]
