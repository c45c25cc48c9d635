"""Write the numbers of docs/experiments.md and docs/reproduction.md from fresh runs.

    python docs/regenerate.py            rewrite every block between <!-- regen:NAME --> and
                                         <!-- /regen --> from fresh runs
    python docs/regenerate.py --check    exit 1 when a doc differs from a fresh run by more than
                                         the tolerance (every number of a block compared)
    python docs/regenerate.py --sensitivity   also the sensitivity table (26 more simulations)

The runs: ``rig run experiment pi`` and ``pi-half`` with SW and DSR (lockstep mock, seed 0, in a
temporary folder) and ``rig sim backpack`` (SW + Wie and DSR at the default asymmetry, SW + Wie at
a round-off asymmetry 1e-15 rad). ``tests/app/test_docs_numbers.py`` renders the same blocks
from the suite's own lockstep runs and fails when the docs disagree.

Tolerance (:data:`REL_TOL`, :data:`DIGITS_TOL`): a number may differ from the fresh one by
1 % of it or by one unit in its last printed digit, whichever is larger. Lockstep runs are
deterministic (the same-values test checks them bit for bit), so this only absorbs rounding at
the printed precision and floating-point differences between machines.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout: the rig of this tree

DOCS = {"experiments": ROOT / "docs" / "experiments.md",
        "reproduction": ROOT / "docs" / "reproduction.md"}  # fmt: skip
REL_TOL = 0.01
DIGITS_TOL = 1.0  # units in the last printed digit

#: Block name → the doc it lives in.
BLOCKS = {"pi-table": "experiments", "pi-summary": "experiments",
          "backpack-table": "reproduction", "sensitivity-table": "reproduction"}  # fmt: skip
#: Rig runs the blocks need, as (experiment, controller).
RIG_CASES = (("pi", "sw"), ("pi", "dsr"), ("pi-half", "sw"), ("pi-half", "dsr"))

_BLOCK = re.compile(r"(<!-- regen:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /regen -->)", re.S)
_NUMBER = re.compile(r"(?<![\w.])[-−]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")

Metrics = Mapping[str, Any]


# --- the runs ---------------------------------------------------------------------------------


def profile_stats(run_dir: Path) -> dict[str, float]:
    """What the metrics do not say: the largest M̂ and γ's distance from saturation at the end."""
    from rig.telemetry.run_folder import load_run

    run = load_run(run_dir)
    tp = run.columns["t_profile"]
    sel = np.isfinite(tp) & np.isfinite(run.columns["M_ref"])
    gamma = run.columns["gamma"][sel]
    wrapped = -(np.mod(-gamma + math.pi, 2 * math.pi) - math.pi)
    return {"m_est_max_nm": float(np.nanmax(run.columns["M_est"][sel])),
            "gamma_end_from_sat_rad": float(abs(wrapped[-1]))}  # fmt: skip


def rig_values(out: Path) -> dict[str, dict[str, Any]]:
    """Metrics and profile stats of :data:`RIG_CASES`, keyed ``pi/sw`` (lockstep, seed 0)."""
    from rig.experiments.runner import RunRequest, run_request

    values = {}
    for experiment, controller in RIG_CASES:
        req = RunRequest.from_cli(
            experiment=experiment, controller=controller, rig="mock", backend=None,
            lockstep=True, duration=None, seed=0, out=out, view=False, serve=False,
            bind="127.0.0.1", faults=[])  # fmt: skip
        (result,) = run_request(req, echo=lambda s: None)
        values[f"{experiment}/{controller}"] = {**result.metrics, **profile_stats(result.run_dir)}
    return values


