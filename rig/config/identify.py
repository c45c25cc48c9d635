"""The identification's sections of a rig profile: its budget and its result.

``[identify]`` is the budget, ``[identified]`` the result.

``rig identify gimbal`` drives the gimbal in torque mode, the rotor at rest, with a chirp whose
torque, frequencies, length and excursion the ``[identify]`` table bounds; ``rig identify
rotor`` spins the rotor up at a known current and lets it coast. What they find goes into
``[identified]`` (written with :class:`~rig.config.editing.ProfileEdit`), which the mock adopts
with ``[backend] plant_from = "identified"`` (:meth:`IdentifiedSection.plant_overrides`).
"""

from __future__ import annotations

from typing import Any, Self

from pydantic import Field, model_validator

from rig.config.fields import FieldError, ProfileModel


class _Model(ProfileModel):
    """Base of this module's models (:class:`~rig.config.fields.ProfileModel`)."""


class IdentifySection(_Model):
    """``[identify]``: the budget of the identification runs and what they need to know.

    Attributes:
        torque_nm: Largest gimbal torque an identification may command (excitation plus the
            hold that keeps the gimbal centred), gimbal side, N m; at most ``limits.u_max_nm``.
        excitation_nm: The chirp's torque amplitude (``--torque`` overrides it, up to
            ``torque_nm``), N m.
        angle_rad: The gimbal stays within ±this of its start angle: the excitation is refused
            before anything moves when the model predicts more, and a run that leaves it stops
            safely.
        f_lo_hz: The chirp's lowest frequency (the largest excursion is there), Hz.
        f_hi_hz: The chirp's highest frequency, Hz (below the loop's Nyquist rate / 10).
        duration_s: The chirp's length, s (a cosine fade in and out over ``fade_s`` each).
        fade_s: Fade in and out of the chirp, s.
        hold_bandwidth_hz: Bandwidth of the weak PD hold about the start angle during the
            excitation (it keeps the gimbal from drifting; the fit uses the total torque).
        rotor_current_a: The rotor's spin-up current, A (the known current J_Ws comes from).
        rotor_speed_rad_s: The spin-up ends at this speed, rad/s; at most
            ``limits.rotor_speed_max_rad_s``.
        rotor_low_rad_s: After the first coast, the rotor is braked at ``-rotor_current_a``
            down to this speed and coasts again (two speeds separate viscous from Coulomb
            friction), rad/s.
        coast_s: Length of each coast-down, s.
        rotor_kt_nm_a: The rotor motor's torque constant, N m/A (datasheet: 60 / (2π Kv) for
            Kv in rpm/V); the mock's rotor motor has this constant.
        rotor_timeout_s: A spin-up or braking segment longer than this stops the run, s.
    """

    torque_nm: float = Field(2.0, gt=0, le=100)
    excitation_nm: float = Field(1.0, gt=0, le=100)
    angle_rad: float = Field(0.6, gt=0, le=3.0)
    f_lo_hz: float = Field(1.5, gt=0, le=50)
    f_hi_hz: float = Field(8.0, gt=0, le=50)
    duration_s: float = Field(6.0, gt=0, le=600)
    fade_s: float = Field(0.5, ge=0, le=60)
    hold_bandwidth_hz: float = Field(0.5, gt=0, le=10)
    rotor_current_a: float = Field(20.0, gt=0, le=200)
    rotor_speed_rad_s: float = Field(150.0, gt=0, le=3000)
    rotor_low_rad_s: float = Field(60.0, gt=0, le=3000)
    coast_s: float = Field(3.0, gt=0, le=600)
    rotor_kt_nm_a: float = Field(0.035, gt=0, le=10)
    rotor_timeout_s: float = Field(20.0, gt=0, le=600)

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.f_hi_hz <= self.f_lo_hz:
            raise FieldError("f_hi_hz", self.f_hi_hz, f"must be above f_lo_hz = {self.f_lo_hz:g}")
        if self.excitation_nm > self.torque_nm:
            raise FieldError("excitation_nm", self.excitation_nm,
                             f"must be at most the budget torque_nm = {self.torque_nm:g}")
        if 2 * self.fade_s >= self.duration_s:
            raise FieldError("fade_s", self.fade_s,
                             f"must be below half of duration_s = {self.duration_s:g}")
        if self.rotor_low_rad_s >= self.rotor_speed_rad_s:
            raise FieldError("rotor_low_rad_s", self.rotor_low_rad_s,
                             f"must be below rotor_speed_rad_s = {self.rotor_speed_rad_s:g}")
        return self


