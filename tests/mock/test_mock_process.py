"""The mock's devices in their own process (``[backend] devices = "process"``).

Real time by nature: these tests check outcomes, never timing. The profiles make the limits
that a loaded machine could trip generous (the overrun policy, the drive's watchdog and stale
limits, the encoder's missed readings), so that only a broken link or process can fail them.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from multiprocessing import resource_tracker
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from typer.testing import CliRunner

from rig.bringup.jog import Jog, JogPlan
from rig.bringup.procedure import run_procedure
from rig.cli import app
from rig.clock import LockstepClock, RealtimeClock
from rig.config import MockConfig, RigProfile, load_rig
from rig.errors import ConfigError
from rig.experiments.runner import RunRequest, check_rig
from rig.experiments.states import Phase
from rig.hal import make_backend
from rig.hal.mock_process import ProcessMockBackend
from rig.mock import process as mock_process
from rig.mock.process_can import LoopbackCanBus, link_addresses
from rig.mock.serial_sim import SocketSerial
from rig.telemetry.run_folder import load_run

PROFILES = Path(__file__).resolve().parents[2] / "profiles"


def _profile_text(**backend: str) -> str:
    """rig-mock.toml with generous limits and ``[backend]`` keys added (TOML values)."""
    text = (PROFILES / "rig-mock.toml").read_text(encoding="utf-8")
    swaps = {
        "stall_max_s = 0.02": "stall_max_s = 1.0",
        "overrun_share_max = 0.1": "overrun_share_max = 1.0",
        "watchdog_timeout_s = 0.1": "watchdog_timeout_s = 2.0",
        "stale_after_s = 0.006": "stale_after_s = 0.5",
        "heartbeat_lost_s = 0.35": "heartbeat_lost_s = 5.0",
        "stale_after_s = 0.25": "stale_after_s = 5.0",  # the ESC's
        "checkbit_errors_max = 10": "checkbit_errors_max = 100",
        "arm_timeout_s = 2.0": "arm_timeout_s = 20.0",
    }
    for old, new in swaps.items():
        assert old in text, old
        text = text.replace(old, new, 1)
    head, sep, tail = text.partition("\n[backend]")
    lines = tail.split("\n")
    for key, value in backend.items():
        at = [i for i, ln in enumerate(lines) if ln.startswith(f"{key} = ")]
        if at:
            lines[at[0]] = f"{key} = {value}"
        else:
            lines.insert(1, f"{key} = {value}")
    return head + sep + "\n".join(lines)


def _profile(tmp_path: Path, name: str = "rig-proc.toml", **backend: str) -> tuple[RigProfile,
                                                                                     Path]:
    path = tmp_path / name
    path.write_text(_profile_text(devices='"process"', **backend), encoding="utf-8")
    prof, _ = load_rig(str(path))
    return prof, path


@pytest.fixture(scope="module", autouse=True)
def _resource_tracker() -> None:
    """multiprocessing's resource tracker, started before any test's leak check looks.

    *Spawn* starts it with the first child, once per session (a helper of this process's that
    ends with it); the mock's leak check would take its pipe for a leak of that test.
    """
    resource_tracker.ensure_running()


@pytest.fixture
def children(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[mock_process.DeviceProcess]]:
    """Every :class:`DeviceProcess` started meanwhile (to find their pids)."""
    started: list[mock_process.DeviceProcess] = []
    real_start = mock_process.DeviceProcess.start

    def start(self: mock_process.DeviceProcess) -> mock_process.DeviceProcess:
        started.append(self)
        return real_start(self)

    monkeypatch.setattr(mock_process.DeviceProcess, "start", start)
    yield started


def _gone(pid: int | None) -> bool:
    """The process no longer runs (reaped, or a zombie waiting for its new parent to reap it)."""
    assert pid is not None
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


def test_every_device_answers_through_the_inter_process_links(tmp_path: Path) -> None:
    prof, _ = _profile(tmp_path)
    b = make_backend(prof, RealtimeClock.for_loop(500.0), None)
    assert isinstance(b, ProcessMockBackend)
    try:
        b.open()
        dev = b.devices
        assert dev is not None and dev.pid is not None and dev.pid != os.getpid()
        assert not _gone(dev.pid)
        assert b.odrive is not None and isinstance(b.odrive._bus, LoopbackCanBus)
        assert isinstance(b._encoder_port, SocketSerial)  # handed over, not opened by path
        rows = b.preflight()
        assert rows and all(r.ok for r in rows), rows
        assert {r.device for r in rows} == {"ODrive", "VESC", "AMT21 gimbal"}
        truth = dev.truth()
        assert truth is not None and dev.advances > 0  # the child's plant comes back
        assert truth[0] > 0 and truth[3] == 0.0  # its time, Ω at rest
    finally:
        b.close()
    assert _gone(b.devices.pid if b.devices else None)


def test_rig_check_runs_the_process_mode_in_real_time(tmp_path: Path,
                                                      children: list[Any]) -> None:
    # With the ptys (opened by path) and timed links (the frames' own timestamps cross over).
    prof, _ = _profile(tmp_path, serial_link='"pty"', timing='"typical"')
    rows = check_rig(prof)  # a lockstep clock would be refused: the check picks real time
    assert all(r.ok for r in rows), rows
    assert len(children) == 1 and children[0].serial_link == "pty"
    assert _gone(children[0].pid)


def test_two_links_on_one_machine_do_not_hear_each_other() -> None:
    (h1, d1, p1), (h2, d2, p2) = link_addresses(), link_addresses()
    assert len({h1, d1, h2, d2}) == 4 or p1 != p2
    a_host, a_dev = LoopbackCanBus(h1, d1, p1), LoopbackCanBus(d1, h1, p1)
    b_host, b_dev = LoopbackCanBus(h2, d2, p2), LoopbackCanBus(d2, h2, p2)
    try:
        a_host.send(can.Message(arbitration_id=0x0C, data=b"\x01\x02", is_extended_id=False,
                                timestamp=12.5))
        got = a_dev.recv(2.0)
        assert got is not None and bytes(got.data) == b"\x01\x02"
        assert got.timestamp == 12.5  # the sender's stamp, not the kernel's receive time
        assert a_host.recv(0.2) is None  # an end never hears itself
        assert b_dev.recv(0.2) is None and b_host.recv(0) is None  # nor the other run
    finally:
        for bus in (a_host, a_dev, b_host, b_dev):
            bus.shutdown()



def test_a_poll_takes_its_shortcut_only_without_filters() -> None:
    """``recv(0)`` skips python-can's loop when no filter is set; a filter still applies."""
    import select

    host, dev, port = link_addresses()
    filtered = LoopbackCanBus(host, dev, port, can_filters=[{"can_id": 0x10, "can_mask": 0x7FF}])
    sender = LoopbackCanBus(dev, host, port)
    try:
        sender.send(can.Message(arbitration_id=0x11, data=b"\x01", is_extended_id=False))
        assert select.select([filtered.fileno()], [], [], 5.0)[0]  # it is there ...
        assert filtered.recv(0) is None  # ... and filtered out
        for aid in (0x11, 0x10):
            sender.send(can.Message(arbitration_id=aid, data=b"\x02", is_extended_id=False))
        got = filtered.recv(2.0)
        assert got is not None and got.arbitration_id == 0x10
        filtered.set_filters(None)
        sender.send(can.Message(arbitration_id=0x12, data=b"\x03", is_extended_id=False,
                                timestamp=4.25))
        assert select.select([filtered.fileno()], [], [], 5.0)[0]
        got = filtered.recv(0)  # the shortcut: the frame as python-can's recv returns it
        assert got is not None and (got.arbitration_id, bytes(got.data)) == (0x12, b"\x03")
        assert got.timestamp == 4.25 and got.is_rx
        assert filtered.recv(0) is None
    finally:
        filtered.shutdown()
        sender.shutdown()

