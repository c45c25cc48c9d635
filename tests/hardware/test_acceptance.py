"""Acceptance on the rig named by ``--rig``: the checklist before the first experiment.

Run with ``pytest --hardware --rig PROFILE tests/hardware`` at the rig (each test says what it
is about to move and waits for a ``y``; ``--yes`` does not wait). Without ``--hardware`` they
run on the mock (``--rig mock``, the default: CI runs them). The backend is built as
``rig check`` and ``rig run`` build it: the profile's ``[backend]``, a lockstep clock for the
mock and the loop's real-time clock otherwise.

The checklist: the preflight passes and every sample is fresh (nothing armed); each device
answers with its firmware; the ODrive's watchdog idles the axis when setpoints stop; the VESC's
timeout releases the rotor to coast; the encoder and the drive agree on a jog; a safe stop from
every phase of a procedure, and from the moment profile of the `pi` experiment, ends with the
gimbal torque zero and the rotor spun down.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from rig.clock import Clock, LockstepClock, RealtimeClock
from rig.config import RigProfile
from rig.experiments.phases import PhaseHandler, RunContext
from rig.experiments.states import Fail, Phase
from rig.hal import Backend, Command, Measurements, make_backend
from rig.loop import FixedRateLoop

pytestmark = pytest.mark.hardware

TICKS = 50
#: How long the samples may take to arrive after configure (the session's arming timeout).
WARM_UP_S = 2.0


@dataclass
class OpenRig:
    """An opened backend and the clock it runs on."""

    backend: Backend
    clock: Clock


@pytest.fixture
def rig(rig_profile: RigProfile) -> Iterator[OpenRig]:
    """The backend the profile names, opened; closed afterwards."""
    loop = rig_profile.loop
    clock: Clock = (LockstepClock() if rig_profile.backend_kind == "mock"
                    else RealtimeClock.for_loop(loop.rate_hz, spin_s=loop.spin_s))
    backend = make_backend(rig_profile, clock, None)
    backend.open()
    try:
        yield OpenRig(backend, clock)
    finally:
        backend.close()


def _failed_checks(backend: Backend) -> list[str]:
    return [f"{r.device} {r.check}: {r.detail}" for r in backend.preflight() if not r.ok]


def _stale(m: Measurements, profile: RigProfile) -> list[str]:
    """What in ``m`` is not fresh: ages beyond the profile's limits, failed reads, lost links."""
    period_s = 1.0 / profile.loop.rate_hz
    limits = [
        # The encoder is asked at the end of every tick and read at the start of the next: its
        # reading must answer the last request (sampled about a period ago, counted from the
        # request), not an older one.
        ("encoder", m.age_encoder_s, 2.0 * period_s),
        ("drive estimates", m.age_drive_s, profile.drive.stale_after_s),
        ("drive heartbeat", m.age_heartbeat_s, profile.drive.heartbeat_lost_s),
        ("ESC values", m.age_esc_s, profile.esc.stale_after_s),
    ]
    out = [f"{name} {age * 1e3:.1f} ms old (limit {limit * 1e3:.1f} ms)"
           for name, age, limit in limits if not age <= limit]
    if not m.encoder_ok:
        out.append(f"encoder read failed ({m.encoder_errors} in a row: {m.link_error})")
    if not (m.drive_link_ok and m.esc_link_ok):
        out.append(f"link lost: {m.link_error}")
    return out


def test_preflight_passes(rig: OpenRig) -> None:
    assert _failed_checks(rig.backend) == []


def test_measurements_are_fresh_without_arming(rig: OpenRig, rig_profile: RigProfile) -> None:
    """50 ticks of reads after open, preflight and configure, each with every sample fresh.

    Each tick reads and then writes the zero command (no gimbal torque to the idle drive, rotor
    coasting), as the loop does: the write asks the encoder for the next reading and polls the
    ESC at its poll rate.
    """
    backend = rig.backend
    assert _failed_checks(backend) == []
    backend.configure()
    m = Measurements()
    cmd = Command()
    stale: list[list[str]] = []

    def tick(k: int, deadline: float, t_start: float) -> bool:
        backend.read(m)
        backend.write(cmd)
        backend.service()
        stale.append(_stale(m, rig_profile))
        return True

    def until_fresh(k: int, deadline: float, t_start: float) -> bool:
        tick(k, deadline, t_start)
        return bool(stale[-1])

    loop = FixedRateLoop(rig.clock, rig_profile.loop.rate_hz)
    loop.run(until_fresh, max_ticks=math.ceil(WARM_UP_S * rig_profile.loop.rate_hz))
    assert not stale[-1], f"not fresh {WARM_UP_S} s after configure: {stale[-1]}"
    stale.clear()
    assert loop.run(tick, max_ticks=TICKS) == TICKS
    late = [(k, what) for k, what in enumerate(stale) if what]
    assert late == [], f"stale samples at ticks {late}"
    assert backend.state == "configured"  # never armed


