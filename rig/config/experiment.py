"""The experiment profile.

The start angle, the moment profile (or the balance loop), the duration, the laws and their
gains.
"""

from __future__ import annotations

import importlib.metadata
import math
import re
from typing import Any, Literal

from pydantic import Field, model_validator

# Where profiles are found (a path, ./profiles, the user's folder, the shipped ones): finding.py.
from rig.config.finding import PROFILES_DIR as PROFILES_DIR
from rig.config.finding import list_profiles as list_profiles
from rig.config.finding import resolve_profile as resolve_profile
from rig.config.loading import _field_error
from rig.config.mock import Push
from rig.config.sections import Finite, _Model


class MomentProfile(_Model):
    """The reference moment M_ref(t) along the tracked axis.

    Attributes:
        kind: ``ramp`` (the paper: ramp at ``rate_nm_s`` to ``peak_nm``, then hold), ``step`` or
            ``sine``.
        rate_nm_s: Ramp rate.
        peak_nm: Final (ramp, step) or amplitude (sine) moment.
        start_s: Time after the profile starts at which the moment begins.
        frequency_hz: Frequency of the sine.
        direction: The tracked axis of the moment (the rig tracks +x).
    """

    kind: Literal["ramp", "step", "sine"] = "ramp"
    rate_nm_s: float = Field(280.0, gt=0, le=1e5)
    peak_nm: float = Field(10.0, ge=-1e3, le=1e3)
    start_s: float = Field(0.0, ge=0, le=60)
    frequency_hz: float = Field(1.0, gt=0, le=100)
    direction: tuple[Finite, Finite, Finite] = (1.0, 0.0, 0.0)

    @model_validator(mode="after")
    def _unit(self) -> MomentProfile:
        n = math.sqrt(sum(c * c for c in self.direction))
        if n < 1e-9:
            raise _field_error("direction", list(self.direction), "must not be the zero vector")
        return self


class BalanceSection(_Model):
    """The outer balance loop: M_ref from the pendulum's state instead of ``[moment]``.

    An experiment with this table needs a free pendulum and a pendulum encoder in the rig
    profile; the pendulum is released at the start of the profile and the balance loop
    (:mod:`rig.control.balance`) gives the allocation law its moment every tick.

    Attributes:
        controller: ``lqr`` (the gains from the weights below, on the design model of the rig
            profile's pendulum and CMG) or ``pd`` (``k_p``, ``k_d`` as given).
        release_angle_rad: The tilt θ0 the pendulum is released from, at rest (on the mock:
            where the release latch holds it; on hardware: where the latch is set).
        q_theta: LQR weight on θ², 1/rad².
        q_theta_dot: LQR weight on θ̇², s²/rad².
        q_h: LQR weight on the stored momentum's deviation (h_x − h_ref)², 1/(N m s)²; 0: the
            two-state design, the momentum left to itself.
        r: LQR weight on M², 1/(N m)².
        h_ref_nms: The momentum along the pivot the loop brings the CMG back to (0: the
            gimbal at ±π/2), N m s.
        k_p: PD gain on θ, N m/rad.
        k_d: PD gain on θ̇, N m s/rad.
        M_max_nm: The largest moment the loop asks for.
        unmet_tolerance_nm: A demand within this of what the CMG can deliver counts as met
            (the deficit check, ``pendulum.deficit_time_s``).
        arrest_rate_rad_s: The fall counts as arrested once |θ̇| stays below this (metrics).
        pushes: Pushes on the pendulum (s after the release); on the mock, the plant applies
            them; on hardware, they are the operator's (the manifest records the plan).
    """

    controller: Literal["lqr", "pd"] = "lqr"
    release_angle_rad: float = Field(0.0, ge=-0.5, le=0.5)
    q_theta: float = Field(5000.0, ge=0, le=1e9)
    q_theta_dot: float = Field(50.0, ge=0, le=1e9)
    q_h: float = Field(0.0, ge=0, le=1e9)
    r: float = Field(1.0, gt=0, le=1e9)
    h_ref_nms: float = Field(0.0, ge=-100, le=100)
    k_p: float = Field(90.0, ge=0, le=1e5)
    k_d: float = Field(14.0, ge=0, le=1e4)
    M_max_nm: float = Field(30.0, gt=0, le=1000)
    unmet_tolerance_nm: float = Field(0.5, ge=0, le=100)
    arrest_rate_rad_s: float = Field(0.05, gt=0, le=10)
    pushes: tuple[Push, ...] = Field((), max_length=100)


_SAFE_NAME = r"[A-Za-z0-9_.-]+"


def safe_name(name: str, default: str = "experiment") -> str:
    """``name`` as a valid experiment name: other characters become ``-`` (64 at most).

    The same rule as the run folders' names (``rig.telemetry.run_folder.sanitize``).
    """
    s = re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip(".-")
    return s[:64] or default


#: Names of the built-in allocation laws the experiments can run (see rig.control);
#: ``--controller all`` runs these.
CONTROLLERS = ("sw", "dsr", "sr", "sda")