def _jog(prof: RigProfile, path: Path, out: Path, *, for_s: float) -> Any:
    plan = JogPlan.from_options(prof, to_deg=None, by_deg=None, rate_deg_s=5.0, for_s=for_s)
    return run_procedure(Jog(plan), prof, path, out=out, echo=lambda s: None, lockstep=False)


def test_a_short_realtime_run_with_the_devices_in_a_process_completes(
        tmp_path: Path, children: list[Any]) -> None:
    prof, path = _profile(tmp_path)
    r = _jog(prof, path, tmp_path / "logs", for_s=0.6)
    assert r.outcome == "completed", r.reason
    m = json.loads((r.run_dir / "manifest.json").read_text())
    assert m["clock"] == "realtime" and m["backend_details"]["devices"] == "process"
    io = m["backend_details"]["devices_io"]  # what the I/O thread got, granted or not
    assert io == "SCHED_FIFO 1" or "SCHED_FIFO 1 not granted" in io
    run = load_run(r.run_dir)
    ticks = run.columns["tick"]
    assert ticks.size == m["telemetry"]["rows"] > 100
    assert np.all(np.diff(ticks) >= 1)
    # The truth columns come back from the child: the gimbal moved at the jog's rate.
    g = run.columns["gamma_true"]
    assert np.isfinite(g[-10:]).all()
    assert abs(g[-1] - g[np.isfinite(g)][0]) > math.radians(1.0)
    assert len(children) == 1 and _gone(children[0].pid)


