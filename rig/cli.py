"""The ``rig`` command line (typer). It parses, loads profiles and calls the runner; nothing else.

Every :class:`~rig.errors.RigError` becomes one line on stderr and the error's exit code
(2 for bad input); any other exception becomes one line too, with the traceback only under
``--debug``.
"""

from __future__ import annotations

import sys
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer

from rig.errors import ConfigError, RigError
from rig.sim.cli import sim_app  # cheap: typer and rig.errors only at import time

app = typer.Typer(
    add_completion=False,
    pretty_exceptions_enable=False,
    no_args_is_help=True,
    help="Run the DSR/SW control moment gyroscope experiments on a rig or its mock.",
)
run_app = typer.Typer(no_args_is_help=True, help="Run something on the rig.")
app.add_typer(run_app, name="run")
app.add_typer(sim_app, name="sim")

@dataclass
class _Settings:
    """What the top-level options set, kept in the root click context's ``obj``."""

    debug: bool = False


def _settings(ctx: typer.Context) -> _Settings:
    """This invocation's settings, kept in the root context's ``obj``."""
    root = ctx.find_root()
    if not isinstance(root.obj, _Settings):
        root.obj = _Settings()
    return root.obj


def _print_version(value: bool) -> None:
    if value:
        from rig import __version__

        typer.echo(f"cmg-rig {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    ctx: typer.Context,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks.")] = False,
    version: Annotated[bool, typer.Option(
        "--version", is_eager=True, callback=_print_version,
        help="Print the package's version and exit.")] = False,
) -> None:
    _settings(ctx).debug = debug


def _guarded(ctx: typer.Context, fn: Callable[[], Any]) -> Any:
    """Run ``fn``; turn errors into one line and an exit code."""
    debug = _settings(ctx).debug
    try:
        return fn()
    except RigError as err:
        if debug:
            traceback.print_exc()
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(err.exit_code) from None
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        raise typer.Exit(130) from None
    except (typer.Exit, typer.Abort):
        raise
    except Exception as err:
        if debug:
            traceback.print_exc()
        typer.echo(f"internal error: {type(err).__name__}: {err} (run with --debug for details)",
                   err=True)
        raise typer.Exit(1) from None


@run_app.command("experiment")
def run_experiment(
    ctx: typer.Context,
    name: Annotated[str, typer.Argument(help="Experiment profile: pi, pi-half, or a .toml path.")],
    controller: Annotated[str | None, typer.Option(
        help="sw, dsr, sr, sda, or all (default: the profile's list).")] = None,
    rig: Annotated[str, typer.Option(help="Rig profile name or path.")] = "mock",
    backend: Annotated[str | None, typer.Option(
        help="mock or hardware (overrides the rig profile).")] = None,
    lockstep: Annotated[bool | None, typer.Option(
        "--lockstep/--realtime",
        help="Mock only: virtual time (fast, deterministic) or wall-clock time. "
             "Default: lockstep, or real time with --view/--serve.")] = None,
    duration: Annotated[float | None, typer.Option(help="Profile duration, s.")] = None,
    seed: Annotated[int | None, typer.Option(
        help="Seed of the mock's noise (default: the rig profile's, 0).")] = None,
    # Relative: logs/ of the working folder at run time, never a folder of the install.
    out: Annotated[Path, typer.Option(
        envvar="RIG_LOGS", help="Parent folder of the run folders (default: ./logs of the "
        "working folder).")] = Path("logs"),
    view: Annotated[bool, typer.Option(help="Open the native rerun viewer live.")] = False,
    serve: Annotated[bool, typer.Option(
        help="Serve rerun's web viewer and print its URL.")] = False,
    bind: Annotated[str, typer.Option(help="Address the served viewer listens on.")] = "127.0.0.1",
    fault: Annotated[list[str] | None, typer.Option(
        help="Mock fault to inject, e.g. encoder-missing@2.0 (repeatable).")] = None,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks.")] = False,
) -> None:
    """Run an experiment: preflight, spin-up, the moment profile with each law, safe stop."""
    if debug:
        _settings(ctx).debug = True

    def go() -> None:
        from rig.experiments.runner import RunRequest, run_request
        from rig.terminal import Terminal

        request = RunRequest.from_cli(
            experiment=name, controller=controller, rig=rig, backend=backend,
            lockstep=lockstep, duration=duration, seed=seed, out=out, view=view, serve=serve,
            bind=bind, faults=fault or [],
        )
        results = run_request(request, echo=Terminal.for_stdout(typer.echo))
        if any(r.outcome != "completed" for r in results):
            raise typer.Exit(3)

    _guarded(ctx, go)