#: The entry-point group of plugin laws: the same string as
#: ``rig.control.plugins.ENTRY_POINT_GROUP`` (a test holds them equal; rig.config does not
#: import the control core).
LAW_ENTRY_POINT_GROUP = "cmg_rig.laws"

#: ``module:Class``, the other way to name a plugin law.
_LAW_TARGET = r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*"


def plugin_law_names() -> list[str]:
    """Names of the installed plugin laws (entry points of :data:`LAW_ENTRY_POINT_GROUP`)."""
    eps = importlib.metadata.entry_points(group=LAW_ENTRY_POINT_GROUP)
    return sorted({ep.name for ep in eps} - set(CONTROLLERS))


def law_name_ok(name: str) -> bool:
    """A built-in law, an installed plugin law's name, or ``module:Class``.

    Only the name is checked here; that it loads and builds is checked when the experiment is
    loaded for a run (``rig.experiments.law_adapter.check_gains``), before any run folder.
    """
    return (name in CONTROLLERS or re.fullmatch(_LAW_TARGET, name) is not None
            or name in plugin_law_names())


def laws_allowed(*extra: str) -> str:
    """What a law's name may be, for an error line (``extra``: more names, e.g. ``all``)."""
    plugins = plugin_law_names()
    found = (f"an installed plugin law ({', '.join(plugins)})" if plugins
             else f"an installed plugin law (none in {LAW_ENTRY_POINT_GROUP!r})")
    return f"allowed: {', '.join((*CONTROLLERS, *extra))}, {found}, or module:Class"


class ControllerSection(_Model):
    """What the laws themselves take from the experiment (``[controller.params.<law>]``).

    Attributes:
        params: Per law, its own parameters, validated against the pydantic model the law class
            declares (``Params``; see docs/control.md) when the experiment is loaded for a run,
            and recorded in the run's manifest (``law.params``). A law that declares none takes
            no table here (its control gains go in ``[gains.<law>]``).
    """

    params: dict[str, dict[str, Any]] = Field(default_factory=dict, max_length=16)


class ExperimentProfile(_Model):
    """An experiment: where the gimbal starts, what moment is asked for, and with which laws.

    Attributes:
        name: Experiment name used in run folder names (:func:`load_experiment`: the file's
            name, with anything but letters, digits, ``-``, ``_`` and ``.`` made ``-``, when the
            profile does not say).
        description: One line shown by ``rig list`` (up to 200 characters).
        start_angle_rad: γ(0), measured from the saturation singularity of a positive command.
        duration_s: Length of the moment profile.
        moment: The moment profile.
        controllers: The laws to run, in order, when ``--controller`` is not given (1 to 16:
            each is a run of its own): built-in names, installed plugin laws' entry-point
            names, or ``module:Class`` (docs/control.md, "Your own law").
        controller: The laws' own parameters (``[controller.params.<law>]``, for a plugin law
            that declares them).
        gains: Per law, overrides of the control parameters (Table I gains and the open
            choices of docs/control.md), e.g. ``[gains.dsr] k_uns_tau = 5.0``. Only the law
            names are checked here (``rig.config`` does not import the control core); the
            values of every law's table, run or not, are checked against
            :class:`~rig.control.params.ControlParams` when the experiment is loaded for a run
            (``rig.experiments.law_adapter.check_gains``), before any run folder exists.
        move_rate_rad_s: Gimbal rate when moving slowly to the start angle.
        settle_time_s: Hold time at the start angle before the profile.
        balance: The outer balance loop on the free pendulum (``fall``, ``balance``); None:
            the ``[moment]`` profile on a clamped (or free) pendulum.
    """

    name: str = Field(min_length=1, max_length=64)
    description: str = Field("", max_length=200)
    start_angle_rad: float = Field(ge=-2 * math.pi, le=2 * math.pi)
    duration_s: float = Field(3.0, gt=0, le=600)
    moment: MomentProfile = MomentProfile()
    controllers: list[str] = Field(default_factory=lambda: ["sw", "dsr"], min_length=1,
                                   max_length=16)
    gains: dict[str, dict[str, Any]] = Field(default_factory=dict)
    controller: ControllerSection = ControllerSection()
    move_rate_rad_s: float = Field(1.0, gt=0, le=5)
    settle_time_s: float = Field(0.3, ge=0, le=10)
    balance: BalanceSection | None = None

    @model_validator(mode="after")
    def _names(self) -> ExperimentProfile:
        for c in self.controllers:
            if not law_name_ok(c):
                raise _field_error("controllers", c, laws_allowed())
        for c in self.gains:
            if not law_name_ok(c):
                raise _field_error("gains", c, laws_allowed())
        for c in self.controller.params:
            if not law_name_ok(c):
                raise _field_error("controller.params", c, laws_allowed())
        if not re.fullmatch(_SAFE_NAME, self.name):
            raise _field_error("name", self.name, "letters, digits, '-', '_' and '.' only "
                               f"(it names the run folders), e.g. {safe_name(self.name)!r}")
        return self


