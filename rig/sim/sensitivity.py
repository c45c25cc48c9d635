"""How the numbers of ``rig sim backpack`` depend on the open choices (docs/reproduction.md).

``python -m rig.sim.sensitivity`` prints a Markdown table: for each variant of one choice (the
initial asymmetry, Wie's ε₀ cap and ω_ε, the reference point of J_H, the gimbal model), SW + Wie
and DSR are simulated from the same start and their escape delays, overshoot and energy compared.
Everything else is the default :class:`~rig.sim.simulate.SimConfig` (Sec. V.A, Table I 'sim').
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

from rig.sim.backpack import compare, result_metrics
from rig.sim.simulate import DEFAULT_ASYMMETRY_RAD, SimConfig, simulate

__all__ = ["VARIANTS", "main", "sensitivity_rows", "variants"]

#: (choice, label, SimConfig updates, ControlParams updates)
VARIANTS: tuple[tuple[str, str, dict[str, Any], dict[str, Any]], ...] = (
    ("asymmetry", "0 rad", {"asymmetry_rad": 0.0}, {}),
    ("asymmetry", "1e-15 rad (round-off)", {"asymmetry_rad": 1e-15}, {}),
    ("asymmetry", "1e-12 rad", {"asymmetry_rad": 1e-12}, {}),
    ("asymmetry", "1e-9 rad", {"asymmetry_rad": 1e-9}, {}),
    ("asymmetry", "1e-6 rad (default)", {"asymmetry_rad": DEFAULT_ASYMMETRY_RAD}, {}),
    ("asymmetry", "1e-4 rad", {"asymmetry_rad": 1e-4}, {}),
    ("asymmetry", "1e-3 rad", {"asymmetry_rad": 1e-3}, {}),
    ("ε₀ cap", "0 (plain SW)", {}, {"wie_eps0_max": 0.0}),
    ("ε₀ cap", "0.7", {}, {"wie_eps0_max": 0.7}),
    ("ω_ε", "100 rad/s", {}, {"wie_omega_eps_rad_s": 100.0}),
    ("J_H about", "centre of mass", {"inertia_about": "com"}, {}),
    ("gimbal model", "rate loop (eq. 9 in the tick)", {"gimbal_model": "rate"}, {}),
    ("gimbal model", "torque (eq. 3)", {"gimbal_model": "torque"}, {}),
)


def variants() -> Iterator[tuple[str, str, SimConfig]]:
    """Yield (choice, label, SW + Wie config) per variant (DSR uses the same with its law)."""
    base = SimConfig(controller="sw-wie", duration_s=0.36)
    for choice, label, sim_upd, ctl_upd in VARIANTS:
        control = base.control.model_copy(update=ctl_upd)
        yield choice, label, base.model_copy(update={**sim_upd, "control": control})


def _ms(v: float | None) -> str:
    return "never" if v is None else f"{1e3 * v:.1f}"


def _f(v: float | None, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def sensitivity_rows() -> list[str]:
    """Return the Markdown table, one row per variant."""
    rows = [
        "| choice | variant | SW + Wie delay 10 % [ms] | DSR delay 10 % [ms] | DSR / SW + Wie "
        "| SW + Wie overshoot [rad] at [s] | DSR overshoot [rad] | DSR energy [J] "
        "| DSR mean power [W] | SW + Wie energy [J] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for choice, label, cfg in variants():
        m = {
            law: result_metrics(simulate(cfg.model_copy(update={"controller": law})))
            for law in ("sw-wie", "dsr")
        }
        c = compare(m)
        sw, dsr = m["sw-wie"], m["dsr"]
        ratio = c.get("dsr_over_sw_wie_escape_delay_10_s")
        rows.append(
            f"| {choice} | {label} | {_ms(sw['escape_delay_10_s'])} "
            f"| {_ms(dsr['escape_delay_10_s'])} | {_f(ratio, '.2f')} "
            f"| {_f(sw['overshoot_rad'], '.2f')} at {_f(sw['t_overshoot_s'], '.3f')} "
            f"| {_f(dsr['overshoot_rad'], '.3f')} | {_f(dsr['energy_j'], '.2f')} "
            f"| {_f(dsr['mean_power_w'], '.1f')} | {_f(sw['energy_j'], '.1f')} |"
        )
    return rows


def main() -> None:
    """Print the table."""
    for row in sensitivity_rows():
        print(row)


if __name__ == "__main__":
    main()
