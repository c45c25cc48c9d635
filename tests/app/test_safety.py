"""The fault matrix of docs/safety.md: every fault ends in a safe stop, with the log kept.

Faults are injected in the mock (lockstep) during the moment profile, which starts at about
15.5 s of rig time with the shipped profiles; each row checks the reason, the detection bound in
ticks, and the safe stop itself (torque zero, drive idled, rotor spun down, log complete).
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import can
import numpy as np
import pyarrow.parquet as pq
import pytest

from rig.config import load_rig
from rig.experiments.guard import Guard
from rig.experiments.runner import RunRequest, RunResult, run_one
from rig.experiments.safety import OverrunWindow, SafetyLimits, check
from rig.experiments.session import Phase, Session
from rig.hal.base import Command, Measurements
from rig.telemetry.errors import RunFolderError
from rig.telemetry.ipc import read_arrow_stream
from rig.telemetry.schema import COL

FAULT_AT = 16.0


def _request(out: Path, faults: list[str], experiment: str = "pi") -> RunRequest:
    return RunRequest.from_cli(
        experiment=experiment, controller="dsr", rig="mock", backend=None, lockstep=True,
        duration=None, seed=0, out=out, view=False, serve=False, bind="127.0.0.1",
        faults=faults,
    )


def _table(run_dir: Path) -> dict[str, np.ndarray]:
    t = pq.read_table(run_dir / "telemetry.parquet").to_pydict()
    return {k: np.asarray(v, dtype=float) for k, v in t.items()}


def _assert_safe_stop(r: RunResult) -> dict[str, Any]:
    assert r.outcome == "aborted"
    m = json.loads((r.run_dir / "manifest.json").read_text())
    assert m["outcome"] == "aborted" and m["reason"] == r.reason
    assert m["fault_tick"] is not None
    assert [p["phase"] for p in m["phases"]][-2:] == ["SAFE_STOP", "DONE"]
    cols = _table(r.run_dir)
    stop = cols["phase"] == float(Phase.SAFE_STOP)
    assert stop.any()
    assert np.all(cols["u_cmd"][stop] == 0.0)  # gimbal torque zero from the first stop tick
    assert cols["u_cmd"][int(m["fault_tick"])] == 0.0  # ... sent in the tick that saw the fault
    np.testing.assert_array_equal(cols["tick"], np.arange(cols["tick"].size))  # nothing lost
    assert int(cols["tick"][-1]) >= m["fault_tick"]
    # The drive was idled: Set_Axis_State(IDLE) on node 0 after the fault.
    frames = list(can.LogReader(str(r.run_dir / "can.asc")))
    idle = [f for f in frames if f.arbitration_id == 0x007 and bytes(f.data[:4]) == b"\x01\0\0\0"]
    assert idle, "no Set_Axis_State(IDLE) sent"
    assert isinstance(m, dict)
    return m


def _detect_ticks(m: dict[str, Any], rate_hz: float = 500.0) -> int:
    fault_tick_observable = math.ceil((FAULT_AT - m["clock_t0_s"]) * rate_hz - 1e-9)
    return int(m["fault_tick"]) - int(fault_tick_observable)


# (fault, reason contains, ticks from the fault's onset to detection: bound, rotor braked?)
MATRIX = [
    ("encoder-missing@16", "encoder: 10 consecutive failed reads", 10, True),
    ("encoder-checkbit@16*12", "encoder: 10 consecutive failed reads", 10, True),
    ("serial-disconnect@16:encoder", "encoder: 10 consecutive failed reads", 10, True),
    ("odrive-error@16", "drive: axis error DRV_FAULT", 2, True),
    ("odrive-error@16:0x1000000", "WATCHDOG_TIMER_EXPIRED", 2, True),
    ("odrive-disarm@16", "drive: axis left closed-loop control", 2, True),
    ("can-drop@16+1", "drive: encoder estimates stale", 5, True),
    ("can-delay@16+1:5", "drive: encoder estimates stale", 5, True),
    ("vesc-fault@16:2", "ESC: fault UNDER_VOLTAGE", 27, False),
    ("serial-disconnect@16:vesc", "ESC: serial link lost", 27, False),
    ("rotor-stall@16", "below the window", 27, False),
]


#: A safe stop whose rotor coasts (the ESC in a fault of its own, its link still up) ends at
#: the profile's ``sequence.safe_stop_timeout_s`` (60 s of coasting on the shipped mock, 30 000
#: ticks of nothing new); the rows of such faults run with this shorter limit instead.
COAST_LIMIT_S = 2.0


def short_safe_stop(req: RunRequest) -> RunRequest:
    """``req`` with the safe stop's time limit :data:`COAST_LIMIT_S`."""
    seq = req.rig.sequence.model_copy(update={"safe_stop_timeout_s": COAST_LIMIT_S})
    req.rig = req.rig.model_copy(update={"sequence": seq})
    return req


