"""One run of an experiment with one allocation law, tick by tick.

All phases run in the same fixed-rate loop, so every tick of every phase is logged and checked:
``ARM`` (closed-loop control confirmed, every sample fresh) → ``MOVE`` (gimbal slowly to the
start angle, rotor at rest) → ``SPINUP`` (rotor ramped to Ω, gimbal held) → ``STEADY`` (wait
until Ω stays within the tolerance) → ``PROFILE`` (the moment profile with the chosen law) →
``ARREST`` (gimbal damped to rest) → ``SPINDOWN`` (rotor braked, gimbal held) → ``DONE``.

Any fault — a stale or failed sample, a device fault, a limit, an overrun storm, a thread's
exception, the operator's Ctrl-C or SIGTERM — switches to ``SAFE_STOP``: gimbal torque zero and
the axis idled, the rotor braked (or left to coast when the ESC link is gone) until it has
spun down, then ``DONE``. The reason and the tick are recorded. Nothing here does file I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import numpy.typing as npt

from rig.config import ExperimentProfile, RigProfile
from rig.experiments.estimator import RigEstimator
from rig.experiments.law_adapter import LawAdapter
from rig.hal.base import Backend, Command, Measurements
from rig.loop import LoopStats

FloatArray = npt.NDArray[np.float64]


class Phase(IntEnum):
    """Phases of a run (logged as the ``phase`` column)."""

    ARM = 0
    MOVE = 1
    SPINUP = 2
    STEADY = 3
    PROFILE = 4
    ARREST = 5
    SPINDOWN = 6
    SAFE_STOP = 7
    DONE = 8


#: Telemetry columns, in order. SI units; angles in rad; ``gamma`` is 0 at the saturation
#: singularity of a positive command.
COLUMNS: tuple[str, ...] = (
    "t", "t_profile", "phase", "tick",
    "M_ref", "M_est", "gamma", "gamma_dot", "gamma_dot_ref", "gamma_ddot_f",
    "u_est", "u_cmd", "u_meas", "p_est", "p_cmd",
    "Omega", "Omega_ref",
    "delta_O", "delta_sat", "delta_uns", "delta_SR", "w_sat_inv", "W_uns", "limit_active",
    "bus_v", "iq_a",
    "tick_late_s", "tick_compute_s", "age_encoder_s", "age_drive_s", "age_esc_s",
    "gamma_true", "gamma_dot_true", "Omega_true", "M_true",
)
COL = {name: i for i, name in enumerate(COLUMNS)}


@dataclass(slots=True)
class Fault:
    """Why and when a run was stopped."""

    reason: str
    tick: int
    t: float


class FaultDetectedError(Exception):
    """Raised inside a tick when a check fails; turned into a :class:`Fault`."""


Fail = FaultDetectedError


def wrap_pi(x: float) -> float:
    """Wrap an angle to [−π, π)."""
    return (x + math.pi) % (2.0 * math.pi) - math.pi


class Session:
    """The state machine of one run; :meth:`tick` is the loop's tick function.

    Args:
        rig: The rig profile.
        exp: The experiment profile.
        law: The allocation law to run in the PROFILE phase.
        backend: The opened, configured and armed backend.
        push_row: Appends one telemetry row (the ring's ``push``).
        checks: Called every tick; raises on a background thread's failure.
        stats: The loop's lateness statistics (for the overrun check).
        clock_now: The run's clock.
        truth: Mock only: fills the truth columns of the row (None on hardware).
        duration_s: Profile duration (the experiment's unless overridden).
    """

    def __init__(
        self,
        rig: RigProfile,
        exp: ExperimentProfile,
        law: LawAdapter,
        backend: Backend,
        push_row: Callable[[FloatArray], bool],
        checks: Callable[[], None],
        stats: LoopStats,
        clock_now: Callable[[], float],
        truth: Callable[[FloatArray], None] | None,
        duration_s: float,
    ) -> None:
        self.rig = rig
        self.exp = exp
        self.law = law
        self.backend = backend
        self._push = push_row
        self._checks = checks
        self._stats = stats
        self._now = clock_now
        self._truth = truth
        self.duration_s = duration_s
        self.dt = 1.0 / rig.loop.rate_hz
        self.meas = Measurements()
        self.cmd = Command(gimbal_mode=rig.drive.control_mode)
        self.row: FloatArray = np.full(len(COLUMNS), np.nan)
        self.est = RigEstimator(rig.cmg.J_Ws, rig.cmg.J_Ts, rig.cmg.J_Tt, rig.cmg.J_Tg, self.dt)
        self.phase = Phase.ARM
        self.phase_t0 = 0.0
        self.fault: Fault | None = None
        self.stop_request: str | None = None
        self.t_profile0: float | None = None
        self.profile_ticks = 0
        self.limit_ticks = 0
        self.rate_clips = 0
        self.guard_clips = 0
        self.progress: list[tuple[Phase, float]] = []
        self._esc_gone = False
        self._drive_idled = False
        # Gimbal trajectory for MOVE and holds.
        self._traj_from = math.nan
        self._traj_to = math.nan
        self._traj_T = 0.0
        self._hold = math.nan
        self._omega_ref = 0.0
        self._steady_since: float | None = None
        self._rest_since: float | None = None
        self._prev_gamma = math.nan
        self._prev_encoder_errors = 0

    # ---------------------------------------------------------------------------------- checks

    def _check(self, m: Measurements, k: int) -> None:
        rig = self.rig
        if not m.drive_link_ok:
            raise Fail(f"drive: CAN link lost ({m.link_error})")
        if not m.esc_link_ok:
            raise Fail(f"ESC: serial link lost ({m.link_error})")
        if m.encoder_errors >= rig.encoder.checkbit_errors_max:
            raise Fail(f"encoder: {m.encoder_errors} consecutive failed reads "
                                f"(limit {rig.encoder.checkbit_errors_max})")
        if not math.isnan(self._prev_gamma) and m.encoder_ok:
            jump = abs(m.gamma - self._prev_gamma)
            if jump > rig.encoder.max_jump_rad:
                raise Fail(f"encoder: jump of {jump:.3f} rad in one tick "
                                    f"(limit {rig.encoder.max_jump_rad:g} rad)")
        if m.encoder_ok:
            self._prev_gamma = m.gamma
        if self.phase == Phase.ARM:
            return  # samples and the axis state are waited for, not checked, while arming
        if m.age_drive_s > rig.drive.stale_after_s:
            raise Fail(f"drive: encoder estimates stale ({m.age_drive_s * 1e3:.1f} ms "
                                f"old, limit {rig.drive.stale_after_s * 1e3:.1f} ms)")
        if m.age_heartbeat_s > rig.drive.heartbeat_lost_s:
            raise Fail(f"drive: heartbeat lost ({m.age_heartbeat_s * 1e3:.0f} ms, "
                                f"limit {rig.drive.heartbeat_lost_s * 1e3:.0f} ms)")
        if m.drive_error:
            raise Fail(f"drive: axis error {self.backend_error_name(m.drive_error)}")
        if m.drive_state != 8:
            raise Fail(f"drive: axis left closed-loop control (state {m.drive_state})")
        if not math.isnan(m.bus_v) and not (rig.limits.bus_voltage_min_v <= m.bus_v
                                            <= rig.limits.bus_voltage_max_v):
            raise Fail(f"drive: bus voltage {m.bus_v:.1f} V outside "
                                f"[{rig.limits.bus_voltage_min_v:g}, "
                                f"{rig.limits.bus_voltage_max_v:g}] V")
        if m.esc_fault:
            raise Fail(f"ESC: fault {self.esc_fault_name(m.esc_fault)}")
        if m.age_esc_s > rig.esc.stale_after_s:
            raise Fail(f"ESC: no telemetry for {m.age_esc_s * 1e3:.0f} ms "
                                f"(limit {rig.esc.stale_after_s * 1e3:.0f} ms)")
        if m.Omega > rig.limits.rotor_speed_max_rad_s:
            raise Fail(f"ESC: rotor overspeed {m.Omega:.0f} rad/s "
                                f"(limit {rig.limits.rotor_speed_max_rad_s:g} rad/s)")
        if self.phase == Phase.PROFILE and m.Omega < rig.limits.rotor_speed_min_rad_s:
            raise Fail(f"ESC: rotor speed {m.Omega:.0f} rad/s below the window "
                                f"({rig.limits.rotor_speed_min_rad_s:g} rad/s): stall?")
        if abs(m.gamma_dot) > 1.25 * rig.limits.gimbal_rate_max_rad_s:
            raise Fail(f"gimbal rate {m.gamma_dot:.2f} rad/s beyond 1.25 × "
                                f"{rig.limits.gimbal_rate_max_rad_s:g} rad/s")
        if self._stats.overruns > rig.loop.overruns_max:
            raise Fail(f"loop: {self._stats.overruns} overruns "
                                f"(limit {rig.loop.overruns_max})")
        if self.stop_request is not None:
            raise Fail(self.stop_request)

    def backend_error_name(self, code: int) -> str:
        """Name of a drive error code (delegates to the drivers' tables)."""
        from drivers.odrive_can import ODriveError, error_names

        names = error_names(code, ODriveError)
        return f"{'|'.join(names) or 'UNKNOWN'} (0x{code:x})"

    def esc_fault_name(self, code: int) -> str:
        """Name of an ESC fault code."""
        from drivers.vesc_uart import fault_name

        return f"{fault_name(code)} ({code})"

    # ---------------------------------------------------------------------------------- helpers

    def _enter(self, phase: Phase, t: float) -> None:
        self.phase = phase
        self.phase_t0 = t
        self.progress.append((phase, t))

    def _hold_torque(self, gamma_target: float, rate_target: float) -> tuple[float, float]:
        """PD hold towards a target angle/rate; returns (torque, velocity) setpoints."""
        m = self.meas
        err = wrap_pi(gamma_target - m.gamma)
        wn = 2.0 * math.pi * 4.0  # 4 Hz position loop, critically damped
        J = self.rig.cmg.J_Tg
        u = self._within_limits(J * (wn * wn * err + 2.0 * wn * (rate_target - m.gamma_dot)))
        vel = rate_target + wn * err
        return u, vel

    def _within_limits(self, u: float) -> float:
        """Saturate a torque that is meant to saturate (holds, arrest) at u_max and p_max."""
        lim = self.rig.limits
        u = max(-lim.u_max_nm, min(lim.u_max_nm, u))
        rate = abs(self.meas.gamma_dot)
        if rate > 1e-9 and abs(u) * rate > lim.p_max_w:
            u = math.copysign(lim.p_max_w / rate * (1.0 - 1e-9), u)
        return u

    def _set_gimbal(self, u: float, vel: float) -> None:
        """Set the gimbal setpoints through the last guard: nothing beyond a limit is sent.

        The allocation law already respects |u| ≤ u_max and |γ̇·u| ≤ p_max; this guard catches
        every other source (holds, arrest, a law's bug) and counts what it clipped.
        """
        lim = self.rig.limits
        umax = lim.u_max_nm
        if not math.isfinite(u):
            u = 0.0
            self.guard_clips += 1
        if abs(u) > umax:
            u = math.copysign(umax, u)
            self.guard_clips += 1
        rate = self.meas.gamma_dot
        if math.isfinite(rate) and abs(u * rate) > lim.p_max_w:
            u = math.copysign(lim.p_max_w / abs(rate), u)
            self.guard_clips += 1
        vmax = lim.gimbal_rate_max_rad_s
        if not math.isfinite(vel):
            vel = 0.0
            self.guard_clips += 1
        if abs(vel) > vmax:
            vel = math.copysign(vmax, vel)
            self.rate_clips += 1
        c = self.cmd
        c.gimbal_torque_nm = u
        c.gimbal_velocity_rad_s = vel

    # ---------------------------------------------------------------------------------- tick

    def tick(self, k: int, t_deadline: float, t_start: float) -> bool:
        """One loop tick: read, check, decide, write, log. Returns False when done."""
        now = self._now
        # One time base for everything: the run clock (0 when the run began), as in the CAN and
        # serial logs and the mock's fault times.
        t = t_deadline
        if not self.progress:
            self._enter(Phase.ARM, t)  # the arming timeout counts from the first tick
        m = self.meas
        row = self.row
        row.fill(math.nan)
        phase = self.phase  # the phase whose logic runs this tick is the one logged
        try:
            self.backend.read(m)
            self._checks()
            if self.phase != Phase.SAFE_STOP:
                self._check(m, k)
                self._decide(t, k)
            else:
                self._safe_stop_step(t)
            self.backend.write(self.cmd)
            self.backend.service()
        except FaultDetectedError as err:
            if self.phase != Phase.SAFE_STOP:
                self._fault(str(err), k, t)
                # The safe command goes out in the same tick the fault was seen.
                self.backend.write(self.cmd)
                self.backend.service()
        # Telemetry row (same layout every tick).
        row[COL["t"]] = t
        row[COL["t_profile"]] = (t - self.t_profile0) if self.t_profile0 is not None else math.nan
        row[COL["phase"]] = float(phase)
        row[COL["tick"]] = float(k)
        row[COL["gamma"]] = m.gamma
        row[COL["gamma_dot"]] = m.gamma_dot
        row[COL["Omega"]] = m.Omega
        row[COL["Omega_ref"]] = self._omega_ref
        row[COL["u_meas"]] = m.torque_meas
        row[COL["bus_v"]] = m.bus_v
        row[COL["iq_a"]] = m.iq_a
        row[COL["age_encoder_s"]] = m.age_encoder_s
        row[COL["age_drive_s"]] = m.age_drive_s
        row[COL["age_esc_s"]] = m.age_esc_s
        row[COL["u_cmd"]] = self.cmd.gimbal_torque_nm
        row[COL["p_cmd"]] = self.cmd.gimbal_torque_nm * m.gamma_dot
        row[COL["tick_late_s"]] = t_start - t_deadline
        if self._truth is not None:
            self._truth(row)
        row[COL["tick_compute_s"]] = now() - t_start
        self._push(row)
        return self.phase != Phase.DONE

    def _fault(self, reason: str, k: int, t: float) -> None:
        self.fault = Fault(reason=reason, tick=k, t=t)
        self._enter(Phase.SAFE_STOP, t)
        self._safe_stop_begin()

    # ---------------------------------------------------------------------------------- phases

    def _decide(self, t: float, k: int) -> None:
        m = self.meas
        rig = self.rig
        exp = self.exp
        row = self.row
        if self.phase == Phase.ARM:
            self._set_gimbal(0.0, 0.0)
            self.cmd.rotor_mode = "coast"
            fresh = (m.age_drive_s <= rig.drive.stale_after_s and m.encoder_ok
                     and m.age_esc_s <= rig.esc.stale_after_s)
            if m.drive_state == 8 and fresh:
                self._enter(Phase.MOVE, t)
            elif t - self.phase_t0 > 2.0:
                raise Fail(f"drive: not armed 2 s after the request (state {m.drive_state}, "
                           f"drive sample age {m.age_drive_s * 1e3:.0f} ms, encoder "
                           f"{'ok' if m.encoder_ok else 'failing'}, ESC sample age "
                           f"{m.age_esc_s * 1e3:.0f} ms)")
            return
        if self.phase == Phase.MOVE:
            if math.isnan(self._traj_from):
                self._traj_from = m.gamma
                dist = wrap_pi(exp.start_angle_rad - m.gamma)
                self._traj_to = m.gamma + dist
                # Smooth (cosine) profile with peak rate move_rate·π/2.
                self._traj_T = max(abs(dist) / exp.move_rate_rad_s, 0.2)
                self.phase_t0 = t
            tau = min((t - self.phase_t0) / self._traj_T, 1.0)
            d = self._traj_to - self._traj_from
            g_ref = self._traj_from + d * 0.5 * (1.0 - math.cos(math.pi * tau))
            r_ref = d * 0.5 * math.pi / self._traj_T * math.sin(math.pi * tau) if tau < 1 else 0.0
            self._set_gimbal(*self._hold_torque(g_ref, r_ref))
            self.cmd.rotor_mode = "coast"
            if tau >= 1.0 and (t - self.phase_t0) >= self._traj_T + exp.settle_time_s:
                self._hold = self._traj_to
                self._enter(Phase.SPINUP, t)
            return
        if self.phase in (Phase.SPINUP, Phase.STEADY):
            self._set_gimbal(*self._hold_torque(self._hold, 0.0))
            target = rig.cmg.Omega_rad_s
            self._omega_ref = min(target, self._omega_ref + rig.esc.spin_up_rate_rad_s2 * self.dt)
            self.cmd.rotor_mode = "speed"
            self.cmd.rotor_speed_rad_s = self._omega_ref
            if self.phase == Phase.SPINUP and self._omega_ref >= target:
                self._enter(Phase.STEADY, t)
            if self.phase == Phase.STEADY:
                if abs(m.Omega - target) <= rig.esc.steady_tolerance * target:
                    if self._steady_since is None:
                        self._steady_since = t
                    if t - self._steady_since >= rig.esc.steady_time_s:
                        self._enter(Phase.PROFILE, t)
                        self.t_profile0 = t
                        self.est.reset()
                        self.law.reset()
                else:
                    self._steady_since = None
                    if t - self.phase_t0 > 10.0:
                        raise Fail(f"ESC: rotor not steady at {target:g} rad/s after "
                                            f"10 s (at {m.Omega:.1f} rad/s)")
            return
        if self.phase == Phase.PROFILE:
            assert self.t_profile0 is not None  # noqa: S101 - set when entering PROFILE
            tp = t - self.t_profile0
            est = self.est.update(m.gamma, m.gamma_dot, m.Omega, m.theta_dot)
            law = self.law
            law.step(tp, m.gamma, m.gamma_dot, m.Omega, m.theta_dot)
            u = law.u_cmd
            vel = law.gamma_dot_ref
            if law.limit_active:
                self.limit_ticks += 1
            self._set_gimbal(u, vel)
            self.cmd.rotor_mode = "speed"
            self.cmd.rotor_speed_rad_s = rig.cmg.Omega_rad_s
            self.profile_ticks += 1
            row[COL["M_ref"]] = law.M_ref
            row[COL["M_est"]] = est.M_est
            row[COL["gamma_dot_ref"]] = law.gamma_dot_ref
            row[COL["gamma_ddot_f"]] = est.gamma_ddot_f
            row[COL["u_est"]] = est.u_est
            row[COL["p_est"]] = est.p_est
            row[COL["delta_O"]] = law.delta_O
            row[COL["delta_sat"]] = law.delta_sat
            row[COL["delta_uns"]] = law.delta_uns
            row[COL["delta_SR"]] = law.delta_SR
            row[COL["w_sat_inv"]] = law.w_sat_inv
            row[COL["W_uns"]] = law.W_uns
            row[COL["limit_active"]] = 1.0 if law.limit_active else 0.0
            if tp >= self.duration_s:
                self._enter(Phase.ARREST, t)
            return
        if self.phase == Phase.ARREST:
            est = self.est.update(m.gamma, m.gamma_dot, m.Omega, m.theta_dot)
            row[COL["M_est"]] = est.M_est
            row[COL["u_est"]] = est.u_est
            row[COL["p_est"]] = est.p_est
            # eq. (9) with γ̇_ref = 0, saturated by design at the torque limit (active above
            # ~0.67 rad/s) and the power limit.
            self._set_gimbal(self._within_limits(-rig.cmg.J_Tg * self.law.k_gamma
                                                 * m.gamma_dot), 0.0)
            if abs(m.gamma_dot) < 0.02:
                if self._rest_since is None:
                    self._rest_since = t
                if t - self._rest_since >= 0.2:
                    self._hold = m.gamma
                    self._enter(Phase.SPINDOWN, t)
            else:
                self._rest_since = None
            if t - self.phase_t0 > 5.0 and self.phase == Phase.ARREST:
                raise Fail(f"gimbal not at rest 5 s after the profile "
                                    f"(rate {m.gamma_dot:.2f} rad/s)")
            return
        if self.phase == Phase.SPINDOWN:
            self._set_gimbal(*self._hold_torque(self._hold, 0.0))
            self._spin_down_rotor()
            if m.Omega < self._stopped_speed():
                self.cmd.rotor_mode = "coast"
                self._set_gimbal(0.0, 0.0)
                self._enter(Phase.DONE, t)
            elif t - self.phase_t0 > 60.0:
                raise Fail(f"rotor still at {m.Omega:.0f} rad/s 60 s into spin-down")
            return

    def _stopped_speed(self) -> float:
        return max(10.0, 0.02 * self.rig.cmg.Omega_rad_s)

    def _spin_down_rotor(self) -> None:
        if self.rig.esc.spin_down == "brake":
            self.cmd.rotor_mode = "brake"
        else:
            self._omega_ref = max(0.0, self._omega_ref - self.rig.esc.spin_up_rate_rad_s2 * self.dt)
            self.cmd.rotor_mode = "speed"
            self.cmd.rotor_speed_rad_s = self._omega_ref

    # ---------------------------------------------------------------------------------- safe stop

    def _safe_stop_begin(self) -> None:
        self._set_gimbal(0.0, 0.0)
        self.cmd.gimbal_torque_nm = 0.0
        self.cmd.gimbal_velocity_rad_s = 0.0
        self._omega_ref = self.meas.Omega if math.isfinite(self.meas.Omega) else 0.0
        self._spin_down_rotor()
        self._esc_gone = False
        self._drive_idled = False

    def _safe_stop_step(self, t: float) -> None:
        self._set_gimbal(0.0, 0.0)
        if not self._drive_idled:
            # Zero setpoint went out last tick; now idle the axis (the gimbal coasts to rest).
            self._drive_idled = True
            self.backend.disarm()
        if not self.meas.esc_link_ok:
            self._esc_gone = True
        if self._esc_gone:
            self.cmd.rotor_mode = "coast"
        else:
            self._spin_down_rotor()
        omega = self.meas.Omega
        spun_down = math.isfinite(omega) and omega < self._stopped_speed()
        stale = self.meas.age_esc_s > self.rig.esc.stale_after_s
        if spun_down or t - self.phase_t0 > 60.0 or (self._esc_gone and stale):
            self.cmd.rotor_mode = "coast"
            self._enter(Phase.DONE, t)
