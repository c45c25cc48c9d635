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


@app.callback()
def _main(
    ctx: typer.Context,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks.")] = False,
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
    out: Annotated[Path, typer.Option(help="Parent folder of the run folders.")] = Path("logs"),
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

        request = RunRequest.from_cli(
            experiment=name, controller=controller, rig=rig, backend=backend,
            lockstep=lockstep, duration=duration, seed=seed, out=out, view=view, serve=serve,
            bind=bind, faults=fault or [],
        )
        results = run_request(request, echo=typer.echo)
        if any(r.outcome != "completed" for r in results):
            raise typer.Exit(3)

    _guarded(ctx, go)


@app.command("list")
def list_cmd(ctx: typer.Context) -> None:
    """List experiments, controllers and rig profiles."""

    def go() -> None:
        from rig.config import CONTROLLERS, RigProfile, list_profiles, load_experiment, load_rig
        from rig.experiments.law_adapter import check_gains, describe_controllers

        typer.echo("experiments:")
        for n in list_profiles("experiment"):
            try:
                exp, exp_path = load_experiment(n)
                check_gains(exp, RigProfile(), str(exp_path))  # on the shipped mock's physics
                typer.echo(f"  {n:<10} {exp.description}")
            except ConfigError as err:
                typer.echo(f"  {n:<10} (invalid: {err})")
        typer.echo("controllers:")
        for c in CONTROLLERS:
            typer.echo(f"  {c:<10} {describe_controllers()[c]}")
        typer.echo("rig profiles:")
        for n in list_profiles("rig"):
            try:
                prof, path = load_rig(n)
                typer.echo(f"  {n:<10} backend={prof.backend_kind} ({path.name})")
            except ConfigError as err:
                typer.echo(f"  {n:<10} (invalid: {err})")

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
    """Recent runs with their outcome and headline metrics; damaged runs say why."""

    def go() -> None:
        from rig.telemetry.run_folder import list_runs

        rows = list_runs(out, last)
        if not rows:
            typer.echo(f"no runs in {out}")
            return
        for line in rows:
            typer.echo(line)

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
    runs: Annotated[list[Path], typer.Argument(help="Run folders to compare.")],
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
        paths = write_report(runs, out, formats=formats, force=force,
                             echo=lambda line: typer.echo(line, err=True))
        folder = paths[-1].parent
        typer.echo(f"report in {folder}/: " + ", ".join(p.name for p in paths))

    _guarded(ctx, go)


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except SystemExit:
        raise
    except BaseException as err:  # pragma: no cover - last resort, never a bare traceback
        print(f"internal error: {err}", file=sys.stderr)
        sys.exit(1)
