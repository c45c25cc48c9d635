"""``rig sweep``: the command, registered in :mod:`rig.cli`.

It parses the options (and a sweep profile), then makes the plan and runs it
(:mod:`rig.sweep.spec`, :mod:`rig.sweep.execute`).
"""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Annotated, Any

import typer

from rig.errors import ConfigError


def parse_seeds(text: str) -> tuple[int, ...]:
    """``--seeds``: a count N (0 … N−1) or a comma list.

    Raises:
        ConfigError: Not a count or a list of seeds in 0 … 2³²−1.
    """
    parts = [p.strip() for p in text.split(",") if p.strip()]
    try:
        nums = [int(p) for p in parts]
    except ValueError:
        raise ConfigError(f"command line: --seeds = {text!r}: allowed: a count N (seeds "
                          "0 … N-1) or a comma list of seeds") from None
    if not nums:
        raise ConfigError(f"command line: --seeds = {text!r}: no seeds (an empty grid)")
    seeds = tuple(range(nums[0])) if len(nums) == 1 and "," not in text else tuple(nums)
    if not seeds:
        raise ConfigError(f"command line: --seeds = {text!r}: no seeds (an empty grid; "
                          "allowed: 1 or more)")
    bad = [s for s in seeds if not 0 <= s < 2**32]
    if bad:
        raise ConfigError(f"command line: --seeds = {text!r}: seed {bad[0]}: allowed: "
                          "0 <= seed < 2**32")
    return seeds


def build_spec(experiment: str, *, controller: str | None, sets: list[str],
               seeds: str | None, random_n: int | None, random_seed: int | None,
               steady_start: bool | None, duration: float | None, rig: str | None,
               max_runs: int | None, keep: str | None) -> tuple[Any, str, str | None]:
    """The :class:`~rig.sweep.spec.SweepSpec` of the options (and of a sweep profile).

    Returns:
        (the spec, ``--keep``, the profile's description or None).

    Raises:
        ConfigError: A bad option or profile (one line).
    """
    from rig.sweep.profile import is_sweep_profile, load_sweep_profile
    from rig.sweep.spec import SweepSpec, axis_from, parse_axis

    prof_path = is_sweep_profile(experiment)
    axes = []
    description = None
    base: dict[str, Any] = {}
    if prof_path is not None:
        prof = load_sweep_profile(prof_path)
        s = prof.sweep
        description = prof.description
        base = {"targets": tuple(s.experiments), "rig": s.rig,
                "controllers": tuple(s.controllers) if s.controllers else None,
                "seeds": (tuple(range(s.seeds)) if isinstance(s.seeds, int)
                          else tuple(s.seeds)) or (None,),
                "random": s.random, "random_seed": s.random_seed,
                "steady_start": s.steady_start, "duration_s": s.duration_s,
                "max_runs": s.max_runs}
        keep = keep or s.keep
        given = {a.partition("=")[0].strip() for a in sets}
        for key, values in s.set.items():
            if key not in given:
                text = values if isinstance(values, str) else ",".join(map(str, values))
                axes.append(axis_from(key, values, f"{key}={text} ({prof_path})"))
    else:
        base = {"targets": tuple(t.strip() for t in experiment.split(",") if t.strip())}
    axes.extend(parse_axis(a) for a in sets)
    if controller is not None:
        names = tuple(c.strip() for c in controller.split(",") if c.strip())
        if not names:
            raise ConfigError(f"command line: --controller = {controller!r}: no law given")
        base["controllers"] = names
    if seeds is not None:
        base["seeds"] = parse_seeds(seeds)
    for key, value in (("random", random_n), ("random_seed", random_seed),
                       ("steady_start", steady_start), ("duration_s", duration), ("rig", rig),
                       ("max_runs", max_runs)):
        if value is not None:
            base[key] = value
    d = base.get("duration_s")
    if d is not None and not 0 < d <= 600:
        raise ConfigError(f"command line: --duration = {d}: allowed: 0 < duration <= 600 s")
    keep = keep or "all"
    if keep not in ("all", "metrics"):
        raise ConfigError(f"command line: --keep = {keep!r}: allowed: all, metrics")
    return SweepSpec(axes=tuple(axes), **base), keep, description


