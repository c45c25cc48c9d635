"""The laws under realistic timing: SW and DSR in ``pi`` and ``pi-half`` under each timing preset.

Issue 19, section 3. Every run is a lockstep ``rig run experiment`` on the shipped mock profile
with one table added (``[backend.timing]``, and for the supply case ``[backend.plant.supply]``);
the cases:

* ``ideal``, ``typical``, ``worst``: the presets of :class:`rig.config.mock.TimingParams`;
* ``age-2ms``, ``age-5ms``, ``age-10ms``: the ``ideal`` links except that the drive's frames
  reach the host that much later (``can_to_host.latency_s``): the gimbal rate γ̇ the law gets
  is 2, 5 or 10 ms old (the encoder's γ a period old, as on ``ideal``); the drive's stale
  limit is raised by as much (:func:`profile_for`);
* ``age-5ms-vel``, ``age-10ms-vel``: as ``age-5ms``, ``age-10ms``, with the drive in velocity
  control (``[drive] control_mode = "velocity"``: γ̇_ref to the ODrive's own velocity loop);
* ``supply``: the ``typical`` links with a weak bench supply (``current_limit_a``,
  ``resistance_ohm`` below), so that the gimbal rate lags its reference as the paper says of its
  Fig. 6;
* ``supply-bench``, ``supply-weak``, ``supply-weak-20a``: the ``ideal`` links with a supply
  that has dynamics (:mod:`rig.mock.supply`: a regulation loop and the DC link capacitor,
  :data:`SUPPLY_DYNAMIC`): a lab supply, a weak one (slow, soft, long leads), and the weak one
  at the shipped 20 A limit. ``--supply-figure`` draws the bus and γ̇_ref − γ̇ of DSR ``pi``
  (seed 0) on the static supply and on ``supply-weak``.

    python benchmarks/timing_laws.py [--seeds 0 1 2] [--cases ideal typical ...]
                                     [--json out.json] [--figure docs/images/timing-laws.png]

It prints one Markdown table (the one in docs/experiments.md, "The laws under realistic timing")
and, with ``--figure``, draws DSR's escape time and π/2 overshoot and SW's swing against the
rate's measurement age. Lockstep runs are deterministic: the same seeds give the same table.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

#: The weak supply of the ``supply`` case: 3 A through 0.5 Ω (the shipped mock: 20 A, 0.02 Ω).
SUPPLY = {"current_limit_a": 3.0, "resistance_ohm": 0.5}

#: The supplies with dynamics (docs/hardware.md, "The bench supply's dynamics", argues them).
SUPPLY_DYNAMIC: dict[str, dict[str, float]] = {
    "supply-bench": {"response_s": 0.0002, "transient_resistance_ohm": 0.05,
                     "capacitance_f": 0.001, "current_limit_a": 30.0},
    "supply-weak": {"response_s": 0.005, "transient_resistance_ohm": 0.5,
                    "capacitance_f": 0.00047, "current_limit_a": 30.0},
    "supply-weak-20a": {"response_s": 0.005, "transient_resistance_ohm": 0.5,
                        "capacitance_f": 0.00047, "current_limit_a": 20.0},
}

#: Case name → the TOML appended to the mock profile.
CASES: dict[str, str] = {
    "ideal": '[backend.timing]\npreset = "ideal"\n',
    "typical": '[backend.timing]\npreset = "typical"\n',
    "worst": '[backend.timing]\npreset = "worst"\n',
    "age-2ms": '[backend.timing]\ncan_to_host = { latency_s = 0.002 }\n',
    "age-5ms": '[backend.timing]\ncan_to_host = { latency_s = 0.005 }\n',
    "age-10ms": '[backend.timing]\ncan_to_host = { latency_s = 0.010 }\n',
    "age-5ms-vel": '[backend.timing]\ncan_to_host = { latency_s = 0.005 }\n',
    "age-10ms-vel": '[backend.timing]\ncan_to_host = { latency_s = 0.010 }\n',
    "supply": ('[backend.timing]\npreset = "typical"\n[backend.plant.supply]\n'
               + "".join(f"{k} = {v}\n" for k, v in SUPPLY.items())),
    **{name: ('[backend.timing]\npreset = "ideal"\n[backend.plant.supply]\n'
              + "".join(f"{k} = {v}\n" for k, v in values.items()))
       for name, values in SUPPLY_DYNAMIC.items()},
}
#: The rate's measurement age each case adds [s] (for the figure's axis).
AGE_S = {"ideal": 0.0, "age-2ms": 0.002, "age-5ms": 0.005, "age-10ms": 0.010,
         "age-5ms-vel": 0.005, "age-10ms-vel": 0.010}
#: The cases run with ``[drive] control_mode = "velocity"``: γ̇_ref to the drive's own velocity
#: loop, which closes on the drive's encoder without the CAN link (the fix proposed in
#: docs/experiments.md).
VELOCITY = frozenset({"age-5ms-vel", "age-10ms-vel"})
CONTROL_LINE = 'control_mode = "torque" '

RUNS = (("pi", "dsr"), ("pi", "sw"), ("pi-half", "dsr"), ("pi-half", "sw"))


#: The shipped drive stale limit (``[drive] stale_after_s``) and its line in rig-mock.toml.
STALE_LINE = "stale_after_s = 0.006 "


def profile_for(case: str, folder: Path) -> Path:
    """The shipped mock profile with the case's tables appended, written to ``folder``.

    The ``age-*`` cases also raise the drive's stale limit by the age they add (6 ms + age):
    the timed links stamp each sample with when it was taken, so a rate 5 or 10 ms old is stale
    by the shipped limit, and the run would stop at arming, before the laws could be measured.
    """
    text = (ROOT / "profiles" / "rig-mock.toml").read_text(encoding="utf-8")
    text = text.replace('\ntiming = "ideal"', '\n# timing = "ideal"', 1)  # the table replaces it
    if case in AGE_S and AGE_S[case] > 0:
        assert STALE_LINE in text, "the shipped [drive] stale_after_s changed"
        text = text.replace(STALE_LINE, f"stale_after_s = {0.006 + AGE_S[case]:.3f} ", 1)
    if case in VELOCITY:
        assert CONTROL_LINE in text, "the shipped [drive] control_mode changed"
        text = text.replace(CONTROL_LINE, 'control_mode = "velocity" ', 1)
    path = folder / f"rig-mock-{case}.toml"
    path.write_text(text + "\n" + CASES[case], encoding="utf-8")
    return path


def run_case(case: str, experiment: str, controller: str, seed: int,
             folder: Path) -> dict[str, Any]:
    """One lockstep run; its metrics, outcome and the telemetry figures the table needs."""
    from rig.experiments.runner import RunRequest, run_request
    from rig.telemetry.run_folder import load_run

    req = RunRequest.from_cli(
        experiment=experiment, controller=controller, rig=str(profile_for(case, folder)),
        backend=None, lockstep=True, duration=None, seed=seed, out=folder / "runs",
        view=False, serve=False, bind="127.0.0.1", faults=[])
    (result,) = run_request(req, echo=lambda s: None)
    cols = load_run(result.run_dir).columns
    tp = cols["t_profile"]
    prof = np.isfinite(tp)
    lag = cols["gamma_dot_ref"][prof] - cols["gamma_dot"][prof]
    lag = lag[np.isfinite(lag)]
    age_d = cols["age_drive_s"][prof]
    age_e = cols["age_encoder_s"][prof]
    bus = cols["bus_v"][np.isfinite(cols["bus_v"])]
    delay = rate_delay_s(cols["gamma_dot_ref"][prof], cols["gamma_dot"][prof], cols["t"][prof])
    return {
        "case": case, "experiment": experiment, "controller": controller, "seed": seed,
        "outcome": result.outcome, "reason": result.reason,
        "escape_50_s": result.metrics.get("escape_time_50_s"),
        "overshoot_rad": result.metrics.get("overshoot_rad"),
        "sign_changes": result.metrics.get("gamma_dot_sign_changes_last_s"),
        "m_p2p_nm": result.metrics.get("m_est_p2p_last_s"),
        "rate_lag_rms": float(np.sqrt(np.mean(lag ** 2))) if lag.size else math.nan,
        "age_drive_max_s": float(np.nanmax(age_d)) if age_d.size else math.nan,
        "age_encoder_max_s": float(np.nanmax(age_e)) if age_e.size else math.nan,
        "bus_min_v": float(bus.min()) if bus.size else math.nan,
        "bus_max_v": float(bus.max()) if bus.size else math.nan,
        "rate_delay_s": delay,
    }


def rate_delay_s(ref: np.ndarray, rate: np.ndarray, t: np.ndarray) -> float:
    """The lag of γ̇ behind γ̇_ref from their cross-correlation (0 to 50 ms), s; NaN if flat."""
    ok = np.isfinite(ref) & np.isfinite(rate)
    if ok.sum() < 50:
        return math.nan
    a, b = ref[ok] - ref[ok].mean(), rate[ok] - rate[ok].mean()
    dt = float(np.median(np.diff(t[ok])))
    if not (np.any(a) and np.any(b)) or dt <= 0:
        return math.nan
    lags = range(0, max(1, round(0.05 / dt)) + 1)
    score = [float(np.dot(a[: a.size - k], b[k:])) for k in lags]
    return float(np.argmax(score)) * dt


def _stat(values: list[Any], spec: str, scale: float = 1.0) -> str:
    got = [float(v) * scale for v in values if v is not None and math.isfinite(float(v))]
    if not got:
        return "–"
    if len(got) < len(values):
        return f"{statistics.median(got):{spec}} ({len(got)}/{len(values)})"
    lo, hi = min(got), max(got)
    if f"{lo:{spec}}" == f"{hi:{spec}}":
        return f"{lo:{spec}}"
    return f"{lo:{spec}}–{hi:{spec}}"


def table(rows: list[dict[str, Any]], cases: list[str]) -> str:
    """The Markdown table: one line per case, ranges over the seeds."""
    head = ("| timing | DSR `pi` escape 50 % [s] | DSR `pi-half` escape 50 % [s] | "
            "DSR π/2 overshoot [rad] | SW `pi-half` γ̇ sign changes, last 1 s | "
            "SW `pi-half` M̂ p-p, last 1 s [N m] | rms(γ̇_ref − γ̇), DSR `pi` [rad/s] | "
            "largest drive age [ms] | largest encoder age [ms] | runs completed |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for case in cases:
        mine = [r for r in rows if r["case"] == case]

        def pick(exp: str, law: str, key: str, rs: list[dict[str, Any]] = mine) -> list[Any]:
            return [r[key] for r in rs if r["experiment"] == exp and r["controller"] == law]

        done = sum(r["outcome"] == "completed" for r in mine)
        lines.append(
            f"| `{case}` | {_stat(pick('pi', 'dsr', 'escape_50_s'), '.3f')} | "
            f"{_stat(pick('pi-half', 'dsr', 'escape_50_s'), '.3f')} | "
            f"{_stat(pick('pi-half', 'dsr', 'overshoot_rad'), '.3f')} | "
            f"{_stat(pick('pi-half', 'sw', 'sign_changes'), '.0f')} | "
            f"{_stat(pick('pi-half', 'sw', 'm_p2p_nm'), '.2f')} | "
            f"{_stat(pick('pi', 'dsr', 'rate_lag_rms'), '.3f')} | "
            f"{_stat([r['age_drive_max_s'] for r in mine], '.1f', 1e3)} | "
            f"{_stat([r['age_encoder_max_s'] for r in mine], '.1f', 1e3)} | "
            f"{done}/{len(mine)} |")
    return head + "\n".join(lines) + "\n"


def figure(rows: list[dict[str, Any]], path: Path) -> None:
    """DSR's escape time and π/2 overshoot and SW's swing against the rate's measurement age."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    panels = ((("pi", "dsr", "escape_50_s"), ("pi-half", "dsr", "escape_50_s")),
              (("pi-half", "dsr", "overshoot_rad"),),
              (("pi-half", "sw", "sign_changes"),))
    titles = ("DSR: escape time (50 % of M_ref)", "DSR: overshoot past saturation, π/2",
              "SW: γ̇ sign changes, last 1 s, π/2")
    units = ("s", "rad", "")
    for ax, series, title, unit in zip(axes, panels, titles, units, strict=True):
        for exp, law, key in series:
            for vel in (False, True):
                xs, ys = [], []
                for r in rows:
                    if ((r["experiment"], r["controller"]) == (exp, law) and r["case"] in AGE_S
                            and (r["case"] in VELOCITY) == vel and r[key] is not None):
                        xs.append(AGE_S[r["case"]] * 1e3)
                        ys.append(float(r[key]))
                if xs:
                    mode = ", drive velocity loop" if vel else ""
                    ax.plot(xs, ys, "s" if vel else "o", label=f"{law.upper()} {exp}{mode}",
                            alpha=0.7)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("age of γ̇ added on the CAN link [ms]")
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def supply_table(rows: list[dict[str, Any]], cases: list[str]) -> str:
    """The supply cases' table: the bus's range and the rate lag of every law and experiment."""
    head = ("| supply | bus min–max [V] | rms(γ̇_ref − γ̇) [rad/s]: DSR `pi` | SW `pi` | "
            "DSR `pi-half` | SW `pi-half` | γ̇ behind γ̇_ref, DSR `pi` [ms] | runs completed |\n"
            "|---|---|---|---|---|---|---|---|\n")
    lines = []
    for case in cases:
        mine = [r for r in rows if r["case"] == case]
        if not mine:
            continue

        def pick(exp: str, law: str, key: str, rs: list[dict[str, Any]] = mine) -> list[Any]:
            return [r[key] for r in rs if r["experiment"] == exp and r["controller"] == law]

        lo = [r.get("bus_min_v") for r in mine]
        hi = [r.get("bus_max_v") for r in mine]
        done = sum(r["outcome"] == "completed" for r in mine)
        lines.append(
            f"| `{case}` | {_stat(lo, '.1f')} – {_stat(hi, '.1f')} | "
            + " | ".join(_stat(pick(e, law, "rate_lag_rms"), ".4f")
                         for e, law in (("pi", "dsr"), ("pi", "sw"), ("pi-half", "dsr"),
                                        ("pi-half", "sw")))
            + f" | {_stat(pick('pi', 'dsr', 'rate_delay_s'), '.0f', 1e3)} | "
            f"{done}/{len(mine)} |")
    return head + "\n".join(lines) + "\n"