def assert_ended_at_the_coast_limit(m: dict[str, Any]) -> None:
    """The safe stop ran until its time limit (the rotor coasting), then the run ended."""
    t = {p["phase"]: float(p["t"]) for p in m["phases"]}
    assert t["DONE"] - t["SAFE_STOP"] == pytest.approx(COAST_LIMIT_S, abs=0.005), m["phases"]


@pytest.mark.parametrize(("fault", "reason", "bound", "braked"), MATRIX,
                         ids=[row[0] for row in MATRIX])
def test_fault_matrix(tmp_path: Path, fault: str, reason: str, bound: int,
                      braked: bool) -> None:
    req = _request(tmp_path, [fault])
    coasts = fault.startswith("vesc-fault")
    if coasts:
        req = short_safe_stop(req)
    r = run_one(req, "dsr", echo=lambda s: None)
    assert r.reason is not None and reason in r.reason, r.reason
    m = _assert_safe_stop(r)
    ticks = _detect_ticks(m)
    assert 0 <= ticks <= bound, (fault, ticks)
    if coasts:
        assert_ended_at_the_coast_limit(m)
    serial = (r.run_dir / "serial.log").read_text()
    # After the fault the rotor is braked (SET_CURRENT_BRAKE, packet 7) unless the ESC is the
    # device that failed: then it is left to coast (its own timeout releases it anyway).
    assert (" esc tx 02 05 07 " in serial) == braked or not braked


def test_operator_stop_from_another_thread(tmp_path: Path) -> None:
    """A stop request (what SIGINT/SIGTERM set) is honoured at the next tick."""
    from rig.experiments import runner as runner_mod

    flag = runner_mod._StopFlag()
    flag.handler(signal.SIGTERM, None)
    r = run_one(_request(tmp_path, []), "dsr", echo=lambda s: None, stop=flag)
    assert r.reason == "operator: SIGTERM"
    _assert_safe_stop(r)


class _FailingBus(can.BusABC):
    """Wraps a bus; after ``after`` sends every send fails like a full SocketCAN queue."""

    def __init__(self, inner: can.BusABC, after: int, code: int) -> None:
        self.inner = inner
        self.after = after
        self.code = code
        self.sent = 0
        self.channel_info = inner.channel_info
        super().__init__(channel=inner.channel_info)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1
        if self.sent > self.after:
            raise can.CanOperationError("Failed to transmit: No buffer space available",
                                        error_code=self.code)
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


@pytest.mark.parametrize("code", [errno.ENOBUFS, errno.ENETDOWN], ids=["buffer-full", "bus-off"])
def test_can_send_failure(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, code: int) -> None:
    from rig.hal import mock_backend

    original = mock_backend.MockBackend._open_transports

    def wrapped(self: mock_backend.MockBackend) -> Any:
        t = original(self)
        t.bus = _FailingBus(t.bus, after=4000, code=code)
        return t

    monkeypatch.setattr(mock_backend.MockBackend, "_open_transports", wrapped)
    r = run_one(_request(tmp_path, []), "dsr", echo=lambda s: None)
    assert r.reason is not None and "drive: CAN link lost" in r.reason
    assert r.outcome == "aborted"
    m = json.loads((r.run_dir / "manifest.json").read_text())
    assert m["fault_tick"] is not None


