"""Loop timing in real time on the mock backend.

Part 1 (``--part run``): ``rig run experiment pi --controller dsr --realtime`` with a 60 s profile;
prints tick lateness p50/p99/max, compute time per tick and overruns (goals: p99 lateness
≤ 100 µs, compute ≤ 10 % of the period, no overruns).

Part 2 (``--part rates``): the highest loop rate the mock sustains without overruns (goal
≥ 2 kHz): the whole tick (mock advance ahead of the deadline, drivers, estimator, DSR step,
telemetry push) at increasing rates for a few seconds each, with the rotor held at speed. The
encoder's reply timeout is set to a quarter of the period (the profile's 1 ms is two periods at
2 kHz), and the loop's spin keeps the profile's share of the period (``--spin`` sets it), as one
would configure a rig for such a rate.

Next to each figure, the machine's floor: the same loop (same clock, same wait, same
scheduling) with an empty tick, for as long; and on a virtual machine the vCPU time its host
took away meanwhile (``steal`` in ``/proc/stat``). Whatever the floor shows (stalls of the machine
itself: a virtual machine's vCPU descheduled by its host, kernel work) no program running on it
can beat; the difference is the mock's and the loop's own.

Part 2 also tells each overrun's cause. Between two tick starts the loop thread's CPU clock
(``time.thread_time``, which a KVM guest's steal clock keeps from advancing while the host runs
something else on the vCPU) falls behind the wall clock only when the thread did not run. That is
the host's doing if the guest switched to no other task meanwhile: the thread's context switch
counts (``getrusage``) did not move, so it neither slept nor was preempted. When the thread slept
(the loop sleeps until ``spin_s`` before each deadline), the guest's share of the time between
the two starts is what the thread ran, what it waited in the run queue behind the guest's other
tasks (``/proc/thread-self/schedstat``) and the sleep the loop asked for; the rest is the
wake-up coming late while the guest had nothing else to run on that CPU (traced with ``perf``:
the sleep's timer expiring 0.2-1.1 ms after its time, the CPU idle in between; docs/
performance-notes.md, "Late wake-ups, traced") or stolen time. This needs one wait per tick, so
it is used with the devices in their own process and in the floor (in the loop's process the
clock waits twice, around the mock's advance). An overrun is **the host's** when, without the
host's time, the tick would have started less than a period late; the others are the tick's
own. The three reads cost about 3 µs a tick, in the full tick and in the floor alike.

Part 3 (``--part kernel``, with the devices in their own process): what the kernel alone costs
the control thread. The same loop and devices' process as part 2, but a tick that only replays
the drivers' system calls (found with ``strace`` on a real tick: the CAN socket drained, the
encoder's and, at the ESC's poll rate, the ESC's reply read, the set point sent, the next
requests written) on their own descriptors with the bytes they send, and no Python of the
drivers, the law or the telemetry; each call timed. Next to it the full tick of part 2. What
the replay costs is the floor of this machine's prices for the system calls, below which no
Python on top can bring the tick.

    python benchmarks/bench_loop.py                 # parts 1 and 2
    python benchmarks/bench_loop.py --part rates --seconds 5
    python benchmarks/bench_loop.py --part rates --priority 50   # ask for SCHED_FIFO 50
    python benchmarks/bench_loop.py --part rates --devices process --cpu 0  # loop on CPU 0
    python benchmarks/bench_loop.py --devices both  # the devices in their own process too
    python benchmarks/bench_loop.py --part rates --explain  # each overrun, and whose it is
    python benchmarks/bench_loop.py --part kernel --rates 500,2000 --seconds 60

``--devices`` (``inprocess``, ``process`` or ``both``): where the mock's simulators and plant
run (``[backend] devices``). In process, the loop's thread does only what it does on the rig
(the drivers on a udp_multicast CAN bus and two socket pairs; :mod:`rig.mock.process`): the
``mock µs`` column is then empty (none of the mock's work is on that thread) and ``child %``
is the CPU the devices' process used meanwhile (user + system, of one core).
"""

from __future__ import annotations

import argparse
import dataclasses
import fcntl
import json
import math
import os
import resource
import sys
import tempfile
import termios
import time
from pathlib import Path

import numpy as np
from can.interfaces.udp_multicast.utils import pack_message

