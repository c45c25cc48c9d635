"""Least-squares fits of the gimbal's and the rotor's parameters from a logged run (numpy).

Both fits use the equations of motion integrated over short windows, so that nothing is
differentiated twice and the noise of the measured rates enters only once:

- the gimbal (rotor at rest, pendulum held), ``J γ̈ + b γ̇ + c sign γ̇ = u`` over a window
  ``[t_i, t_j]``:  ``J (γ̇_j − γ̇_i) + b (γ_j − γ_i) + c Σ sign(γ̇) dt = Σ u dt``, with the drive's
  velocity estimate γ̇, the encoder's γ and the commanded torque ``u`` (delayed by the drive's
  latency, which the fit finds: the number of ticks with the smallest residual); only windows
  in which the gimbal slides one way at :data:`MIN_RATE_RAD_S` or more (at rest and through a
  reversal the friction sticks, and ``c sign γ̇`` would bias the viscous term);
- the rotor, ``J_Ws Ω̇ + b_r Ω + c_r sign Ω = K_t I``, with the ESC's measured current ``I``
  and the motor's torque constant ``K_t``: an output-error fit of the measured speed, segment
  by segment (spin-up, coast, braking, coast), on the equation's closed-form solution
  (:func:`fit_rotor`).

Each estimate comes with its standard error, from the fit's covariance ``s² (XᵀX)⁻¹`` (``s²``
the residual variance, X the regressors or the Jacobian), and the fit with its residual (RMS,
and relative to the RMS of the right-hand side). A fit that cannot be trusted — too few rows,
a regressor matrix that is (nearly) singular, an estimate that is not physical or not
determined to better than :data:`MAX_RELATIVE_SE` — raises :class:`IdentificationError` (one
line, exit code 2).

The backlash, where the drive's motor encoder and the gimbal encoder are both read: their
difference ``γ_drive − γ`` is ``d₀ + (β/2) sign u + u / k`` (the play β, the gear's compliance
1/k), fitted on the ticks where the torque is clearly away from zero.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from rig.errors import ConfigError

FloatArray = npt.NDArray[np.float64]

#: An estimate with a larger relative standard error than this makes the fit fail.
MAX_RELATIVE_SE = 0.25
#: Largest condition number of the column-scaled regressor matrix.
MAX_CONDITION = 1e6
#: Fewest rows (windows) a fit needs.
MIN_ROWS = 20


class IdentificationError(ConfigError):
    """An identification that cannot converge or cannot be trusted (exit code 2)."""


@dataclass(frozen=True, slots=True)
class Estimate:
    """One fitted parameter.

    Attributes:
        name: Its key in ``[identified]``.
        value: The estimate.
        se: Its standard error (1 σ, from the fit's covariance).
        unit: Its unit.
    """

    name: str
    value: float
    se: float
    unit: str

    def describe(self) -> str:
        """``J_Tg = 0.04170 ± 0.00012 kg m² (0.3 %)``."""
        rel = f" ({abs(self.se / self.value):.1%})" if self.value else ""
        return f"{self.name} = {self.value:.5g} ± {self.se:.2g} {self.unit}{rel}"


@dataclass
class FitResult:
    """A fit's estimates and how well it fits.

    Attributes:
        what: ``gimbal`` or ``rotor``.
        estimates: The fitted parameters, in order.
        residual_rms: RMS of the fit's residual, in the unit of its right-hand side.
        residual_rel: ``residual_rms`` over the RMS of the right-hand side.
        rows: How many windows entered the fit.
        condition: Condition number of the column-scaled regressor matrix.
        extra: Anything else the fit found (the drive's latency in ticks, ...).
    """

    what: str
    estimates: list[Estimate]
    residual_rms: float
    residual_rel: float
    rows: int
    condition: float
    extra: dict[str, float] = field(default_factory=dict)

    def __getitem__(self, name: str) -> Estimate:
        for e in self.estimates:
            if e.name == name:
                return e
        raise KeyError(name)

    def values(self) -> dict[str, float]:
        """``{name: value}`` of every estimate."""
        return {e.name: e.value for e in self.estimates}

    def to_json(self) -> dict[str, object]:
        """The result for the run's manifest."""
        return {"what": self.what, "residual_rms": self.residual_rms,
                "residual_rel": self.residual_rel, "rows": self.rows,
                "condition": self.condition, "extra": dict(self.extra),
                "estimates": [{"name": e.name, "value": e.value, "se": e.se, "unit": e.unit}
                              for e in self.estimates]}


def least_squares(X: FloatArray, y: FloatArray, names: Sequence[str], units: Sequence[str],
                  what: str) -> FitResult:
    """Ordinary least squares ``y ≈ X θ`` with standard errors; refuses what cannot be trusted.

    Raises:
        IdentificationError: Too few rows, a (nearly) singular regressor matrix, or no residual
            degrees of freedom.
    """
    n, p = X.shape
    if n < max(MIN_ROWS, p + 2):
        raise IdentificationError(f"identify {what}: only {n} usable windows of data (at "
                                  f"least {max(MIN_ROWS, p + 2)} needed): the run was too short "
                                  "or the rig did not move")
    finite = np.isfinite(X).all(axis=1) & np.isfinite(y)
    X, y = X[finite], y[finite]
    n = y.size
    if n < max(MIN_ROWS, p + 2):
        raise IdentificationError(f"identify {what}: only {n} windows with every sample "
                                  "present: the log has gaps")
    scale = np.sqrt((X * X).mean(axis=0))
    if not np.all(scale > 0):
        zero = [names[i] for i in range(p) if not scale[i] > 0]
        raise IdentificationError(f"identify {what}: nothing in the run excites "
                                  f"{', '.join(zero)} (a singular fit): too little excitation")
    Xs = X / scale
    cond = float(np.linalg.cond(Xs))
    if not math.isfinite(cond) or cond > MAX_CONDITION:
        raise IdentificationError(f"identify {what}: the fit is singular (condition number "
                                  f"{cond:.3g}, limit {MAX_CONDITION:.0g}): too little "
                                  "excitation to tell the parameters apart")
    theta_s, *_ = np.linalg.lstsq(Xs, y, rcond=None)
    resid = y - Xs @ theta_s
    dof = n - p
    s2 = float(resid @ resid) / dof
    cov_s = s2 * np.linalg.inv(Xs.T @ Xs)
    theta = theta_s / scale
    se = np.sqrt(np.diag(cov_s)) / scale
    y_rms = float(np.sqrt(np.mean(y * y)))
    rms = float(np.sqrt(np.mean(resid * resid)))
    return FitResult(
        what=what,
        estimates=[Estimate(nm, float(v), float(s), u)
                   for nm, v, s, u in zip(names, theta, se, units, strict=True)],
        residual_rms=rms, residual_rel=rms / y_rms if y_rms > 0 else math.inf, rows=n,
        condition=cond)


def check_physical(fit: FitResult, positive: Sequence[str], nonneg: Sequence[str]) -> None:
    """Refuse estimates that are not physical or not determined well enough.

    Raises:
        IdentificationError: A parameter that must be positive is not, a friction is clearly
            negative, or a positive parameter's relative standard error exceeds
            :data:`MAX_RELATIVE_SE`.
    """
    for name in positive:
        e = fit[name]
        if not e.value > 0:
            raise IdentificationError(f"identify {fit.what}: {e.describe()}: not positive, the "
                                      "fit did not converge (too little excitation?)")
        if e.se > MAX_RELATIVE_SE * e.value:
            raise IdentificationError(
                f"identify {fit.what}: {e.describe()}: not determined (standard error above "
                f"{MAX_RELATIVE_SE:.0%}): too little excitation")
    for name in nonneg:
        e = fit[name]
        if e.value < -3.0 * e.se:
            raise IdentificationError(f"identify {fit.what}: {e.describe()}: a negative "
                                      "friction, the model does not fit the run")


# ---------------------------------------------------------------------------------- gimbal


@dataclass(frozen=True, slots=True)
class GimbalData:
    """What the gimbal fit reads from the excitation's ticks (equally spaced by ``dt``).

    Attributes:
        gamma: The encoder's angle, rad.
        gamma_dot: The drive's velocity estimate, rad/s.
        u: The torque commanded on each tick, gimbal side, N m.
        dt: The loop period, s.
        gamma_drive: The drive's motor encoder, gimbal side, rad (None: not read).
    """

    gamma: FloatArray
    gamma_dot: FloatArray
    u: FloatArray
    dt: float
    gamma_drive: FloatArray | None = None


#: The gimbal fit's windows: this many ticks each (20 ms at 500 Hz).
GIMBAL_WINDOW = 10
#: Windows with a rate below this (gimbal side) are left out: near rest the gimbal sticks.
MIN_RATE_RAD_S = 0.05
#: The drive latencies tried, ticks.
LATENCIES = range(0, 5)


def _gimbal_rows(d: GimbalData, latency: int, window: int) -> tuple[FloatArray, FloatArray]:
    n = d.gamma.size
    u = np.empty(n)
    u[:latency] = 0.0
    u[latency:] = d.u[:n - latency] if latency else d.u
    start = np.arange(latency, n - window, window)
    end = start + window
    csum_u = np.concatenate([[0.0], np.cumsum(u)]) * d.dt
    gd = d.gamma_dot
    # sign of the rate over each tick's interval (the mean of its two ends)
    mid = 0.5 * (gd[:-1] + gd[1:])
    csum_s = np.concatenate([[0.0], np.cumsum(np.sign(mid))]) * d.dt
    y = csum_u[end] - csum_u[start]
    X = np.column_stack([gd[end] - gd[start], d.gamma[end] - d.gamma[start],
                         csum_s[end] - csum_s[start]])
    # Only windows in which the gimbal slides one way throughout: near rest and through a
    # reversal the friction is not c·sign(γ̇) (it holds the gimbal, or the drive's rate is noise).
    slow = np.abs(gd) < MIN_RATE_RAD_S
    csum_slow = np.concatenate([[0], np.cumsum(slow)])
    steady = ((csum_slow[end + 1] - csum_slow[start]) == 0) & (np.sign(gd[start])
                                                               == np.sign(gd[end]))
    return X[steady], y[steady]


def fit_gimbal(d: GimbalData, *, window: int = GIMBAL_WINDOW) -> FitResult:
    """J_Tg, viscous and Coulomb friction of the gimbal (and the drive's latency, ticks).

    Raises:
        IdentificationError: The fit cannot be trusted (see :func:`least_squares`).
    """
    names = ("J_Tg", "gimbal_viscous_nm_s_rad", "gimbal_coulomb_nm")
    units = ("kg m²", "N m s/rad", "N m")
    best: FitResult | None = None
    for lat in LATENCIES:
        X, y = _gimbal_rows(d, lat, window)
        fit = least_squares(X, y, names, units, "gimbal")
        if best is None or fit.residual_rms < best.residual_rms:
            best = fit
            best.extra["latency_ticks"] = float(lat)
    assert best is not None
    check_physical(best, positive=("J_Tg",), nonneg=names[1:])
    if d.gamma_drive is not None and np.isfinite(d.gamma_drive).mean() > 0.9:
        backlash = fit_backlash(d.gamma, d.gamma_drive, d.u)
        if backlash is not None:
            best.estimates.append(backlash)
    return best


def fit_backlash(gamma: FloatArray, gamma_drive: FloatArray, u: FloatArray) -> Estimate | None:
    """The gear's play between the two encoders, or None when the run cannot tell.

    ``γ_drive − γ = d₀ + (β/2) sign u + u / k`` on the ticks with ``|u|`` above a third of its
    largest value (near zero torque the gear floats in its play).
    """
    ok = np.isfinite(gamma) & np.isfinite(gamma_drive) & np.isfinite(u)
    big = ok & (np.abs(u) > np.abs(u[ok]).max() / 3.0) if ok.any() else ok
    if big.sum() < 50 or np.all(u[big] > 0) or np.all(u[big] < 0):
        return None
    diff = gamma_drive[big] - gamma[big]
    X = np.column_stack([np.ones(diff.size), 0.5 * np.sign(u[big]), u[big]])
    theta, *_ = np.linalg.lstsq(X, diff, rcond=None)
    resid = diff - X @ theta
    s2 = float(resid @ resid) / max(1, diff.size - 3)
    cov = s2 * np.linalg.inv(X.T @ X)
    value, se = float(theta[1]), float(math.sqrt(cov[1, 1]))
    # A play cannot be negative, and one within two standard errors of zero is not resolved:
    # the gear counts as rigid (0), the standard error says how small a play would show.
    return Estimate("gimbal_backlash_rad", value if value > 2.0 * se else 0.0, se, "rad")


# ---------------------------------------------------------------------------------- rotor


@dataclass(frozen=True, slots=True)
class RotorData:
    """The ESC's samples of a rotor identification.

    Attributes:
        t: When each sample was taken, s.
        omega: Rotor speed, rad/s.
        current: The ESC's measured motor current, A.
        segment: A label per sample; windows never span two segments (spin-up, coast, brake).
    """

    t: FloatArray
    omega: FloatArray
    current: FloatArray
    segment: npt.NDArray[np.int64]


def _segment_speed(t: FloatArray, omega0: float, alpha: float, beta: float) -> FloatArray:
    """Ω(t) of ``Ω̇ = α − β Ω`` from ``Ω(0) = omega0`` (β ≥ 0; β = 0 a straight line)."""
    if beta <= 1e-12:
        return omega0 + alpha * t
    return omega0 * np.exp(-beta * t) - (alpha / beta) * np.expm1(-beta * t)


def fit_rotor(d: RotorData, kt_nm_a: float, *, skip: int = 3) -> FitResult:
    """J_Ws and the rotor's viscous and Coulomb friction, from every ESC sample.

    Within a segment the current is (nearly) constant, so ``J Ω̇ = K_t Ī − b Ω − c`` has the
    closed-form solution of :func:`_segment_speed`; the speed of every segment (from a starting
    speed of its own, a nuisance parameter) is fitted to the measured Ω by nonlinear least
    squares (:func:`scipy.optimize.least_squares`), the standard errors from its Jacobian. The
    first ``skip`` samples of every segment are left out (the current settling after a change
    of command). The rotor turns one way throughout (Ω > 0), so sign Ω = 1.

    Raises:
        IdentificationError: The fit cannot be trusted.
    """
    from scipy.optimize import least_squares as nls

    seg = d.segment
    bounds = np.flatnonzero(np.diff(seg)) + 1
    parts: list[tuple[FloatArray, FloatArray, float]] = []
    for a, b in zip(np.concatenate([[0], bounds]), np.concatenate([bounds, [seg.size]]),
                    strict=True):
        a = int(a) + skip
        if b - a < 10:
            continue
        t, om, cur = d.t[a:b], d.omega[a:b], d.current[a:b]
        if np.any(om <= 0) or not np.isfinite(om).all():
            continue
        parts.append((t - t[0], om, float(np.mean(cur))))
    n = sum(p[1].size for p in parts)
    if len(parts) < 2 or n < MIN_ROWS:
        raise IdentificationError("identify rotor: too few samples of a spinning rotor to fit "
                                  f"({len(parts)} segments, {n} samples): the rotor did not "
                                  "spin up, or the log has gaps")
    J0 = 1e-2
    x0 = np.array([J0, 0.0, 0.0, *(p[1][0] for p in parts)])
    scale_om = max(1.0, float(np.max([np.abs(p[1]).max() for p in parts])))

    def resid(x: FloatArray) -> FloatArray:
        J, b, c = x[0], x[1], x[2]
        out = []
        for k, (t, om, cur) in enumerate(parts):
            alpha = (kt_nm_a * cur - c) / J
            out.append(_segment_speed(t, x[3 + k], alpha, max(b, 0.0) / J) - om)
        return np.concatenate(out)

    lo = np.array([1e-6, 0.0, 0.0, *([-np.inf] * len(parts))])
    hi = np.array([10.0, 10.0, 10.0, *([np.inf] * len(parts))])
    x_scale = np.array([J0, 1e-4, 1e-2, *([scale_om] * len(parts))])
    sol = nls(resid, x0, bounds=(lo, hi), x_scale=x_scale, method="trf", xtol=1e-12,
              ftol=1e-12, gtol=1e-12, max_nfev=2000)
    if not sol.success:
        raise IdentificationError(f"identify rotor: the fit did not converge ({sol.message})")
    r = sol.fun
    dof = r.size - sol.x.size
    Jac = sol.jac * x_scale
    cond = float(np.linalg.cond(Jac))
    if not math.isfinite(cond) or cond > MAX_CONDITION:
        raise IdentificationError(f"identify rotor: the fit is singular (condition number "
                                  f"{cond:.3g}): too little excitation to tell the parameters "
                                  "apart")
    s2 = float(r @ r) / max(1, dof)
    cov = s2 * np.linalg.inv(Jac.T @ Jac) * np.outer(x_scale, x_scale)
    se = np.sqrt(np.diag(cov))
    rms = float(np.sqrt(np.mean(r * r)))
    om_all = np.concatenate([p[1] for p in parts])
    spread = float(np.std(om_all))
    fit = FitResult(
        what="rotor",
        estimates=[Estimate("J_Ws", float(sol.x[0]), float(se[0]), "kg m²"),
                   Estimate("rotor_viscous_nm_s_rad", float(sol.x[1]), float(se[1]),
                            "N m s/rad"),
                   Estimate("rotor_coulomb_nm", float(sol.x[2]), float(se[2]), "N m")],
        residual_rms=rms, residual_rel=rms / spread if spread > 0 else math.inf, rows=r.size,
        condition=cond, extra={"segments": float(len(parts))})
    check_physical(fit, positive=("J_Ws",),
                   nonneg=("rotor_viscous_nm_s_rad", "rotor_coulomb_nm"))
    return fit


def relative_errors(fit: FitResult, truth: Mapping[str, float]) -> dict[str, float]:
    """``|estimate − truth| / truth`` for every estimate with a true value (the mock's tests)."""
    return {k: abs(fit[k].value - v) / abs(v) for k, v in truth.items()}
