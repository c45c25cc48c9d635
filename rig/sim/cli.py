"""``rig sim``: the paper's N = 2 simulation on a falling human (no rig needed).

Mounted by ``rig/cli.py`` with ``app.add_typer(sim_app, name="sim")``. Bad option values raise
:class:`rig.errors.ConfigError` (one line naming the option, the value and the allowed range); the
commands turn every :class:`rig.errors.RigError` into that line on stderr and its exit code, with
the traceback only under ``--debug``.
"""

from __future__ import annotations

import math
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

import typer

from rig.errors import ConfigError, RigError

if TYPE_CHECKING:  # the simulation (numpy, pydantic, the control core) loads only when used
    from rig.sim.simulate import Controller

__all__ = ["parse_controllers", "sim_app", "validate_backpack_options"]

T = TypeVar("T")

sim_app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    help="The paper's N = 2 simulation on a falling human (no rig needed).",
)

#: Laws ``--controller`` accepts (besides "all").
SIM_LAWS: tuple[Controller, ...] = ("sw-wie", "dsr", "sr", "sda", "sw")
_ALL: tuple[Controller, ...] = ("sw-wie", "dsr", "sr", "sda")
_MAX_DURATION_S = 30.0
_MAX_ASYMMETRY_RAD = 0.5


def parse_controllers(value: str | None) -> tuple[Controller, ...]:
    """Return the laws of ``--controller``: a name, a comma-separated list, or "all".

    None gives the paper's pair (SW + Wie and DSR); "all" adds the SR and SDA baselines.

    Raises:
        ConfigError: An unknown name (the message lists the valid ones).
    """
    if value is None:
        return ("sw-wie", "dsr")
    if value.strip() == "all":
        return _ALL
    names = [v.strip() for v in value.split(",") if v.strip()]
    out: list[Controller] = []
    for n in names:
        if n not in SIM_LAWS:
            raise ConfigError(
                f"--controller {value!r}: unknown law {n!r}; valid: {'|'.join(SIM_LAWS)}|all "
                "(or a comma-separated list)"
            )
        out.append(n)
    if not out:
        raise ConfigError(f"--controller {value!r}: empty; valid: {'|'.join(SIM_LAWS)}|all")
    return tuple(dict.fromkeys(out))


def validate_backpack_options(asymmetry: float, duration: float, out: Path) -> None:
    """Check ``backpack``'s numeric options and the output folder.

    Raises:
        ConfigError: A value outside its range, one line naming the option and the range.
    """
    if not (math.isfinite(asymmetry) and 0.0 <= asymmetry <= _MAX_ASYMMETRY_RAD):
        raise ConfigError(f"--asymmetry {asymmetry}: must be in [0, {_MAX_ASYMMETRY_RAD}] rad")
    if not (math.isfinite(duration) and 0.0 < duration <= _MAX_DURATION_S):
        raise ConfigError(f"--duration {duration}: must be in (0, {_MAX_DURATION_S}] s")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")


def _guarded(debug: bool, fn: Callable[[], T]) -> T:
    """Run ``fn``; turn a RigError into one line and its exit code."""
    try:
        return fn()
    except RigError as err:
        if debug:
            traceback.print_exc()
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(err.exit_code) from None


def _live_sink() -> Any:
    """Open the native rerun viewer (the telemetry package's helper if it has one)."""
    from rig.telemetry import rerun_live
    from rig.telemetry.errors import ViewerUnavailableError

    opener = getattr(rerun_live, "open_live_sink", None)
    try:
        if callable(opener):
            return opener(view=True, serve=False, bind="127.0.0.1")
        return rerun_live.LiveSink.spawn_viewer()
    except ViewerUnavailableError as err:
        raise ViewerUnavailableError(
            f"{err}; or run without --view and open the run folders with `rig view`"
        ) from err


@sim_app.command("backpack")
def backpack_cmd(
    controller: Annotated[
        str | None,
        typer.Option(
            help="sw-wie, dsr, sr, sda, sw, a comma-separated list, or all (sw-wie, dsr, sr, "
            "sda). Default: sw-wie and dsr (the paper's Fig. 5)."
        ),
    ] = None,
    asymmetry: Annotated[
        float,
        typer.Option(
            metavar="RAD", help="Initial distance of the gimbals from anti-saturation, rad."
        ),
    ] = 1e-6,
    duration: Annotated[float, typer.Option(metavar="S", help="Simulated time, s.")] = 0.6,
    out: Annotated[Path, typer.Option(
        envvar="RIG_LOGS", help="Parent folder of the run folders (default: ./logs of the "
        "working folder).")] = Path("logs"),
    view: Annotated[bool, typer.Option(help="Stream to the native rerun viewer.")] = False,
    seed: Annotated[
        int | None,
        typer.Option(
            help="Perturb the gimbals along a random direction from this seed "
            "(default: along α, the scissor)."
        ),
    ] = None,
    fmt: Annotated[list[str] | None, typer.Option(
        "--format", help="Figure format beside PNG: pdf or svg (repeatable, or a comma list).",
    )] = None,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks.")] = False,
) -> None:
    """Simulate two CMGs arresting a falling human (Sec. V.A, Fig. 5): one run folder per law."""

    def go() -> None:
        from rig.sim.backpack import run_backpack, summary_table

        controllers = parse_controllers(controller)
        validate_backpack_options(asymmetry, duration, out)
        from rig.telemetry.style import parse_formats

        formats = parse_formats(fmt)
        live = _live_sink() if view else None
        try:
            report = run_backpack(
                controllers, asymmetry_rad=asymmetry, duration_s=duration, seed=seed, out=out,
                live=live, echo=typer.echo, formats=formats,
            )  # fmt: skip
        finally:
            if live is not None:
                live.close()
        typer.echo("")
        typer.echo(summary_table(report))
        typer.echo("")
        for r in report.runs:
            typer.echo(f"logs [{r.controller}]: {r.run_dir}")
        if report.overlay is not None:
            typer.echo(f"figure: {report.overlay}")

    _guarded(debug, go)


@sim_app.command("measures")
def measures_cmd(
    out: Annotated[Path, typer.Option(
        envvar="RIG_LOGS", help="Folder for the PNG (default: ./logs of the working "
        "folder).")] = Path("logs"),
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks.")] = False,
) -> None:
    """Fig. 3: δ_SR, δ_SDA, δ_O from anti-saturation to saturation; the times of their minima."""

    def go() -> None:
        from rig.sim.fig3_measures import run_measures

        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out}: exists and is not a folder")
        report = run_measures(out)
        for line in report.lines():
            typer.echo(line)
        typer.echo(f"figure: {report.figure}")

    _guarded(debug, go)