class IdentifiedSection(_Model):
    """``[identified]``: what ``rig identify`` found (every key optional: only what was fitted).

    Attributes:
        J_Tg: The gimbal axis's inertia as the drive sees it (frame, rotor, the gimbal motor's
            rotor reflected through the gear), kg m².
        gimbal_viscous_nm_s_rad: Gimbal viscous friction, gimbal side, N m s/rad.
        gimbal_coulomb_nm: Gimbal Coulomb friction, gimbal side, N m.
        gimbal_backlash_rad: The gear's play between the motor encoder and the gimbal encoder,
            gimbal side, rad (only where both encoders are read).
        J_Ws: The rotor's inertia about its spin axis, kg m².
        rotor_viscous_nm_s_rad: Rotor viscous friction, N m s/rad.
        rotor_coulomb_nm: Rotor Coulomb friction, N m.
    """

    J_Tg: float | None = Field(None, gt=0, le=10)
    gimbal_viscous_nm_s_rad: float | None = Field(None, ge=0, le=100)
    gimbal_coulomb_nm: float | None = Field(None, ge=0, le=100)
    gimbal_backlash_rad: float | None = Field(None, ge=0, le=0.2)
    J_Ws: float | None = Field(None, gt=0, le=10)
    rotor_viscous_nm_s_rad: float | None = Field(None, ge=0, le=10)
    rotor_coulomb_nm: float | None = Field(None, ge=0, le=10)

    def plant_overrides(self, gear_ratio: float, motor_inertia_kg_m2: float) -> dict[str, Any]:
        """The mock plant's parameters these values stand for (``plant_from = "identified"``).

        The mock's ``cmg.J_Tg`` is the gimbal without its motor's rotor, which the plant adds
        (``gear_ratio² × motor_inertia_kg_m2``); the identified J_Tg includes it, so the
        reflected inertia is taken off (and the motor's inertia set to 0 when it is larger than
        the identified total, a rigid gear then).

        Raises:
            FieldError: A backlash was identified but no motor inertia is left to carry it.
        """
        out: dict[str, Any] = {}
        cmg: dict[str, float] = {}
        gimbal: dict[str, float] = {}
        rotor: dict[str, float] = {}
        if self.J_Tg is not None:
            reflected = gear_ratio**2 * motor_inertia_kg_m2
            if reflected < 0.5 * self.J_Tg:
                cmg["J_Tg"] = self.J_Tg - reflected
            else:
                cmg["J_Tg"] = self.J_Tg
                gimbal["motor_inertia_kg_m2"] = 0.0
        if self.J_Ws is not None:
            cmg["J_Ws"] = self.J_Ws
        if self.gimbal_viscous_nm_s_rad is not None:
            gimbal["viscous_nm_s_rad"] = self.gimbal_viscous_nm_s_rad
        if self.gimbal_coulomb_nm is not None:
            gimbal["coulomb_nm"] = self.gimbal_coulomb_nm
        if self.gimbal_backlash_rad is not None:
            if gimbal.get("motor_inertia_kg_m2") == 0.0 and self.gimbal_backlash_rad > 0:
                raise FieldError("identified.gimbal_backlash_rad", self.gimbal_backlash_rad,
                                 "needs the mock's motor inertia below half of J_Tg")
            gimbal["backlash_rad"] = self.gimbal_backlash_rad
        if self.rotor_viscous_nm_s_rad is not None:
            rotor["viscous_nm_s_rad"] = self.rotor_viscous_nm_s_rad
        if self.rotor_coulomb_nm is not None:
            rotor["coulomb_nm"] = self.rotor_coulomb_nm
        for key, table in (("cmg", cmg), ("gimbal", gimbal), ("rotor", rotor)):
            if table:
                out[key] = table
        return out