from drivers.amt21 import decode_position_reply, encode_position_request
from drivers.errors import ProtocolError
from drivers.odrive_can import encode_set_input_torque
from drivers.vesc_uart import encode_get_values_selective, encode_set_rpm, erpm_from_rad_s
from rig.clock import RealtimeClock
from rig.config import RigProfile, load_experiment, load_rig
from rig.experiments.estimator import RigEstimator
from rig.experiments.law_adapter import LawAdapter
from rig.experiments.runner import RunRequest, run_request
from rig.hal.base import Command, Measurements
from rig.hal.mock_backend import MockBackend
from rig.hal.mock_process import ProcessMockBackend
from rig.loop import FixedRateLoop, realtime_section
from rig.memory import resident_zeros
from rig.mock.process_can import LoopbackCanBus
from rig.telemetry.ring import TelemetryRing

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import steal_s  # noqa: E402

SPIN_S: float | None = None
EXPLAIN = False
PRIORITY: int | None = None
CPU: int | None = None


class RunClock:
    """The loop thread's CPU time, run-queue wait and context switches at every tick's start
    (preallocated)."""

    def __init__(self, capacity: int) -> None:
        self.wall = resident_zeros(capacity)  # mapped now, not in a tick (rig.memory)
        self.cpu = resident_zeros(capacity)
        self.delay = resident_zeros(capacity)
        self.switches = resident_zeros(capacity)
        self.n = 0
        self._schedstat: int | None = None  # the loop thread's own, opened on its first mark

    def mark(self, t_start: float) -> None:
        """Record at the start of a tick (``t_start``: the loop's clock)."""
        i = self.n
        if i < self.wall.shape[0]:
            if self._schedstat is None:
                self._schedstat = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
            ru = resource.getrusage(resource.RUSAGE_THREAD)
            self.wall[i] = t_start
            # Not ru_utime + ru_stime: those are scheduler-tick samples (4 ms steps here).
            self.cpu[i] = time.thread_time()
            # schedstat: run time, time runnable but waiting for the CPU (ns), slices.
            self.delay[i] = int(os.pread(self._schedstat, 80, 0).split()[1]) * 1e-9
            self.switches[i] = ru.ru_nvcsw + ru.ru_nivcsw
        self.n = i + 1

    def close(self) -> None:
        if self._schedstat is not None:
            os.close(self._schedstat)
            self._schedstat = None

    def host_overruns(self, late_s: np.ndarray, compute_s: np.ndarray, period: float,
                      spin_s: float, one_wait: bool, what: str = "tick") -> int:
        """Overruns that the host's time alone explains (see the module docstring).

        ``late_s[i]`` and ``compute_s[i]`` must be the lateness and compute time of the tick
        marked ``i``; ``spin_s`` the loop's busy-wait; ``one_wait``: the clock waits once per
        tick (no advance hooks), so the sleep it meant to take is known; ``what``: the loop's
        name in ``--explain``'s lines.
        """
        n = min(self.n, late_s.shape[0])
        count = 0
        for i in np.nonzero(late_s[1:n] > period)[0] + 1:
            wall = self.wall[i] - self.wall[i - 1]
            ran = self.cpu[i] - self.cpu[i - 1]
            waited = asked = math.nan
            if self.switches[i] == self.switches[i - 1]:
                host = wall - ran  # it never left the CPU, yet did not run: the host's
            elif one_wait:
                # It slept: the guest's share is what the thread ran, what it waited for the
                # CPU behind the guest's other tasks, and the sleep the loop asked for (until
                # the deadline less the spin). The rest is a wake-up that came late while the
                # guest had nothing else to run there (a trace with perf: the timer's expiry
                # 0.2-1.1 ms after its time, the CPU idle in between), or stolen time.
                waited = self.delay[i] - self.delay[i - 1]
                asked = max(0.0, (self.wall[i] - late_s[i]) - spin_s
                            - (self.wall[i - 1] + compute_s[i - 1]))
                host = wall - ran - waited - asked
            else:  # the guest ran another task, or slept twice: not provably the host's
                host = math.nan
            verdict = "host" if late_s[i] - host <= period else "own"
            count += verdict == "host"
            if EXPLAIN:
                print(f"    {what}: overrun at tick {i}: late {late_s[i] * 1e6:.0f} µs; since "
                      f"the last start {wall * 1e6:.0f} µs: ran {ran * 1e6:.0f}, waited for the "
                      f"CPU {waited * 1e6:.0f}, asked to sleep {asked * 1e6:.0f} (the tick "
                      f"before computed {compute_s[i - 1] * 1e6:.0f}), the rest "
                      f"{host * 1e6:.0f}: "
                      f"{verdict}")
        return count