@app.command("list")
def list_cmd(ctx: typer.Context) -> None:
    """List experiments, controllers and rig profiles, and where each profile comes from."""

    def go() -> None:
        from rig.config import CONTROLLERS, RigProfile, load_experiment, load_rig
        from rig.config.finding import FoundProfile, find_profiles, search_folders
        from rig.experiments.law_adapter import check_gains, describe_controllers

        folders = search_folders()
        typer.echo("profile folders (a bare name is looked up in this order; a .toml path is "
                   "used as given):")
        for f in folders:
            typer.echo(f"  {f.describe(how=True, width=11)}")

        def origin(p: FoundProfile) -> str:
            hides = ", ".join(s.label for s in p.shadows)
            return f"[{p.folder.label}; hides {hides}]" if hides else f"[{p.folder.label}]"

        def none_found(kind: str, files: str) -> None:
            where = ", ".join(f.label for f in folders)
            typer.echo(f"  (none: no {kind} profile ({files}) in {where})")
            if not any(f.source == "shipped" and f.path.is_dir() for f in folders):
                typer.echo("  (the shipped profiles are missing: a broken install; reinstall "
                           "cmg-rig)")

        typer.echo("experiments:")
        experiments = find_profiles("experiment")
        for p in experiments:
            try:
                exp, exp_path = load_experiment(str(p.path))
                check_gains(exp, RigProfile(), str(exp_path))  # on the shipped mock's physics
                typer.echo(f"  {p.name:<10} {exp.description} {origin(p)}")
            except ConfigError as err:
                typer.echo(f"  {p.name:<10} (invalid: {err}) {origin(p)}")
        if not experiments:
            none_found("experiment", "*.toml not named rig*")
        typer.echo("controllers:")
        for c in CONTROLLERS:
            typer.echo(f"  {c:<10} {describe_controllers()[c]}")
        typer.echo("rig profiles:")
        rigs = find_profiles("rig")
        for p in rigs:
            try:
                prof, path = load_rig(str(p.path))
                typer.echo(f"  {p.name:<10} backend={prof.backend_kind} ({path.name}) "
                           f"{origin(p)}")
            except ConfigError as err:
                typer.echo(f"  {p.name:<10} (invalid: {err}) {origin(p)}")
        if not rigs:
            none_found("rig", "rig.toml, rig-NAME.toml")
        from rig.sweep.profile import load_sweep_profile

        typer.echo("sweep profiles (rig sweep NAME):")
        for p in find_profiles("sweep"):
            try:
                typer.echo(f"  {p.name:<26} {load_sweep_profile(p.path).description} "
                           f"{origin(p)}")
            except ConfigError as err:
                typer.echo(f"  {p.name:<26} (invalid: {err}) {origin(p)}")

    _guarded(ctx, go)


@app.command("init")
def init_cmd(
    ctx: typer.Context,
    folder: Annotated[Path, typer.Argument(
        help="Working folder; the profiles go into its profiles/.")] = Path("."),
    force: Annotated[bool, typer.Option("--force", help="Replace files that exist.")] = False,
) -> None:
    """Write editable copies of the shipped profiles into FOLDER/profiles/ (overwrites nothing)."""

    def go() -> None:
        from rig.config.finding import copy_shipped_profiles

        for path in copy_shipped_profiles(folder, force=force):
            typer.echo(f"wrote {path}")
        typer.echo(f"run rig from {folder} and a bare name finds these copies first (rig list "
                   "shows it); logs go to its logs/. For the real rig edit profiles/rig.toml "
                   "(docs/hardware.md), then: rig check --rig rig")

    _guarded(ctx, go)


@app.command("check")
def check_cmd(
    ctx: typer.Context,
    rig: Annotated[str, typer.Option(help="Rig profile name or path.")] = "mock",
    backend: Annotated[str | None, typer.Option(help="mock or hardware.")] = None,
) -> None:
    """Preflight: every device answers, firmware, faults, bus voltage, encoder."""

    def go() -> None:
        from rig.experiments.runner import run_check

        rows = run_check(rig, backend)
        width = max(len(r.device) for r in rows)
        for r in rows:
            mark = "ok  " if r.ok else "FAIL"
            typer.echo(f"{mark} {r.device:<{width}}  {r.check:<28} {r.detail}")
        if not all(r.ok for r in rows):
            raise RigError("preflight failed")

    _guarded(ctx, go)


