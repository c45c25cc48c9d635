"""``rig calibrate encoder --measured``: the encoder's offset from the pendulum's response.

The alternative to the guided calibration (:mod:`rig.bringup.calibrate`) where a pendulum
encoder is fitted (``[encoder] pendulum_address``) and the pendulum may swing a little about a
stable rest (hung down, or held by a spring; not leaning on an end stop). Nobody has to put the
spin axis on a mark.

The physics (rig/mock/dynamics.py, docs/control.md): the angular momentum of pendulum + CMG about
the pivot is ``L = I·θ̇ + J_Ws·Ω·cos γ`` and ``dL/dt`` is the external torque (gravity or a
spring, pivot friction). The gimbal moving therefore turns the pendulum with
``−J_Ws·Ω·d(cos γ)/dt = +J_Ws·Ω·γ̇·sin γ`` (the pendulum receives −M_x, M_x = −J_Ws·Ω·γ̇·sin γ).
The encoder reads ``γ_m``, and the plant's γ = s·(γ_m − δ), with δ the reading at the true
γ = 0 and s = ±1; ``cos γ = cos(γ_m − δ) = cos δ·cos γ_m + sin δ·sin γ_m`` whatever s. With the
rotor spinning at the profile's Ω, the gimbal is swept slowly on the drive (a sinusoid of
``--amplitude`` about where it stands, its peak rate within ``limits.gimbal_rate_max_rad_s``)
and the momentum balance is fitted by least squares over the logged run (:func:`fit_offset`),
integrated twice from the window's start so that neither θ̈ nor a differentiated θ̇ enters::

    θ(t) = c₀ + c₁·τ + c₂·τ² − (c/I)·∫θ − (k/I)·∬θ − (a/I)·∫(Ω/Ω₀)·cos γ_m − (b/I)·∫(Ω/Ω₀)·sin γ_m

where ``(a, b) = J_Ws·Ω₀·(cos δ, sin δ)``; c₀, c₁, c₂ hold the initial angle and momentum and
the restoring torque's rest angle, c the pivot friction and k the restoring stiffness (gravity
linearised, or a spring: small swings); Ω is the ESC's measured speed (its speed loop lets it
move by a few tenths of a rad/s as the pendulum swings, which matters at this precision). Then
``δ = atan2(b, a)``, with its standard error from the fit's covariance widened by the AR(1)
factor of the residuals (they are correlated, as in any integrated fit). That error counts the
noise only; the difference between the estimates of the window's two halves is reported with
it, for what the model leaves out.

The direction s is not in the pendulum's response at all (cos is even: a mirrored encoder gives
the same response), so it comes from the check of the guided calibration, done on the same
sweep: the encoder's move against the drive's (their slope must be ±1 within
:data:`~rig.bringup.calibrate.SCALE_TOLERANCE`; its sign is s). Then, as the guided path,
``angle_offset_rad = s·(o_old − δ)`` and ``direction = s·d_old`` (wrapped; see :func:`solve`),
shown as a diff and written with :class:`~rig.config.editing.ProfileEdit`.

A fit that cannot converge (the pendulum hardly moved: clamped, on its stop, the rotor at rest;
a singular fit) raises :class:`~rig.bringup.calibrate.CalibrationError`: one line, exit code 2,
nothing written; the run has already ended in the usual spin-down (its run folder kept).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rig.bringup.calibrate import SCALE_TOLERANCE, Calibration, CalibrationError
from rig.bringup.procedure import GimbalSteps, HoldDrive, Procedure, Settle, hold_on_drive
from rig.config import RigProfile
from rig.errors import ConfigError
from rig.experiments.guard import wrap_pi
from rig.experiments.phases import PhaseHandler, RunContext
from rig.experiments.states import Fail, Phase
from rig.telemetry.ring import FloatArray
from rig.telemetry.run_folder import Run

#: The fitted gyroscopic response must exceed its standard error this many times.
RESPONSE_SNR_MIN = 20.0
#: Largest standard error of δ that is written, rad (0.5°).
OFFSET_SE_MAX_RAD = math.radians(0.5)
#: Largest ``--amplitude``, degrees.
AMPLITUDE_MAX_DEG = 45.0
#: Time held still with the rotor at speed before the sweep (and after it, in the fit), s.
SETTLE_S = 1.0


@dataclass(frozen=True)
class SweepPlan:
    """The gimbal's sweep of the measured calibration.

    Attributes:
        amplitude_rad: Amplitude of the sinusoid about the gimbal's present angle, rad.
        period_s: Its period, s.
        cycles: Full periods (the first and last ramped in and out).
        omega_rad_s: Rotor speed, rad/s (the profile's Ω).
    """

    amplitude_rad: float
    period_s: float
    cycles: int
    omega_rad_s: float

    @property
    def peak_rate_rad_s(self) -> float:
        """Largest gimbal rate of the sweep, rad/s (the ramps stay below it)."""
        return self.amplitude_rad * 2 * math.pi / self.period_s * 1.2

    @property
    def duration_s(self) -> float:
        """Length of the sweep, s."""
        return self.period_s * self.cycles

    @classmethod
    def from_options(cls, rig: RigProfile, *, amplitude_deg: float, period_s: float,
                     cycles: int) -> SweepPlan:
        """Check the options against the profile (the pendulum encoder, the rate limit).

        Raises:
            ConfigError: One line naming the option or field, its value and the allowed range.
        """
        if rig.encoder.pendulum_address is None:
            raise ConfigError("rig profile: [encoder] pendulum_address is not set: the measured "
                              "calibration reads the pendulum's encoder (without one, use the "
                              "guided calibration: rig calibrate encoder without --measured)")
        if not (math.isfinite(amplitude_deg) and 1.0 <= amplitude_deg <= AMPLITUDE_MAX_DEG):
            raise ConfigError(f"command line: --amplitude = {amplitude_deg:g}: allowed: 1 to "
                              f"{AMPLITUDE_MAX_DEG:g} degrees")
        if not (math.isfinite(period_s) and 0.5 <= period_s <= 60.0):
            raise ConfigError(f"command line: --period = {period_s:g}: allowed: 0.5 to 60 s")
        if not 3 <= cycles <= 50:
            raise ConfigError(f"command line: --cycles = {cycles}: allowed: 3 to 50")
        plan = cls(math.radians(amplitude_deg), period_s, cycles, rig.cmg.Omega_rad_s)
        vmax = rig.limits.gimbal_rate_max_rad_s
        if plan.peak_rate_rad_s > vmax:
            raise ConfigError(
                f"command line: --amplitude {amplitude_deg:g}° over --period {period_s:g} s "
                f"sweeps at up to {math.degrees(plan.peak_rate_rad_s):.3g}°/s: allowed: up to "
                f"{math.degrees(vmax):.4g}°/s (limits.gimbal_rate_max_rad_s); a smaller "
                "amplitude or a longer period")
        return plan

    def at(self, tau: float) -> tuple[float, float]:
        """``(offset, rate)`` of the sweep ``tau`` seconds after it began (0 outside it).

        ``A·e(τ)·sin(ωτ)``, the envelope e rising and falling as a half cosine over the first
        and the last period, so the sweep starts and ends at rest.
        """
        T, total = self.period_s, self.duration_s
        if tau <= 0.0 or tau >= total:
            return 0.0, 0.0
        w = 2 * math.pi / T
        if tau < T:
            e, de = 0.5 * (1 - math.cos(math.pi * tau / T)), 0.5 * math.pi / T * math.sin(
                math.pi * tau / T)
        elif tau > total - T:
            q = total - tau
            e, de = 0.5 * (1 - math.cos(math.pi * q / T)), -0.5 * math.pi / T * math.sin(
                math.pi * q / T)
        else:
            e, de = 1.0, 0.0
        a = self.amplitude_rad
        return a * e * math.sin(w * tau), a * (de * math.sin(w * tau) + e * w * math.cos(w * tau))


class _SpinSweep(PhaseHandler):
    """``SPINUP`` and ``STEADY``: the rotor up to Ω, held; the gimbal still, swept, still again.

    The gimbal is held on the drive's angle throughout (the encoder is what is calibrated).
    """

    def __init__(self, proc: MeasuredCalibration) -> None:
        self.proc = proc
        self._center = math.nan
        self._at_speed: float | None = None

    def step(self, ctx: RunContext, t: float) -> None:
        """See the class."""
        m, rig, plan, proc = ctx.meas, ctx.rig, self.proc.plan, self.proc
        if math.isnan(self._center):
            self._center = m.gamma_drive
        w = plan.omega_rad_s
        ctx.omega_ref = min(w, ctx.omega_ref + rig.esc.spin_up_rate_rad_s2 * ctx.dt)
        ctx.cmd.rotor_mode = "speed"
        ctx.cmd.rotor_speed_rad_s = ctx.omega_ref
        proc.record(ctx, t)
        if ctx.phase == Phase.SPINUP:
            hold_on_drive(ctx, self._center, 0.0)
            if ctx.omega_ref >= w:
                ctx.enter(Phase.STEADY, t)
            return
        if self._at_speed is None:
            hold_on_drive(ctx, self._center, 0.0)
            if abs(m.Omega - w) <= rig.esc.steady_tolerance * w:
                self._at_speed = t
                proc.sweep_window = (t + SETTLE_S, t + SETTLE_S + plan.duration_s)
            elif t - ctx.phase_t0 > rig.sequence.steady_timeout_s:
                raise Fail(f"ESC: rotor not at {w:g} rad/s {rig.sequence.steady_timeout_s:g} s "
                           f"after the ramp (at {m.Omega:.1f} rad/s)")
            return
        t0, t1 = proc.sweep_window
        d, r = plan.at(t - t0)
        hold_on_drive(ctx, self._center + d, r)
        if t >= t1 + SETTLE_S:
            ctx.enter(Phase.SPINDOWN, t)


class MeasuredCalibration(Procedure):
    """The run of the measured calibration (see the module docstring).

    Attributes:
        plan: The sweep.
        sweep_window: ``(start, end)`` of the sweep on the run clock (NaN: never reached).
    """

    name = "calibrate-encoder-measured"
    phase_text = {Phase.MOVE: "holding the gimbal",  # noqa: RUF012
                  Phase.STEADY: "rotor at speed: the gimbal still, swept, still again",
                  Phase.SPINDOWN: "sweep done: the rotor spins down, the gimbal held"}

    def __init__(self, plan: SweepPlan) -> None:
        super().__init__()
        self.plan = plan
        self.sweep_window = (math.nan, math.nan)

    def handlers(self) -> dict[Phase, PhaseHandler]:
        """See :class:`Procedure`."""
        spin = _SpinSweep(self)
        return {Phase.MOVE: GimbalSteps([Settle(0.2)], self, then=Phase.SPINUP),
                Phase.SPINUP: spin, Phase.STEADY: spin, Phase.SPINDOWN: HoldDrive(self)}

    def duration_s(self, rig: RigProfile) -> float:
        """See :class:`Procedure`."""
        ramp = self.plan.omega_rad_s / rig.esc.spin_up_rate_rad_s2
        return 2 * ramp + self.plan.duration_s + 2 * SETTLE_S + rig.sequence.steady_timeout_s

    def lengths(self, rig: RigProfile) -> dict[Phase, float]:
        """See :class:`Procedure`."""
        ramp = self.plan.omega_rad_s / rig.esc.spin_up_rate_rad_s2
        return {Phase.ARM: 0.1, Phase.MOVE: 0.2, Phase.SPINUP: ramp,
                Phase.STEADY: self.plan.duration_s + 2 * SETTLE_S, Phase.SPINDOWN: ramp,
                Phase.SAFE_STOP: ramp}

    def describe(self) -> dict[str, Any]:
        """See :class:`Procedure`."""
        p = self.plan
        return {"name": self.name, "amplitude_rad": p.amplitude_rad, "period_s": p.period_s,
                "cycles": p.cycles, "omega_rad_s": p.omega_rad_s}

    def reading(self, ctx: RunContext) -> tuple[float, ...] | None:
        """``(Ω, γ encoder, drive angle, θ)``."""
        m = ctx.meas
        return (m.Omega, m.gamma, m.gamma_drive, m.theta)

    def format_reading(self, values: tuple[float, ...]) -> str:
        """See :class:`Procedure`."""
        w, g, gd, th = values
        return (f"Ω {w:7.1f} rad/s   γ encoder {math.degrees(g):+9.3f}°   drive angle "
                f"{math.degrees(gd):+9.3f}°   θ {math.degrees(th):+8.3f}°")


@dataclass(frozen=True)
class OffsetFit:
    """What :func:`fit_offset` found.

    Attributes:
        delta_rad: δ, what the encoder (old calibration) reads at the true γ = 0, rad.
        delta_se_rad: Its standard error (1 σ), rad.
        sign: s = ±1, the encoder's move over the drive's (its sign).
        ratio: That slope (≈ ±1).
        response_rad_s: |(a, b)|/I, the fitted gyroscopic response, rad/s per unit of cos γ.
        response_snr: It over its standard error.
        theta_swing_rad: The pendulum's swing over the window (largest minus smallest θ).
        residual_rms_rad: RMS of the fit's residual (in θ), rad.
        halves_rad: |δ of the first half − δ of the second half| of the window (NaN: a half
            could not be fitted): the model's errors, which the standard error does not count.
        rows: Samples fitted.
    """

    delta_rad: float
    delta_se_rad: float
    sign: int
    ratio: float
    response_rad_s: float
    response_snr: float
    theta_swing_rad: float
    residual_rms_rad: float
    halves_rad: float
    rows: int

    def to_json(self) -> dict[str, Any]:
        """The fit as JSON values."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def fit_offset(run: Run, window: tuple[float, float], omega_rad_s: float) -> OffsetFit:
    """δ and s from the logged run over ``window`` (run clock, s) (see the module docstring).

    Raises:
        CalibrationError: Too few samples, the gimbal or the pendulum hardly moved, the encoder
            did not follow the drive in scale, or the fit is singular or too uncertain.
    """
    t0, t1 = window
    if not (math.isfinite(t0) and math.isfinite(t1)):
        raise CalibrationError("calibration cannot converge: the sweep never ran (the rotor did "
                               "not reach its speed); nothing written")
    cols = run.columns
    t_all = cols["t"]
    sel = (t_all >= t0) & (t_all <= t1)
    t = t_all[sel]
    g = cols["gamma"][sel]
    gd = cols["gamma_drive"][sel]
    om = cols["Omega"][sel]
    th = np.unwrap(cols["theta"][sel])  # a hanging pendulum reads about ±π
    ok = np.isfinite(t) & np.isfinite(g) & np.isfinite(gd) & np.isfinite(om) & np.isfinite(th)
    t, g, gd, om, th = t[ok], g[ok], gd[ok], om[ok], th[ok]
    n = len(t)
    if n < 200:
        raise CalibrationError(f"calibration cannot converge: only {n} complete samples in the "
                               "sweep (encoder, drive, ESC, pendulum encoder); nothing written")
    # The direction: the encoder's move against the drive's, over the sweep.
    gu = np.unwrap(g)
    dg, dd = gu - gu.mean(), gd - gd.mean()
    span = float(dd.max() - dd.min())
    if span < math.radians(1.0):
        raise CalibrationError(f"calibration cannot converge: the drive moved only "
                               f"{math.degrees(span):.2f}° over the sweep (blocked gimbal, torque "
                               "limit limits.u_max_nm too low?); nothing written")
    ratio = float(np.dot(dg, dd) / np.dot(dd, dd))
    if abs(abs(ratio) - 1.0) > SCALE_TOLERANCE:
        raise CalibrationError(
            f"calibration cannot converge: the encoder moved {ratio:+.3f} times the drive over "
            f"the sweep (allowed ±1 within {SCALE_TOLERANCE:.0%}): check encoder.bits and "
            "drive.gear_ratio, and the encoder's coupling; nothing written")
    sign = 1 if ratio > 0 else -1
    if float(np.ptp(th)) == 0.0:
        raise CalibrationError("calibration cannot converge: the pendulum did not move at all "
                               "(is it clamped?); nothing written")
    scale = om / omega_rad_s
    x, y, c, s2 = _balance_fit(t, g, scale, th)
    r2 = x * x + y * y
    resp = math.sqrt(r2)
    grad_r = np.array([x, y]) / max(resp, 1e-300)
    resp_se = math.sqrt(max(float(grad_r @ c @ grad_r), 0.0))
    snr = resp / resp_se if resp_se > 0 else math.inf
    swing = float(th.max() - th.min())
    if not (snr >= RESPONSE_SNR_MIN):
        raise CalibrationError(
            f"calibration cannot converge: too little pendulum response (gyroscopic term "
            f"{resp:.3g} ± {resp_se:.2g}, {snr:.1f} σ, allowed ≥ {RESPONSE_SNR_MIN:g} σ; the "
            f"pendulum swung {math.degrees(swing):.3f}°): is it free to swing, the rotor at "
            "speed? A larger --amplitude or more --cycles; nothing written")
    delta = math.atan2(y, x)
    grad = np.array([-y, x]) / r2
    se = math.sqrt(max(float(grad @ c @ grad), 0.0))
    # The covariance counts the noise only; what the model leaves out (on the mock: the ESC's
    # Ω against the rotor's) shows as a difference between the estimates of the window's two
    # halves (each less certain than the whole: an upper bound rather than an estimate).
    half = n // 2
    try:
        x1, y1, _, _ = _balance_fit(t[:half], g[:half], scale[:half], th[:half])
        x2, y2, _, _ = _balance_fit(t[half:], g[half:], scale[half:], th[half:])
        halves = abs(wrap_pi(math.atan2(y1, x1) - math.atan2(y2, x2)))
    except CalibrationError:
        halves = math.nan
    if not se <= OFFSET_SE_MAX_RAD:
        raise CalibrationError(
            f"calibration cannot converge: the offset is {math.degrees(delta):+.2f}° ± "
            f"{math.degrees(se):.2f}° (allowed ± {math.degrees(OFFSET_SE_MAX_RAD):g}°): a larger "
            "--amplitude or more --cycles; nothing written")
    return OffsetFit(delta_rad=delta, delta_se_rad=se, sign=sign, ratio=ratio,
                     response_rad_s=resp, response_snr=snr, theta_swing_rad=swing,
                     residual_rms_rad=math.sqrt(s2), halves_rad=halves, rows=n)


def _balance_fit(t: FloatArray, g: FloatArray, scale: FloatArray,
                 th: FloatArray) -> tuple[float, float, FloatArray, float]:
    """``(x, y, cov, s²)``: the gyroscopic coefficients ∝ (cos δ, sin δ), their covariance.

    Raises:
        CalibrationError: The fit is singular.
    """
    n = len(t)
    # The momentum balance integrated twice from the window's start (no θ̇, no θ̈): θ against
    # 1, τ, τ² (initial angle, momentum, rest angle), ∫θ, ∬θ (friction, stiffness) and
    # ∫(Ω/Ω₀)·cos γ_m, ∫(Ω/Ω₀)·sin γ_m (the gyroscopic term, Ω as the ESC measured it).
    tau = t - t[0]
    th_c = th - th.mean()

    def cum(y: FloatArray) -> FloatArray:
        return np.concatenate(([0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(tau))))

    i1 = cum(th_c)
    X = np.column_stack([np.ones(n), tau, tau * tau, i1, cum(i1), cum(scale * np.cos(g)),
                         cum(scale * np.sin(g))])
    norms = np.linalg.norm(X, axis=0)
    if not bool(np.all(norms > 0)):
        raise CalibrationError("calibration cannot converge: the pendulum did not move at all "
                               "(is it clamped?); nothing written")
    Xn = X / norms
    coef, _, rank, sv = np.linalg.lstsq(Xn, th_c, rcond=None)
    if rank < X.shape[1] or sv[-1] < 1e-12 * sv[0]:
        raise CalibrationError("calibration cannot converge: the fit is singular (the pendulum "
                               "did not move: is it clamped or on its stop?); nothing written")
    resid = th_c - Xn @ coef
    dof = max(n - X.shape[1], 1)
    s2 = float(resid @ resid) / dof
    # Residuals of an integrated fit are correlated: widen the covariance by the AR(1) factor
    # (1 + ρ)/(1 − ρ) of the residuals' lag-one correlation ρ (an effective sample size).
    rho = float(resid[1:] @ resid[:-1]) / max(float(resid @ resid), 1e-300)
    rho = min(max(rho, 0.0), 0.999)
    cov = s2 * (1 + rho) / (1 - rho) * np.linalg.inv(Xn.T @ Xn) / np.outer(norms, norms)
    beta = coef / norms
    # θ ∋ −(a/I)·∫cos γ_m − (b/I)·∫sin γ_m with I > 0: (x, y) ∝ (a, b) = J_Ws·Ω·(cos δ, sin δ).
    x, y = -float(beta[5]), -float(beta[6])
    return x, y, cov[5:7, 5:7], s2


def solve(rig: RigProfile, fit: OffsetFit) -> Calibration:
    """The new ``angle_offset_rad`` and ``direction`` from the fit.

    The old calibration reads γ_m = d·raw + o and the plant's γ = s·(γ_m − δ); the new one must
    read γ itself: ``d_new = s·d``, ``o_new = s·(o − δ)``, wrapped to [−π, π) (the guided
    path's :func:`rig.bringup.calibrate.solve` gives the same with δ its reading at the mark).
    """
    d_old, o_old = rig.encoder.direction, rig.encoder.angle_offset_rad
    return Calibration(angle_offset_rad=wrap_pi(fit.sign * (o_old - fit.delta_rad)),
                       direction=fit.sign * d_old, ratio=fit.ratio, at_mark_rad=fit.delta_rad)