def floor(rate: float, seconds: float, spin_s: float, priority: int,
          spin_fallback_s: float | None = None) -> dict[str, float]:
    """The loop with an empty tick: what the machine alone does to lateness and overruns."""
    clock = RealtimeClock.for_loop(rate, spin_s=spin_s)
    n = int(rate * seconds)
    loop = FixedRateLoop(clock, rate, stats_capacity=n + 10)
    marks = RunClock(n + 10)

    def tick(k: int, deadline: float, t_start: float) -> bool:
        marks.mark(t_start)
        return True

    with realtime_section(priority, CPU, enabled=True) as grant:
        clock.spin_s = grant.spin_s(spin_s, spin_fallback_s)  # as rig run does
        loop.run(tick, max_ticks=n)
    marks.close()
    out = loop.stats.summary()
    out["host_overruns"] = float(marks.host_overruns(
        loop.stats.late_s, loop.stats.compute_s, 1.0 / rate, clock.spin_s, one_wait=True,
        what=f"floor {rate:g} Hz"))
    return out


def part_run(duration_s: float, devices: str = "inprocess") -> None:
    out = Path(tempfile.mkdtemp(prefix="bench-loop-"))
    req = RunRequest.from_cli(
        experiment="pi", controller="dsr", rig="mock", backend=None, lockstep=False,
        duration=duration_s, seed=0, out=out, view=False, serve=False, bind="127.0.0.1",
        faults=[], devices=devices,
    )
    if CPU is not None:  # the loop pinned there; the devices' process keeps off it
        loop = req.rig.loop.model_copy(update={"cpu": CPU})
        req = dataclasses.replace(req, rig=req.rig.model_copy(update={"loop": loop}))
    stolen = steal_s()
    res = run_request(req, echo=lambda s: None)[0]
    stolen = steal_s() - stolen
    manifest = json.loads((res.run_dir / "manifest.json").read_text())
    m = manifest["metrics"]
    period = 1.0 / req.rig.loop.rate_hz
    io = manifest.get("backend_details", {}).get("devices_io")
    print(f"real-time mock run, pi/dsr, devices {devices}, profile {duration_s:g} s, "
          f"{req.rig.loop.rate_hz:g} Hz, loop "
          f"{'not pinned' if CPU is None else f'on CPU {CPU}'}"
          f"{'' if io is None else f', devices I/O thread {io}'} "
          f"(outcome: {res.outcome}{'' if res.reason is None else ', ' + res.reason})")
    print("  loop: " + "; ".join(n for n in manifest.get("realtime", [])
                                 if "SCHED_FIFO" in n or "busy-waiting" in n))
    print(f"  whole run ({m.get('late_p50_s') is not None and 'all phases'}):")
    print(f"  tick lateness  p50 {m['late_p50_s'] * 1e6:8.1f} µs   p99 {m['late_p99_s'] * 1e6:8.1f}"
          f" µs   max {m['late_max_s'] * 1e6:8.1f} µs   (goal p99 ≤ 100 µs)")
    print(f"  compute/tick   p50 {m['compute_p50_s'] * 1e6:8.1f} µs   p99 "
          f"{m['compute_p99_s'] * 1e6:8.1f} µs   max {m['compute_max_s'] * 1e6:8.1f} µs   "
          f"= {m['compute_p50_s'] / period:.1%} / {m['compute_p99_s'] / period:.1%} of the "
          "period (goal ≤ 10 %)")
    print(f"  overruns {m['overruns']:.0f} (goal 0); the host stole {stolen * 1e3:.0f} ms of vCPU "
          "time meanwhile (both vCPUs, the whole run)")
    stolen = steal_s()
    f = floor(req.rig.loop.rate_hz, duration_s, req.rig.loop.spin_s,
              req.rig.loop.realtime_priority, req.rig.loop.spin_fallback_s)
    stolen = steal_s() - stolen
    print(f"  machine floor, empty tick, {duration_s:g} s: lateness p99 "
          f"{f['late_p99_s'] * 1e6:.1f} µs, max {f['late_max_s'] * 1e6:.1f} µs, "
          f"{f['overruns']:.0f} overruns; host steal {stolen * 1e3:.0f} ms")