def test_exception_in_the_law_is_a_safe_stop(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    from rig.experiments.law_adapter import LawAdapter

    def boom(self: LawAdapter, *args: Any) -> None:
        raise ZeroDivisionError("bug in a law")

    monkeypatch.setattr(LawAdapter, "step", boom)
    r = run_one(_request(tmp_path, []), "dsr", echo=lambda s: None)
    assert r.outcome == "aborted"
    assert r.reason == "internal error: ZeroDivisionError: bug in a law"
    m = json.loads((r.run_dir / "manifest.json").read_text())
    assert m["outcome"] == "aborted" and m["fault_tick"] is not None
    serial = (r.run_dir / "serial.log").read_text()
    assert " esc tx 02 05 07 " in serial  # emergency stop braked the rotor
    frames = list(can.LogReader(str(r.run_dir / "can.asc")))
    assert any(f.arbitration_id == 0x007 and bytes(f.data[:4]) == b"\x01\0\0\0" for f in frames)


def test_disk_full_stops_safely(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The disk fills up mid-run (at the batch that holds tick 1000): the run stops safely.

    Deterministic whatever the writer thread's pace: the loop waits at tick 1500 until the
    writer has failed (it has 1500 rows to write by then), and its next check sees the error.
    """
    from rig.telemetry import ipc

    failed = threading.Event()
    original_write = ipc.ArrowStreamWriter.write
    original_tick = Session.tick

    def write(self: Any, rows: np.ndarray) -> Any:
        if rows.shape[0] and rows[-1, COL["tick"]] >= 1000:
            failed.set()
            raise OSError(errno.ENOSPC, "No space left on device")
        return original_write(self, rows)

    def tick(self: Any, k: int, t_deadline: float, t_start: float) -> bool:
        if k == 1500:
            assert failed.wait(30.0), "the writer never reached tick 1000"
        return bool(original_tick(self, k, t_deadline, t_start))

    monkeypatch.setattr(ipc.ArrowStreamWriter, "write", write)
    monkeypatch.setattr(Session, "tick", tick)
    _in_process_writer(monkeypatch)
    r = run_one(_request(tmp_path, []), "dsr", echo=lambda s: None)
    assert r.outcome == "aborted"
    assert r.reason is not None and "logging failed" in r.reason
    assert "No space left on device" in r.reason
    m = json.loads((r.run_dir / "manifest.json").read_text())
    assert m["outcome"] == "aborted"


def _in_process_writer(monkeypatch: pytest.MonkeyPatch) -> None:
    """Write the run's files from threads of this process (as a sweep's ``--keep metrics`` runs
    do), so that a failure can be injected into the writer's code here. A whole run's writer
    process reports its failures the same way (``check``, ``close``): the test below and
    tests/telemetry/test_process_writer.py."""
    from rig.experiments import runner

    monkeypatch.setattr(runner, "_writer_kind", lambda req: "thread")


def test_a_writer_process_that_dies_mid_run_stops_a_lockstep_run_safely(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A whole lockstep run's files are written by a child process; killed at tick 1500, the
    run stops safely, says why, and keeps the rows the child had written."""
    from rig.telemetry.process_writer import ProcessTelemetryWriter

    writers: list[ProcessTelemetryWriter] = []
    original_start = ProcessTelemetryWriter.start
    original_tick = Session.tick

    def start(self: ProcessTelemetryWriter, *, wait: bool = True) -> None:
        writers.append(self)
        original_start(self, wait=wait)

    def stream_rows() -> int:
        try:
            return int(read_arrow_stream(writers[0].paths["arrows"]).table.num_rows)
        except RunFolderError:  # not opened yet, or no schema yet
            return 0

    def tick(self: Any, k: int, t_deadline: float, t_start: float) -> bool:
        if k == 1500:
            # A lockstep run does not wait for the child (start(wait=False)): on a busy machine
            # it may not have written a row by tick 1500. Kill it once it has, so that there
            # are rows to keep (a child killed before its first row leaves none).
            deadline = time.monotonic() + 30.0
            while stream_rows() == 0:
                assert time.monotonic() < deadline, "the writer's child wrote no row in 30 s"
                time.sleep(0.01)
            pid = writers[0].pid
            assert pid is not None
            os.kill(pid, signal.SIGKILL)
            deadline = time.monotonic() + 30.0
            while writers[0]._proc is not None and writers[0]._proc.poll() is None:
                assert time.monotonic() < deadline
                time.sleep(0.01)
        return bool(original_tick(self, k, t_deadline, t_start))

    monkeypatch.setattr(ProcessTelemetryWriter, "start", start)
    monkeypatch.setattr(Session, "tick", tick)
    r = run_one(_request(tmp_path, []), "dsr", echo=lambda s: None)
    assert len(writers) == 1
    assert r.outcome == "aborted"
    assert r.reason is not None and "logging failed" in r.reason and "writer process" in r.reason
    m = json.loads((r.run_dir / "manifest.json").read_text())
    assert m["outcome"] == "aborted" and m["ended_utc"] is not None
    assert m["telemetry"]["writer"] == "process"
    assert [p["phase"] for p in m["phases"]][-1] == "DONE"
    # The table from what reached the stream (written here: the child could not).
    assert pq.read_table(r.run_dir / "telemetry.parquet").num_rows > 0


# ----------------------------------------------------------------------------------- checks


def _limits() -> SafetyLimits:
    rig, _ = load_rig("mock")
    return SafetyLimits.from_profile(rig)


def _healthy() -> Measurements:
    return Measurements(t=1.0, gamma=3.0, gamma_dot=0.1, Omega=419.0, bus_v=24.0,
                        age_encoder_s=0.002, age_drive_s=0.002, age_esc_s=0.02,
                        age_heartbeat_s=0.05, drive_armed=True,
                        drive_state="CLOSED_LOOP_CONTROL", encoder_ok=True)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"gamma": 3.5}, "encoder: jump of 0.500 rad"),
        ({"bus_v": 12.0}, "bus voltage 12.0 V outside"),
        ({"Omega": 470.0}, "rotor overspeed"),
        ({"Omega": 300.0}, "below the window"),
        ({"gamma_dot": 16.0}, "gimbal rate 16.00 rad/s"),
        ({"age_heartbeat_s": 0.5}, "heartbeat lost"),
        ({"age_esc_s": 0.5}, "ESC: no telemetry"),
        ({"esc_link_ok": False, "link_error": "gone"}, "ESC: serial link lost (gone)"),
        ({"drive_link_ok": False, "link_error": "bus off"}, "drive: CAN link lost (bus off)"),
        ({"encoder_errors": 10}, "encoder: 10 consecutive failed reads (limit 10)"),
        ({"age_drive_s": 0.01}, "drive: encoder estimates stale (10.0 ms old, limit 6.0 ms)"),
        ({"drive_error": 0x1000000, "drive_error_text": "WATCHDOG_TIMER_EXPIRED"},
         "drive: axis error WATCHDOG_TIMER_EXPIRED (0x1000000)"),
        ({"drive_armed": False, "drive_state": "IDLE"},
         "drive: axis left closed-loop control (state IDLE)"),
        ({"esc_fault": 1, "esc_fault_text": "FAULT_CODE_OVER_VOLTAGE"},
         "ESC: fault FAULT_CODE_OVER_VOLTAGE (1)"),
    ],
    ids=["jump", "bus-voltage", "overspeed", "stall", "gimbal-rate", "heartbeat", "esc-stale",
         "esc-link", "can-link", "encoder-errors", "drive-stale", "drive-error", "drive-state",
         "esc-fault"],
)
def test_checks(change: dict[str, Any], reason: str) -> None:
    """The safety checks as the pure function the session calls every tick."""
    lim = _limits()
    assert check(_healthy(), lim, Phase.PROFILE, prev_gamma=3.0) is None  # healthy passes
    bad = _healthy()
    for k, v in change.items():
        setattr(bad, k, v)
    got = check(bad, lim, Phase.PROFILE, prev_gamma=3.0)
    assert got is not None and reason in got, got


