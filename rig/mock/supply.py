"""The bench supply with dynamics: its regulation loop and the drives' DC link capacitor.

The static supply of :func:`rig.mock.dynamics.electrical` answers every load at once (a source
behind a resistance, with a current limit). A real bench supply does not: its regulation loop
needs tens of µs (a linear lab supply) to a few ms (a switcher, a weak or current-limited
supply) to restore its output after a load step, and the drives' own bulk capacitors hold the
bus meanwhile. :class:`SupplyDynamics` models that with two states, integrated by RK4 on the
plant's sub-step with the drives' power held over it (the zero-order hold the electrics already
use, :meth:`rig.mock.plant.Plant.step`):

* ``e``: the regulator's internal source voltage. The supply senses its own terminals,
  ``v_t = e − R_t·i_s``, and its loop moves ``e`` at the rate ``τ·ė = V_set − v_t``: after a
  load step its terminals recover to ``V_set`` with the time constant ``τ`` (``response_s``).
* ``v``: the DC link (bus) voltage at the drives, ``C·v̇ = i_s − i_load``, with the supply's
  current ``i_s = (e − v) / (R_t + R_s)`` clamped to ``[0, I_lim]``: constant-current mode at
  the limit, and it cannot sink (regenerated power goes to the brake resistor, as in the static
  model). ``R_s`` (``resistance_ohm``) is the leads', outside the sense point: a steady load
  ``I`` leaves the bus at ``V_set − R_s·I``, as the static model does.
* The drives are constant-power loads over a sub-step: ``i_load = P / v``, P the power they
  asked for at the sub-step's start (``v·i`` of each motor after its voltage headroom); below
  the bus voltage that P needs at full modulation the load current stops growing (the drives
  run out of headroom rather than drawing more current).

Without the capacitor (C → 0) a load step ``ΔI`` from rest gives the first-order answer
``v(t) = V_set − R_s·ΔI − R_t·ΔI·e^(−t/τ)``: an immediate sag of ``(R_s + R_t)·ΔI`` that
recovers to the leads' droop in ``τ``. With C the sag's edge is rounded off by
``(R_s + R_t)·C``. The parameters (:class:`~rig.config.mock.SupplyParams`) and the values
argued from real bench supplies are in docs/hardware.md ("The bench supply's dynamics").

The bus voltage reaches the motors through their voltage headroom ``|R·i + Kt·ω| ≤ duty·v``
(:func:`electrical_on_bus`, the same rule as the static model) and the drives' own reports
(the ODrive's bus voltage, its under-voltage trip, the VESC's input voltage).
"""

from __future__ import annotations

import math

from rig.config.mock import SupplyParams
from rig.mock.dynamics import GAMMA_M_DOT, OMEGA, Electrical, PlantConstants, State


def electrical_on_bus(
    x: State, motor_current_a: float, rotor_current_a: float, k: PlantConstants,
    rotor_locked: bool, v_bus: float,
) -> Electrical:
    """The motors' currents on a bus at ``v_bus``: each limited by its voltage headroom.

    The rule of :func:`rig.mock.dynamics.electrical` (|R·i + Kt·ω| ≤ duty·V, reducing |i| only,
    never reversing it) with the bus voltage given by :class:`SupplyDynamics` instead of the
    static source.
    """
    emf_m = k.kt_m * k.N * x[GAMMA_M_DOT]
    emf_r = 0.0 if rotor_locked else k.kt_r * x[OMEGA]
    v_max = k.duty * v_bus if v_bus > 0.0 else 0.0
    i_m, lim_m, v_m = _headroom(motor_current_a, emf_m, k.R_m, v_max)
    i_r, lim_r, v_r = _headroom(rotor_current_a, emf_r, k.R_r, v_max)
    v = v_bus if v_bus > 1e-9 else 1e-9
    i_od, i_ve = v_m * i_m / v, v_r * i_r / v
    i_bus = i_od + i_ve
    return Electrical(i_m, i_r, v_bus, i_bus if i_bus > 0 else 0.0, i_od, i_ve, lim_m or lim_r)


def _headroom(i: float, emf: float, r: float, v_max: float) -> tuple[float, bool, float]:
    """One motor's current after its headroom, whether it was limited, and its voltage."""
    v = r * i + emf
    if v > v_max and i > 0:
        i = max(0.0, (v_max - emf) / r)
        return i, True, r * i + emf
    if v < -v_max and i < 0:
        i = min(0.0, (-v_max - emf) / r)
        return i, True, r * i + emf
    return i, False, v