def _child_cpu_s(pid: int | None) -> float:
    """User + system CPU seconds of process ``pid`` so far (``/proc/PID/stat``; 0 if gone)."""
    if pid is None:
        return 0.0
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rate_profile(rate: float, devices: str) -> RigProfile:
    """The mock rig profile for a run at ``rate`` (see part 2 in the module docstring)."""
    rig, _ = load_rig("mock")
    # Only what the profile sets, plus the changes: a full dump would make the mock's defaults
    # explicit and override what the backend derives from the profile (e.g. its tick).
    data = rig.model_dump(exclude_unset=True)
    for section in ("loop", "esc", "drive", "encoder"):
        data.setdefault(section, {})
    data["loop"]["rate_hz"] = rate
    data["esc"]["poll_rate_hz"] = 50.0
    data["drive"]["stale_after_s"] = max(3.0 / rate, 0.003)
    # The wait for an encoder reply still on its way: at most a quarter of the period (the
    # profile's 1 ms is two periods at 2 kHz); a reply later than that is a missed reading.
    data["encoder"]["timeout_s"] = min(rig.encoder.timeout_s, 0.25 / rate)
    if PRIORITY is not None:
        data["loop"]["realtime_priority"] = PRIORITY
    if CPU is not None:  # the loop pinned there; the devices' process keeps off it
        data["loop"]["cpu"] = CPU
    # The profile's spin keeps its share of the period (0.3 ms of rig-mock.toml's 2 ms: 75 µs at
    # 2 kHz; a real-time loop busy the whole period starves the other tasks on its CPU, and the
    # kernel then gives them 50 ms at once, a stall of 50 ms: 53.8 ms at 2 kHz with 0.3 ms);
    # without real time its fallback (the whole period), as rig run does. At most the whole
    # period; half of it under SCHED_FIFO (the profile's rule).
    priority = data["loop"].get("realtime_priority", rig.loop.realtime_priority)
    spin_max = (0.5 if priority > 0 else 1.0) / rate
    share = rig.loop.rate_hz / rate
    data["loop"]["spin_s"] = min(rig.loop.spin_s * share if SPIN_S is None else SPIN_S, spin_max)
    fallback = rig.loop.spin_fallback_s
    data["loop"]["spin_fallback_s"] = (None if SPIN_S is not None or fallback is None
                                       else min(fallback * share, 1.0 / rate))
    data["backend"] = dict(data.get("backend") or {"kind": "mock"})
    data["backend"]["plant"] = dict(data["backend"].get("plant") or {})
    data["backend"]["plant"]["initial"] = {"gamma_rad": 3.0, "omega_rad_s": 419.0}
    data["backend"]["devices"] = devices
    return type(rig).model_validate(data)