def sweep_cmd(
    ctx: typer.Context,
    experiment: Annotated[str, typer.Argument(
        help="Experiment profile(s) (pi, or pi,pi-half), sim:backpack, or a sweep profile "
             "(sweep-NAME or a .toml with a [sweep] table).")],
    controller: Annotated[str | None, typer.Option(
        help="Laws, comma-separated (e.g. dsr,sw; default: the profile's).")] = None,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="KEY=VALUES to sweep (repeatable): a,b,c or low:high:count[:log] (for "
                      "--random also low:high); keys control.*, gains.<law>.*, experiment.*, "
                      "rig.*, mock.*, sim.*.")] = None,
    seeds: Annotated[str | None, typer.Option(
        help="Seeds of every point: a count N (0 … N-1) or a comma list (default: the "
             "profile's seed).")] = None,
    random_n: Annotated[int | None, typer.Option(
        "--random", help="N random points from the --set ranges instead of the grid.")] = None,
    random_seed: Annotated[int | None, typer.Option(
        help="Seed of the --random draws (default 0).")] = None,
    jobs: Annotated[int | None, typer.Option(
        "-j", "--jobs", help="Worker processes (default: the CPUs).")] = None,
    dask: Annotated[str | None, typer.Option(
        help="Send the runs to this Dask scheduler (e.g. tcp://10.0.0.5:8786) instead of "
             "local processes (pip install 'cmg-rig[dask]').")] = None,
    keep: Annotated[str | None, typer.Option(
        help="all: every run folder; metrics: only their manifests (with the metrics) and "
             "events.")] = None,
    steady_start: Annotated[bool | None, typer.Option(
        "--steady-start/--full-start",
        help="Mock only: start at the steady rotor speed and the start angle and skip the "
             "spin-up and spin-down (recorded in each manifest).")] = None,
    duration: Annotated[float | None, typer.Option(help="Profile duration, s.")] = None,
    rig: Annotated[str | None, typer.Option(help="Rig profile (the mock).")] = None,
    max_runs: Annotated[int | None, typer.Option(
        help="Refuse a sweep of more runs than this (default 10000).")] = None,
    out: Annotated[Path, typer.Option(
        envvar="RIG_LOGS", help="Parent folder of the sweep folder (default: ./logs).")
    ] = Path("logs"),
) -> None:
    """Run an experiment over a grid of profile values and seeds, in parallel, on the mock.

    Each run is a lockstep run of the mock; the sweep folder gets sweep.parquet (one row per
    run) and the run folders. Ctrl-C, then the same command again, resumes.
    """
    from rig.cli import _guarded

    def go() -> None:
        from rig.sweep.warm import start_pool

        if dask is None:  # its imports overlap ours, the profiles' loading and the points' checks
            start_pool()
        from rig.sweep.execute import run_sweep
        from rig.sweep.spec import make_plan
        from rig.terminal import Terminal

        if jobs is not None and not 1 <= jobs <= 256:
            raise ConfigError(f"command line: -j = {jobs}: allowed: 1 to 256")
        spec, keep_, description = build_spec(
            experiment, controller=controller, sets=set_ or [], seeds=seeds,
            random_n=random_n, random_seed=random_seed, steady_start=steady_start,
            duration=duration, rig=rig, max_runs=max_runs, keep=keep)
        plan = make_plan(spec)
        term = Terminal.for_stdout(typer.echo)
        if description:
            term.line(description, "dim")
        res = run_sweep(plan, out, term, workers=jobs, dask=dask,
                        keep="metrics" if keep_ == "metrics" else "all")
        counts = ", ".join(f"{n} {k}" for k, n in sorted(res.outcomes.items()))
        term.line(f"sweep: {len(res.rows)} of {len(plan.jobs)} runs done ({counts}); "
                  f"{res.ran} ran now in {res.wall_s:.1f} s; table "
                  f"{res.folder / 'sweep.parquet'}; figures: rig report {res.folder}",
                  "warning" if res.interrupted else "ok")
        if res.interrupted:  # the shell's code for a stop by a signal: 128 + its number
            raise typer.Exit(128 + signal.Signals[res.signal or "SIGINT"].value)

    _guarded(ctx, go)
