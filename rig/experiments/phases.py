"""One handler per phase of a run: what the tick does in that phase, and when the next begins.

Every handler's :meth:`PhaseHandler.step` runs once per tick, after the safety checks passed,
with the tick's measurements in ``ctx.meas``; it sets ``ctx.cmd`` (through the guard) and calls
:meth:`RunContext.enter` to change phase, or raises :class:`~rig.experiments.states.Fail` when a
phase's own time limit (``[sequence]`` of the rig profile) runs out. :class:`SafeStop` is the
one handler that also runs when a check failed, and never raises.

Nothing here does I/O or talks to a backend: the session writes ``ctx.cmd`` every tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rig.config import ExperimentProfile, RigProfile
from rig.experiments.estimator import Estimate, RigEstimator
from rig.experiments.guard import Guard, hold_setpoints, wrap_pi
from rig.experiments.law_adapter import LawAdapter
from rig.experiments.moment_source import BalanceSource
from rig.experiments.states import Fail, Phase
from rig.hal.base import Command, Measurements

# Looked up once (an enum member's lookup costs about 0.1 µs here, every tick of a spin-up).
_SPINUP, _STEADY = Phase.SPINUP, Phase.STEADY


@dataclass
class RunContext:
    """What the phases of one run share (one object per run, mutated in place).

    Attributes:
        rig: The rig profile.
        exp: The experiment profile.
        law: The allocation law of the PROFILE phase.
        est: The moment/torque/power estimator.
        guard: The last guard before the drive.
        meas: This tick's measurements (filled by the backend).
        cmd: This tick's command (sent by the session).
        dt: Loop period, s.
        duration_s: Length of the moment profile, s.
        phase: The current phase.
        phase_t0: When it began (MOVE: when its trajectory began), run clock, s.
        progress: Every phase change, ``(phase, t)``, in order (read by the console thread).
        t_profile0: When PROFILE began (None before).
        profile_ticks: Ticks of PROFILE so far.
        limit_ticks: PROFILE ticks in which a hard limit bound the law.
        omega_ref: The rotor speed reference of the ramps, rad/s.
        hold: The angle the gimbal is held at between phases, rad.
        law_ran: True when the law stepped this tick (its columns go in the row).
        estimate: The estimate of this tick, or None when the estimator did not run.
        notes: What the run has to say besides its phases, ``(t, text)``, in order (read by the
            console thread; also in the manifest): a rotor left to coast, a brake without
            effect, a failure during the safe stop.
        nonfinite_ticks: Consecutive PROFILE ticks in which the law's setpoints were not finite.
        pendulum: The experiment balances the free pendulum (its latch opens with PROFILE).
        unmet_since: Since when the balance loop's demand has been beyond the CMG (None: met).
    """

    rig: RigProfile
    exp: ExperimentProfile
    law: LawAdapter
    est: RigEstimator
    guard: Guard
    meas: Measurements
    cmd: Command
    dt: float
    duration_s: float
    phase: Phase = Phase.ARM
    phase_t0: float = 0.0
    progress: list[tuple[Phase, float]] = field(default_factory=list)
    t_profile0: float | None = None
    profile_ticks: int = 0
    limit_ticks: int = 0
    omega_ref: float = 0.0
    hold: float = math.nan
    law_ran: bool = False
    estimate: Estimate | None = None
    notes: list[tuple[float, str]] = field(default_factory=list)
    nonfinite_ticks: int = 0
    pendulum: bool = False
    unmet_since: float | None = None
    # The rig's figures read every tick, as plain attributes (a pydantic field costs about
    # four times as much to read, in CPython 3.11); the profile is frozen.
    _J_Tg: float = field(init=False, repr=False)
    _hold_bandwidth_hz: float = field(init=False, repr=False)
    _Omega_rad_s: float = field(init=False, repr=False)
    _spin_up_rate_rad_s2: float = field(init=False, repr=False)
    _rotor_stopped_rad_s: float = field(init=False, repr=False)
    _steady_start: bool = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rig = self.rig
        self._J_Tg = rig.cmg.J_Tg
        self._hold_bandwidth_hz = rig.sequence.hold_bandwidth_hz
        self._Omega_rad_s = rig.cmg.Omega_rad_s
        self._spin_up_rate_rad_s2 = rig.esc.spin_up_rate_rad_s2
        seq = rig.sequence
        self._rotor_stopped_rad_s = max(seq.rotor_stopped_min_rad_s,
                                        seq.rotor_stopped_fraction * rig.cmg.Omega_rad_s)
        self._steady_start = bool(getattr(rig.backend, "steady_start", False))

    def enter(self, phase: Phase, t: float) -> None:
        """Begin ``phase`` at ``t``."""
        self.phase = phase
        self.phase_t0 = t
        self.progress.append((phase, t))

    def note(self, t: float, text: str) -> None:
        """Say something about the run at ``t`` (console, events, manifest)."""
        self.notes.append((t, text))

    def set_gimbal(self, u: float, vel: float) -> None:
        """Gimbal setpoints through the guard."""
        self.guard.set_gimbal(self.cmd, u, vel, self.meas.gamma_dot)

    def hold_gimbal(self, gamma_target: float, rate_target: float) -> None:
        """Hold the gimbal at an angle (and rate) with the PD hold."""
        m = self.meas
        self.set_gimbal(*hold_setpoints(self.guard, m.gamma, m.gamma_dot, gamma_target,
                                        rate_target, self._J_Tg, self._hold_bandwidth_hz))

    def spin_down_rotor(self) -> None:
        """The rotor command of a spin-down: brake, or ramp the speed reference to zero."""
        esc = self.rig.esc
        if esc.spin_down == "brake":
            self.cmd.rotor_mode = "brake"
        else:
            self.omega_ref = max(0.0, self.omega_ref - self._spin_up_rate_rad_s2 * self.dt)
            self.cmd.rotor_mode = "speed"
            self.cmd.rotor_speed_rad_s = self.omega_ref

    def rotor_stopped_rad_s(self) -> float:
        """Below this speed the rotor counts as stopped."""
        return self._rotor_stopped_rad_s


class PhaseHandler:
    """What one phase does each tick (subclasses override :meth:`step`)."""

    def step(self, ctx: RunContext, t: float) -> None:
        """One tick of this phase at run time ``t``.

        Raises:
            FaultDetectedError: The phase's own limit ran out.
        """
        raise NotImplementedError


class Arm(PhaseHandler):
    """Zero setpoint until the drive reports closed-loop control and every sample is fresh."""

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        m, rig = ctx.meas, ctx.rig
        ctx.set_gimbal(0.0, 0.0)
        ctx.cmd.rotor_mode = "coast"
        fresh = (m.age_drive_s <= rig.drive.stale_after_s and m.encoder_ok
                 and m.age_esc_s <= rig.esc.stale_after_s)
        if m.drive_armed and fresh:
            ctx.enter(Phase.MOVE, t)
        elif t - ctx.phase_t0 > rig.sequence.arm_timeout_s:
            raise Fail(f"drive: not armed {rig.sequence.arm_timeout_s:g} s after the request "
                       f"(state {m.drive_state}, drive sample age {m.age_drive_s * 1e3:.0f} ms, "
                       f"encoder {'ok' if m.encoder_ok else 'failing'}, ESC sample age "
                       f"{m.age_esc_s * 1e3:.0f} ms)")


class Move(PhaseHandler):
    """The gimbal to the start angle on a cosine trajectory, rotor at rest; then a settle time."""

    def __init__(self) -> None:
        self._from = math.nan
        self._to = math.nan
        self._T = 0.0

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        m, exp = ctx.meas, ctx.exp
        if math.isnan(self._from):
            self._from = m.gamma
            dist = wrap_pi(exp.start_angle_rad - m.gamma)
            self._to = m.gamma + dist
            # Smooth (cosine) profile with peak rate move_rate·π/2.
            self._T = max(abs(dist) / exp.move_rate_rad_s, 0.2)
            ctx.phase_t0 = t
        tau = min((t - ctx.phase_t0) / self._T, 1.0)
        d = self._to - self._from
        g_ref = self._from + d * 0.5 * (1.0 - math.cos(math.pi * tau))
        r_ref = d * 0.5 * math.pi / self._T * math.sin(math.pi * tau) if tau < 1 else 0.0
        ctx.hold_gimbal(g_ref, r_ref)
        ctx.cmd.rotor_mode = "coast"
        settle = exp.settle_time_s
        if ctx._steady_start:
            # The mock's steady start: held as long as a spin-up would let it settle (roughly).
            settle += getattr(ctx.rig.backend, "steady_start_hold_s", 0.0)
        if tau >= 1.0 and (t - ctx.phase_t0) >= self._T + settle:
            ctx.hold = self._to
            ctx.enter(Phase.SPINUP, t)


class SpinUp(PhaseHandler):
    """SPINUP ramps the rotor to Ω (gimbal held); STEADY waits until Ω stays in its band."""

    def __init__(self) -> None:
        self._steady_since: float | None = None

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        m, rig = ctx.meas, ctx.rig
        ctx.hold_gimbal(ctx.hold, 0.0)
        target = ctx._Omega_rad_s
        ctx.omega_ref = min(target, ctx.omega_ref + ctx._spin_up_rate_rad_s2 * ctx.dt)
        ctx.cmd.rotor_mode = "speed"
        ctx.cmd.rotor_speed_rad_s = ctx.omega_ref
        if ctx.phase == _SPINUP and ctx.omega_ref >= target:
            ctx.enter(Phase.STEADY, t)
        if ctx.phase != _STEADY:
            return
        if abs(m.Omega - target) <= rig.esc.steady_tolerance * target:
            if self._steady_since is None:
                self._steady_since = t
            if t - self._steady_since >= rig.esc.steady_time_s:
                ctx.enter(Phase.PROFILE, t)
                ctx.t_profile0 = t
                ctx.est.reset()
                ctx.law.reset()
        else:
            self._steady_since = None
            limit = rig.sequence.steady_timeout_s
            if t - ctx.phase_t0 > limit:
                raise Fail(f"ESC: rotor not steady at {target:g} rad/s after "
                           f"{limit:g} s (at {m.Omega:.1f} rad/s)")


class Profile(PhaseHandler):
    """The moment profile with the allocation law (the experiment itself)."""

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        t0 = ctx.t_profile0
        if t0 is None:  # entered only through STEADY, which sets it
            raise Fail("internal: PROFILE without a start time")
        tp = t - t0
        if ctx.pendulum:
            # The pendulum's latch opens with the profile (it stays open for the run).
            ctx.cmd.pendulum_release = True
        law = step_law(ctx, tp)
        if ctx.pendulum:
            self._check_deficit(ctx, t)
        if law.limit_active:
            ctx.limit_ticks += 1
        ctx.profile_ticks += 1
        if tp >= ctx.duration_s:
            # On the free pendulum the balance loop first lowers it onto its stop.
            ctx.enter(Phase.LOWER if ctx.pendulum else Phase.ARREST, t)

    @staticmethod
    def _check_deficit(ctx: RunContext, t: float) -> None:
        """The balance loop asking for more than the CMG can deliver for too long: a fault."""
        src = ctx.law.source
        if not src.unmet:
            ctx.unmet_since = None
            return
        if ctx.unmet_since is None:
            ctx.unmet_since = t
        limit = ctx.rig.pendulum.deficit_time_s
        if t - ctx.unmet_since > limit:
            raise Fail(f"balance: the loop asked for M_ref = {ctx.law.M_ref:.2f} N m, beyond what "
                       f"the CMG can deliver (γ = {ctx.meas.gamma:.2f} rad), for more than "
                       f"{limit:g} s (pendulum.deficit_time_s): momentum budget or singularity")


def step_law(ctx: RunContext, tp: float) -> LawAdapter:
    """One step of the estimator and the law at profile time ``tp`` (PROFILE and LOWER).

    The gimbal's setpoints go through the guard; the rotor is held at Ω.

    Raises:
        FaultDetectedError: The law's setpoints were not finite too many ticks in a row.
    """
    m = ctx.meas
    ctx.estimate = ctx.est.update(m.gamma, m.gamma_dot, m.Omega, m.theta_dot)
    law = ctx.law
    if ctx.pendulum:
        law.step(tp, m.gamma, m.gamma_dot, m.Omega, m.theta_dot, m.theta)
    else:
        law.step(tp, m.gamma, m.gamma_dot, m.Omega, m.theta_dot)
    ctx.law_ran = True
    if math.isfinite(law.u_cmd) and math.isfinite(law.gamma_dot_ref):
        ctx.nonfinite_ticks = 0
    else:
        # The guard sends zero instead; a law that keeps doing it is broken (a bad gain).
        ctx.nonfinite_ticks += 1
        limit = ctx.rig.sequence.law_nonfinite_ticks_max
        if ctx.nonfinite_ticks > limit:
            raise Fail(f"law {law.name}: setpoints not finite for {ctx.nonfinite_ticks} "
                       f"ticks in a row (u = {law.u_cmd}, γ̇_ref = {law.gamma_dot_ref}; "
                       f"limit {limit}): check its gains")
    ctx.set_gimbal(law.u_cmd, law.gamma_dot_ref)
    ctx.cmd.rotor_mode = "speed"
    ctx.cmd.rotor_speed_rad_s = ctx._Omega_rad_s
    return law


class Lower(PhaseHandler):
    """The free pendulum lowered onto its end stop by the balance loop, before the arrest.

    A spun-down CMG cannot hold the pendulum, so every run on the free pendulum ends on a stop;
    falling there freely, the pendulum's rate would swing the gimbal through the gyroscopic
    torque J_Ws·Ω·θ̇·sin γ (beyond u_max from about 1.2 rad/s). The loop's tilt reference moves
    at ``pendulum.lower_rate_rad_s`` to just past the stop, on the side where gravity gives
    back the momentum the CMG holds (the side of the tilt when it holds little); once the
    pendulum rests on the stop the gimbal is arrested. The tilt limit does not apply here (the
    stop is beyond it); ``pendulum.lower_timeout_s`` does.
    """

    def __init__(self) -> None:
        self._side = 0.0
        self._on_since: float | None = None

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        m, pe = ctx.meas, ctx.rig.pendulum
        src = ctx.law.source
        if not isinstance(src, BalanceSource) or ctx.t_profile0 is None:
            raise Fail("internal: LOWER without the balance loop")
        if self._side == 0.0:
            dh = src.loop.h_x - src.loop.h_ref
            if abs(dh) > 0.5:
                self._side = -1.0 if dh > 0 else 1.0
            else:
                self._side = -1.0 if m.theta < 0 else 1.0
        target = self._side * (pe.stop_rad + 0.03)
        step = pe.lower_rate_rad_s * ctx.dt
        d = target - src.theta_ref
        src.theta_ref += d if abs(d) <= step else math.copysign(step, d)
        step_law(ctx, t - ctx.t_profile0)
        if abs(m.theta) >= pe.stop_rad - 0.01 and abs(m.theta_dot) < 0.1:
            if self._on_since is None:
                self._on_since = t
            if t - self._on_since >= 0.1:
                ctx.enter(Phase.ARREST, t)
                return
        else:
            self._on_since = None
        if t - ctx.phase_t0 > pe.lower_timeout_s:
            raise Fail(f"pendulum not on its stop {pe.lower_timeout_s:g} s after the profile "
                       f"(tilt {m.theta:+.3f} rad, stop ±{pe.stop_rad:g} rad)")


class Arrest(PhaseHandler):
    """The gimbal damped to rest after the profile (eq. 9 with γ̇_ref = 0, saturated)."""

    def __init__(self) -> None:
        self._rest_since: float | None = None

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        m, rig = ctx.meas, ctx.rig
        ctx.estimate = ctx.est.update(m.gamma, m.gamma_dot, m.Omega, m.theta_dot)
        # Saturated by design at the torque limit (active above ~0.67 rad/s) and the power limit.
        ctx.set_gimbal(ctx.guard.saturate(-rig.cmg.J_Tg * ctx.law.k_gamma * m.gamma_dot,
                                          m.gamma_dot), 0.0)
        seq = rig.sequence
        if abs(m.gamma_dot) < seq.rest_rate_rad_s:
            if self._rest_since is None:
                self._rest_since = t
            if t - self._rest_since >= seq.rest_time_s:
                ctx.hold = m.gamma
                ctx.enter(Phase.SPINDOWN, t)
        else:
            self._rest_since = None
        if t - ctx.phase_t0 > seq.arrest_timeout_s and ctx.phase == Phase.ARREST:
            raise Fail(f"gimbal not at rest {seq.arrest_timeout_s:g} s after the profile "
                       f"(rate {m.gamma_dot:.2f} rad/s)")


class SpinDown(PhaseHandler):
    """The rotor braked (or ramped) to a stop, the gimbal held; then DONE."""

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        m = ctx.meas
        if ctx._steady_start:
            # The mock's steady start (rig sweep): the run ends with the rotor at speed, as it
            # began; the spin-down changes no metric of the profile.
            ctx.note(t, "steady start (mock only): spin-down skipped, the simulated rotor is "
                        "left at speed")
            ctx.cmd.rotor_mode = "coast"
            ctx.set_gimbal(0.0, 0.0)
            ctx.enter(Phase.DONE, t)
            return
        ctx.hold_gimbal(ctx.hold, 0.0)
        ctx.spin_down_rotor()
        limit = ctx.rig.sequence.spin_down_timeout_s
        if m.Omega < ctx.rotor_stopped_rad_s():
            ctx.cmd.rotor_mode = "coast"
            ctx.set_gimbal(0.0, 0.0)
            ctx.enter(Phase.DONE, t)
        elif t - ctx.phase_t0 > limit:
            raise Fail(f"rotor still at {m.Omega:.0f} rad/s {limit:g} s into spin-down")


class SafeStop(PhaseHandler):
    """Gimbal torque zero, then the drive idled; the rotor braked (coasting if its link is gone).

    :meth:`begin` runs on the tick the fault was seen (the zero setpoint goes out on that
    tick); :meth:`step` on every tick after it, whatever else fails, until the rotor has
    stopped, its link is gone and its last sample is stale, or ``safe_stop_timeout_s``.
    """

    def __init__(self) -> None:
        self._esc_gone = False
        self._drive_idled = False
        self.brake_failed = False

    def begin(self, ctx: RunContext) -> None:
        """The tick of the fault: zero the gimbal, start the rotor's spin-down."""
        ctx.set_gimbal(0.0, 0.0)
        m = ctx.meas
        ctx.omega_ref = m.Omega if math.isfinite(m.Omega) else 0.0
        ctx.spin_down_rotor()
        self._esc_gone = False
        self._drive_idled = False

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        m, cmd = ctx.meas, ctx.cmd
        ctx.set_gimbal(0.0, 0.0)
        if not self._drive_idled:
            # The zero setpoint went out last tick; idle the axis now (the gimbal coasts).
            self._drive_idled = True
            cmd.drive_enabled = False
        if not m.esc_link_ok and not self._esc_gone:
            self._esc_gone = True
            ctx.note(t, f"ESC link lost: the rotor is left to coast (last reading "
                        f"{m.Omega:.0f} rad/s)")
        if self._esc_gone:
            cmd.rotor_mode = "coast"
        else:
            ctx.spin_down_rotor()
        omega = m.Omega
        spun_down = math.isfinite(omega) and omega < ctx.rotor_stopped_rad_s()
        stale = m.age_esc_s > ctx.rig.esc.stale_after_s
        timed_out = t - ctx.phase_t0 > ctx.rig.sequence.safe_stop_timeout_s
        if spun_down or timed_out or (self._esc_gone and stale):
            cmd.rotor_mode = "coast"
            ctx.enter(Phase.DONE, t)


def make_handlers() -> dict[Phase, PhaseHandler]:
    """A fresh handler for every phase that has logic (DONE has none)."""
    spin = SpinUp()
    return {Phase.ARM: Arm(), Phase.MOVE: Move(), Phase.SPINUP: spin, Phase.STEADY: spin,
            Phase.PROFILE: Profile(), Phase.LOWER: Lower(), Phase.ARREST: Arrest(),
            Phase.SPINDOWN: SpinDown(), Phase.SAFE_STOP: SafeStop()}
