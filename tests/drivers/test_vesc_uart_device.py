"""VescUart against a scripted VESC on a raw pty pair."""

from __future__ import annotations

import os
from collections.abc import Callable

import pytest
import serial

from drivers import LinkLostError
from drivers import vesc_uart as v

from ._drivers_support import Resources, read_fd, wait_until

PtyFactory = Callable[..., tuple[int, serial.Serial]]


class FakeClock:
    def __init__(self) -> None:
        self.t = 10.0

    def __call__(self) -> float:
        return self.t


def test_sends_golden_bytes(pty_port: PtyFactory) -> None:
    master, port = pty_port()
    with v.VescUart(port, pole_pairs=7) as vesc:
        assert not vesc.low_latency_enabled  # a pty refuses; tolerated
        vesc.send_rpm(10000)
        assert read_fd(master, 10) == bytes.fromhex("02 05 08 00 00 27 10 8f 6d 03")
        vesc.send_alive()
        assert read_fd(master, 6) == bytes.fromhex("02 01 1e f3 ff 03")
        vesc.request_values()
        assert read_fd(master, 6) == bytes.fromhex("02 01 04 40 84 03")
        vesc.send_speed_rad_s(419.0)
        payload = v.decode_frame(read_fd(master, 10))
        assert v.decode_command(payload) == v.SetRpm(v.erpm_from_rad_s(419.0, 7))


def test_selective_reply_is_picked_up_by_later_polls(pty_port: PtyFactory) -> None:
    master, port = pty_port()
    clock = FakeClock()
    mask = v.ValuesField.RPM | v.ValuesField.V_IN | v.ValuesField.FAULT
    with v.VescUart(port, pole_pairs=7, time_fn=clock, stale_after_s=0.05) as vesc:
        vesc.request_values_selective(mask)
        assert vesc.awaiting_reply
        req = v.decode_command(v.decode_frame(read_fd(master, 10)))
        assert req == v.GetValuesSelective(mask)
        reply = v.encode_get_values_selective_reply(v.Values(erpm=20000, v_in_v=24.0), mask)
        os.write(master, reply[:7])  # half now, half later
        wait_until(lambda: port.in_waiting >= 7)
        assert vesc.poll() == 0 and vesc.latest_values() is None
        clock.t = 10.01
        os.write(master, reply[7:])
        wait_until(lambda: vesc.poll() == 1)
        s = vesc.latest_values()
        assert s is not None and s.value.erpm == 20000 and s.value.fault == 0
        assert s.t_rx_s == 10.01 and not s.stale
        assert not vesc.awaiting_reply
        clock.t = 10.07
        s = vesc.latest_values()
        assert s is not None and s.stale and s.age_s == pytest.approx(0.06)


def test_garbage_on_the_line_is_counted(pty_port: PtyFactory) -> None:
    master, port = pty_port()
    with v.VescUart(port, pole_pairs=7) as vesc:
        bad = bytearray(v.encode_get_values_selective_reply(v.Values(erpm=1), v.ValuesField.RPM))
        bad[-2] ^= 0x55
        good = v.encode_get_values_selective_reply(v.Values(erpm=2), v.ValuesField.RPM)
        os.write(master, b"\xff\x00" + bytes(bad) + v.encode_alive() + good)
        got = 0

        def step() -> bool:
            nonlocal got
            got += vesc.poll()
            return got >= 2

        wait_until(step)
        s = vesc.latest_values()
        assert s is not None and s.value.erpm == 2
        assert vesc.decoder.crc_errors == 1
        assert vesc.bad_replies == 1  # ALIVE is framed fine but is not a reply
        assert vesc.rx_error_count >= 2  # plus any false starts inside the bad frame


