"""The gimbal's excitation: a faded logarithmic chirp, and the check of its budget.

:class:`Chirp` is evaluated once per tick on the control thread (plain ``math``, nothing
allocated). :func:`check_budget` runs before anything moves: it simulates the frictionless
gimbal of the rig profile (``cmg.J_Tg``) under the chirp and the centring hold, and refuses an
excitation whose torque, excursion or rate would leave the ``[identify]`` budget (friction only
makes the real excursion smaller).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.config import RigProfile
from rig.config.identify import IdentifySection
from rig.errors import ConfigError


@dataclass(frozen=True, slots=True)
class Chirp:
    """``A · w(t) · sin φ(t)``: frequency from ``f0`` to ``f1`` exponentially over ``T``.

    ``w`` fades in and out over ``fade`` with a half cosine each; 0 outside ``[0, T]``.
    """

    amplitude: float
    f0: float
    f1: float
    T: float
    fade: float

    @classmethod
    def from_profile(cls, ident: IdentifySection, amplitude: float | None = None,
                     duration: float | None = None) -> Chirp:
        """The chirp of ``[identify]`` (``amplitude``/``duration``: the command line's)."""
        return cls(ident.excitation_nm if amplitude is None else amplitude, ident.f_lo_hz,
                   ident.f_hi_hz, ident.duration_s if duration is None else duration,
                   ident.fade_s)

    def __call__(self, t: float) -> float:
        """The torque at ``t`` s after the chirp began, N m."""
        if t <= 0.0 or t >= self.T:
            return 0.0
        k = math.log(self.f1 / self.f0) / self.T
        phase = 2.0 * math.pi * self.f0 * (math.exp(k * t) - 1.0) / k
        w = 1.0
        if self.fade > 0:
            if t < self.fade:
                w = 0.5 - 0.5 * math.cos(math.pi * t / self.fade)
            elif t > self.T - self.fade:
                w = 0.5 - 0.5 * math.cos(math.pi * (self.T - t) / self.fade)
        return self.amplitude * w * math.sin(phase)


@dataclass(frozen=True, slots=True)
class Prediction:
    """What the frictionless model predicts for an excitation.

    Attributes:
        angle_rad: Largest excursion from the start angle.
        rate_rad_s: Largest rate.
        torque_nm: Largest total torque (chirp + hold).
    """

    angle_rad: float
    rate_rad_s: float
    torque_nm: float


def hold_torque(J: float, bandwidth_hz: float, err: float, rate: float) -> float:
    """The centring hold's torque: a critically damped PD at ``bandwidth_hz`` on inertia ``J``."""
    wn = 2.0 * math.pi * bandwidth_hz
    return J * (wn * wn * err - 2.0 * wn * rate)


def predict(chirp: Chirp, J: float, bandwidth_hz: float, dt: float) -> Prediction:
    """Simulate the frictionless gimbal (inertia ``J``) under ``chirp`` and the hold."""
    g = gd = 0.0
    peak_g = peak_gd = peak_u = 0.0
    n = int(math.ceil(chirp.T / dt)) + 1
    for k in range(n):
        u = chirp(k * dt) + hold_torque(J, bandwidth_hz, -g, gd)
        gd += u / J * dt
        g += gd * dt
        peak_g, peak_gd, peak_u = max(peak_g, abs(g)), max(peak_gd, abs(gd)), max(peak_u, abs(u))
    return Prediction(peak_g, peak_gd, peak_u)


def check_budget(rig: RigProfile, chirp: Chirp, source: str) -> Prediction:
    """Refuse an excitation that would leave the profile's budget, before anything moves.

    Args:
        rig: The rig profile (``[identify]``, ``cmg.J_Tg``, ``limits``).
        chirp: The excitation.
        source: What to name in the message (the file, or "command line: --torque").

    Raises:
        ConfigError: The chirp's torque is above ``identify.torque_nm``, its frequencies are
            beyond the loop's rate, or the predicted excursion, rate or total torque leaves the
            budget (one line with the figure and the limit; nothing moved).
    """
    ident = rig.identify
    if chirp.amplitude > ident.torque_nm:
        raise ConfigError(f"{source}: excitation torque {chirp.amplitude:g} N m: above the "
                          f"budget identify.torque_nm = {ident.torque_nm:g} N m")
    nyquist = 0.1 * rig.loop.rate_hz
    if chirp.f1 > nyquist:
        raise ConfigError(f"{source}: identify.f_hi_hz = {chirp.f1:g}: allowed: at most "
                          f"loop.rate_hz / 10 = {nyquist:g} Hz")
    if chirp.T <= 2 * chirp.fade:
        raise ConfigError(f"{source}: excitation duration {chirp.T:g} s: must be above twice "
                          f"identify.fade_s = {chirp.fade:g} s")
    pred = predict(chirp, rig.cmg.J_Tg, ident.hold_bandwidth_hz, 1.0 / rig.loop.rate_hz)
    if pred.angle_rad > ident.angle_rad:
        raise ConfigError(
            f"{source}: the excitation ({chirp.amplitude:g} N m from {chirp.f0:g} Hz) would move "
            f"the gimbal {pred.angle_rad:.2f} rad from its start (J_Tg = {rig.cmg.J_Tg:g} kg m², "
            f"no friction): above the budget identify.angle_rad = {ident.angle_rad:g}; lower "
            "the torque or raise identify.f_lo_hz")
    rate_max = rig.limits.gimbal_rate_max_rad_s
    if pred.rate_rad_s > 0.8 * rate_max:
        raise ConfigError(f"{source}: the excitation would reach a gimbal rate of "
                          f"{pred.rate_rad_s:.1f} rad/s: above 80 % of "
                          f"limits.gimbal_rate_max_rad_s = {rate_max:g}")
    if pred.torque_nm > ident.torque_nm:
        raise ConfigError(f"{source}: the excitation and the centring hold would need "
                          f"{pred.torque_nm:.2f} N m: above the budget identify.torque_nm = "
                          f"{ident.torque_nm:g} N m")
    return pred