# ---------------------------------------------------------------------------------- checklist
# The checklist a researcher runs at the rig before the first experiment (docs/hardware.md,
# "Bring-up"). Each test says what it is about to move (``confirm``) and, on hardware without
# --yes, waits for the operator; on the mock (CI) it runs straight through.


def _tick(backend: Backend, m: Measurements, cmd: Command | None) -> None:
    backend.read(m)
    if cmd is not None:
        backend.write(cmd)
        backend.service()


def _run_until(rig: OpenRig, profile: RigProfile, m: Measurements, cmd: Command | None,
               done: Callable[[], bool], limit_s: float) -> bool:
    """Tick (read, and write ``cmd`` unless None) until ``done()`` or ``limit_s``; done?"""
    hit = False

    def tick(k: int, deadline: float, t_start: float) -> bool:
        nonlocal hit
        _tick(rig.backend, m, cmd)
        hit = done()
        return not hit

    FixedRateLoop(rig.clock, profile.loop.rate_hz).run(
        tick, max_ticks=math.ceil(limit_s * profile.loop.rate_hz))
    return hit


def test_each_device_answers_with_its_firmware(rig: OpenRig) -> None:
    rows = rig.backend.preflight()
    info = getattr(rig.backend, "device_info", None)
    assert callable(info)
    rows += info()
    failed = [f"{r.device} {r.check}: {r.detail}" for r in rows if not r.ok]
    assert failed == []
    devices = {r.device for r in rows if "firmware" in r.check}
    assert {"ODrive", "VESC"} <= devices, rows
    assert any(d.startswith("AMT21 gimbal") for d in devices)
    for r in rows:
        print(f"{r.device:<14} {r.check:<20} {r.detail}")


def test_drive_watchdog_disarms_when_setpoints_stop(
        rig: OpenRig, rig_profile: RigProfile, confirm: Callable[[str], None]) -> None:
    wd = rig_profile.drive.watchdog_timeout_s
    confirm(f"the gimbal drive is armed with zero torque, then its setpoints stop: its watchdog "
            f"({wd:g} s) must idle it (the gimbal may coast a little)")
    b = rig.backend
    assert _failed_checks(b) == []
    b.configure()
    b.arm()
    m = Measurements()
    cmd = Command(gimbal_mode=rig_profile.drive.control_mode)
    try:
        assert _run_until(rig, rig_profile, m, cmd, lambda: m.drive_armed,
                          rig_profile.sequence.arm_timeout_s), f"not armed ({m.drive_state})"
        assert not _run_until(rig, rig_profile, m, cmd, lambda: not m.drive_armed, 0.3), (
            f"the drive left closed-loop control while fed ({m.drive_state}, "
            f"{m.drive_error_text})")
        # No setpoint any more: only reads (the heartbeat says when the axis went idle).
        assert _run_until(rig, rig_profile, m, None, lambda: not m.drive_armed,
                          wd + rig_profile.drive.heartbeat_lost_s + 0.2), (
            f"still {m.drive_state} {wd:g} s after the last setpoint: the watchdog is off "
            "(axis.config.enable_watchdog, watchdog_timeout)")
        assert "WATCHDOG_TIMER_EXPIRED" in m.drive_error_text
    finally:
        b.disarm()


