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

    python benchmarks/bench_loop.py                 # both parts
    python benchmarks/bench_loop.py --part rates --seconds 5
    python benchmarks/bench_loop.py --part rates --priority 50   # ask for SCHED_FIFO 50
    python benchmarks/bench_loop.py --part rates --devices process --cpu 0  # loop on CPU 0
    python benchmarks/bench_loop.py --devices both  # the devices in their own process too
    python benchmarks/bench_loop.py --part rates --explain  # each overrun, and whose it is

``--devices`` (``inprocess``, ``process`` or ``both``): where the mock's simulators and plant
run (``[backend] devices``). In process, the loop's thread does only what it does on the rig
(the drivers on a udp_multicast CAN bus and two socket pairs; :mod:`rig.mock.process`): the
``mock µs`` column is then empty (none of the mock's work is on that thread) and ``child %``
is the CPU the devices' process used meanwhile (user + system, of one core).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rig.clock import RealtimeClock
from rig.config import load_experiment, load_rig
from rig.experiments.estimator import RigEstimator
from rig.experiments.law_adapter import LawAdapter
from rig.experiments.runner import RunRequest, run_request
from rig.hal.base import Command, Measurements
from rig.hal.mock_backend import MockBackend
from rig.hal.mock_process import ProcessMockBackend
from rig.loop import FixedRateLoop, realtime_section
from rig.memory import resident_zeros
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


def _one_rate(rate: float, seconds: float, devices: str = "inprocess") -> dict[str, float]:
    exp, _ = load_experiment("pi")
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
    rig = type(rig).model_validate(data)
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
    floor_stolen = steal_s()
    fl = floor(rate, seconds, rig.loop.spin_s, rig.loop.realtime_priority,
               rig.loop.spin_fallback_s)
    out["floor_steal_s"] = steal_s() - floor_stolen
    out["floor_overruns"] = fl["overruns"]
    out["floor_host_overruns"] = fl["host_overruns"]
    out["floor_late_p99_s"] = fl["late_p99_s"]
    return out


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
    ap.add_argument("--part", choices=["run", "rates", "all"], default="all")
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


if __name__ == "__main__":
    main()
