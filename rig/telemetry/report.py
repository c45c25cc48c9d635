"""Paper-style figures and a metrics table for one or more runs (``rig report RUN [RUN...]``).

One figure per start angle (runs grouped by ``manifest["start_angle_rad"]``), named after the
experiment (``report_pi-half.png``) and laid out like the paper's Fig. 6 and 7: from top to
bottom the moment in the command direction (estimate, solid; reference, dashed), the gimbal
angle γ, the gimbal rates (γ̇ solid, γ̇_ref dashed), the gimbal torque (û solid, the drive's
measured torque dotted when logged), the gimbal power p̂, and δ_O, δ_sat, δ_uns each on its own
axis. Each run has one colour (SW blue, DSR red, others from a spare palette; later runs drawn
thinner, so overlapping runs both show); legends sit outside the data; every trace shares one
time window and the end of the moment profile is marked. 7 × 10.5 in, PNG at 150 dpi, and PDF
or SVG beside it on request.

And ``report.md``: the figures and a Markdown table of every metric of the runs, with its unit
and meaning (:mod:`rig.telemetry.metric_defs`), straight from their manifests. The report goes
next to the runs (their shared folder), in a folder named after them; a report already there is
kept unless ``force``. A run that cannot be read is left out with one line; the others are
still reported.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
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
from rig.telemetry.files import MANIFEST_NAME, REPORT_NAME
from rig.telemetry.metric_defs import (
    LOCKSTEP_NA,
    METRIC_KEYS,
    METRICS,
    SIM_METRICS,
    metric_info,
)
from rig.telemetry.run_folder import Run, load_run
from rig.telemetry.run_list import manifest_problems
from rig.telemetry.style import (
    DPI,
    FIGURE_RC,
    VECTOR_FORMATS,
    hex_color,
    run_colors,
    run_labels,
)

FIGSIZE_IN = (7.0, 10.5)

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

#: (key, y label, title) of the three singularity-measure panels, each on its own axis.
DELTA_PANELS: tuple[tuple[str, str, str], ...] = (
    ("delta_O", "δ_O [1]", "Directional singularity measure δ_O, eq. (6)"),
    ("delta_sat", "δ_sat [1]", "Saturation singularity measure δ_sat, eq. (7)"),
    ("delta_uns", "δ_uns [1]", "Unsaturated singularity measure δ_uns, eq. (8)"),
)


@dataclass(frozen=True)
class Window:
    """The time window every trace of a figure shares.

    Attributes:
        end_s: The window's end (the window starts at 0 with a profile, at the first ``t``
            without).
        profile_end_s: When the moment profile ended (marked), or None.
        from_profile: True when the x axis is the time since the profile started.
    """

    end_s: float | None
    profile_end_s: float | None
    from_profile: bool


def _time_axis(run: Run) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_] | None]:
    """The x axis: time since the moment profile started where the run logs it, else ``t``.

    A rig run logs every phase (arming, moving, spin-up ...); the paper's figures show the
    profile and the arrest after it, so rows before the profile (``t_profile`` NaN) and after
    the arrest (no moment estimate any more, or 0.5 s after the profile) are left out.
    """
    tp = run.get("t_profile")
    if tp is not None and np.isfinite(tp).any():
        sel = np.isfinite(tp)
        duration = run.manifest.get("duration_s")
        if isinstance(duration, int | float):
            # The profile and the arrest after it; not the spin-down, which can take seconds.
            sel &= tp <= float(duration) + 0.5
        m = run.get("M_est")
        if m is not None and (sel & np.isfinite(m)).any():
            last = int(np.flatnonzero(sel & np.isfinite(m))[-1])
            sel[last + 1:] = False  # the arrest ends where the moment estimate does
        return tp[sel], sel
    t = run.get("t")
    if t is None:
        return np.arange(run.n_rows, dtype=np.float64), None
    return t, None


def time_window(runs: Sequence[Run]) -> Window:
    """The window of ``runs``: from the profile's start to the end of the last run's arrest."""
    ends, profile_ends = [], []
    from_profile = False
    for run in runs:
        x, _ = _time_axis(run)
        from_profile |= run.get("t_profile") is not None
        if x.size and np.isfinite(x).any():
            ends.append(float(np.nanmax(x)))
        duration = run.manifest.get("duration_s")
        if isinstance(duration, int | float) and not isinstance(duration, bool):
            profile_ends.append(float(duration))
    end = max(ends) if ends else None
    pend = max(profile_ends) if profile_ends else None
    if pend is not None and end is not None and pend >= end - 1e-9:
        pend = None  # the profile lasts the whole run (the simulation): nothing to mark
    return Window(end, pend, from_profile)


def _linewidth(k: int) -> float:
    """The k-th run's line width: later runs thinner, so a run drawn over another shows both."""
    return max(0.7, 1.7 - 0.6 * k)