class SupplyDynamics:
    """The supply's two states (``e``, ``v``) and their RK4 integration (module docstring).

    Args:
        p: The supply's parameters; :attr:`~rig.config.mock.SupplyParams.dynamic` must hold.

    Attributes:
        e: The regulator's internal source voltage, V.
        v: The DC link (bus) voltage at the drives, V.
        supply_current_a: The supply's output current at the end of the last step, A.
        limited: The supply was at its current limit during the last step.
    """

    __slots__ = ("V_set", "R_t", "R_out", "I_lim", "C", "tau", "duty", "_h_max",
                 "_p", "_v_knee", "_hit", "e", "v", "supply_current_a", "limited")

    def __init__(self, p: SupplyParams) -> None:
        if not p.dynamic:
            raise ValueError("the supply has no dynamics (response_s = 0 or disabled)")
        self.V_set, self.R_t = p.voltage_v, p.transient_resistance_ohm
        self.R_out = p.resistance_ohm + p.transient_resistance_ohm
        self.I_lim, self.C, self.tau, self.duty = (p.current_limit_a, p.capacitance_f,
                                                   p.response_s, p.max_duty)
        # RK4 steps of a quarter of the fastest time constant: a local error of ~1e-5 of the
        # transient (10 µV on a 1 V sag; half of it gave 1e-4).
        self._h_max = 0.25 * min(self.tau, self.R_out * self.C)
        self._p = 0.0
        self._v_knee = 0.0
        self.e = self.v = p.voltage_v  # at rest: no load, the capacitor charged
        self.supply_current_a = 0.0
        self.limited = False
        self._hit = False

    def load(self, power_w: float, v_needed: float = 0.0) -> None:
        """Hold the drives' power demand for the next :meth:`advance`.

        Args:
            power_w: The power the drives draw from the bus (regeneration, < 0, goes to the
                brake resistor and is ignored).
            v_needed: The largest motor voltage they need; the bus voltage below which the
                load's current stops growing is ``v_needed / max_duty``.
        """
        self._p = power_w if power_w > 0.0 else 0.0
        self._v_knee = v_needed / self.duty

    def _current(self, e: float, v: float) -> float:
        i = (e - v) / self.R_out
        if i > self.I_lim:
            return self.I_lim
        return i if i > 0.0 else 0.0

    def _f(self, e: float, v: float, p: float, knee: float, i_extra: float, v_set: float,
           r_t: float, g: float, i_lim: float, k_tau: float, k_c: float) -> tuple[float, float]:
        """(ė, v̇) at one RK4 stage (module docstring); the constants passed in, for speed.

        ``g`` is R_t + R_s, ``k_tau`` τ and ``k_c`` C.
        """
        i_s = (e - v) / g
        if i_s > i_lim:
            i_s = i_lim
            self._hit = True
        elif i_s < 0.0:
            i_s = 0.0
        vk = v if v > knee else knee
        return ((v_set - e + r_t * i_s) / k_tau,
                (i_s - ((p / vk if vk > 1e-6 else 0.0) + i_extra)) / k_c)

    def advance(self, h: float, i_extra_a: float = 0.0) -> None:
        """Integrate both states over ``h`` with the held load (and a constant extra current).

        Args:
            h: Step, s; split into as many equal RK4 steps as the fastest time constant needs.
            i_extra_a: A constant load current besides the drives' power (for tests: the
                response to a current step).
        """
        n = max(1, math.ceil(h / self._h_max - 1e-9))
        dt = h / n
        hh, h6 = 0.5 * dt, dt / 6.0
        e, v = self.e, self.v
        v_set, r_t, g, i_lim = self.V_set, self.R_t, self.R_out, self.I_lim
        k_tau, k_c = self.tau, self.C
        p, knee = self._p, self._v_knee
        self._hit = False
        f = self._f
        for _ in range(n):
            a1, b1 = f(e, v, p, knee, i_extra_a, v_set, r_t, g, i_lim, k_tau, k_c)
            a2, b2 = f(e + hh * a1, v + hh * b1, p, knee, i_extra_a, v_set, r_t, g, i_lim,
                       k_tau, k_c)
            a3, b3 = f(e + hh * a2, v + hh * b2, p, knee, i_extra_a, v_set, r_t, g, i_lim,
                       k_tau, k_c)
            a4, b4 = f(e + dt * a3, v + dt * b3, p, knee, i_extra_a, v_set, r_t, g, i_lim,
                       k_tau, k_c)
            e += h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            v += h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            if v < 0.0:
                v = 0.0
        limited = self._hit
        self.e, self.v = e, v
        self.limited = limited
        self.supply_current_a = self._current(e, v)

    def electrical(
        self, x: State, motor_current_a: float, rotor_current_a: float, k: PlantConstants,
        rotor_locked: bool = False,
    ) -> Electrical:
        """The motors' currents on the present bus voltage; holds their power for the step."""
        el = electrical_on_bus(x, motor_current_a, rotor_current_a, k, rotor_locked, self.v)
        v_m = k.R_m * el.motor_current_a + k.kt_m * k.N * x[GAMMA_M_DOT]
        v_r = k.R_r * el.rotor_current_a + (0.0 if rotor_locked else k.kt_r * x[OMEGA])
        self.load(v_m * el.motor_current_a + v_r * el.rotor_current_a,
                  max(abs(v_m), abs(v_r)))
        if self.limited and not el.limited:
            return el._replace(limited=True)
        return el
