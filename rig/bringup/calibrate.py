"""``rig calibrate encoder``: find ``[encoder] angle_offset_rad`` and ``direction``.

γ = 0 is the saturation singularity of a positive command: the rotor's spin axis on the mark
that docs/hardware.md draws (along the pendulum's axis). The guided calibration:

1. the user jogs the gimbal until the spin axis is on the mark (``rig jog --by``, or the
   command's own prompt), and confirms (``--mark-reached``: it is there already; on the mock,
   the mock stands in for the user and jogs to its own true γ = 0, which it knows);
2. one procedure run (:class:`EncoderCalibration`): the gimbal is held still and the encoder
   averaged at the mark, moved a small positive step on the drive (``--step``), averaged again,
   and moved back;
3. the encoder's move is compared with the drive's: their ratio must be ±1 within
   :data:`SCALE_TOLERANCE` (else the calibration cannot converge: a wrong ``encoder.bits`` or
   ``drive.gear_ratio``, a loose coupling), its sign is the direction, and the reading at the
   mark gives the offset (:func:`solve`);
4. the change to the rig profile is shown as a diff and written (:class:`ProfileEdit`) after
   confirmation (``--yes``).

Everything that can refuse (the profile is shipped or not writable, the options) refuses before
anything moves; a calibration that cannot converge is one line, exit code 2, nothing written,
and the rig has already ended its run in the usual safe stop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rig.bringup.procedure import Average, GimbalSteps, MoveBy, Procedure, Settle, Step
from rig.config import RigProfile
from rig.errors import ConfigError, RigError
from rig.experiments.guard import wrap_pi
from rig.experiments.phases import PhaseHandler, RunContext
from rig.experiments.states import Phase

#: The encoder's move over the drive's must be ±1 within this share.
SCALE_TOLERANCE = 0.1
#: The encoder at the mark may spread this much over its averaging window, rad (0.5°).
SPREAD_MAX_RAD = math.radians(0.5)
#: The mock's stand-in for the user stops within this of its true mark, rad.
MOCK_MARK_TOLERANCE_RAD = math.radians(0.05)
#: Largest ``--step``, degrees.
STEP_MAX_DEG = 30.0


class CalibrationError(RigError):
    """The calibration cannot converge (exit code 2, nothing written)."""

    exit_code = 2


@dataclass(frozen=True)
class Calibration:
    """The result of a guided calibration.

    Attributes:
        angle_offset_rad: The new ``[encoder] angle_offset_rad``.
        direction: The new ``[encoder] direction``.
        ratio: The encoder's move over the drive's on the step (≈ ±1 before the change).
        at_mark_rad: γ at the mark as the old calibration read it.
    """

    angle_offset_rad: float
    direction: int
    ratio: float
    at_mark_rad: float


def solve(rig: RigProfile, mark: Average, step: Average, step_rad: float) -> Calibration:
    """The offset and direction from the two averages (at the mark, after the step).

    With the old calibration the rig read γ_old = d·raw + o. The step moved the drive by Δ and
    the encoder by ``d·d_true·Δ``: their ratio is ``d·d_true``, so the new direction is ``d``
    times its sign; at the mark γ must read 0: ``o_new = −d_new·raw_mark``, wrapped to
    [−π, π).

    Raises:
        CalibrationError: The gimbal did not move, the encoder did not follow it or not in
            scale, or its reading at the mark was not steady.
    """
    if mark.n == 0 or step.n == 0:
        raise CalibrationError("calibration: no encoder reading in an averaging window; "
                               "nothing written (is the encoder answering? rig check)")
    d_drive = step.gamma_drive - mark.gamma_drive
    d_enc = step.gamma - mark.gamma
    if abs(d_drive) < 0.5 * abs(step_rad):
        raise CalibrationError(
            f"calibration cannot converge: the drive moved {math.degrees(d_drive):+.2f}° of the "
            f"{math.degrees(step_rad):+.2f}° step (blocked gimbal, torque limit "
            "limits.u_max_nm too low?); nothing written")
    ratio = d_enc / d_drive
    if abs(abs(ratio) - 1.0) > SCALE_TOLERANCE:
        raise CalibrationError(
            f"calibration cannot converge: the encoder moved {math.degrees(d_enc):+.2f}° while "
            f"the drive moved {math.degrees(d_drive):+.2f}° (ratio {ratio:+.3f}, allowed ±1 "
            f"within {SCALE_TOLERANCE:.0%}): check encoder.bits and drive.gear_ratio, and the "
            "encoder's coupling; nothing written")
    if mark.spread_rad > SPREAD_MAX_RAD:
        raise CalibrationError(
            f"calibration cannot converge: the encoder's reading at the mark spread over "
            f"{math.degrees(mark.spread_rad):.2f}° (allowed {math.degrees(SPREAD_MAX_RAD):g}°): "
            "a loose coupling or a noisy encoder; nothing written")
    d_old, o_old = rig.encoder.direction, rig.encoder.angle_offset_rad
    raw = d_old * (mark.gamma - o_old)
    d_new = d_old * (1 if ratio > 0 else -1)
    return Calibration(angle_offset_rad=wrap_pi(-d_new * raw), direction=d_new, ratio=ratio,
                       at_mark_rad=mark.gamma)


class _ToTrueMark(Step):
    """The mock's stand-in for the user: a move on the drive by minus the plant's true γ."""

    def __init__(self, rate_rad_s: float) -> None:
        self.move = MoveBy(lambda ctx: -wrap_pi(ctx.meas.gamma_true), rate_rad_s)

    def begin(self, ctx: RunContext, t: float, target_rad: float) -> float:
        """See :class:`Step`."""
        if abs(wrap_pi(ctx.meas.gamma_true)) <= MOCK_MARK_TOLERANCE_RAD:
            self.move = MoveBy(0.0, 1.0)
        return self.move.begin(ctx, t, target_rad)

    def step(self, ctx: RunContext, t: float) -> tuple[float, float, bool]:
        """See :class:`Step`."""
        return self.move.step(ctx, t)


class EncoderCalibration(Procedure):
    """The measuring run of the guided calibration (see the module docstring).

    Args:
        step_rad: The positive step, rad.
        rate_rad_s: Peak rate of the moves, rad/s.
        seek_true_mark: The mock only: first jog to the plant's true γ = 0 (two passes).

    Attributes:
        mark: The averages at the mark.
        stepped: The averages after the step.
    """

    name = "calibrate-encoder"
    phase_text = {Phase.MOVE: "calibrating: at the mark, a small positive step, back",  # noqa: RUF012
                  Phase.SPINDOWN: "calibration moves done: gimbal torque zero"}

    def __init__(self, step_rad: float, rate_rad_s: float, seek_true_mark: bool = False) -> None:
        super().__init__()
        self.step_rad = step_rad
        self.rate_rad_s = rate_rad_s
        self.seek_true_mark = seek_true_mark
        self.mark = Average()
        self.stepped = Average()

    def handlers(self) -> dict[Phase, PhaseHandler]:
        """See :class:`Procedure`."""
        seek: list[Step] = []
        if self.seek_true_mark:
            seek = [_ToTrueMark(self.rate_rad_s), Settle(0.3),
                    _ToTrueMark(self.rate_rad_s), Settle(0.3)]
        steps = [*seek, Settle(0.6, self.mark, average_s=0.4),
                 MoveBy(self.step_rad, self.rate_rad_s), Settle(0.6, self.stepped, average_s=0.4),
                 MoveBy(-self.step_rad, self.rate_rad_s), Settle(0.3)]
        return {Phase.MOVE: GimbalSteps(steps, self)}

    def duration_s(self, rig: RigProfile) -> float:
        """See :class:`Procedure`."""
        return 20.0 + 4 * math.pi / self.rate_rad_s

    def describe(self) -> dict[str, Any]:
        """See :class:`Procedure`."""
        return {"name": self.name, "step_rad": self.step_rad, "rate_rad_s": self.rate_rad_s,
                "mock_seeks_its_mark": self.seek_true_mark}

    def reading(self, ctx: RunContext) -> tuple[float, ...] | None:
        """``(γ encoder, γ drive)``, rad."""
        return (ctx.meas.gamma, ctx.meas.gamma_drive)

    def format_reading(self, values: tuple[float, ...]) -> str:
        """See :class:`Procedure`."""
        return (f"γ encoder {math.degrees(values[0]):+9.3f}°   drive angle "
                f"{math.degrees(values[1]):+9.3f}°")


def check_step(rig: RigProfile, step_deg: float, rate_deg_s: float | None) -> tuple[float, float]:
    """``--step`` and ``--rate`` in rad, checked against the profile.

    Raises:
        ConfigError: One line naming the option, its value and the allowed range.
    """
    if not (math.isfinite(step_deg) and 0.5 <= step_deg <= STEP_MAX_DEG):
        raise ConfigError(f"command line: --step = {step_deg:g}: allowed: 0.5 to "
                          f"{STEP_MAX_DEG:g} degrees")
    vmax = rig.limits.gimbal_rate_max_rad_s
    rate = 0.05 * vmax if rate_deg_s is None else math.radians(rate_deg_s)
    if not (math.isfinite(rate) and 0 < rate <= vmax):
        raise ConfigError(f"command line: --rate = {rate_deg_s:g}: allowed: 0 < rate <= "
                          f"{math.degrees(vmax):.4g} deg/s (limits.gimbal_rate_max_rad_s)")
    return math.radians(step_deg), rate