def test_a_fault_in_the_child_ends_in_the_safe_stop_with_its_reason(
        tmp_path: Path, children: list[Any]) -> None:
    # The fault's time is on the run's clock, counted from before the child starts: 15 s leaves
    # the child time to start on a loaded machine, and the jog runs long enough to meet it.
    prof, path = _profile(tmp_path, faults='["odrive-error@15"]')
    r = _jog(prof, path, tmp_path / "logs", for_s=40.0)
    assert r.outcome == "aborted"
    assert r.reason is not None and r.reason.startswith("drive"), r.reason
    m = json.loads((r.run_dir / "manifest.json").read_text())
    assert [p["phase"] for p in m["phases"]][-2:] == ["SAFE_STOP", "DONE"], m["reason"]
    assert 14.9 < m["phases"][-2]["t"] < 16.0  # stopped at the fault, not at the jog's end
    cols = load_run(r.run_dir).columns
    stop = cols["phase"] == float(Phase.SAFE_STOP)
    assert stop.any() and np.all(cols["u_cmd"][stop] == 0.0)
    assert _gone(children[0].pid)


def test_a_child_that_dies_is_the_runs_failure_reason(
        tmp_path: Path, children: list[Any], monkeypatch: pytest.MonkeyPatch) -> None:
    prof, path = _profile(tmp_path)
    armed = threading.Event()
    real_arm = ProcessMockBackend.arm

    def arm(self: ProcessMockBackend) -> None:
        real_arm(self)
        armed.set()

    monkeypatch.setattr(ProcessMockBackend, "arm", arm)

    def kill_when_running() -> None:
        if armed.wait(120.0):  # the loop is about to run: kill the devices in the middle of it
            time.sleep(1.0)
            pid = children[0].pid
            assert pid is not None
            os.kill(pid, signal.SIGKILL)

    killer = threading.Thread(target=kill_when_running, daemon=True)
    killer.start()
    r = _jog(prof, path, tmp_path / "logs", for_s=30.0)
    killer.join(5.0)
    assert r.outcome == "aborted"
    assert r.reason is not None and "mock device process" in r.reason, r.reason
    assert "ended during the run" in r.reason and "-9" in r.reason
    assert _gone(children[0].pid)


def test_process_devices_are_refused_with_a_lockstep_clock(tmp_path: Path) -> None:
    prof, path = _profile(tmp_path)
    with pytest.raises(ConfigError, match=r"backend.devices = 'process': needs a real-time clock"):
        ProcessMockBackend(prof, LockstepClock(), None)
    with pytest.raises(ConfigError, match=r"backend.devices = 'process' with --lockstep"):
        RunRequest.from_cli(experiment="pi", rig=str(path), lockstep=True)
    # Without a clock asked for, the devices' own process picks real time.
    assert RunRequest.from_cli(experiment="pi", rig=str(path)).lockstep is False
    assert RunRequest.from_cli(experiment="pi", devices="process").lockstep is False
    with pytest.raises(ConfigError, match=r"--devices = 'process' with --lockstep"):
        RunRequest.from_cli(experiment="pi", devices="process", lockstep=True)
    # --devices inprocess puts a process profile back in one process, lockstep allowed.
    req = RunRequest.from_cli(experiment="pi", rig=str(path), devices="inprocess", lockstep=True)
    assert req.lockstep and isinstance(req.rig.backend, MockConfig)
    assert req.rig.backend.devices == "inprocess"


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--devices", "process", "--lockstep"], "--devices = 'process' with --lockstep"),
        (["--devices", "thread"], "--devices = 'thread'"),
        (["--devices", "process", "--rig", "rig"],
         "--devices = 'process': only the mock backend"),
    ],
)
def test_cli_devices_errors_are_one_line_exit_2(args: list[str], expected: str) -> None:
    result = CliRunner().invoke(app, ["run", "experiment", "pi", *args])
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and expected in lines[0], result.output


def test_profile_devices_value_is_checked(tmp_path: Path) -> None:
    path = tmp_path / "rig-bad.toml"
    path.write_text(_profile_text(devices='"thread"'), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"backend.devices = 'thread'"):
        load_rig(str(path))
    prof, _ = _profile(tmp_path, serial_link='"memory"')
    with pytest.raises(ConfigError, match=r"serial_link = 'memory' cannot cross processes"):
        ProcessMockBackend(prof, RealtimeClock(), None)