def _one_rate(rate: float, seconds: float, devices: str = "inprocess",
              with_floor: bool = True) -> dict[str, float]:
    exp, _ = load_experiment("pi")
    rig = _rate_profile(rate, devices)
    clock = RealtimeClock.for_loop(rate, spin_s=rig.loop.spin_s)
    backend: MockBackend | ProcessMockBackend = (
        ProcessMockBackend(rig, clock, None) if devices == "process"
        else MockBackend(rig, clock, None))
    backend.open()
    backend.configure()
    backend.arm()
    law = LawAdapter("dsr", rig, exp)
    est = RigEstimator(rig.cmg.J_Ws, rig.cmg.J_Ts, rig.cmg.J_Tt, rig.cmg.J_Tg, 1.0 / rate)
    ring = TelemetryRing([f"c{i}" for i in range(35)], int(rate * (seconds + 5)))
    row = np.zeros(35)
    meas = Measurements()
    cmd = Command(rotor_mode="speed", rotor_speed_rad_s=419.0)
    n_ticks = int(seconds * rate)
    warm = int(0.5 * rate)
    # The warm-up and the measured run on loops of their own: the measured one's time line
    # starts after the bookkeeping between them (reading /proc), which would otherwise make its
    # first tick late (half a period and more at 2 kHz: an overrun that is the benchmark's).
    loop = FixedRateLoop(clock, rate, stats_capacity=warm + 10)
    measured = FixedRateLoop(clock, rate, stats_capacity=n_ticks + 10)
    marks = RunClock(n_ticks + 10)
    marking = [False]

    def tick(k: int, deadline: float, t_start: float) -> bool:
        if marking[0]:  # one mark per tick of the measured run, as in its stats
            marks.mark(t_start)
        backend.read(meas)
        if marking[0]:  # the law from the measured run's first tick (k counts from 0 there)
            e = est.update(meas.gamma, meas.gamma_dot, meas.Omega)
            law.step(k / rate, meas.gamma, meas.gamma_dot, meas.Omega)
            cmd.gimbal_torque_nm = law.u_cmd
            row[0] = e.M_est
            row[1] = law.u_cmd
        backend.write(cmd)
        backend.service()
        ring.push(row)
        return True

    try:
        with realtime_section(rig.loop.realtime_priority, rig.loop.cpu, enabled=True) as grant:
            clock.spin_s = grant.spin_s(rig.loop.spin_s, rig.loop.spin_fallback_s)
            loop.run(tick, max_ticks=warm)
            pid = backend.devices.pid if isinstance(backend, ProcessMockBackend) \
                and backend.devices is not None else None
            child0 = _child_cpu_s(pid)
            stolen = steal_s()
            marking[0] = True
            measured.run(tick, max_ticks=n_ticks)
            stolen = steal_s() - stolen
            child_s = _child_cpu_s(pid) - child0
        if isinstance(backend, MockBackend):
            mock = backend.mock
            assert mock is not None
            mock_s = mock.time_plant_s + mock.time_devices_s + mock.time_settle_s
            ticks0 = mock.ticks
        else:  # none of the mock's work is on the loop's thread
            mock_s, ticks0 = math.nan, 1
    finally:
        backend.disarm()
        backend.close()
    marks.close()
    out = measured.stats.summary()
    out["host_overruns"] = float(marks.host_overruns(
        measured.stats.late_s, measured.stats.compute_s, 1.0 / rate, clock.spin_s,
        one_wait=isinstance(backend, ProcessMockBackend),  # in process: the mock's hook
        what=f"full tick {rate:g} Hz"))
    # The mock's own work per tick (plant, simulators, serial pump), on the loop's thread
    # before each deadline; not part of the tick's compute time.
    out["mock_s"] = mock_s / max(ticks0, 1)
    out["child_share"] = child_s / seconds if devices == "process" else math.nan
    out["steal_s"] = stolen
    if not with_floor:
        return out
    floor_stolen = steal_s()
    fl = floor(rate, seconds, rig.loop.spin_s, rig.loop.realtime_priority,
               rig.loop.spin_fallback_s)
    out["floor_steal_s"] = steal_s() - floor_stolen
    out["floor_overruns"] = fl["overruns"]
    out["floor_host_overruns"] = fl["host_overruns"]
    out["floor_late_p99_s"] = fl["late_p99_s"]
    return out


#: The system calls of a tick with the devices in their own process, as the drivers make them
#: (``strace`` of a real tick): the CAN socket drained (one ``recv`` a frame and one that finds
#: none), the encoder's reply (``FIONREAD``, ``read``), the set point (``sendto``), the next
#: encoder request (``FIONREAD`` of the input flush, ``write``), and at the ESC's poll rate its
#: reply (``FIONREAD``, ``read``) and its command and poll (``write``).
KERNEL_CALLS = ("recv (a frame)", "recv (none left)", "FIONREAD", "read", "sendto", "write")


class _Replay:
    """Part 3's tick's state: replies awaited and counted, the tick's number.

    (A plain class: a dataclass needs its module in ``sys.modules``, which a benchmark loaded
    by path, as the tests load it, is not.)
    """

    __slots__ = ("enc_last", "enc_pending", "enc_replies", "esc_pending", "esc_replies", "got",
                 "k")

    def __init__(self) -> None:
        self.esc_pending = False
        self.enc_pending = False
        self.k = 0
        self.enc_replies = 0
        self.esc_replies = 0
        self.enc_last = b""
        self.got = b""  # the last serial read's bytes