def test_esc_timeout_lets_the_rotor_coast(
        rig: OpenRig, rig_profile: RigProfile, confirm: Callable[[str], None]) -> None:
    """The commands stop while the rotor accelerates towards its target: it must not get there.

    With its timeout (app_conf.timeout_msec) the VESC releases the motor: the current drops to
    zero and the rotor coasts, slowing on its friction; without it, the last SET_RPM holds and
    the rotor reaches the target.
    """
    from rig.hal.rig_backend import ESC_POLL_MASK, DriverBackend

    b = rig.backend
    assert isinstance(b, DriverBackend) and b.vesc is not None
    vesc = b.vesc
    target = min(200.0, 0.5 * rig_profile.limits.rotor_speed_max_rad_s)
    confirm(f"the rotor is commanded to {target:g} rad/s and its commands stop at "
            f"{0.3 * target:g} rad/s: the VESC's timeout must release it to coast; then it is "
            "braked to rest (gimbal idle)")
    assert _failed_checks(b) == []
    b.configure()
    m = Measurements()
    cmd = Command(rotor_mode="speed", rotor_speed_rad_s=target)
    try:
        assert _run_until(rig, rig_profile, m, cmd, lambda: m.Omega >= 0.3 * target, 20.0), (
            f"Ω only {m.Omega:.0f} rad/s")
        # No command, no keep-alive: only GET_VALUES polls, which do not reset the timeout.
        polls = {"k": 0}
        trace: list[tuple[float, float]] = []

        def coasting() -> bool:
            polls["k"] += 1
            if polls["k"] % 10 == 0:
                vesc.request_values_selective(ESC_POLL_MASK)
                trace.append((m.Omega, m.esc_current_a))
            return False

        _run_until(rig, rig_profile, m, None, coasting, 4.0)
        peak = max(w for w, _ in trace)
        end_w, end_a = trace[-1]
        second_ago = trace[-1 - round(rig_profile.loop.rate_hz / 10)][0]
        assert peak < 0.9 * target, (
            f"the rotor went on to {peak:.0f} rad/s of the {target:g} commanded after its "
            "commands stopped: the VESC's timeout (app_conf.timeout_msec) is off")
        assert abs(end_a) < 1.0, f"the ESC still drives {end_a:.1f} A: not released"
        assert end_w < second_ago, f"Ω {end_w:.1f} rad/s, a second before {second_ago:.1f}: " \
                                   "not coasting"
    finally:
        cmd.rotor_mode = "brake"
        _run_until(rig, rig_profile, m, cmd, lambda: m.Omega < 10.0, 60.0)
        cmd.rotor_mode = "coast"
        _run_until(rig, rig_profile, m, cmd, lambda: False, 0.1)
    assert m.Omega < 10.0, f"the rotor did not brake to rest ({m.Omega:.0f} rad/s)"


def _rig_path(pytestconfig: pytest.Config) -> Path:
    from rig.config import load_rig

    return load_rig(pytestconfig.getoption("--rig"))[1]


def test_encoder_and_drive_agree_on_a_jog(
        rig_profile: RigProfile, confirm: Callable[[str], None], tmp_path: Path,
        pytestconfig: pytest.Config) -> None:
    from rig.bringup.jog import Jog, JogPlan, agreement
    from rig.bringup.procedure import run_procedure

    confirm("the gimbal jogs +10° on the drive (10°/s, rotor at rest), then its torque is zero")
    proc = Jog(JogPlan.from_options(rig_profile, to_deg=None, by_deg=10.0, rate_deg_s=10.0,
                                    for_s=None))
    result = run_procedure(proc, rig_profile, _rig_path(pytestconfig), out=tmp_path,
                           echo=lambda line: None)
    assert result.outcome == "completed", result.reason
    verdict = agreement(*proc.moved())
    print(verdict)
    assert verdict.startswith("agree"), f"{verdict} (rig calibrate encoder)"


class _StopIn:
    """Wraps a phase's handler: a stop (as the operator's) once it has run ``after_s``."""

    def __init__(self, inner: PhaseHandler, phase: Phase, after_s: float) -> None:
        self.inner, self.phase, self.after_s = inner, phase, after_s
        self._t0: float | None = None

    def step(self, ctx: RunContext, t: float) -> None:
        if self._t0 is None:
            self._t0 = t
        if t - self._t0 >= self.after_s:
            raise Fail(f"acceptance: a stop in {self.phase.name}")
        self.inner.step(ctx, t)


STOP_PHASES = [Phase.ARM, Phase.MOVE, Phase.SPINUP, Phase.STEADY, Phase.SPINDOWN]


