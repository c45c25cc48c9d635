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
calibrate_app = typer.Typer(no_args_is_help=True,
                            help="Calibrate the rig (writes the rig profile).")
app.add_typer(calibrate_app, name="calibrate")
identify_app = typer.Typer(
    no_args_is_help=True,
    help="Identify the rig's gimbal or rotor (writes the profile's \\[identified]).")
app.add_typer(identify_app, name="identify")


#: Options of every command that runs on a rig (one definition, the same help everywhere).
RigOption = Annotated[str, typer.Option(help="Rig profile name or path.")]
BackendOption = Annotated[str | None, typer.Option(help="mock or hardware.")]
RunsOutOption = Annotated[Path, typer.Option(envvar="RIG_LOGS",
                                             help="Parent of the run folder.")]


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
        help="sw, dsr, sr, sda, all (these four), an installed plugin law, or "
             "module:Class (default: the profile's list).")] = None,
    rig: RigOption = "mock",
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
    linger: Annotated[bool | None, typer.Option(
        "--linger/--no-linger",
        help="With --serve: keep serving the runs after they end, until Ctrl-C. Default: only "
             "when stdin and stdout are a terminal (never in scripts, CI, pipes).")] = None,
    fault: Annotated[list[str] | None, typer.Option(
        help="Mock fault to inject, e.g. encoder-missing@2.0 (repeatable).")] = None,
    devices: Annotated[str | None, typer.Option(
        help="Mock only: inprocess, or process (the simulators and the plant in a child "
             "process; real time only, the default clock then). Default: the rig profile's "
             "[backend] devices.")] = None,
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
            bind=bind, faults=fault or [], linger=linger, devices=devices,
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
        from rig.experiments.law_adapter import describe_plugins

        for line in describe_plugins():
            typer.echo(line)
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
    rig: RigOption = "mock",
    backend: BackendOption = None,
) -> None:
    """Preflight: which backend answered (the mock names its simulators), every device, firmware."""

    def go() -> None:
        from rig.bringup.commands import check_lines, describe_backend, load
        from rig.experiments.runner import check_rig

        prof, path = load(rig, backend)
        for line in describe_backend(prof, path):
            typer.echo(line)
        rows = check_rig(prof, firmware=True)
        for line in check_lines(prof, rows):
            typer.echo(line)
        if not all(r.ok for r in rows):
            raise RigError("preflight failed")

    _guarded(ctx, go)


def _ask(question: str) -> str | None:
    """The user's answer at a terminal; None when there is none to ask at."""
    if not sys.stdin.isatty():
        return None
    try:
        return input(question)
    except EOFError:
        return None


@app.command("jog")
def jog_cmd(
    ctx: typer.Context,
    to: Annotated[float | None, typer.Option(
        "--to", help="Target angle γ by the encoder, degrees.")] = None,
    by: Annotated[float | None, typer.Option(
        "--by", help="Relative move on the drive's angle, degrees.")] = None,
    rate: Annotated[float | None, typer.Option(
        "--rate", help="Rate, deg/s (with --for; or the peak rate of --to/--by; default 10, "
                       "at most half of limits.gimbal_rate_max_rad_s).")] = None,
    for_s: Annotated[float | None, typer.Option(
        "--for", help="Duration of a rate jog, s.")] = None,
    rig: RigOption = "mock",
    backend: BackendOption = None,
    out: RunsOutOption = Path("logs"),
) -> None:
    """Jog the gimbal (rotor at rest): γ from the encoder and from the drive, side by side."""

    def go() -> None:
        from rig.bringup.commands import jog
        from rig.terminal import Terminal

        jog(rig, backend, to_deg=to, by_deg=by, rate_deg_s=rate, for_s=for_s, out=out,
            term=Terminal.for_stdout(typer.echo))

    _guarded(ctx, go)


