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
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rig.bringup.jog import default_rate_rad_s
from rig.bringup.procedure import (
    Average,
    GimbalSteps,
    HoldDrive,
    MoveBy,
    Procedure,
    Settle,
    Step,
)
from rig.config import RigProfile
from rig.errors import ConfigError, RigError
from rig.experiments.guard import wrap_pi
from rig.experiments.phases import PhaseHandler, RunContext
from rig.experiments.states import Fail, Phase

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


#: What the user answered: a move by so many rad, ``"mark"`` (on the mark) or ``"stop"``.
Answer = float | str


class GuidedMoves(Step):
    """The guided part, inside the calibration's run: the user's jogs until the mark is reached.

    The gimbal is held (armed, on the drive's angle) while the user decides; each answer is a
    :class:`~rig.bringup.procedure.MoveBy` on the drive. The answers come from another thread
    (:class:`Asker`) through a queue: in real time the loop only looks (``get_nowait``), in
    lockstep it waits for the answer (virtual time stands still meanwhile, so the run stays
    deterministic).

    Args:
        answers: The queue the asker fills.
        idle: Set when the gimbal is still and the next answer may be asked for.
        rate_rad_s: Peak rate of the moves.
        wait: Block for an answer (lockstep) instead of polling (real time).
    """

    def __init__(self, answers: queue.Queue[Answer], idle: threading.Event, rate_rad_s: float,
                 wait: bool) -> None:
        self.answers = answers
        self.idle = idle
        self.rate = rate_rad_s
        self.wait = wait
        self._move: MoveBy | None = None
        self._target = 0.0
        #: ``(γ encoder, drive angle)`` when the gimbal last came to rest (for the prompt).
        self.where = (math.nan, math.nan)
        #: True while the gimbal is held waiting for the user's answer.
        self.waiting = False

    def begin(self, ctx: RunContext, t: float, target_rad: float) -> float:
        """See :class:`Step`."""
        self._target = target_rad
        self.where = (ctx.meas.gamma, ctx.meas.gamma_drive)
        self.waiting = True
        self.idle.set()
        return target_rad

    def step(self, ctx: RunContext, t: float) -> tuple[float, float, bool]:
        """See :class:`Step`."""
        if self._move is not None:
            g, r, done = self._move.step(ctx, t)
            if done:
                self._target, self._move = g, None
                self.where = (ctx.meas.gamma, ctx.meas.gamma_drive)
                self.waiting = True
                self.idle.set()
            return g, r, False
        if not self.wait and self.answers.empty():  # no exception raised every tick
            return self._target, 0.0, False
        try:
            answer = self.answers.get(timeout=60.0) if self.wait else self.answers.get_nowait()
        except queue.Empty:
            if self.wait:
                raise Fail("calibration: no answer from the user within 60 s") from None
            return self._target, 0.0, False
        self.waiting = False
        if answer == "mark":
            return self._target, 0.0, True
        if isinstance(answer, str):
            raise Fail("calibration: stopped by the user before the mark")
        self._move = MoveBy(answer, self.rate)
        self._move.begin(ctx, t, self._target)
        return self._target, 0.0, False


