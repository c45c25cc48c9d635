"""Paper-style figures and a metrics table for one or more runs (``rig report RUN [RUN...]``).

One PNG per start angle (runs grouped by ``manifest["start_angle_rad"]``), laid out like the
paper's Fig. 6 and 7: from top to bottom the moment in the command direction (estimate, solid;
reference, dashed), the gimbal angle γ, the gimbal rates (γ̇ solid, γ̇_ref dashed), the gimbal
torque (û solid, the drive's measured torque dotted when logged), the gimbal power p̂, and the
singularity measures (δ_O solid, δ_sat dashed, δ_uns dotted). Each run has one colour (SW blue,
DSR red, others from a spare palette). 7 × 9 in at 150 dpi.

And ``report.md``: a Markdown table of the runs' headline metrics, straight from their manifests.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, cast

import matplotlib as mpl
import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, MultipleLocator

from rig.telemetry.channels import per_cmg
from rig.telemetry.errors import RunFolderError
from rig.telemetry.files import REPORT_NAME
from rig.telemetry.run_folder import METRIC_KEYS, Run, load_run
from rig.telemetry.style import DPI, FIGURE_RC, hex_color, run_colors, run_labels

FIGSIZE_IN = (7.0, 9.0)

#: unit and meaning of the headline metrics
METRIC_INFO: dict[str, tuple[str, str]] = {
    "escape_time_10_s": ("s", "M̂ reaches 10 % of the peak reference"),
    "escape_time_50_s": ("s", "M̂ reaches 50 % of the peak reference"),
    "rms_error_nm": ("N m", "RMS of M_ref − M̂"),
    "peak_u_nm": ("N m", "largest abs(û)"),
    "peak_p_w": ("W", "largest abs(p̂)"),
    "energy_j": ("J", "∫ abs(p̂) dt"),
    "t_saturation_s": ("s", "γ first reaches the saturation singularity"),
    "overshoot_rad": ("rad", "largest excursion past saturation"),
    "gamma_dot_sign_changes_last_s": ("1", "sign changes of γ̇ in the last second"),
    "m_est_p2p_last_s": ("N m", "peak-to-peak M̂ in the last second"),
    "peak_u_cmd_nm": ("N m", "largest abs(u_cmd)"),
    "peak_p_true_w": ("W", "largest abs(γ̇ u_cmd)"),
    "late_p50_s": ("s", "tick lateness, median"),
    "late_p99_s": ("s", "tick lateness, 99th percentile"),
    "late_max_s": ("s", "tick lateness, maximum"),
    "overruns": ("1", "ticks that overran their period"),
}



# --- labels -----------------------------------------------------------------------------------


def angle_label(angle_rad: float | None, *, ascii_only: bool = False) -> str:
    """``π rad``, ``π/2 rad``, ``1.2 rad`` (``pi``, ``pi-2``, ``1.2rad`` with ``ascii_only``)."""
    if angle_rad is None:
        return "unknown" if ascii_only else "an unknown angle"
    r = angle_rad / math.pi
    for den in range(1, 9):
        num = round(r * den)
        if num != 0 and abs(r * den - num) < 1e-6:
            g = math.gcd(num, den)
            num, den = num // g, den // g
            pi = "pi" if ascii_only else "π"
            head = pi if num == 1 else ("-" + pi if num == -1 else f"{num}{pi}")
            if ascii_only:
                return head if den == 1 else f"{head}-{den}"
            return (head if den == 1 else f"{head}/{den}") + " rad"
    if abs(angle_rad) < 1e-12:
        return "0" if ascii_only else "0 rad"
    return f"{angle_rad:.4g}rad" if ascii_only else f"{angle_rad:.4g} rad"


def _pi_formatter(x: float, _pos: object) -> str:
    n = round(2 * x / math.pi)
    if abs(2 * x / math.pi - n) > 1e-6:
        return f"{x:.2f}"
    if n == 0:
        return "0"
    if n % 2 == 0:
        k = n // 2
        return "π" if k == 1 else ("−π" if k == -1 else f"{k}π")
    return "π/2" if n == 1 else ("−π/2" if n == -1 else f"{n}π/2")


# --- figures ----------------------------------------------------------------------------------


LineStyle = Literal["-", "--", ":", "-."]


def _time_axis(run: Run) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_] | None]:
    """The x axis: time since the moment profile started where the run logs it, else ``t``.

    A rig run logs every phase (arming, moving, spin-up ...); the paper's figures show the
    profile and what follows it, so rows before the profile (``t_profile`` NaN) are left out.
    """
    tp = run.get("t_profile")
    if tp is not None and np.isfinite(tp).any():
        sel = np.isfinite(tp)
        duration = run.manifest.get("duration_s")
        if isinstance(duration, int | float):
            # The profile and the arrest after it; not the spin-down, which can take seconds.
            sel &= tp <= float(duration) + 0.5
        return tp[sel], sel
    t = run.get("t")
    if t is None:
        return np.arange(run.n_rows, dtype=np.float64), None
    return t, None


def _plot(ax: Axes, run: Run, names: Sequence[str], color: str, style: LineStyle) -> list[str]:
    """Plot ``names`` of ``run`` (per-CMG channels: one line each, fading); return drawn names."""
    x, sel = _time_axis(run)
    drawn = []
    for k, name in enumerate(names):
        y = run.get(name)
        if y is None:
            continue
        ax.plot(x, y if sel is None else y[sel], linestyle=style, color=color,
                alpha=1.0 if k == 0 else 0.55)
        drawn.append(name)
    return drawn


def _moment_names(run: Run) -> tuple[list[str], list[str]]:
    if "M_est" in run:
        return ["M_est"], ["M_ref"]
    if "M_v" in run:  # the paper's N = 2 simulation: M_v is the command direction
        return ["M_v"], ["M_ref_v"]
    return [], []


def _first(run: Run, *bases: str) -> list[str]:
    for base in bases:
        names = per_cmg(list(run.columns), base)
        if names:
            return names
    return []


def is_pendulum_run(run: Run) -> bool:
    """A run of the balance loop on the free pendulum (``fall``, ``balance``)."""
    src = run.manifest.get("moment_source")
    return isinstance(src, dict) and src.get("kind") == "balance"


def figure_for(runs: Sequence[Run], title: str) -> Figure:
    """The six-panel comparison figure of ``runs`` (one start angle).

    Colour tells the run (legend at the bottom), line style the quantity (legend in each panel).
    Runs on the free pendulum get the paper's Fig. 5 panels instead: θ, M, γ, u, p, δ.
    """
    if runs and all(is_pendulum_run(r) for r in runs):
        return _pendulum_figure(runs, title)
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(6, 1, sharex=True)
    ax_m, ax_g, ax_gd, ax_u, ax_p, ax_d = axes
    # per panel: (style, legend text) of the quantities drawn, in order
    styles: dict[int, dict[str, LineStyle]] = {i: {} for i in range(6)}
    colors = [hex_color(c) for c in run_colors(runs)]
    for run, c in zip(runs, colors, strict=True):
        m_est, m_ref = _moment_names(run)
        panels: list[tuple[int, list[str], LineStyle, str]] = [
            (0, m_est, "-", "M̂ (estimate)"),
            (0, m_ref, "--", "M_ref (reference)"),
            (1, _first(run, "gamma"), "-", "γ"),
            (2, _first(run, "gamma_dot"), "-", "γ̇"),
            (2, _first(run, "gamma_dot_ref"), "--", "γ̇_ref"),
            (3, _first(run, "u_est", "u"), "-", "û (estimate)"),
            (3, _first(run, "u_meas"), ":", "u (drive)"),
            (4, _first(run, "p_est", "p"), "-", "p̂"),
            (5, ["delta_O"], "-", "δ_O"),
            (5, ["delta_sat"], "--", "δ_sat"),
            (5, ["delta_uns"], ":", "δ_uns"),
        ]
        for i, names, style, text in panels:
            if _plot(axes[i], run, names, c, style):
                styles[i].setdefault(text, style)
    for i, ax in enumerate(axes):
        if styles[i]:
            handles = [Line2D([], [], color="0.25", linestyle=st) for st in styles[i].values()]
            ax.legend(handles, list(styles[i]), loc="upper right", ncol=len(handles),
                      fontsize=6.5, framealpha=0.85, handlelength=2.4)  # fmt: skip
        else:
            ax.text(0.5, 0.5, "not logged", transform=ax.transAxes, ha="center", va="center",
                    color="0.5")  # fmt: skip
    ax_m.set_ylabel("M [N m]")
    ax_m.set_title("Moment in the command direction", loc="left")
    ax_g.set_ylabel("γ [rad]")
    ax_g.set_title("Gimbal angle", loc="left")
    ax_g.yaxis.set_major_locator(MultipleLocator(math.pi / 2))
    ax_g.yaxis.set_major_formatter(FuncFormatter(_pi_formatter))
    ax_gd.set_ylabel("γ̇ [rad/s]")
    ax_gd.set_title("Gimbal rate: reference and actual", loc="left")
    ax_u.set_ylabel("u [N m]")
    ax_u.set_title("Gimbal motor torque", loc="left")
    ax_p.set_ylabel("p [W]")
    ax_p.set_title("Gimbal motor power", loc="left")
    ax_d.set_ylabel("δ [1]")
    ax_d.set_title("Singularity measures", loc="left")
    profile_time = any(r.get("t_profile") is not None for r in runs)
    ax_d.set_xlabel("t [s] from the start of the moment profile" if profile_time else "t [s]")
    run_handles = [Line2D([], [], color=c, linewidth=2.0) for c in colors]
    fig.legend(run_handles, run_labels(runs), loc="outside lower center",
               ncol=max(1, min(len(runs), 2)),
               frameon=False, fontsize=8)  # fmt: skip
    fig.suptitle(title, fontsize=10)
    return fig


# --- the table --------------------------------------------------------------------------------


def _fmt(v: object) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return "–" if not math.isfinite(v) else f"{v:.6g}"
    return str(v).replace("|", "\\|").replace("\n", " ")


def metrics_table(runs: Sequence[Run]) -> str:
    """Markdown: one column per run, one row per headline metric (values from the manifests)."""
    keys = list(METRIC_KEYS)
    for r in runs:
        keys += sorted(k for k in r.metrics if k not in keys)
    head = ["quantity", "unit", *(f"`{r.path.name}`" for r in runs)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def row(name: str, unit: str, values: Sequence[object]) -> None:
        cells = [name.replace("|", "\\|"), unit, *(_fmt(v) for v in values)]
        lines.append("| " + " | ".join(cells) + " |")

    row("experiment", "", [r.experiment for r in runs])
    row("controller", "", [r.controller for r in runs])
    row("start angle", "rad", [r.start_angle_rad for r in runs])
    row("outcome", "", [r.outcome for r in runs])
    row("reason", "", [r.manifest.get("reason") for r in runs])
    row("backend", "", [r.manifest.get("backend") for r in runs])
    row("seed", "", [r.manifest.get("seed") for r in runs])
    for k in keys:
        unit, meaning = METRIC_INFO.get(k, ("", ""))
        name = f"`{k}`" + (f" ({meaning})" if meaning else "")
        row(name, unit, [r.metrics.get(k) for r in runs])
    return "\n".join(lines) + "\n"


# --- entry point ------------------------------------------------------------------------------


def _default_out(run_dirs: Sequence[Path]) -> Path:
    if len(run_dirs) == 1:
        return Path(run_dirs[0])
    return Path(os.path.commonpath([str(Path(p).resolve()) for p in run_dirs])) / "report"


def write_report(run_dirs: Sequence[Path], out_dir: Path | None = None) -> list[Path]:
    """Write the figures (one PNG per start angle) and ``report.md``; return their paths.

    Args:
        run_dirs: Run folders (read with :func:`rig.telemetry.run_folder.load_run`).
        out_dir: Where to write; default: the run folder for one run, else ``report/`` in the
            runs' common parent folder.

    Raises:
        RunFolderError: No run given, or a run folder cannot be read.
    """
    if not run_dirs:
        raise RunFolderError("no run folder given")
    runs = [load_run(Path(p)) for p in run_dirs]
    out = Path(out_dir) if out_dir is not None else _default_out([r.path for r in runs])
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunFolderError(f"{out}: cannot create the report folder ({err})") from err

    groups: dict[float | None, list[Run]] = {}
    for r in runs:
        a = r.start_angle_rad
        groups.setdefault(None if a is None else round(a, 6), []).append(r)
    order = sorted(groups, key=lambda a: (a is None, -(a or 0.0)))

    written: list[Path] = []
    for angle in order:
        group = groups[angle]
        experiments = sorted({r.experiment for r in group})
        title = (
            f"Spin axis initially {angle_label(angle)} from the saturation singularity"
            f" ({', '.join(experiments)})"
        )
        path = out / f"report_start_{angle_label(angle, ascii_only=True)}.png"
        with mpl.rc_context(cast(Any, FIGURE_RC)):
            figure_for(group, title).savefig(path, dpi=DPI)
        written.append(path)

    md = out / REPORT_NAME
    parts = ["# Run report", ""]
    parts += [f"![{p.stem}]({p.name})" for p in written]
    parts += ["", "## Headline metrics", "", metrics_table(runs)]
    md.write_text("\n".join(parts), encoding="utf-8")
    written.append(md)
    return written


def _pendulum_figure(runs: Sequence[Run], title: str) -> Figure:
    """Fig. 5 of the paper on the rig: tilt, moment, gimbal angle, torque, power, measures."""
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(6, 1, sharex=True)
    styles: dict[int, dict[str, LineStyle]] = {i: {} for i in range(6)}
    colors = [hex_color(c) for c in run_colors(runs)]
    for run, c in zip(runs, colors, strict=True):
        panels: list[tuple[int, list[str], LineStyle, str]] = [
            (0, ["theta"], "-", "θ (encoder)"),
            (0, ["theta_true"], ":", "θ (mock's truth)"),
            (1, ["M_est"], "-", "M̂ (estimate)"),
            (1, ["M_ref"], "--", "M_ref (balance loop)"),
            (2, ["gamma"], "-", "γ"),
            (3, ["u_est"], "-", "û (estimate)"),
            (3, ["u_meas"], ":", "u (drive)"),
            (4, ["p_est"], "-", "p̂"),
            (5, ["delta_O"], "-", "δ_O"),
            (5, ["delta_sat"], "--", "δ_sat"),
            (5, ["delta_uns"], ":", "δ_uns"),
        ]
        for i, names, style, text in panels:
            if _plot(axes[i], run, names, c, style):
                styles[i].setdefault(text, style)
    for i, ax in enumerate(axes):
        if styles[i]:
            handles = [Line2D([], [], color="0.25", linestyle=st) for st in styles[i].values()]
            ax.legend(handles, list(styles[i]), loc="upper right", ncol=len(handles),
                      fontsize=6.5, framealpha=0.85, handlelength=2.4)  # fmt: skip
    labels = [("θ [rad]", "Pendulum tilt"), ("M [N m]", "Moment about the pivot"),
              ("γ [rad]", "Gimbal angle"), ("u [N m]", "Gimbal motor torque"),
              ("p [W]", "Gimbal motor power"), ("δ [1]", "Singularity measures")]
    for ax, (ylabel, text) in zip(axes, labels, strict=True):
        ax.set_ylabel(ylabel)
        ax.set_title(text, loc="left")
    axes[2].yaxis.set_major_locator(MultipleLocator(math.pi / 2))
    axes[2].yaxis.set_major_formatter(FuncFormatter(_pi_formatter))
    axes[5].set_xlabel("t [s] from the release of the pendulum")
    run_handles = [Line2D([], [], color=c, linewidth=2.0) for c in colors]
    fig.legend(run_handles, run_labels(runs), loc="outside lower center",
               ncol=max(1, min(len(runs), 2)), frameon=False, fontsize=8)
    fig.suptitle(title, fontsize=10)
    return fig