def test_the_child_ends_when_its_parent_dies(tmp_path: Path) -> None:
    _, path = _profile(tmp_path)
    script = (
        "import os\n"
        "from rig.clock import RealtimeClock\n"
        "from rig.config import load_rig\n"
        "from rig.hal import make_backend\n"
        "prof, _ = load_rig(" + repr(str(path)) + ")\n"
        "b = make_backend(prof, RealtimeClock(), None)\n"
        "b.open()\n"
        "print(b.devices.pid, flush=True)\n"
        "os.kill(os.getpid(), 9)\n"  # no close(), no atexit: as if the parent were killed
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120, check=False)
    assert out.returncode == -signal.SIGKILL, out.stderr
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 20.0
    while not _gone(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _gone(pid), f"device process {pid} outlived its parent"


def _device_children(parent: int) -> list[int]:
    """Pids of the processes ``parent`` started with multiprocessing's spawn."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmdline = (d / "cmdline").read_bytes()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == parent and b"spawn_main" in cmdline:
            pids.append(int(d.name))
    return pids


def _telemetry_rows(out: Path) -> int:
    from rig.telemetry.ipc import read_arrow_stream

    for p in out.glob("*/telemetry.arrows"):
        try:
            return int(read_arrow_stream(p).table.num_rows)
        except Exception:  # noqa: BLE001 - the stream may not have its first batch yet
            return 0
    return 0


def test_ctrl_c_runs_the_safe_stop_with_the_devices_answering_and_ends_the_child(
        tmp_path: Path) -> None:
    """Ctrl-C at a terminal reaches the whole process group: the child ignores it, the run
    stops safely (the devices still answer), and the child ends with the run."""
    _, path = _profile(tmp_path)
    out = tmp_path / "logs"
    cmd = [sys.executable, "-c", "from rig.cli import main; main()", "jog", "--rig", str(path),
           "--rate", "5", "--for", "60", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=tmp_path, start_new_session=True)
    try:
        deadline = time.monotonic() + 120.0
        while _telemetry_rows(out) < 500 and time.monotonic() < deadline:  # ~1 s of the loop
            assert proc.poll() is None, proc.communicate()[0]
            time.sleep(0.1)
        children = _device_children(proc.pid)
        assert len(children) == 1, children
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole group
        text, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "Traceback" not in text, text
    m = json.loads(next(out.glob("*/manifest.json")).read_text())
    assert m["outcome"] == "aborted" and m["reason"] == "operator: SIGINT", m["reason"]
    assert [p["phase"] for p in m["phases"]][-2:] == ["SAFE_STOP", "DONE"]
    assert _gone(children[0])


def test_a_failure_on_a_child_thread_is_the_parents_reason() -> None:
    """The protocol of a failure, both ends in this process: the child's status word and its
    message on the pipe become the parent's HardwareError, at the first check, once."""
    import multiprocessing

    from rig.errors import HardwareError
    from rig.hal.mock_backend import mock_params

    ctx = multiprocessing.get_context("spawn")
    parent_end, child_end = ctx.Pipe(duplex=True)
    block = ctx.RawArray("d", mock_process._BLOCK_LEN)
    prof, _ = load_rig("mock")
    args = mock_process._ChildArgs(params=mock_params(prof), seed=0, serial_link="socket",
                                   host_group="239.255.0.2", device_group="239.255.0.3", port=1,
                                   epoch_s=0.0, parent_pid=os.getpid())
    child = mock_process._Child(args, child_end, block)
    dev = mock_process.DeviceProcess(mock_params(prof), seed=0, clock=RealtimeClock())
    dev._block, dev._conn = block, parent_end
    try:
        dev.check()  # running: nothing to say
        child.fail("advance thread: FloatingPointError: overflow")
        child.fail("a second failure is not sent")
        with pytest.raises(HardwareError, match="advance thread: FloatingPointError: overflow"):
            dev.check()
        with pytest.raises(HardwareError, match="advance thread"):  # latched
            dev.check()
    finally:
        parent_end.close()
        child_end.close()


def test_a_ctrl_c_while_the_child_starts_does_not_end_it(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A terminal's Ctrl-C reaches the child too, also while its interpreter still imports
    (before :func:`child_main` ignores it): the child starts with SIGINT and SIGTERM ignored,
    so the run ends as the operator asked (the parent's handler got the signal: the safe stop,
    "operator: SIGINT"), not with "ended before it was ready"."""
    from rig.hal.mock_backend import mock_params

    real_wait = mock_process.DeviceProcess._wait_ready
    sent: list[int] = []

    def wait_ready(self: mock_process.DeviceProcess) -> dict[str, Any]:
        assert self.pid is not None
        for sig in (signal.SIGINT, signal.SIGTERM):  # right after the spawn: still importing
            os.kill(self.pid, sig)
            sent.append(sig)
        return real_wait(self)

    monkeypatch.setattr(mock_process.DeviceProcess, "_wait_ready", wait_ready)
    got: list[int] = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
    prof, _ = load_rig("mock")
    dev = mock_process.DeviceProcess(mock_params(prof), seed=0, clock=RealtimeClock())
    try:
        dev.start()
        assert sent == [signal.SIGINT, signal.SIGTERM]
        dev.check_alive()  # still running
        os.kill(os.getpid(), signal.SIGINT)  # this process's handler is its own again
        assert got == [signal.SIGINT]
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    finally:
        signal.signal(signal.SIGINT, old)
        dev.close()
    assert dev.exitcode == 0


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to choose from")
def test_the_child_keeps_off_the_loops_cpu_and_never_preempts_on_wake_up() -> None:
    from rig.hal.mock_backend import mock_params

    cpu = min(os.sched_getaffinity(0))
    prof, _ = load_rig("mock")
    dev = mock_process.DeviceProcess(mock_params(prof), seed=0, clock=RealtimeClock(),
                                     loop_cpu=cpu)
    try:
        dev.start()
        tasks = list(Path(f"/proc/{dev.pid}/task").iterdir())
        assert len(tasks) >= 2  # its main thread and the I/O thread
        policies = []
        for task in tasks:
            allowed = os.sched_getaffinity(int(task.name))
            assert cpu not in allowed and allowed == os.sched_getaffinity(0) - {cpu}
            policies.append(os.sched_getscheduler(int(task.name)))
        # The I/O thread real time where granted (as root), every other thread SCHED_BATCH.
        fifo = policies.count(os.SCHED_FIFO)
        assert fifo == (1 if dev.io_scheduling == "SCHED_FIFO 1" else 0)
        assert policies.count(os.SCHED_BATCH) == len(tasks) - fifo
    finally:
        dev.close()
    assert os.sched_getaffinity(0) >= {cpu}  # this process is left as it was
    assert os.sched_getscheduler(0) != os.SCHED_BATCH


def _in_a_thread(fn: Any) -> Any:
    """``fn()`` on a new thread (its scheduling is the thread's own), its result."""
    out: list[Any] = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join()
    return out[0]


def test_the_io_thread_asks_for_real_time_and_says_what_it_got(
        monkeypatch: pytest.MonkeyPatch) -> None:
    def check() -> tuple[str, int, int]:
        text = mock_process._io_scheduling()
        return text, os.sched_getscheduler(0), os.sched_getparam(0).sched_priority

    text, policy, priority = _in_a_thread(check)
    if text == "SCHED_FIFO 1":
        assert policy == os.SCHED_FIFO and priority == 1
    else:
        assert "SCHED_FIFO 1 not granted" in text and policy != os.SCHED_FIFO

    def refuse(pid: int, policy: int, param: Any) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    text, policy, priority = _in_a_thread(check)
    assert text == "SCHED_OTHER (SCHED_FIFO 1 not granted: Operation not permitted)"
    assert policy == os.SCHED_OTHER
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the test's own thread untouched


def test_a_run_says_when_the_devices_io_thread_got_no_real_time(
        tmp_path: Path, children: list[Any], monkeypatch: pytest.MonkeyPatch) -> None:
    refused = "SCHED_BATCH (SCHED_FIFO 1 not granted: Operation not permitted)"
    wait_ready = mock_process.DeviceProcess._wait_ready

    def as_if_refused(self: mock_process.DeviceProcess) -> dict[str, Any]:
        return {**wait_ready(self), "io": refused}

    monkeypatch.setattr(mock_process.DeviceProcess, "_wait_ready", as_if_refused)
    prof, path = _profile(tmp_path)
    lines: list[str] = []
    plan = JogPlan.from_options(prof, to_deg=None, by_deg=None, rate_deg_s=5.0, for_s=0.3)
    r = run_procedure(Jog(plan), prof, path, out=tmp_path / "logs", echo=lines.append,
                      lockstep=False)
    assert r.outcome == "completed", r.reason
    m = json.loads((r.run_dir / "manifest.json").read_text())
    assert m["backend_details"]["devices_io"] == refused
    note = [ln for ln in lines if "devices' I/O thread" in ln]
    assert len(note) == 1 and refused in note[0] and "docs/performance-notes.md" in note[0]