def _plot(ax: Axes, run: Run, names: Sequence[str], color: str, style: LineStyle,
          width: float) -> list[str]:
    """Plot ``names`` of ``run`` (per-CMG channels: one line each, fading); return drawn names."""
    x, sel = _time_axis(run)
    drawn = []
    for k, name in enumerate(names):
        y = run.get(name)
        if y is None:
            continue
        ax.plot(x, y if sel is None else y[sel], linestyle=style, color=color, linewidth=width,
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


def style_legend(ax: Axes, entries: Mapping[str, LineStyle],
                 extra: Sequence[tuple[str, Line2D]] = ()) -> None:
    """The line styles of a panel, above its top right corner: outside the data, always."""
    handles = [Line2D([], [], color="0.25", linestyle=st, linewidth=1.1)
               for st in entries.values()]
    labels = list(entries)
    for label, handle in extra:
        labels.append(label)
        handles.append(handle)
    ax.legend(handles, labels, loc="lower right", bbox_to_anchor=(1.0, 1.0),
              ncol=len(handles), frameon=False, fontsize=7, handlelength=2.4,
              borderaxespad=0.1, borderpad=0.1, columnspacing=1.2)  # fmt: skip


def _unit_range(ax: Axes) -> None:
    """A measure within [0, 1] is shown on [0, 1] (a constant 1 stays a visible line)."""
    lo, hi = ax.dataLim.y0, ax.dataLim.y1
    if np.isfinite(lo) and np.isfinite(hi) and lo >= -1e-6 and hi <= 1.0 + 1e-6:
        ax.set_ylim(-0.06, 1.12)


#: How the end of the moment profile is drawn (a vertical line in every panel).
PROFILE_END_STYLE: dict[str, Any] = {"color": "0.45", "linewidth": 0.8,
                                     "linestyle": (0, (4, 2))}


def mark_profile_end(axes: Sequence[Axes], t_end: float) -> Line2D:
    """A vertical line at the end of the moment profile in every panel; return a legend handle."""
    for ax in axes:
        ax.axvline(t_end, zorder=0.5, **PROFILE_END_STYLE)
    return Line2D([], [], **PROFILE_END_STYLE)


def is_pendulum_run(run: Run) -> bool:
    """A run of the balance loop on the free pendulum (``fall``, ``balance``)."""
    src = run.manifest.get("moment_source")
    return isinstance(src, dict) and src.get("kind") == "balance"


def figure_for(runs: Sequence[Run], title: str) -> Figure:
    """The comparison figure of ``runs`` (one start angle), laid out like the paper's Fig. 6, 7.

    From top to bottom: the moment in the command direction, γ, γ̇ and γ̇_ref, û (and the
    drive's u), p̂, then δ_O, δ_sat and δ_uns each on its own axis. Colour tells the run (legend
    below the panels), line style the quantity (legend above each panel, outside the data).
    Every trace shares one time window (:func:`time_window`); the end of the moment profile is
    marked. Runs on the free pendulum get the paper's Fig. 5 panels instead: θ, M, γ, u, p, δ.
    """
    if runs and all(is_pendulum_run(r) for r in runs):
        return _pendulum_figure(runs, title)
    n_main = 5
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = list(fig.subplots(n_main + len(DELTA_PANELS), 1, sharex=True,
                             gridspec_kw={"height_ratios": [1.0] * n_main
                                          + [0.62] * len(DELTA_PANELS)}))  # fmt: skip
    ax_g = axes[1]
    styles: dict[int, dict[str, LineStyle]] = {i: {} for i in range(len(axes))}
    colors = [hex_color(c) for c in run_colors(runs)]
    for k, (run, c) in enumerate(zip(runs, colors, strict=True)):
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
        ]
        panels += [(n_main + j, [key], "-", "") for j, (key, _, _) in enumerate(DELTA_PANELS)]
        for i, names, style, text in panels:
            if _plot(axes[i], run, names, c, style, _linewidth(k)):
                styles[i].setdefault(text, style)
    window = time_window(runs)
    end_marker: list[tuple[str, Line2D]] = []
    if window.profile_end_s is not None:
        end_marker = [("end of profile", mark_profile_end(axes, window.profile_end_s))]
    for i, ax in enumerate(axes):
        entries = {text: st for text, st in styles[i].items() if text}
        if i == 0 or len(entries) > 1 or (entries and i < n_main):
            style_legend(ax, entries, end_marker if i == 0 else ())
        if not styles[i]:
            ax.text(0.5, 0.5, "not logged", transform=ax.transAxes, ha="center", va="center",
                    color="0.5")  # fmt: skip
    for ax, (label, title_) in zip(axes, [
        ("M [N m]", "Moment in the command direction"),
        ("γ [rad]", "Gimbal angle"),
        ("γ̇ [rad/s]", "Gimbal rate: reference and actual"),
        ("u [N m]", "Gimbal motor torque"),
        ("p [W]", "Gimbal motor power"),
        *((lab, tit) for _, lab, tit in DELTA_PANELS),
    ], strict=True):  # fmt: skip
        ax.set_ylabel(label)
        ax.set_title(title_, loc="left")
    ax_g.yaxis.set_major_locator(MultipleLocator(math.pi / 2))
    ax_g.yaxis.set_major_formatter(FuncFormatter(_pi_formatter))
    for ax in axes[n_main:]:
        _unit_range(ax)
    if window.end_s is not None:
        axes[-1].set_xlim(0.0 if window.from_profile else None, window.end_s)
    axes[-1].set_xlabel("t [s] from the start of the moment profile" if window.from_profile
                        else "t [s]")  # fmt: skip
    run_handles = [Line2D([], [], color=c, linewidth=2.0) for c in colors]
    fig.legend(run_handles, run_labels(runs), loc="outside lower center",
               ncol=max(1, min(len(runs), 4)),
               frameon=False, fontsize=8)  # fmt: skip
    fig.suptitle(title, fontsize=10)
    return fig