def _kernel_rate(rate: float, seconds: float) -> dict[str, float]:
    """A tick of nothing but the system calls a real tick makes, against the devices' process.

    The same profile, loop, scheduling and devices as part 2's full tick with ``--devices
    process``; the tick replays the drivers' system calls on their own descriptors, with the
    bytes they send (a zero torque set point, the gimbal's position request, the ESC's speed
    command and poll), and no Python of the drivers, the law or the telemetry around them: what
    the kernel and the devices' process alone cost the control thread at this machine's prices.
    """
    rig = _rate_profile(rate, "process")
    clock = RealtimeClock.for_loop(rate, spin_s=rig.loop.spin_s)
    backend = ProcessMockBackend(rig, clock, None)
    backend.open()
    backend.configure()
    backend.arm()
    n_ticks = int(seconds * rate)
    warm = int(0.5 * rate)
    try:
        od, vesc, enc = backend.odrive, backend.vesc, backend.encoders
        assert od is not None and vesc is not None and enc is not None
        bus = od._bus  # the LoopbackCanBus: its socket and the devices' group
        assert isinstance(bus, LoopbackCanBus)
        sock, dest = bus._sock, bus._dest
        setpoint = pack_message(encode_set_input_torque(od.node_id, 0.0, fw=od.firmware))
        enc_fd = enc._port.fd
        request = encode_position_request(rig.encoder.gimbal_address)
        esc_fd = vesc._port.fd
        esc_frames = (encode_set_rpm(erpm_from_rad_s(419.0, rig.esc.pole_pairs))
                      + encode_get_values_selective(backend.esc_poll_mask))
        poll_every = max(1, round(rate / rig.esc.poll_rate_hz))
        # Whatever the backend's own start left on the serial links (a reply to arm()'s last
        # request) goes first: every reply counted below answers a replayed request.
        clock.sleep_until(clock.now() + 0.05)
        for fd in (enc_fd, esc_fd):
            try:
                while os.read(fd, 4096):
                    pass
            except BlockingIOError:
                pass
        cap = (n_ticks + warm + 10) * 8
        samples = {name: resident_zeros(cap) for name in KERNEL_CALLS}
        count = dict.fromkeys(KERNEL_CALLS, 0)
        per_tick = resident_zeros(n_ticks + warm + 10)
        inq = bytearray(4)
        fionread = termios.FIONREAD
        pc = time.perf_counter
        state = _Replay()

        def timed(name: str, t0: float) -> float:
            t1 = pc()
            samples[name][count[name]] = t1 - t0
            count[name] += 1
            return t1 - t0

        def read_reply(fd: int) -> float:
            """A serial port's reply as the drivers read it (the count, then what is there):
            the bytes in ``state.got`` (empty: none yet); returns the time in the calls."""
            t0 = pc()
            fcntl.ioctl(fd, fionread, inq)
            spent = timed("FIONREAD", t0)
            waiting = int.from_bytes(inq, sys.byteorder)
            state.got = b""
            if waiting:
                t0 = pc()
                state.got = os.read(fd, waiting)
                spent += timed("read", t0)
            return spent

        marks = RunClock(n_ticks + 10)
        marking = [False]

        def tick(k: int, deadline: float, t_start: float) -> bool:
            if marking[0]:  # as part 2's full tick: the same reads, for the same attribution
                marks.mark(t_start)
            spent = 0.0
            while True:  # OdriveCan.poll
                t0 = pc()
                try:
                    sock.recv(4096)
                except BlockingIOError:
                    spent += timed("recv (none left)", t0)
                    break
                spent += timed("recv (a frame)", t0)
            if state.esc_pending:  # VescUart.poll
                spent += read_reply(esc_fd)
                if state.got:
                    state.esc_pending = False
                    state.esc_replies += 1
            if state.enc_pending:  # Amt21Bus.receive_position
                spent += read_reply(enc_fd)
                if state.got:
                    state.enc_last = state.got
                    state.enc_replies += 1
            t0 = pc()  # OdriveCan.set_input_torque
            sock.sendto(setpoint, dest)
            spent += timed("sendto", t0)
            t0 = pc()  # Amt21Bus.send_position_request: the input flush looks first
            fcntl.ioctl(enc_fd, fionread, inq)
            spent += timed("FIONREAD", t0)
            t0 = pc()
            os.write(enc_fd, request)
            spent += timed("write", t0)
            state.enc_pending = True
            i = state.k
            if i % poll_every == 0:  # DriverBackend.write at the ESC's poll rate
                t0 = pc()
                os.write(esc_fd, esc_frames)
                spent += timed("write", t0)
                state.esc_pending = True
            per_tick[i] = spent
            state.k = i + 1
            return True

        loop = FixedRateLoop(clock, rate, stats_capacity=warm + 10)
        measured = FixedRateLoop(clock, rate, stats_capacity=n_ticks + 10)
        with realtime_section(rig.loop.realtime_priority, rig.loop.cpu, enabled=True) as grant:
            clock.spin_s = grant.spin_s(rig.loop.spin_s, rig.loop.spin_fallback_s)
            loop.run(tick, max_ticks=warm)
            first = {name: count[name] for name in KERNEL_CALLS}
            k0 = state.k
            marking[0] = True
            measured.run(tick, max_ticks=n_ticks)
    finally:
        backend.disarm()
        backend.close()
    marks.close()
    out = measured.stats.summary()
    out["host_overruns"] = float(marks.host_overruns(
        measured.stats.late_s, measured.stats.compute_s, 1.0 / rate, clock.spin_s,
        one_wait=True, what=f"system calls alone {rate:g} Hz"))
    for name in KERNEL_CALLS:
        got = samples[name][first[name]:count[name]]
        out[f"{name} p50"] = float(np.median(got)) if got.size else math.nan
        out[f"{name} per tick"] = got.size / n_ticks
    out["syscalls_p50_s"] = float(np.median(per_tick[k0:state.k]))
    # What the devices made of the replayed bytes: the encoder answered the request with a
    # reply whose check bits hold, the ESC answered its poll, the drive's frames came in.
    out["encoder_replies"] = float(state.enc_replies)
    out["esc_replies"] = float(state.esc_replies)
    # (A read can hold two replies, the one before having come late: each must hold.)
    last = state.enc_last
    try:
        for i in range(0, len(last), 2):
            decode_position_reply(last[i:i + 2], rig.encoder.bits)
        out["encoder_reply_valid"] = 1.0 if last and len(last) % 2 == 0 else 0.0
    except ProtocolError:
        out["encoder_reply_valid"] = 0.0
    return out


