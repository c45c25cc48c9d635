"""``rig report SWEEP``: each metric against each swept value, one column per law.

A sweep folder (:mod:`rig.sweep.execute`) holds ``sweep.parquet``, one row per run. For every
swept key this writes one figure, ``sweep_<key>.png`` (and PDF/SVG with ``--format``): a row
per metric, a column per law (SW and DSR side by side, on the same y scale), every run a dot
and the median over the seeds (and over the other swept keys) a line, one colour per
experiment. ``sweep.md`` has the medians as a table, and the outcomes.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rig.telemetry.errors import RunFolderError
from rig.telemetry.metric_defs import metric_info

#: The table's metrics, in this order, where a sweep has them (rig runs, then the simulation).
HEADLINE = ("escape_time_10_s", "escape_time_50_s", "escape_delay_10_s", "rms_error_nm",
            "peak_u_nm", "peak_p_w", "energy_j", "overshoot_rad", "theta2_max_deg",
            "t_arrest_s")
#: Columns of sweep.parquet that are not metrics.
NOT_METRICS = ("index", "experiment", "controller", "seed", "outcome", "reason", "run_dir",
               "wall_s", "traceback")
#: Metrics left out of the figures: the loop's timing (n/a in lockstep).
NOT_DRAWN = re.compile(r"^(late_|compute_|overruns$)")
#: Colours of the experiments (the report's palette order).
COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")


def is_sweep_folder(path: Path) -> bool:
    """True for a folder with a ``sweep.parquet``."""
    return (path / "sweep.parquet").is_file()


def load_sweep(folder: Path) -> tuple[dict[str, list[Any]], list[str]]:
    """The columns of ``sweep.parquet`` and the swept keys (from ``sweep.json``).

    Raises:
        RunFolderError: The table cannot be read.
    """
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(folder / "sweep.parquet")
    except Exception as err:  # noqa: BLE001 - a damaged file: one line
        raise RunFolderError(f"{folder / 'sweep.parquet'}: cannot read ({err})") from err
    cols = {n: table.column(n).to_pylist() for n in table.column_names}
    keys = [n for n in table.column_names if "." in n]
    spec = folder / "sweep.json"
    if spec.is_file():
        try:
            given = list(json.loads(spec.read_text(encoding="utf-8")).get("set", {}))
            keys = [k for k in given if k in cols] or keys
        except (OSError, json.JSONDecodeError):
            pass
    return cols, keys


def _num(v: Any) -> float:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def metrics_of(cols: dict[str, list[Any]], keys: Sequence[str]) -> list[str]:
    """The metric columns with at least one finite value, headline ones first."""
    names = [n for n in cols if n not in NOT_METRICS and n not in keys]
    finite = [n for n in names if any(math.isfinite(_num(v)) for v in cols[n])]
    head = [n for n in HEADLINE if n in finite]
    return head + sorted(n for n in finite if n not in head)


def _label(key: str) -> str:
    unit, _ = metric_info(key)
    return f"{key} [{unit}]" if unit else key


def _xscale(ax: Axes, xs: Sequence[float]) -> None:
    pos = [x for x in xs if x > 0]
    if pos and min(xs) >= 0 and max(pos) / min(pos) >= 100:
        if min(xs) == 0:
            ax.set_xscale("symlog", linthresh=min(pos))
        else:
            ax.set_xscale("log")


def sweep_figure(cols: dict[str, list[Any]], key: str, metrics: Sequence[str],
                 title: str) -> Figure:
    """The figure of one swept key: a row per metric, a column per law."""
    laws = list(dict.fromkeys(str(c) for c in cols["controller"]))
    exps = list(dict.fromkeys(str(e) for e in cols["experiment"]))
    done = [o == "completed" for o in cols["outcome"]]
    x_all = [_num(v) for v in cols[key]]
    numeric = any(math.isfinite(x) for x in x_all)
    cats = list(dict.fromkeys(str(v) for v in cols[key]))
    xs = x_all if numeric else [float(cats.index(str(v))) for v in cols[key]]
    fig = Figure(figsize=(3.6 * len(laws) + 0.6, 1.9 * len(metrics) + 0.9))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(metrics), len(laws), squeeze=False, sharex=True, sharey="row")
    for r, metric in enumerate(metrics):
        ys = [_num(v) for v in cols[metric]]
        for c, law in enumerate(laws):
            ax = axes[r][c]
            for e, exp in enumerate(exps):
                colour = COLOURS[e % len(COLOURS)]
                sel = [i for i in range(len(ys)) if str(cols["controller"][i]) == law
                       and str(cols["experiment"][i]) == exp and done[i]
                       and math.isfinite(xs[i])]
                if not sel:
                    continue
                px = [xs[i] for i in sel]
                py = [ys[i] for i in sel]
                ok = [j for j in range(len(py)) if math.isfinite(py[j])]
                ax.plot([px[j] for j in ok], [py[j] for j in ok], "o", ms=3, alpha=0.45,
                        color=colour, mec="none")
                grid = sorted(set(px))
                med = [float(np.nanmedian([py[j] for j in range(len(px)) if px[j] == g]))
                       if any(px[j] == g and math.isfinite(py[j]) for j in range(len(px)))
                       else math.nan for g in grid]
                ax.plot(grid, med, "-", lw=1.4, color=colour,
                        label=exp if r == 0 and c == 0 else None)
                never = [g for g in grid if all(not math.isfinite(py[j])
                                                for j in range(len(px)) if px[j] == g)]
                if never:  # e.g. an escape time of a run that never escaped
                    ax.plot(never, [0.0] * len(never), "x", ms=5, color=colour)
            if r == 0:
                ax.set_title(law.upper())
            if c == 0:
                ax.set_ylabel(_label(metric), fontsize=7)
            if r == len(metrics) - 1:
                ax.set_xlabel(key)
            ax.grid(True, lw=0.3, alpha=0.5)
            ax.tick_params(labelsize=7)
            if numeric:
                _xscale(ax, [x for x in xs if math.isfinite(x)])
            else:
                ax.set_xticks(range(len(cats)), cats)
    if len(exps) > 1:
        axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.35 / fig.get_figheight()))
    return fig


def _cell(v: float) -> str:
    return "never" if not math.isfinite(v) else f"{v:.4g}"


def sweep_table(cols: dict[str, list[Any]], keys: Sequence[str],
                metrics: Sequence[str]) -> list[str]:
    """Markdown lines: the median of each metric per experiment, law and swept values.

    A metric with no finite value in a group (an escape that never happened) is ``never``.
    """
    group_keys = ["experiment", *keys, "controller"]
    groups: dict[tuple[str, ...], list[int]] = {}
    for i in range(len(cols["index"])):
        if cols["outcome"][i] != "completed":
            continue
        g = tuple(_show(cols[k][i]) for k in group_keys)
        groups.setdefault(g, []).append(i)
    head = [m for m in metrics if m in HEADLINE] or list(metrics[:6])
    lines = ["| " + " | ".join([*group_keys, "runs", *[_label(m) for m in head]]) + " |",
             "|" + "---|" * (len(group_keys) + 1 + len(head))]
    for g in sorted(groups, key=lambda t: tuple(_sort_key(v) for v in t)):
        idx = groups[g]
        cells = []
        for m in head:
            vals = [_num(cols[m][i]) for i in idx]
            fin = [v for v in vals if math.isfinite(v)]
            cells.append(_cell(float(np.median(fin))) if fin else "never")
        lines.append("| " + " | ".join([*g, str(len(idx)), *cells]) + " |")
    return lines


def _show(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _sort_key(v: str) -> tuple[int, float, str]:
    try:
        return (0, float(v), "")
    except ValueError:
        return (1, 0.0, v)


def write_sweep_report(folder: Path, *, formats: Sequence[str] = ("png",), force: bool = False,
                       echo: Callable[[str], None] | None = None) -> list[Path]:
    """Write ``sweep_<key>.<format>`` per swept key and ``sweep.md`` into the sweep folder.

    Raises:
        RunFolderError: No table, no finished run, a report already there (without
            ``force``), or a file that cannot be written.
    """
    from rig.telemetry.report import save_figure

    cols, keys = load_sweep(folder)
    md = folder / "sweep.md"
    if md.exists() and not force:
        raise RunFolderError(f"{folder}: holds a sweep report already; --force to write over it")
    n = len(cols.get("index", []))
    outcomes: dict[str, int] = {}
    for o in cols.get("outcome", []):
        outcomes[str(o)] = outcomes.get(str(o), 0) + 1
    if not outcomes.get("completed"):
        raise RunFolderError(f"{folder}: no completed run in sweep.parquet ({n} rows)")
    metrics = metrics_of(cols, keys)
    drawn = [m for m in metrics if not NOT_DRAWN.match(m)]
    fmts = list(dict.fromkeys(["png", *formats]))
    paths: list[Path] = []
    x_keys = keys or ["seed"]
    exps = ", ".join(dict.fromkeys(str(e) for e in cols["experiment"]))
    for key in x_keys:
        others = [k for k in keys if k != key]
        title = (f"sweep of {exps}: metrics against {key}"
                 + (f" (medians over seeds and {', '.join(others)})" if others
                    else " (medians over seeds)"))
        fig = sweep_figure(cols, key, drawn, title)
        stem = folder / f"sweep_{re.sub(r'[^A-Za-z0-9_.-]+', '-', key)}"
        paths.extend(save_figure(fig, stem, fmts))
    lines = [f"# Sweep {folder.name}", "",
             f"{n} runs: " + ", ".join(f"{v} {k}" for k, v in sorted(outcomes.items())) + ".",
             "Medians over the seeds of the completed runs; `never`: no run of the group "
             "reached it.", "", *sweep_table(cols, keys, metrics), ""]
    failed = [i for i in range(n) if cols["outcome"][i] != "completed"]
    if failed:
        lines += ["Runs not completed:", ""]
        lines += [f"- {cols['index'][i]} {cols['controller'][i]} seed {cols['seed'][i]}: "
                  f"{cols['outcome'][i]}: {cols['reason'][i]}" for i in failed[:50]]
    try:
        md.write_text("\n".join(lines) + "\n", encoding="utf-8")
    except OSError as err:
        raise RunFolderError(f"{md}: cannot write ({err.strerror or err})") from err
    if echo is not None and failed:
        echo(f"{len(failed)} runs not completed (listed in {md.name})")
    paths.append(md)
    return paths