def sim_values() -> dict[str, dict[str, Any]]:
    """The backpack's metrics and what its table adds, keyed by law (and ``sw-wie@1e-15``)."""
    from rig.sim.backpack import compare, result_metrics, run_backpack
    from rig.sim.simulate import SimConfig, simulate

    report = run_backpack(out=None)
    values: dict[str, dict[str, Any]] = {}
    for run in report.runs:
        cols = run.result.columns
        r = run.result.reference_dir
        m_along = r[0] * cols["M_u"] + r[1] * cols["M_v"] + r[2] * cols["M_w"]
        t = cols["t"]
        dt = np.diff(t, append=t[-1])
        t_sat = run.metrics.get("t_saturation_s")
        after = t >= (t_sat if t_sat is not None else t[-1])
        values[run.controller] = {
            **run.metrics,
            "m_u_max_nm": float(np.max(np.abs(cols["M_u"]))),
            "m_u_rms_nm": float(np.sqrt(np.mean(cols["M_u"] ** 2))),
            "m_v_swing_nm": float(np.max(np.abs(cols["M_v"][after]))),
            "sustained_95_s": float(np.sum(dt[m_along >= 95.0])),
            "t_end_s": float(t[-1]),
        }
    values["comparison"] = dict(report.comparison)
    low = SimConfig(controller="sw-wie").model_copy(update={"asymmetry_rad": 1e-15})
    values["sw-wie@1e-15"] = result_metrics(simulate(low))
    values["comparison@1e-15"] = compare({"sw-wie": values["sw-wie@1e-15"],
                                          "dsr": values["dsr"]})  # fmt: skip
    return values


# --- the blocks -------------------------------------------------------------------------------


def _f(v: Any, spec: str, scale: float = 1.0, none: str = "–") -> str:
    return none if v is None else format(float(v) * scale, spec)