def save_figure(fig: Figure, stem: Path, formats: Sequence[str]) -> list[Path]:
    """Write ``fig`` as ``stem.<format>`` for each of ``formats``; return the paths.

    Raises:
        RunFolderError: A file cannot be written.
    """
    paths = []
    for fmt in formats:
        path = stem.with_name(f"{stem.name}.{fmt}")
        try:
            with mpl.rc_context(cast(Any, FIGURE_RC)):
                fig.savefig(path, dpi=DPI, format=fmt, metadata=_metadata(fmt))
        except OSError as err:
            raise RunFolderError(f"{path}: cannot write ({err.strerror or err})") from err
        paths.append(path)
    return paths


def _metadata(fmt: str) -> dict[str, str | None]:
    # No creation date in a vector file: the same runs give the same bytes.
    if fmt == "pdf":
        return {"CreationDate": None, "Creator": "cmg-rig"}
    if fmt == "svg":
        return {"Date": None, "Creator": "cmg-rig"}
    return {"Software": "cmg-rig"}


# --- the table --------------------------------------------------------------------------------


def _fmt(v: object) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return "–" if not math.isfinite(v) else f"{v:.6g}"
    return str(v).replace("|", "\\|").replace("\n", " ")


def _str_or_none(v: object) -> str | None:
    return v if isinstance(v, str) else None  # a value of the wrong type: left out


def _int_or_none(v: object) -> int | None:
    return v if isinstance(v, int) and not isinstance(v, bool) else None


def _lockstep(run: Run) -> bool:
    return run.manifest.get("clock") == "lockstep"


def _metric_keys(runs: Sequence[Run]) -> list[str]:
    """The rig's headline metrics, then any other metric a run has, in the tables' order."""
    keys = list(METRIC_KEYS)
    order = [k for k, _, _ in (*METRICS, *SIM_METRICS)]
    extra = {k for r in runs for k in r.metrics if k not in keys}
    keys += [k for k in order if k in extra]
    keys += sorted(extra.difference(order))
    return keys