class Asker(threading.Thread):
    """Asks the user for jogs (off the loop's thread) and hands the answers to the run.

    Args:
        ask: Asks a question; returns the answer, or None when there is nobody to ask.
        say: Prints a line.
        answers: Where the answers go (:class:`GuidedMoves` takes them).
        idle: Set by :class:`GuidedMoves` when the next answer may be asked for.
    """

    PROMPT = "degrees to move (e.g. 5 or -2.5), 'y' when on the mark, 'q' to stop: "

    def __init__(self, ask: Callable[[str], str | None], say: Callable[[str], None],
                 guided: GuidedMoves) -> None:
        super().__init__(name="calibration-asker", daemon=True)
        self.ask, self.say, self.guided = ask, say, guided
        self.answers, self.idle = guided.answers, guided.idle
        self.done = threading.Event()

    def run(self) -> None:
        """Ask until the user confirms the mark or stops."""
        while not self.done.is_set():
            if not self.idle.wait(0.2):
                continue
            self.idle.clear()
            enc, drive = (math.degrees(v) for v in self.guided.where)
            self.say(f"the gimbal is held: γ by the encoder {enc:+.3f}°, drive angle "
                     f"{drive:+.3f}°")
            text = self.ask(self.PROMPT)
            answer = "stop" if text is None else text.strip().lower()
            if answer in ("y", "yes"):
                self.answers.put("mark")
                return
            if answer in ("q", "quit", "stop", ""):
                self.answers.put("stop")
                return
            try:
                deg = float(answer)
            except ValueError:
                self.say(f"not a number: {text!r}")
                self.idle.set()
                continue
            if not (math.isfinite(deg) and abs(deg) <= STEP_MAX_DEG * 3):
                self.say(f"{deg:g}: allowed: -{STEP_MAX_DEG * 3:g} to {STEP_MAX_DEG * 3:g} "
                         "degrees per jog")
                self.idle.set()
                continue
            self.answers.put(math.radians(deg))


class EncoderCalibration(Procedure):
    """The measuring run of the guided calibration (see the module docstring).

    Args:
        step_rad: The positive step, rad.
        rate_rad_s: Peak rate of the moves, rad/s.
        seek_true_mark: The mock only: first jog to the plant's true γ = 0 (two passes).
        guided: The user's jogs to the mark first (:class:`GuidedMoves`), or None.

    Attributes:
        mark: The averages at the mark.
        stepped: The averages after the step.
    """

    name = "calibrate-encoder"
    phase_text = {Phase.MOVE: "calibrating: at the mark, a small positive step, back",  # noqa: RUF012
                  Phase.SPINDOWN: "calibration moves done: gimbal torque zero"}

    def __init__(self, step_rad: float, rate_rad_s: float, seek_true_mark: bool = False,
                 guided: GuidedMoves | None = None) -> None:
        super().__init__()
        self.guided = guided
        self.step_rad = step_rad
        self.rate_rad_s = rate_rad_s
        self.seek_true_mark = seek_true_mark
        self.mark = Average()
        self.stepped = Average()

    def handlers(self) -> dict[Phase, PhaseHandler]:
        """See :class:`Procedure`."""
        seek: list[Step] = [] if self.guided is None else [self.guided]
        if self.seek_true_mark:
            seek = [_ToTrueMark(self.rate_rad_s), Settle(0.3),
                    _ToTrueMark(self.rate_rad_s), Settle(0.3)]
        steps = [*seek, Settle(0.6, self.mark, average_s=0.4),
                 MoveBy(self.step_rad, self.rate_rad_s), Settle(0.6, self.stepped, average_s=0.4),
                 MoveBy(-self.step_rad, self.rate_rad_s), Settle(0.3)]
        return {Phase.MOVE: GimbalSteps(steps, self), Phase.SPINDOWN: HoldDrive(self)}

    def duration_s(self, rig: RigProfile) -> float:
        """See :class:`Procedure`."""
        return 20.0 + 4 * math.pi / self.rate_rad_s

    def describe(self) -> dict[str, Any]:
        """See :class:`Procedure`."""
        return {"name": self.name, "step_rad": self.step_rad, "rate_rad_s": self.rate_rad_s,
                "mock_seeks_its_mark": self.seek_true_mark}

    def reading(self, ctx: RunContext) -> tuple[float, ...] | None:
        """``(γ encoder, γ drive)``, rad (none while the user is asked for a jog)."""
        if self.guided is not None and self.guided.waiting:
            return None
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
    rate = default_rate_rad_s(rig) if rate_deg_s is None else math.radians(rate_deg_s)
    if not (math.isfinite(rate) and 0 < rate <= vmax):
        raise ConfigError(f"command line: --rate = {rate_deg_s:g}: allowed: 0 < rate <= "
                          f"{math.degrees(vmax):.4g} deg/s (limits.gimbal_rate_max_rad_s)")
    return math.radians(step_deg), rate