@app.command("spin")
def spin_cmd(
    ctx: typer.Context,
    omega: Annotated[float | None, typer.Option(
        help="Rotor speed, rad/s (default: the profile's cmg.Omega_rad_s).")] = None,
    hold: Annotated[float, typer.Option(help="How long Ω is held, s.")] = 5.0,
    rig: RigOption = "mock",
    backend: BackendOption = None,
    out: RunsOutOption = Path("logs"),
) -> None:
    """Spin the rotor up, hold, spin down (gimbal held): Ω, current, voltage, temperatures."""

    def go() -> None:
        from rig.bringup.commands import spin
        from rig.terminal import Terminal

        spin(rig, backend, omega=omega, hold_s=hold, out=out,
             term=Terminal.for_stdout(typer.echo))

    _guarded(ctx, go)


@calibrate_app.command("encoder")
def calibrate_encoder_cmd(
    ctx: typer.Context,
    rig: Annotated[str, typer.Option(help="Rig profile (your own copy: rig init).")] = "rig",
    backend: BackendOption = None,
    mark_reached: Annotated[bool, typer.Option(
        "--mark-reached", help="The spin axis is on the γ = 0 mark already (on the mock: the "
        "mock jogs to its own true mark).")] = False,
    yes: Annotated[bool, typer.Option("--yes", help="Write the change without asking.")] = False,
    step: Annotated[float, typer.Option(help="The positive test step, degrees.")] = 5.0,
    rate: Annotated[float | None, typer.Option(help="Peak rate of the moves, deg/s.")] = None,
    measured: Annotated[bool, typer.Option(
        "--measured", help="No mark: the offset from the pendulum's response to a gimbal sweep "
        "with the rotor spinning (needs [encoder] pendulum_address and a pendulum free to "
        "swing a little).")] = False,
    amplitude: Annotated[float, typer.Option(help="--measured: sweep amplitude, degrees.")]
    = 10.0,
    period: Annotated[float, typer.Option(help="--measured: sweep period, s.")] = 4.0,
    cycles: Annotated[int, typer.Option(help="--measured: sweep periods.")] = 3,
    out: Annotated[Path, typer.Option(envvar="RIG_LOGS", help="Parent of the run folders.")]
    = Path("logs"),
) -> None:
    """The encoder's angle_offset_rad and direction (at the γ = 0 mark, or --measured)."""

    def go() -> None:
        from rig.bringup.commands import calibrate_encoder, calibrate_encoder_measured
        from rig.errors import ConfigError
        from rig.terminal import Terminal

        if measured and mark_reached:
            raise ConfigError("command line: --mark-reached is for the guided calibration; "
                              "--measured needs no mark")
        if measured:
            calibrate_encoder_measured(rig, backend, amplitude_deg=amplitude, period_s=period,
                                       cycles=cycles, yes=yes, out=out,
                                       term=Terminal.for_stdout(typer.echo),
                                       ask=_ask if sys.stdin.isatty() else None)
            return
        calibrate_encoder(rig, backend, step_deg=step, rate_deg_s=rate,
                          mark_reached=mark_reached, yes=yes, out=out,
                          term=Terminal.for_stdout(typer.echo),
                          ask=_ask if sys.stdin.isatty() else None)

    _guarded(ctx, go)


def _identify(ctx: typer.Context, what: str, rig: str, backend: str | None, out: Path,
              yes: bool, write: bool, **options: Any) -> None:
    def go() -> None:
        from rig.bringup.commands import load
        from rig.identify.run import identify
        from rig.terminal import Terminal

        prof, path = load(rig, backend)
        identify("gimbal" if what == "gimbal" else "rotor", prof, path, out=out,
                 echo=Terminal.for_stdout(typer.echo), write=write, yes=yes,
                 confirm=lambda q: (_ask(q + " [y/N] ") or "").strip().lower() in ("y", "yes"),
                 **options)

    _guarded(ctx, go)