@pytest.mark.parametrize("phase", STOP_PHASES, ids=[p.name for p in STOP_PHASES])
def test_a_safe_stop_from_every_phase(
        phase: Phase, rig_profile: RigProfile, confirm: Callable[[str], None], tmp_path: Path,
        pytestconfig: pytest.Config) -> None:
    from rig.bringup.procedure import run_procedure
    from rig.bringup.spin import Spin, SpinPlan
    from rig.experiments.phases import make_handlers
    from rig.telemetry.run_folder import load_manifest, load_run

    omega = min(120.0, 0.5 * rig_profile.limits.rotor_speed_max_rad_s)

    class StopSpin(Spin):
        def handlers(self) -> dict[Phase, PhaseHandler]:
            h = super().handlers()
            inner = h.get(phase) or make_handlers()[phase]
            after = 0.0 if phase == Phase.ARM else 0.1
            h[phase] = _StopIn(inner, phase, after)  # type: ignore[assignment]
            return h

    confirm(f"a spin to {omega:g} rad/s (gimbal held) that is stopped in {phase.name}: gimbal "
            "torque zero, drive idle, rotor spun down")
    proc = StopSpin(SpinPlan(omega, 0.5))
    result = run_procedure(proc, rig_profile, _rig_path(pytestconfig), out=tmp_path,
                           echo=lambda line: None)
    assert result.outcome == "aborted"
    assert result.reason == f"acceptance: a stop in {phase.name}"
    manifest = load_manifest(result.run_dir)
    phases = [p["phase"] for p in manifest["phases"]]
    assert phases[-2:] == ["SAFE_STOP", "DONE"] and phase.name in phases, phases
    assert manifest["rotor_at_end"]["state"] == "stopped"
    cols = load_run(result.run_dir).columns
    after = cols["phase"] >= float(Phase.SAFE_STOP)
    after &= cols["phase"] != float(Phase.LOWER)
    assert after.any()
    assert float(abs(cols["u_cmd"][after]).max()) == 0.0  # torque zero from the stop's tick


def test_a_safe_stop_in_the_profile(rig_profile: RigProfile, confirm: Callable[[str], None],
                                    tmp_path: Path, pytestconfig: pytest.Config) -> None:
    """The phase that moves most: the ``pi`` experiment with DSR, stopped 0.1 s into its
    moment profile (the rotor at speed, the gimbal leaving π)."""
    from rig.bringup.procedure import Procedure
    from rig.experiments.phases import make_handlers
    from rig.experiments.runner import RunRequest, run_one
    from rig.telemetry.run_folder import load_manifest, load_run

    class StopInProfile(Procedure):
        name = "stop-in-profile"
        gimbal_mode = None

        def handlers(self) -> dict[Phase, PhaseHandler]:
            return {Phase.PROFILE: _StopIn(make_handlers()[Phase.PROFILE],  # type: ignore[dict-item]
                                           Phase.PROFILE, 0.1)}

    confirm("the pi experiment with DSR (rotor to speed, gimbal from π), stopped 0.1 s into the "
            "profile: gimbal torque zero, drive idle, rotor spun down")
    req = RunRequest.from_cli(
        experiment="pi", controller="dsr", rig=str(_rig_path(pytestconfig)), backend=None,
        lockstep=rig_profile.backend_kind == "mock", duration=None, seed=0, out=tmp_path,
        view=False, serve=False, bind="127.0.0.1", faults=[])
    result = run_one(req, "dsr", lambda line: None, procedure=StopInProfile())
    assert result.outcome == "aborted"
    assert result.reason == "acceptance: a stop in PROFILE"
    manifest = load_manifest(result.run_dir)
    phases = [p["phase"] for p in manifest["phases"]]
    assert phases[-3:] == ["PROFILE", "SAFE_STOP", "DONE"], phases
    assert manifest["rotor_at_end"]["state"] == "stopped"
    cols = load_run(result.run_dir).columns
    profile = cols["phase"] == float(Phase.PROFILE)
    assert float(abs(cols["gamma_dot"][profile]).max()) > 0.3  # it was moving when stopped
    after = cols["phase"] >= float(Phase.SAFE_STOP)
    assert after.any()
    assert float(abs(cols["u_cmd"][after]).max()) == 0.0  # torque zero from the stop's tick