def supply_figure(path: Path, folder: Path, seed: int = 0) -> None:
    """Bus voltage and γ̇_ref − γ̇ of DSR ``pi`` on the static supply and on ``supply-weak``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rig.experiments.runner import RunRequest, run_request
    from rig.telemetry.run_folder import load_run

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.4))
    for case, style in (("ideal", "-"), ("supply-weak", "--")):
        req = RunRequest.from_cli(
            experiment="pi", controller="dsr", rig=str(profile_for(case, folder)),
            backend=None, lockstep=True, duration=None, seed=seed, out=folder / "fig-runs",
            view=False, serve=False, bind="127.0.0.1", faults=[])
        (result,) = run_request(req, echo=lambda s: None)
        cols = load_run(result.run_dir).columns
        t, bus = cols["t"], cols["bus_v"]
        ok = np.isfinite(bus)
        axes[0].plot(t[ok], bus[ok], style, lw=0.8, label=case)
        prof = np.isfinite(cols["t_profile"])
        axes[1].plot(cols["t_profile"][prof],
                     (cols["gamma_dot_ref"] - cols["gamma_dot"])[prof], style, lw=0.8,
                     label=case)
    axes[0].set_title("bus voltage (the drive's report), whole run", fontsize=9)
    axes[0].set_xlabel("t [s]")
    axes[0].set_ylabel("V")
    axes[1].set_title("DSR pi: γ̇_ref − γ̇ during the profile", fontsize=9)
    axes[1].set_xlabel("t_profile [s]")
    axes[1].set_ylabel("rad/s")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--json", type=Path, default=None, help="write every run's figures here")
    ap.add_argument("--figure", type=Path, default=None, help="draw the figure here (PNG)")
    ap.add_argument("--supply-figure", type=Path, default=None,
                    help="draw the supply figure here (PNG; runs DSR pi twice)")
    ap.add_argument("--load", type=Path, nargs="+", default=None,
                    help="no runs: the table and figure of runs written before with --json")
    args = ap.parse_args(argv)
    rows: list[dict[str, Any]] = []
    if args.load:
        for path in args.load:
            rows.extend(json.loads(path.read_text(encoding="utf-8")))
        present = {r["case"] for r in rows}
        args.cases = [c for c in CASES if c in present]
    with tempfile.TemporaryDirectory(prefix="timing-laws-") as tmp:
        folder = Path(tmp)
        for case in [] if args.load else args.cases:
            for seed in args.seeds:
                for experiment, controller in RUNS:
                    r = run_case(case, experiment, controller, seed, folder)
                    print(f"{case:9s} seed {seed} {experiment:8s} {controller:4s} "
                          f"{r['outcome']:9s} {r['reason'] or ''}", file=sys.stderr, flush=True)
                    rows.append(r)
                    if args.json is not None:  # after every run: a long sweep cut short keeps it
                        args.json.write_text(json.dumps(rows, indent=1), encoding="utf-8")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1), encoding="utf-8")
    print(table(rows, args.cases))
    supplies = [c for c in args.cases if c == "ideal" or c in SUPPLY_DYNAMIC]
    if any(c in SUPPLY_DYNAMIC for c in supplies):
        print(supply_table(rows, supplies))
    if args.figure is not None:
        figure(rows, args.figure)
    if args.supply_figure is not None:
        with tempfile.TemporaryDirectory(prefix="timing-laws-") as tmp:
            supply_figure(args.supply_figure, Path(tmp), min(args.seeds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