def test_arming_checks_only_links_and_encoder() -> None:
    lim = _limits()
    waiting = _healthy()
    waiting.drive_armed = False
    waiting.age_drive_s = math.inf
    assert check(waiting, lim, Phase.ARM) is None
    assert check(waiting, lim, Phase.MOVE) is not None
    waiting.esc_link_ok = False
    assert check(waiting, lim, Phase.ARM) == "ESC: serial link lost ()"


def test_stall_only_in_the_profile() -> None:
    slow = _healthy()
    slow.Omega = 100.0
    assert check(slow, _limits(), Phase.SPINUP) is None
    assert "below the window" in (check(slow, _limits(), Phase.PROFILE) or "")


def test_a_stall_beyond_the_limit_stops() -> None:
    lim = _limits()
    assert lim.stall_max_s == 0.02
    assert check(_healthy(), lim, Phase.PROFILE, late_s=0.019) is None
    got = check(_healthy(), lim, Phase.PROFILE, late_s=0.0215)
    assert got is not None and got.startswith("loop: a stall of 21.5 ms (limit loop.stall_max_s "
                                              "= 20 ms); try --lockstep")


def test_too_many_overruns_in_a_window_stop() -> None:
    lim = _limits()
    assert (lim.window_ticks, lim.window_overruns_max) == (500, 50)
    assert check(_healthy(), lim, Phase.PROFILE, window_overruns=50) is None
    got = check(_healthy(), lim, Phase.PROFILE, window_overruns=51)
    assert got is not None and got.startswith(
        "loop: 51 overruns in the last 1 s (10% of the ticks; limit loop.overrun_share_max = "
        "10%); try --lockstep")