def part_kernel(rates: list[float], seconds: float) -> None:
    """The tick's system calls alone against the full tick, devices in their own process."""
    print(f"the control thread's system calls alone (the drivers' calls replayed on their "
          f"descriptors, no Python around them) against the full tick, {seconds:g} s each, "
          "devices in their own process")
    for rate in rates:
        period = 1.0 / rate
        k = _kernel_rate(rate, seconds)
        full = _one_rate(rate, seconds, "process", with_floor=False)
        print(f"  {rate:g} Hz; 3 % of the period (issue 19's goal for the compute p50, at 500 Hz) "
              f"is {0.03 * period * 1e6:.0f} µs; each call's median × calls a tick:")
        print("    " + "; ".join(f"{name} {k[name + ' p50'] * 1e6:.1f} µs × "
                                  f"{k[name + ' per tick']:.2f}" for name in KERNEL_CALLS))
        print(f"    {'':34} {'compute p50 µs':>15} {'of the period':>14} {'of 3 %':>8}")
        for what, c in (("system calls alone, in the calls", k["syscalls_p50_s"]),
                        ("system calls alone, the tick", k["compute_p50_s"]),
                        ("full tick (drivers, law, ring)", full["compute_p50_s"])):
            print(f"    {what:34} {c * 1e6:15.1f} {c / period:14.1%} "
                  f"{c / (0.03 * period):7.2f}×")
        print(f"    the system calls' share of the full tick: "
              f"{k['compute_p50_s'] / full['compute_p50_s']:.0%}; overruns (the host's / the "
              f"tick's own): system calls alone {k['overruns']:.0f} ({k['host_overruns']:.0f} / "
              f"{k['overruns'] - k['host_overruns']:.0f}), full tick {full['overruns']:.0f} "
              f"({full['host_overruns']:.0f} / {full['overruns'] - full['host_overruns']:.0f})")