def test_keepalive_repeats_last_set_while_spinning(pty_port: PtyFactory) -> None:
    master, port = pty_port()
    clock = FakeClock()  # steps are binary fractions so the comparisons are exact
    with v.VescUart(port, pole_pairs=7, time_fn=clock, keepalive_period_s=0.25) as vesc:
        assert not vesc.service()  # nothing commanded yet
        vesc.send_rpm(5000)
        first = read_fd(master, 10)
        clock.t += 0.125
        assert not vesc.service()
        clock.t += 0.125
        assert vesc.service()
        assert read_fd(master, 10) == first
        clock.t += 0.125
        vesc.send_rpm(6000)  # a new SET restarts the period
        read_fd(master, 10)
        clock.t += 0.1875
        assert not vesc.service()
        clock.t += 0.0625
        assert vesc.service(clock.t)
        assert v.decode_command(v.decode_frame(read_fd(master, 10))) == v.SetRpm(6000)
        vesc.release()  # SET_CURRENT 0: the rotor coasts, no more keep-alive
        assert v.decode_command(v.decode_frame(read_fd(master, 10))) == v.SetCurrent(0.0)
        clock.t += 5.0
        assert not vesc.service()


def test_keepalive_alive_mode_and_brake(pty_port: PtyFactory) -> None:
    master, port = pty_port()
    clock = FakeClock()
    with v.VescUart(
        port, pole_pairs=7, time_fn=clock, keepalive="alive", keepalive_period_s=0.25
    ) as vesc:
        vesc.send_current_brake(10.0)  # braking down: keep the brake alive too
        read_fd(master, 10)
        clock.t += 0.25
        assert vesc.service()
        assert read_fd(master, 6) == v.encode_alive()
        vesc.request_values()  # GET_VALUES does not reset the ESC timeout ...
        read_fd(master, 6)
        clock.t += 0.25
        assert vesc.service()  # ... so the keep-alive is still due
        assert read_fd(master, 6) == v.encode_alive()


def test_send_frames_is_one_write(pty_port: PtyFactory) -> None:
    master, port = pty_port()
    writes: list[tuple[str, object]] = []
    with v.VescUart(port, pole_pairs=7, tap=lambda d, o: writes.append((d, o))) as vesc:
        frames = [v.encode_set_rpm(100), v.encode_get_values_selective(v.ValuesField.RPM)]
        vesc.send_frames(frames)
        assert read_fd(master, 20) == b"".join(frames)
        assert writes == [("tx", b"".join(frames))]
        assert vesc.awaiting_reply
        os.write(master, v.encode_get_values_selective_reply(v.Values(erpm=5), 1 << 7))
        wait_until(lambda: vesc.poll() == 1)
        assert writes[-1][0] == "rx"


def test_vanished_peer_is_link_lost(pty_port: PtyFactory, resources: Resources) -> None:
    master, port = pty_port()
    with v.VescUart(port, pole_pairs=7) as vesc:
        resources.close_fd(master)
        with pytest.raises(LinkLostError, match="read failed") as info:
            vesc.poll()
        assert isinstance(info.value.__cause__, (OSError, serial.SerialException))
        with pytest.raises(LinkLostError, match="write failed") as info:
            vesc.send_alive()
        assert str(info.value).count("write failed") == 1  # pyserial's words, not repeated


def test_io_error_messages_say_what_failed_once() -> None:
    from drivers.base import io_failed

    err = serial.SerialException("write failed: [Errno 32] Broken pipe")
    assert io_failed("vesc", "write", err) == "vesc: write failed: [Errno 32] Broken pipe"
    assert io_failed("vesc", "read", OSError(5, "Input/output error")) == \
        "vesc: read failed: [Errno 5] Input/output error"


def test_close_is_idempotent(pty_port: PtyFactory) -> None:
    _, port = pty_port()
    vesc = v.VescUart(port, pole_pairs=7)
    vesc.close()
    vesc.close()
    assert not port.is_open
    with pytest.raises(LinkLostError):
        vesc.poll()


def test_bad_arguments_close_the_port(pty_port: PtyFactory) -> None:
    _, port = pty_port()
    with pytest.raises(ValueError, match="pole_pairs"):
        v.VescUart(port, pole_pairs=0)
    assert not port.is_open