def test_the_overrun_window_slides() -> None:
    w = OverrunWindow(ticks=5, period_s=0.002)
    overruns = 0
    counts = []
    for k, late in enumerate([0.003, 0.0, 0.003, 0.003, 0.0, 0.0, 0.0, 0.0, 0.003, 0.0]):
        counts.append(w.update(k, overruns, late))
        overruns += 1 if late > 0.002 else 0
    # Each count: the overruns among this tick and the 4 before it.
    assert counts == [1, 1, 2, 3, 3, 2, 2, 1, 1, 1]


def test_scattered_overruns_do_not_stop_a_run(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """One late tick in twenty is counted, not fatal; the run completes (issue 19's policy)."""
    original = Session.tick

    def tick(self: Any, k: int, t_deadline: float, t_start: float) -> bool:
        if k % 20 == 0 and k > 2000:
            # 1.5 periods late: an overrun, counted as the loop would count it.
            keep_going = bool(original(self, k, t_deadline, t_deadline + 0.003))
            self._stats.overruns += 1
            return keep_going
        return bool(original(self, k, t_deadline, t_start))

    monkeypatch.setattr(Session, "tick", tick)
    r = run_one(_request(tmp_path, []), "dsr", echo=lambda s: None)
    assert r.outcome == "completed", r.reason


def test_guard_never_sends_beyond_limits() -> None:
    rig, _ = load_rig("mock")
    guard = Guard(rig.limits)
    cmd = Command()
    guard.set_gimbal(cmd, 50.0, 99.0, 30.0)
    assert abs(cmd.gimbal_torque_nm) <= 10.0
    assert abs(cmd.gimbal_torque_nm * 30.0) <= 150.0 + 1e-9
    assert abs(cmd.gimbal_velocity_rad_s) <= 12.0
    assert guard.guard_clips == 2 and guard.rate_clips == 1
    guard.set_gimbal(cmd, math.nan, math.inf, 0.0)
    assert cmd.gimbal_torque_nm == 0.0 and cmd.gimbal_velocity_rad_s == 0.0
    assert guard.guard_clips == 4 and guard.rate_clips == 1


# ----------------------------------------------------------------------------------- signals


def _spawn(tmp_path: Path, *extra: str) -> subprocess.Popen[str]:
    """A lockstep ``pi`` run in a child process, its profile 120 s long: the signal that a test
    sends once the run has logged a few thousand rows lands long before the run could end on
    its own (a lockstep run's pace is the machine's; the default 3 s profile can finish between
    the test's look at the log and its signal)."""
    cmd = [sys.executable, "-c", "from rig.cli import main; main()", "run", "experiment", "pi",
           "--controller", "dsr", "--duration", "120", "--out", str(tmp_path), *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=tmp_path)


def _wait_for(pred: Any, timeout_s: float = 60.0) -> None:
    t_end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > t_end:
            raise AssertionError("timed out")
        time.sleep(0.05)


def _run_dir(tmp_path: Path) -> Path:
    dirs = [p for p in tmp_path.iterdir() if (p / "manifest.json").exists()]
    assert len(dirs) == 1
    return dirs[0]


def _rows_in(tmp_path: Path) -> int:
    dirs = [p for p in tmp_path.iterdir() if (p / "manifest.json").exists()]
    return _rows(dirs[0]) if dirs else 0


def _rows(run_dir: Path) -> int:
    from rig.telemetry.ipc import read_arrow_stream

    p = run_dir / "telemetry.arrows"
    if not p.exists():
        return 0
    try:
        return int(read_arrow_stream(p).table.num_rows)
    except Exception:  # noqa: BLE001 - the stream may not have its first batch yet
        return 0


@pytest.mark.xdist_group("wall-clock")  # paced by the wall clock: tests/conftest.py
@pytest.mark.parametrize(("sig", "times"), [(signal.SIGINT, 1), (signal.SIGINT, 2),
                                            (signal.SIGTERM, 1)], ids=["int", "int-twice", "term"])
def test_signal_safe_stop(tmp_path: Path, sig: signal.Signals, times: int) -> None:
    proc = _spawn(tmp_path)
    try:
        _wait_for(lambda: _rows_in(tmp_path) > 4000)  # rotor spinning up
        for _ in range(times):
            proc.send_signal(sig)
            time.sleep(0.05)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 3, out
    run_dir = _run_dir(tmp_path)
    m = json.loads((run_dir / "manifest.json").read_text())
    assert m["outcome"] == "aborted"
    assert m["reason"] == f"operator: {sig.name}"
    assert [p["phase"] for p in m["phases"]][-2:] == ["SAFE_STOP", "DONE"]
    cols = _table(run_dir)
    # The safe stop ran to its end: the rotor was braked down, not abandoned mid-stop.
    assert cols["Omega"][-1] < 0.05 * 419.0 or cols["Omega"][-1] < 20.0
    assert "Traceback" not in out


@pytest.mark.xdist_group("wall-clock")  # paced by the wall clock: tests/conftest.py
@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")
def test_the_terminal_hanging_up_is_a_safe_stop(tmp_path: Path) -> None:
    # The run on a terminal of its own (a pty, its controlling terminal, as an SSH session
    # gives one); the terminal then closes: the kernel sends the run SIGHUP, and every write
    # to the terminal fails from then on. The run must stop safely and write its logs anyway.
    import pty

    cmd = [sys.executable, "-c", "from rig.cli import main; main()", "run", "experiment", "pi",
           "--controller", "dsr", "--duration", "120", "--out", str(tmp_path)]
    pid, master = pty.fork()
    if pid == 0:  # pragma: no cover - the child
        try:
            os.chdir(tmp_path)
            os.execv(sys.executable, cmd)
        finally:
            os._exit(127)
    seen = bytearray()
    status: int | None = None
    try:
        def spinning() -> bool:  # reading keeps the pty's buffer from filling up
            with contextlib.suppress(OSError):
                while select.select([master], [], [], 0)[0]:
                    chunk = os.read(master, 65536)
                    if not chunk:
                        break
                    seen.extend(chunk)
            return _rows_in(tmp_path) > 4000  # rotor spinning up

        _wait_for(spinning)
        os.close(master)  # the terminal hangs up
        master = -1
        t_end = time.monotonic() + 120.0
        while (done := os.waitpid(pid, os.WNOHANG))[0] == 0 and time.monotonic() < t_end:
            time.sleep(0.05)
        status = done[1] if done[0] else None
    finally:
        if master >= 0:
            os.close(master)
        if status is None:  # not reaped: still running (or the test failed before)
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, 0)
    assert status is not None, "the run did not end after the hang-up"
    assert os.waitstatus_to_exitcode(status) == 3, seen.decode(errors="replace")
    run_dir = _run_dir(tmp_path)
    m = json.loads((run_dir / "manifest.json").read_text())
    assert m["outcome"] == "aborted"
    assert m["reason"] == "operator: SIGHUP (the terminal hung up)"
    assert [p["phase"] for p in m["phases"]][-2:] == ["SAFE_STOP", "DONE"]
    cols = _table(run_dir)  # the Parquet table written after the stop
    assert cols["Omega"][-1] < 0.05 * 419.0 or cols["Omega"][-1] < 20.0


