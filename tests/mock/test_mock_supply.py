"""The bench supply with dynamics (rig.mock.supply): step response, current limit, the plant."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rig.config import load_rig
from rig.config.mock import InitialState, PlantParams, SupplyParams
from rig.errors import ConfigError
from rig.mock.plant import Plant
from rig.mock.supply import SupplyDynamics

ROOT = Path(__file__).resolve().parents[2]
H = 0.002 / 4  # the plant's sub-step at 500 Hz

#: A weak supply: 5 ms recovery, 0.5 Ω before the loop reacts, 0.02 Ω of leads, 470 µF.
WEAK = {"response_s": 0.005, "transient_resistance_ohm": 0.5, "resistance_ohm": 0.02,
        "capacitance_f": 470e-6, "current_limit_a": 30.0}


def _exact(p: SupplyParams, current_a: float, t: np.ndarray) -> np.ndarray:
    """Bus voltage after a current step from rest: the linear system's exact solution."""
    v_set, r_t, r_s = p.voltage_v, p.transient_resistance_ohm, p.resistance_ohm
    r, c, tau = r_s + r_t, p.capacitance_f, p.response_s
    # x = (e, v):  τ ė = V − e + R_t (e − v)/R,   C v̇ = (e − v)/R − I.
    a = np.array([[(-1 + r_t / r) / tau, -(r_t / r) / tau], [1 / (r * c), -1 / (r * c)]])
    x_ss = np.array([v_set + r_t * current_a, v_set - r_s * current_a])
    lam, vec = np.linalg.eig(a)
    coef = np.linalg.solve(vec, np.array([v_set, v_set]) - x_ss)
    x = x_ss[:, None] + (vec @ (coef[:, None] * np.exp(np.outer(lam, t)))).real
    return np.asarray(x[1])


@pytest.mark.parametrize("capacitance_f", [470e-6, 10e-6])
def test_a_current_step_sags_and_recovers_as_the_parameters_say(capacitance_f: float) -> None:
    p = SupplyParams(**{**WEAK, "capacitance_f": capacitance_f})
    sup = SupplyDynamics(p)
    t = np.arange(1, 81) * H
    got = []
    for _ in t:
        sup.advance(H, i_extra_a=4.0)
        got.append(sup.v)
    v = np.array(got)
    sag = (0.02 + 0.5) * 4.0  # (R_s + R_t)·ΔI = 2.08 V
    assert np.max(np.abs(v - _exact(p, 4.0, t))) < 2e-5 * sag  # RK4 on the exact solution
    # The first-order answer: a sag of (R_s + R_t)·ΔI, back to the leads' droop in τ. The
    # capacitor rounds its edge off over RC = (R_s + R_t)·C and delays the recovery by about
    # as much: the first-order answer holds to ~RC/τ of the sag (5 % at 470 µF, 0.1 % at 10 µF).
    rc = 0.52 * capacitance_f
    first = 24.0 - 0.02 * 4.0 - 0.5 * 4.0 * np.exp(-t / 0.005)
    late = t > 5 * rc
    assert np.max(np.abs(v - first)[late]) < 2 * rc / 0.005 * sag
    assert 24.0 - v.min() > 0.8 * sag
    assert v[-1] == pytest.approx(24.0 - 0.02 * 4.0, abs=1e-3)  # 8 τ later: the leads only


def test_at_its_current_limit_the_supply_lets_the_capacitor_run_down() -> None:
    sup = SupplyDynamics(SupplyParams(**{**WEAK, "current_limit_a": 10.0}))
    for _ in range(4):  # the supply reaches its limit within a few (R_s + R_t)·C
        sup.advance(H, i_extra_a=12.0)
    v1 = sup.v
    sup.advance(H, i_extra_a=12.0)
    assert sup.limited and sup.supply_current_a == 10.0
    assert (sup.v - v1) / H == pytest.approx((10.0 - 12.0) / 470e-6, rel=1e-9)


def test_the_default_supply_is_static_and_a_dynamic_one_starts_charged() -> None:
    assert not SupplyParams().dynamic and Plant().supply is None
    assert not SupplyParams(enabled=False, **WEAK).dynamic  # an ideal source has none
    plant = Plant(PlantParams(supply=SupplyParams(**WEAK)))
    assert plant.supply is not None and plant.supply.v == 24.0
    for _ in range(10):
        plant.step(H, 0.0, 0.0)
    assert plant.supply.v == 24.0 and plant.supply.e == 24.0


def test_the_gimbal_does_not_feel_a_sag_its_headroom_covers() -> None:
    # The gimbal needs ~1 V at 15 A and 1 rad/s: a 2 V sag of a 24 V bus changes nothing of its
    # torque, so its motion is the static supply's to rounding, while the bus moves.
    start = InitialState(omega_rad_s=419.0)
    static, weak = (Plant(PlantParams(initial=start, supply=s))
                    for s in (SupplyParams(), SupplyParams(**WEAK)))
    assert weak.supply is not None
    buses = []
    for i in range(400):
        demand = 15.0 if (i // 40) % 2 == 0 else -15.0  # torque steps every 20 ms
        for plant in (static, weak):
            plant.step(H, demand, 0.8)
        buses.append(weak.supply.v)
    assert weak.x[3] == pytest.approx(static.x[3], abs=1e-12)
    assert max(buses) - min(buses) > 0.1


def test_a_collapsing_bus_limits_the_motors_through_their_headroom() -> None:
    # 1 A cannot feed the rotor's ~600 W: the bus runs down until the rotor's back-EMF (14.7 V at
    # 419 rad/s) uses all of it, and the rotor's current falls away.
    p = PlantParams(initial=InitialState(omega_rad_s=419.0),
                    supply=SupplyParams(**{**WEAK, "current_limit_a": 1.0}))
    plant = Plant(p)
    for _ in range(200):
        plant.step(H, 0.0, 40.0)
    assert plant.elec.limited and plant.elec.rotor_current_a < 5.0
    assert plant.elec.bus_voltage_v < 14.7 / 0.95 + 0.5


@pytest.mark.parametrize(("table", "message"), [
    ("response_s = 0.005",
     "key backend.plant.supply.capacitance_f = 0.0: allowed: 1e-06 to 1 F when response_s > 0"),
    ("response_s = 2.0\ncapacitance_f = 0.001", "key backend.plant.supply.response_s = 2.0"),
    ("response_s = 0.000001\ncapacitance_f = 0.001",
     "key backend.plant.supply.response_s = 1e-06: allowed: 0 (no dynamics) or 2e-06 to 1 s"),
    ("response_s = 0.005\ncapacitance_f = 0.00001\nresistance_ohm = 0.0",
     "key backend.plant.supply.capacitance_f = 1e-05: allowed: at least"),
])
def test_a_bad_supply_names_the_field(tmp_path: Path, table: str, message: str) -> None:
    text = (ROOT / "profiles" / "rig-mock.toml").read_text(encoding="utf-8")
    path = tmp_path / "rig-bad.toml"
    path.write_text(text + f"\n[backend.plant.supply]\n{table}\n", encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_rig(str(path))
    assert message in str(err.value) and str(path) in str(err.value)