def metrics_table(runs: Sequence[Run]) -> str:
    """Markdown: one column per run, one row per metric with its unit and meaning.

    Values come from the manifests. Tick lateness and compute time of a lockstep run read
    ``n/a (lockstep)`` (virtual time: zero by design), as the console summary says.
    """
    head = ["quantity", "unit", "meaning", *(f"`{r.path.name}`" for r in runs)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def row(name: str, unit: str, meaning: str, values: Sequence[object]) -> None:
        cells = [c.replace("|", "\\|") for c in (name, unit, meaning)]
        lines.append("| " + " | ".join([*cells, *(_fmt(v) for v in values)]) + " |")

    row("experiment", "", "", [r.experiment for r in runs])
    row("controller", "", "", [r.controller for r in runs])
    row("start angle", "rad", "γ(0) from the saturation singularity",
        [r.start_angle_rad for r in runs])
    row("outcome", "", "", [r.outcome for r in runs])
    row("reason", "", "why the run stopped", [_str_or_none(r.manifest.get("reason")) for r in runs])
    row("backend", "", "", [_str_or_none(r.manifest.get("backend")) for r in runs])
    row("clock", "", "", [_str_or_none(r.manifest.get("clock")) for r in runs])
    row("seed", "", "the mock's noise", [_int_or_none(r.manifest.get("seed")) for r in runs])
    for k in _metric_keys(runs):
        unit, meaning = metric_info(k)
        na = k.startswith(("late_", "compute_"))
        row(f"`{k}`", unit, meaning,
            [LOCKSTEP_NA if na and _lockstep(r) else r.metrics.get(k) for r in runs])
    return "\n".join(lines) + "\n"


# --- entry point ------------------------------------------------------------------------------


#: The figure formats ``write_report`` takes (PNG always written).
FORMATS = ("png", *VECTOR_FORMATS)

_STAMP = re.compile(r"^(\d{8}T\d{6}Z)_")


def _run_dir(p: Path) -> Path:
    return p.parent if p.is_file() else p


def report_name(runs: Sequence[Run]) -> str:
    """The default report folder's name, after the runs it reads.

    ``report_<first stamp>[-<last stamp>]_<experiments>_<controllers>``, e.g.
    ``report_20260101T120000Z-120140Z_pi+pi-half_sw+dsr`` (stamps from the run folders' names).
    """
    stamps = sorted(m.group(1) for r in runs if (m := _STAMP.match(r.path.name)))
    when = ""
    if stamps:
        first, last = stamps[0], stamps[-1]
        when = first if first == last else f"{first}-{last[9:] if last[:9] == first[:9] else last}"
    experiments = "+".join(dict.fromkeys(r.experiment for r in runs))
    controllers = "+".join(dict.fromkeys(r.controller for r in runs))
    parts = [p for p in ("report", when, experiments, controllers) if p]
    return re.sub(r"[^\w.+-]", "-", "_".join(parts))


def default_out(run_dirs: Sequence[Path], runs: Sequence[Run]) -> Path:
    """Next to the runs: in the folder they share (else their common ancestor), named after them."""
    parents = {str(_run_dir(Path(p)).resolve().parent) for p in run_dirs}
    base = Path(parents.pop()) if len(parents) == 1 else Path(os.path.commonpath(sorted(parents)))
    return base / report_name(runs)


def figure_stem(group: Sequence[Run], angle: float | None) -> str:
    """``report_<experiment>`` (``report_pi-half``); the start angle when no experiment is known."""
    experiments = [e for e in dict.fromkeys(r.experiment for r in group) if e != "?"]
    name = "+".join(experiments) if experiments else f"start_{angle_label(angle, ascii_only=True)}"
    return "report_" + re.sub(r"[^\w.+-]", "-", name)


def load_runs(run_dirs: Sequence[Path],
              echo: Callable[[str], None] | None = None) -> tuple[list[Run], list[str]]:
    """The runs of ``run_dirs`` that can be reported, and one note per run left out or damaged.

    A run whose telemetry cannot be read (or holds a column that is not numbers) is left out; a
    run whose manifest is unreadable is kept without it (``manifest_error``), and one whose
    manifest has values of the wrong type is kept with those values left out. Each case is one
    note, also passed to ``echo`` (unless no run can be reported: then only the error says it).

    Raises:
        RunFolderError: Not one run could be read (the reasons in the message).
    """
    if not run_dirs:
        raise RunFolderError("no run folder given")
    runs: list[Run] = []
    notes: list[str] = []
    skipped: list[str] = []

    def note(text: str) -> None:
        notes.append(text)

    for p in run_dirs:
        try:
            run = load_run(Path(p), strict_manifest=False)
        except RunFolderError as err:
            skipped.append(str(err))
            note(f"left out {p}: {err}")
            continue
        if run.manifest_error is not None:
            note(f"{run.manifest_error}; {p} reported without its manifest")
        else:
            problems = manifest_problems(run.manifest)
            if problems:
                note(f"{p}: {MANIFEST_NAME}: {'; '.join(problems)}; those values are left out")
        runs.append(run)
    if not runs:
        if len(skipped) == 1:
            raise RunFolderError(skipped[0])
        raise RunFolderError(f"none of the {len(skipped)} run folders can be reported: "
                             + "; ".join(skipped))
    if echo is not None:  # only now: when nothing can be reported, the error says it all
        for text in notes:
            echo(text)
    return runs, notes


def write_report(run_dirs: Sequence[Path], out_dir: Path | None = None, *,
                 formats: Sequence[str] = ("png",), force: bool = False,
                 echo: Callable[[str], None] | None = None) -> list[Path]:
    """Write the figures (one per start angle, in each format) and ``report.md``; return the paths.

    Runs that cannot be read are left out, with one line each (to ``echo``, and in
    ``report.md``); see :func:`load_runs`.

    Args:
        run_dirs: Run folders (read with :func:`rig.telemetry.run_folder.load_run`).
        out_dir: The report's folder; default: next to the runs, in the folder they share,
            named after them (:func:`default_out`).
        formats: Figure formats, of :data:`FORMATS`; PNG is always written.
        force: Write over a report already in the folder.
        echo: Called with each note about a run left out or damaged.

    Raises:
        RunFolderError: No run given, no run can be read, a report is already in the folder
            (without ``force``), an unknown format, or the report cannot be written.
    """
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise RunFolderError(f"figure format {unknown[0]!r}: not one of {', '.join(FORMATS)}")
    fmts = list(dict.fromkeys(["png", *formats]))
    runs, notes = load_runs(run_dirs, echo)
    out = Path(out_dir) if out_dir is not None else default_out(run_dirs, runs)
    md = out / REPORT_NAME
    if md.exists() and not force:
        raise RunFolderError(f"{out}: holds a report already; --force to write over it, or "
                             "--out DIR")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunFolderError(f"{out}: cannot create the report folder ({err})") from err

    from rig.telemetry.identify_report import (
        identification_figure,
        identification_table,
        is_identification,
    )

    idents = [r for r in runs if is_identification(r)]  # rig identify: measured vs model
    groups: dict[float | None, list[Run]] = {}
    for r in runs:
        if r in idents:
            continue
        a = r.start_angle_rad
        groups.setdefault(None if a is None else round(a, 6), []).append(r)
    order = sorted(groups, key=lambda a: (a is None, -(a or 0.0)))

    written: list[Path] = []
    pngs: list[Path] = []
    stems: set[str] = set()
    for angle in order:
        group = groups[angle]
        experiments = sorted({r.experiment for r in group})
        title = (
            f"Spin axis initially {angle_label(angle)} from the saturation singularity"
            f" ({', '.join(experiments)})"
        )
        stem = figure_stem(group, angle)
        if stem in stems:  # one experiment at two start angles
            stem += f"_start_{angle_label(angle, ascii_only=True)}"
        stems.add(stem)
        with mpl.rc_context(cast(Any, FIGURE_RC)):
            fig = figure_for(group, title)
        paths = save_figure(fig, out / stem, fmts)
        pngs.append(paths[0])
        written += paths

    for r in idents:
        with mpl.rc_context(cast(Any, FIGURE_RC)):
            paths = save_figure(identification_figure(r), out / f"identify_{r.path.name}", fmts)
        pngs.append(paths[0])
        written += paths

    parts = ["# Run report", ""]
    parts += [f"![{p.stem}]({p.name})" for p in pngs]
    vectors = [p.name for p in written if p.suffix != ".png"]
    if vectors:
        parts += ["", "Vector figures: " + ", ".join(f"[{n}]({n})" for n in vectors)]
    if idents:
        parts += ["", "## Identification", ""] + [identification_table(r) for r in idents]
    parts += ["", "## Headline metrics", "", metrics_table(runs)]
    if notes:
        parts += ["## Runs left out or damaged", ""]
        parts += [f"- {_fmt(n)}" for n in notes]
        parts += [""]
    try:
        md.write_text("\n".join(parts), encoding="utf-8")
    except OSError as err:
        raise RunFolderError(f"{md}: cannot write ({err.strerror or err})") from err
    written.append(md)
    return written


def _pendulum_figure(runs: Sequence[Run], title: str) -> Figure:
    """Fig. 5 of the paper on the rig: tilt, moment, gimbal angle, torque, power, measures."""
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(6, 1, sharex=True)
    styles: dict[int, dict[str, LineStyle]] = {i: {} for i in range(6)}
    colors = [hex_color(c) for c in run_colors(runs)]
    for k, (run, c) in enumerate(zip(runs, colors, strict=True)):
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
            if _plot(axes[i], run, names, c, style, _linewidth(k)):
                styles[i].setdefault(text, style)
    for i, ax in enumerate(axes):
        if styles[i]:
            style_legend(ax, styles[i])  # above the panel: never on the data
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