def pi_table(rig: Mapping[str, Metrics]) -> str:
    """The π and π/2 runs' numbers, one row per run."""
    lines = [
        "| profile | law | escape 50 % [s] | at saturation [s] | overshoot [rad] "
        "| γ from saturation at the end [rad] | γ̇ sign changes, last 1 s "
        "| M̂ peak-to-peak, last 1 s [N m] | largest M̂ [N m] | `rms_error_nm` [N m] "
        "| energy [J] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, m in rig.items():
        experiment, law = key.split("/")
        lines.append(
            f"| `{experiment}` | {law.upper()} | {_f(m['escape_time_50_s'], '.3f', none='never')} "
            f"| {_f(m['t_saturation_s'], '.3f', none='never')} "
            f"| {_f(m['overshoot_rad'], '.3f')} | {_f(m['gamma_end_from_sat_rad'], '.3f')} "
            f"| {_f(m['gamma_dot_sign_changes_last_s'], '.0f')} "
            f"| {_f(m['m_est_p2p_last_s'], '.3g')} | {_f(m['m_est_max_nm'], '.3g')} "
            f"| {_f(m['rms_error_nm'], '.2f')} | {_f(m['energy_j'], '.3g')} |")
    return "\n".join(lines) + "\n"


def pi_summary(rig: Mapping[str, Metrics]) -> str:
    """Two sentences: what the mock shows from π and from π/2."""
    a, b = rig["pi/sw"], rig["pi/dsr"]
    c, d = rig["pi-half/sw"], rig["pi-half/dsr"]
    return (
        f"- From π (`pi`): SW stays locked (M̂ at most {_f(a['m_est_max_nm'], '.2g')} N m); DSR "
        f"reaches 50 % of M_ref after {_f(b['escape_time_50_s'], '.3f')} s, tracks 10 N m and "
        f"comes to rest near saturation after {_f(b['t_saturation_s'], '.2f')} s.\n"
        f"- From π/2 (`pi-half`): SW arrives at saturation at {_f(c['t_saturation_s'], '.2f')} s, "
        f"overshoots by {_f(c['overshoot_rad'], '.3f')} rad and keeps swinging "
        f"({_f(c['gamma_dot_sign_changes_last_s'], '.0f')} γ̇ sign changes in the profile's "
        f"last second); DSR stops {_f(d['gamma_end_from_sat_rad'], '.3f')} rad short of it "
        f"without passing ({_f(d['gamma_dot_sign_changes_last_s'], '.0f')} sign changes).\n"
    )


def backpack_table(sim: Mapping[str, Metrics]) -> str:
    """The simulation's results beside the paper's (docs/reproduction.md)."""
    s, d, c = sim["sw-wie"], sim["dsr"], sim["comparison"]
    s15, c15 = sim["sw-wie@1e-15"], sim["comparison@1e-15"]
    after_s = s["t_end_s"] - s["t_saturation_s"]
    ms = 1e3
    rows = [
        "| | paper | SW + Wie (ours) | DSR (ours) |",
        "|---|---|---|---|",
        f"| escape time 10 % / 50 % | – | {_f(s['escape_time_10_s'], '.1f', ms)} / "
        f"{_f(s['escape_time_50_s'], '.1f', ms)} ms | {_f(d['escape_time_10_s'], '.1f', ms)} / "
        f"{_f(d['escape_time_50_s'], '.1f', ms)} ms |",
        f"| escape delay 10 % (after the ramp's own {_f(s['ideal_time_10_s'], '.1f', ms)} ms) "
        f"| DSR \"approximately 80 % shorter\" | {_f(s['escape_delay_10_s'], '.1f', ms)} ms "
        f"| {_f(d['escape_delay_10_s'], '.1f', ms)} ms: "
        f"**{_f(c['dsr_delay_shorter_pct_10'], '.0f')} % shorter** "
        f"(ratio {_f(c['dsr_over_sw_wie_escape_delay_10_s'], '.2f')}) |",
        f"| … with a round-off asymmetry (1e-15 rad) | | {_f(s15['escape_delay_10_s'], '.1f', ms)} "
        f"ms | {_f(d['escape_delay_10_s'], '.1f', ms)} ms: "
        f"**{_f(c15['dsr_delay_shorter_pct_10'], '.0f')} % shorter** "
        f"(ratio {_f(c15['dsr_over_sw_wie_escape_delay_10_s'], '.2f')}) |",
        f"| saturation reached | ≈ 0.3 s (Fig. 5), ≥ 0.33 s (Fig. 3) "
        f"| {_f(s['t_saturation_s'], '.3f')} s | {_f(d['t_saturation_s'], '.3f')} s |",
        f"| gimbal overshoot at saturation | SW at ~0.3 s, DSR none "
        f"| {_f(s['overshoot_rad'], '.2f')} rad, peak at {_f(s['t_overshoot_s'], '.3f')} s, then "
        f"sustained oscillation ({_f(s['gamma_dot_sign_changes_after_sat'], '.0f')} rate reversals "
        f"in {after_s:.2f} s, M_v swinging ±{_f(s['m_v_swing_nm'], '.0f')} N·m) "
        f"| {_f(d['overshoot_rad'], '.3f')} rad, "
        f"{_f(d['gamma_dot_sign_changes_after_sat'], '.0f')} reversals: damped to rest |",
        f"| oscillation before escape | \"noticeable\" for SW + Wie "
        f"| M_u up to {_f(s['m_u_max_nm'], '.1f')} N·m, RMS {_f(s['m_u_rms_nm'], '.1f')} N·m over "
        f"the run | {_m_u_none(d['m_u_max_nm'])} |",
        f"| mean power with the gimbals active | \"on average 16 W\" "
        f"| {_f(s['mean_power_w'], '.0f')} W (pinned at p_max = 80 W while oscillating) "
        f"| **{_f(d['mean_power_w'], '.1f')} W** ({_f(d['active_time_s'], '.2f')} s active) |",
        f"| energy per manoeuvre | \"5 J\" | {_f(s['energy_j'], '.0f')} J in "
        f"{s['t_end_s']:.1f} s (oscillation) | **{_f(d['energy_j'], '.2f')} J** |",
        f"| peak torque / power | u_max 10 N·m, p_max 80 W | {_f(s['peak_u_nm'], '.1f')} N·m / "
        f"{_f(s['peak_p_w'], '.1f')} W | {_f(d['peak_u_nm'], '.1f')} N·m / "
        f"{_f(d['peak_p_w'], '.1f')} W |",
        f"| `rms_error_nm` (command direction, over the profile) | – "
        f"| {_f(s['rms_error_nm'], '.2f')} N·m (until saturation "
        f"{_f(s['rms_error_to_sat_nm'], '.2f')}) | {_f(d['rms_error_nm'], '.2f')} N·m (until "
        f"saturation {_f(d['rms_error_to_sat_nm'], '.2f')}) |",
        f"| 100 N·m sustained | \"up to 0.25 s\" | {_f(s['sustained_95_s'], '.2f')} s at ≥ 95 N·m "
        f"| {_f(d['sustained_95_s'], '.2f')} s at ≥ 95 N·m |",
        f"| the human | – | largest lean {_f(s['theta2_max_deg'], '.2f')}°, arrested at "
        f"{_f(s['t_arrest_s'], '.3f')} s, {_f(s['theta2_end_deg'], '.2f')}° at "
        f"{s['t_end_s']:.1f} s | {_f(d['theta2_max_deg'], '.2f')}°, arrested at "
        f"{_f(d['t_arrest_s'], '.3f')} s, {_f(d['theta2_end_deg'], '.2f')}° at "
        f"{d['t_end_s']:.1f} s |",
    ]
    return "\n".join(rows) + "\n"


def _m_u_none(m_u_max_nm: float) -> str:
    if m_u_max_nm < 1e-9:  # round-off: a printed value would be noise
        return "none (M_u = 0: a symmetric scissor)"
    return f"M_u up to {m_u_max_nm:.2g} N·m"


def sensitivity_table() -> str:
    """``python -m rig.sim.sensitivity``'s table."""
    from rig.sim.sensitivity import sensitivity_rows

    return "\n".join(sensitivity_rows()) + "\n"


def render(rig: Mapping[str, Metrics] | None, sim: Mapping[str, Metrics] | None,
           sensitivity: bool = False) -> dict[str, str]:
    """The blocks that the given runs fill (None: those blocks are not rendered)."""
    blocks: dict[str, str] = {}
    if rig is not None:
        blocks["pi-table"] = pi_table(rig)
        blocks["pi-summary"] = pi_summary(rig)
    if sim is not None:
        blocks["backpack-table"] = backpack_table(sim)
    if sensitivity:
        blocks["sensitivity-table"] = sensitivity_table()
    return blocks


# --- the docs ---------------------------------------------------------------------------------


def doc_blocks(text: str) -> dict[str, str]:
    """The bodies of the doc's regen blocks, by name."""
    return {m.group("name"): m.group("body") for m in _BLOCK.finditer(text)}


def fill(text: str, blocks: Mapping[str, str]) -> str:
    """``text`` with each named block's body replaced (blocks not given are kept)."""
    def sub(m: re.Match[str]) -> str:
        body = blocks.get(m.group("name"), m.group("body"))
        return m.group(1) + body + m.group(4)

    return _BLOCK.sub(sub, text)


def _numbers(text: str) -> list[tuple[float, float]]:
    """(value, one unit in its last printed digit) of every number in ``text``."""
    out = []
    for tok in _NUMBER.findall(text):
        tok = tok.replace("−", "-")
        mant = tok.split("e")[0]
        decimals = len(mant.split(".")[1]) if "." in mant else 0
        exp = int(tok.split("e")[1]) if "e" in tok else 0
        out.append((float(tok), 10.0 ** (exp - decimals)))
    return out


def differences(doc: str, fresh: str) -> list[str]:
    """Where the doc's block disagrees with the fresh one beyond the tolerance (empty: agrees)."""
    a, b = _numbers(doc), _numbers(fresh)
    if len(a) != len(b):
        return [f"{len(a)} numbers in the doc, {len(b)} in a fresh run: regenerate the block"]
    bad = []
    for i, ((x, ulp), (y, _)) in enumerate(zip(a, b, strict=True)):
        if abs(x - y) > max(REL_TOL * abs(y), DIGITS_TOL * ulp) + 1e-12:
            bad.append(f"number {i + 1}: the doc says {x:g}, a fresh run {y:g}")
    return bad


def check(blocks: Mapping[str, str]) -> list[str]:
    """Every disagreement between the docs and ``blocks``, one line each."""
    problems = []
    for name, fresh in blocks.items():
        path = DOCS[BLOCKS[name]]
        have = doc_blocks(path.read_text(encoding="utf-8"))
        if name not in have:
            problems.append(f"{path.name}: no block <!-- regen:{name} -->")
            continue
        problems += [f"{path.name} [{name}]: {p}" for p in differences(have[name], fresh)]
    return problems


def main(argv: list[str] | None = None) -> int:
    """Regenerate (or ``--check``) the docs' numbers; return the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true", help="compare only; exit 1 on a difference")
    ap.add_argument("--sensitivity", action="store_true", help="also the sensitivity table")
    args = ap.parse_args(argv)
    say: Callable[[str], None] = lambda s: print(s, file=sys.stderr)  # noqa: E731
    with tempfile.TemporaryDirectory(prefix="regen-") as tmp:
        say("running pi and pi-half, SW and DSR (lockstep, seed 0) ...")
        rig = rig_values(Path(tmp))
    say("running the backpack simulation ...")
    blocks = render(rig, sim_values(), sensitivity=args.sensitivity)
    if args.check:
        problems = check(blocks)
        for p in problems:
            print(p)
        return 1 if problems else 0
    for doc, path in DOCS.items():
        text = path.read_text(encoding="utf-8")
        new = fill(text, {k: v for k, v in blocks.items() if BLOCKS[k] == doc})
        if new != text:
            path.write_text(new, encoding="utf-8")
            say(f"rewrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