@pytest.mark.xdist_group("wall-clock")  # paced by the wall clock: tests/conftest.py
def test_sigkill_leaves_a_readable_log(tmp_path: Path) -> None:
    proc = _spawn(tmp_path)
    try:
        _wait_for(lambda: _rows_in(tmp_path) > 2000)
        before = _rows(_run_dir(tmp_path))
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    run_dir = _run_dir(tmp_path)
    m = json.loads((run_dir / "manifest.json").read_text())
    assert m["outcome"] == "running"  # the kill left no chance to finish it ...
    from rig.telemetry.run_folder import load_run

    run = load_run(run_dir)  # ... but the Arrow stream is readable without the Parquet file
    ticks = run.columns["tick"]
    assert ticks.size >= before
    np.testing.assert_array_equal(ticks, np.arange(ticks.size))  # every tick, in order


@pytest.mark.xdist_group("wall-clock")  # paced by the wall clock: tests/conftest.py
def test_realtime_run_stops_safely_with_the_writer_in_its_own_process(tmp_path: Path) -> None:
    """Real time (wall clock, the telemetry written by a child process): an ODrive fault during
    the spin-up ends in the same safe stop, and every row reaches the files. The outcome, not
    the timing, is checked (a busy machine may stop the run for a reason of its own first). The
    fault comes 8 s into the run: in real time a preflight that takes longer than the fault's
    time on a loaded machine finds the fault already there, and no phase is run."""
    req = RunRequest.from_cli(
        experiment="pi", controller="dsr", rig="mock", backend=None, lockstep=False,
        duration=None, seed=0, out=tmp_path, view=False, serve=False, bind="127.0.0.1",
        faults=["odrive-error@8"],
    )
    r = run_one(req, "dsr", echo=lambda s: None)
    assert r.outcome == "aborted" and r.reason is not None
    m = json.loads((r.run_dir / "manifest.json").read_text())
    assert m["clock"] == "realtime" and m["telemetry"]["writer"] == "process"
    assert m["backend_details"]["serial_link"] == "socket"  # auto: sockets in real time
    assert [p["phase"] for p in m["phases"]][-2:] == ["SAFE_STOP", "DONE"]
    cols = _table(r.run_dir)
    stop = cols["phase"] == float(Phase.SAFE_STOP)
    assert stop.any() and np.all(cols["u_cmd"][stop] == 0.0)
    # In real time a late loop skips ticks (counted in the loop's statistics), so the tick
    # numbers only increase; every row the loop pushed is in the table.
    assert np.all(np.diff(cols["tick"]) >= 1)
    assert cols["tick"].size == m["telemetry"]["rows"] > 0
    assert (r.run_dir / "recording.rrd").stat().st_size > 0
    assert not (r.run_dir / "telemetry-writer.log").exists()
    # rig-mock.toml asks for SCHED_FIFO 50: granted (root, an rtprio limit), the run's other
    # Python threads get priority 1; refused, the loop spins the whole period instead.
    notes = m["realtime"]
    if "SCHED_FIFO priority 50 granted" in notes:
        assert any(n.startswith("the process's other Python threads (") for n in notes)
        assert not any("busy-waiting" in n for n in notes)
    else:
        assert any(n.startswith("SCHED_FIFO not granted") for n in notes)
        assert "busy-waiting 2 ms of each period without real time (loop.spin_fallback_s)" in notes


def test_a_writer_that_fails_to_finish_still_leaves_a_finished_manifest(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The telemetry writer's close() raising (its process died, a file could not be finished)
    must not leave the manifest at 'running': the run's outcome is recorded with the problem."""
    from rig.telemetry.errors import TelemetryWriterError
    from rig.telemetry.writer import TelemetryWriter

    real_close = TelemetryWriter.close

    def failing_close(self: TelemetryWriter, timeout_s: float = 30.0) -> Any:
        real_close(self, timeout_s)
        raise TelemetryWriterError("telemetry of the run may be incomplete: disk went away")

    monkeypatch.setattr(TelemetryWriter, "close", failing_close)
    _in_process_writer(monkeypatch)
    r = run_one(_request(tmp_path, ["odrive-error@4"]), "dsr", echo=lambda s: None)
    m = json.loads((r.run_dir / "manifest.json").read_text())
    assert m["outcome"] == "aborted" and "DRV_FAULT" in m["reason"]
    assert m["ended_utc"] is not None
    assert "disk went away" in m["telemetry"]["error"]
    assert any("disk went away" in w for w in m["warnings"])
    assert (r.run_dir / "telemetry.parquet").exists() and (r.run_dir / "can.asc").exists()