_IdRig = Annotated[str, typer.Option(help="Rig profile (your own copy: rig init).")]
_IdBackend = Annotated[str | None, typer.Option(help="mock or hardware.")]
_IdOut = Annotated[Path, typer.Option(envvar="RIG_LOGS", help="Parent of the run folder.")]
_IdYes = Annotated[bool, typer.Option("--yes", help="Write \\[identified] without asking.")]
_IdWrite = Annotated[bool, typer.Option("--write/--no-write",
                                        help="Offer to write \\[identified] (or only report).")]


@identify_app.command("gimbal")
def identify_gimbal_cmd(
    ctx: typer.Context, rig: _IdRig = "rig", backend: _IdBackend = None,
    torque: Annotated[float | None, typer.Option(
        help="Chirp amplitude, N m (default identify.excitation_nm; at most "
             "identify.torque_nm).")] = None,
    duration: Annotated[float | None, typer.Option(
        help="Chirp length, s (default identify.duration_s).")] = None,
    out: _IdOut = Path("logs"), yes: _IdYes = False, write: _IdWrite = True,
) -> None:
    """Rotor at rest, a torque chirp on the gimbal: fit J_Tg, viscous and Coulomb friction."""
    _identify(ctx, "gimbal", rig, backend, out, yes, write, torque=torque, duration=duration)


@identify_app.command("rotor")
def identify_rotor_cmd(
    ctx: typer.Context, rig: _IdRig = "rig", backend: _IdBackend = None,
    current: Annotated[float | None, typer.Option(
        help="Spin-up current, A (default and largest: identify.rotor_current_a).")] = None,
    out: _IdOut = Path("logs"), yes: _IdYes = False, write: _IdWrite = True,
) -> None:
    """Spin-up at a known current and coast-downs: fit J_Ws and the rotor's friction."""
    _identify(ctx, "rotor", rig, backend, out, yes, write, current=current)


@app.command("logs")
def logs_cmd(
    ctx: typer.Context,
    out: Annotated[Path, typer.Option(
        envvar="RIG_LOGS", help="Folder of the run folders (default: ./logs).")] = Path("logs"),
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
    runs: Annotated[list[Path], typer.Argument(
        help="Run folders (or recording.rrd files); a bare run name is looked up in --out.")],
    serve: Annotated[bool, typer.Option(
        help="Serve the web viewer instead of opening a window (no display needed).")] = False,
    bind: Annotated[str, typer.Option(help="Address the served viewer listens on.")] = "127.0.0.1",
    port: Annotated[int | None, typer.Option(
        help="With --serve: the web viewer's port, 1-65535 (default: a free one).")] = None,
    out: Annotated[Path, typer.Option(
        envvar="RIG_LOGS", help="Folder of the run folders (default: ./logs).")] = Path("logs"),
) -> None:
    """Open recorded runs in the rerun viewer (several: overlaid for comparison).

    The plots open on the moment profile's window; several runs also get a comparison view
    where each plot overlays them (one colour per run) on the time since their profile began.
    """

    def go() -> None:
        from rig.experiments.request import bind_warning, view_address
        from rig.telemetry.viewer import find_run, open_runs, serve_runs

        address = view_address(bind, port)
        warning = bind_warning(address)
        if warning is not None:
            typer.echo(f"warning: {warning}", err=True)
        paths = [find_run(r, out) for r in runs]
        if serve:
            import signal

            def _term(signum: int, frame: object) -> None:
                raise KeyboardInterrupt

            signal.signal(signal.SIGTERM, _term)  # stop the server on SIGTERM too
            handle = serve_runs(paths, bind=address, web_port=port)
            typer.echo(f"web viewer: {handle.url}  (listening on {address}; Ctrl-C to stop)")
            try:
                handle.wait()
            except KeyboardInterrupt:
                pass
            finally:
                handle.stop()
        else:
            open_runs(paths, bind=address)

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