def part_rates(rates: list[float], seconds: float, devices: str = "inprocess") -> None:
    print(f"highest sustained rate: the full tick for {seconds:g} s per rate, rotor at speed, "
          f"devices {devices}")
    print(f"{'rate Hz':>8} {'overruns':>9} {'host':>5} {'own':>4} {'floor':>6} {'host':>5} "
          f"{'late p50 µs':>12} {'late p99 µs':>12} {'max µs':>8} {'floor':>6} "
          f"{'compute p50 µs':>15} {'compute p99 µs':>15} "
          f"{'mock µs':>8} {'busy/period':>12} {'child %':>8} {'steal ms':>9} {'floor':>6}")
    clean: list[float] = []
    clean_own: list[float] = []
    for rate in rates:
        s = _one_rate(rate, seconds, devices)
        own = s["overruns"] - s["host_overruns"]
        if s["overruns"] == 0:
            clean.append(rate)
        if own == 0:
            clean_own.append(rate)
        print(f"{rate:8.0f} {s['overruns']:9.0f} {s['host_overruns']:5.0f} {own:4.0f} "
              f"{s['floor_overruns']:6.0f} {s['floor_host_overruns']:5.0f} "
              f"{s['late_p50_s'] * 1e6:12.1f} {s['late_p99_s'] * 1e6:12.1f} "
              f"{s['late_max_s'] * 1e6:8.0f} {s['floor_late_p99_s'] * 1e6:6.1f} "
              f"{s['compute_p50_s'] * 1e6:15.1f} {s['compute_p99_s'] * 1e6:15.1f} "
              f"{s['mock_s'] * 1e6:8.1f} "
              f"{(s['compute_p50_s'] + np.nan_to_num(s['mock_s'])) * rate:12.1%} "
              f"{s['child_share'] * 100:8.1f} "
              f"{s['steal_s'] * 1e3:9.0f} {s['floor_steal_s'] * 1e3:6.0f}")
    def hz(rs: list[float]) -> str:
        return ", ".join(f"{r:g}" for r in rs) + " Hz" if rs else "none"

    print(f"rates without overruns: {hz(clean)} (goal: up to ≥ 2000 Hz)")
    print(f"rates without overruns of their own: {hz(clean_own)}")
    print("host: overruns the host's time alone explains (the loop thread got no CPU, and the "
          "guest ran nothing else; module docstring); own: the rest. floor: the same loop with "
          "an empty tick, as long; mock: the mock's work per tick (plant, simulators, serial), "
          "done before each deadline; busy: (compute p50 + mock) / period; steal: vCPU time the "
          "host took (both vCPUs), during the rate and its floor")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--part", choices=["run", "rates", "kernel", "all"], default="all")
    ap.add_argument("--duration", type=float, default=60.0, help="profile length of part 1, s")
    ap.add_argument("--seconds", type=float, default=5.0, help="seconds per rate in part 2")
    ap.add_argument("--rates", default="500,1000,2000,2500,4000,5000")
    ap.add_argument("--spin", type=float, default=None,
                    help="loop.spin_s for part 2 (default: the rig profile's)")
    ap.add_argument("--priority", type=int, default=None,
                    help="loop.realtime_priority for part 2 (default: the rig profile's)")
    ap.add_argument("--cpu", type=int, default=None,
                    help="loop.cpu for both parts and their floors: the loop pinned to that "
                         "CPU (the devices' process then keeps off it); default: not pinned")
    ap.add_argument("--devices", choices=["inprocess", "process", "both"], default="inprocess",
                    help="the mock's devices in the loop's process, in their own, or both "
                         "one after the other")
    ap.add_argument("--explain", action="store_true",
                    help="part 2: print each overrun's figures and whose it is (host or own)")
    args = ap.parse_args()
    global SPIN_S, PRIORITY, CPU, EXPLAIN
    EXPLAIN = args.explain
    SPIN_S = args.spin
    PRIORITY = args.priority
    CPU = args.cpu
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; "
          f"python {sys.version.split()[0]}")
    modes = ["inprocess", "process"] if args.devices == "both" else [args.devices]
    for devices in modes:
        if args.part in ("run", "all"):
            part_run(args.duration, devices)
    for devices in modes:
        if args.part in ("rates", "all"):
            part_rates([float(r) for r in args.rates.split(",")], args.seconds, devices)
    if args.part == "kernel":
        part_kernel([float(r) for r in args.rates.split(",")], args.seconds)


if __name__ == "__main__":
    main()
