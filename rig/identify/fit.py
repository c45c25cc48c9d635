"""Least-squares fits of the gimbal's and the rotor's parameters from a logged run (numpy).

Both fits use the equations of motion integrated over short windows, so that nothing is
differentiated twice and the noise of the measured rates enters only once:

- the gimbal (rotor at rest, pendulum held), ``J γ̈ + b γ̇ + c sign γ̇ = u`` over a window
  ``[t_i, t_j]``:  ``J (γ̇_j − γ̇_i) + b (γ_j − γ_i) + c Σ sign(γ̇) dt = Σ u dt``, with the drive's
  velocity estimate γ̇, the encoder's γ and the commanded torque ``u`` (delayed by the drive's
  latency, which the fit finds: the number of ticks with the smallest residual);
- the rotor, ``J_Ws Ω̇ + b_r Ω + c_r sign Ω = K_t I`` over windows of the ESC's samples, with
  the ESC's measured current ``I`` and the motor's torque constant ``K_t``.

Each estimate comes with its standard error, from the fit's covariance ``s² (XᵀX)⁻¹`` (``s²``
the residual variance), and the fit with its residual (RMS, and relative to the RMS of the
right-hand side). A fit that cannot be trusted — too few rows, a regressor matrix that is
(nearly) singular, an estimate that is not physical or not determined to better than
:data:`MAX_RELATIVE_SE` — raises :class:`IdentificationError` (one line, exit code 2).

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
    return X, y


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
    # A play cannot be negative: a negative estimate is noise about zero.
    return Estimate("gimbal_backlash_rad", max(0.0, value), se, "rad")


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


#: The rotor fit's windows: this many ESC samples each.
ROTOR_WINDOW = 5


def fit_rotor(d: RotorData, kt_nm_a: float, *, window: int = ROTOR_WINDOW,
              skip: int = 3) -> FitResult:
    """J_Ws and the rotor's viscous and Coulomb friction.

    Windows of ``window`` samples inside one segment, the first ``skip`` samples of every
    segment left out (the current settling after a change of command).

    Raises:
        IdentificationError: The fit cannot be trusted.
    """
    rows_X: list[FloatArray] = []
    rows_y: list[FloatArray] = []
    seg = d.segment
    bounds = np.flatnonzero(np.diff(seg)) + 1
    for a, b in zip(np.concatenate([[0], bounds]), np.concatenate([bounds, [seg.size]]),
                    strict=True):
        a = a + skip
        if b - a < window + 1:
            continue
        t, om, cur = d.t[a:b], d.omega[a:b], d.current[a:b]
        dt = np.diff(t)
        # trapezoids between samples
        int_i = np.concatenate([[0.0], np.cumsum(0.5 * (cur[1:] + cur[:-1]) * dt)])
        int_o = np.concatenate([[0.0], np.cumsum(0.5 * (om[1:] + om[:-1]) * dt)])
        sgn = np.sign(om)
        int_s = np.concatenate([[0.0], np.cumsum(0.5 * (sgn[1:] + sgn[:-1]) * dt)])
        s = np.arange(0, om.size - window, window)
        e = s + window
        rows_X.append(np.column_stack([om[e] - om[s], int_o[e] - int_o[s],
                                       int_s[e] - int_s[s]]))
        rows_y.append(kt_nm_a * (int_i[e] - int_i[s]))
    if not rows_X:
        raise IdentificationError("identify rotor: no segment of the run is long enough to fit "
                                  "(the rotor did not spin up, or the log has gaps)")
    fit = least_squares(np.concatenate(rows_X), np.concatenate(rows_y),
                        ("J_Ws", "rotor_viscous_nm_s_rad", "rotor_coulomb_nm"),
                        ("kg m²", "N m s/rad", "N m"), "rotor")
    check_physical(fit, positive=("J_Ws",),
                   nonneg=("rotor_viscous_nm_s_rad", "rotor_coulomb_nm"))
    return fit


def relative_errors(fit: FitResult, truth: Mapping[str, float]) -> dict[str, float]:
    """``|estimate − truth| / truth`` for every estimate with a true value (the mock's tests)."""
    return {k: abs(fit[k].value - v) / abs(v) for k, v in truth.items()}