@app.command("logs")
def logs_cmd(
    ctx: typer.Context,
    out: Annotated[Path, typer.Option(help="Folder of the run folders.")] = Path("logs"),
    last: Annotated[int, typer.Option(
        "-n", help="List at most N runs, the most recent (N >= 1).")] = 20,
) -> None:
    """Recent runs, newest first: outcome and headline metrics; damaged runs say why."""

    def go() -> None:
        from rig.telemetry.run_list import LOG_METRICS, list_runs
        from rig.terminal import Cell, Column, Level, Terminal

        rows = list_runs(out, last)
        if not rows:
            typer.echo(f"no runs in {out}")
            return
        levels: dict[str, Level] = {"completed": "ok", "aborted": "error", "running": "warning",
                  "damaged": "warning"}
        columns = [Column("run (newest first)", justify="left"), Column("outcome", justify="left"),
                   *(Column(name, unit) for _, name, unit in LOG_METRICS),
                   Column("notes", justify="left", wrap=True)]
        Terminal.for_stdout(typer.echo).table(columns, [
            [r.name, Cell(r.outcome, levels.get(r.outcome, "warning")), *r.metrics,
             Cell(r.notes, "error" if "ROTOR" in r.notes else "info")]
            for r in rows])

    _guarded(ctx, go)


@app.command("view")
def view_cmd(
    ctx: typer.Context,
    runs: Annotated[list[Path], typer.Argument(help="Run folders (or recording.rrd files).")],
    serve: Annotated[bool, typer.Option(
        help="Serve the web viewer instead of opening a window (no display needed).")] = False,
    bind: Annotated[str, typer.Option(help="Address the served viewer listens on.")] = "127.0.0.1",
) -> None:
    """Open recorded runs in the rerun viewer (several: compare on one time axis)."""

    def go() -> None:
        from rig.telemetry.viewer import open_runs, serve_runs

        if serve:
            import signal

            def _term(signum: int, frame: object) -> None:
                raise KeyboardInterrupt

            signal.signal(signal.SIGTERM, _term)  # stop the server on SIGTERM too
            handle = serve_runs(runs, bind=bind)
            typer.echo(f"web viewer: {handle.url}  (listening on {bind}; Ctrl-C to stop)")
            try:
                handle.wait()
            except KeyboardInterrupt:
                pass
            finally:
                handle.stop()
        else:
            open_runs(runs)

    _guarded(ctx, go)


@app.command("report")
def report_cmd(
    ctx: typer.Context,
    runs: Annotated[list[Path], typer.Argument(
        help="Run folders to compare, or one sweep folder (rig sweep).")],
    out: Annotated[Path | None, typer.Option(
        help="The report's folder (default: next to the runs, in the folder they share, "
             "named after them: report_<stamps>_<experiments>_<controllers>).")] = None,
    fmt: Annotated[list[str] | None, typer.Option(
        "--format", help="Figure format beside PNG: pdf or svg (repeatable, or a comma "
                         "list: --format pdf,svg).")] = None,
    force: Annotated[bool, typer.Option(
        "--force", help="Write over a report already in the folder.")] = False,
) -> None:
    """Write paper-style figures (PNG, and PDF/SVG with --format) and a Markdown metrics table.

    A second report of the same runs is refused unless --force; the command says where it wrote.
    """

    def go() -> None:
        from rig.telemetry.report import write_report
        from rig.telemetry.style import parse_formats

        formats = parse_formats(fmt)
        from rig.telemetry.sweep_report import is_sweep_folder, write_sweep_report

        if len(runs) == 1 and is_sweep_folder(runs[0]):  # a sweep folder: metrics vs values
            paths = write_sweep_report(runs[0], formats=formats, force=force,
                                       echo=lambda line: typer.echo(line, err=True))
            typer.echo(f"sweep report in {runs[0]}/: " + ", ".join(p.name for p in paths))
            return
        paths = write_report(runs, out, formats=formats, force=force,
                             echo=lambda line: typer.echo(line, err=True))
        folder = paths[-1].parent
        typer.echo(f"report in {folder}/: " + ", ".join(p.name for p in paths))

    _guarded(ctx, go)


from rig.sweep.cli import sweep_cmd  # noqa: E402 - it imports _guarded from here, lazily

app.command("sweep")(sweep_cmd)


def main() -> None:
    """Console-script entry point (also ``python -m rig``)."""
    try:
        app(prog_name="rig")
    except SystemExit:
        raise
    except BaseException as err:  # pragma: no cover - last resort, never a bare traceback
        print(f"internal error: {err}", file=sys.stderr)
        sys.exit(1)
