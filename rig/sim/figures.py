"""Figures of the simulation, laid out like the paper's Fig. 5 and Fig. 3 (matplotlib, Agg).

Figures are drawn on the Agg canvas directly (no pyplot, no global backend, no display).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, cast

import matplotlib as mpl
import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from rig.telemetry.style import FIGURE_RC

__all__ = ["CONTROLLER_COLORS", "FIG5_PANELS", "LABELS", "fig3_measures", "fig5_backpack", "save"]

FloatArray = npt.NDArray[np.float64]
Columns = Mapping[str, FloatArray]

#: Colour per controller (SW + Wie blue and DSR red, as the rig's reports draw SW and DSR).
CONTROLLER_COLORS: dict[str, str] = {
    "sw-wie": "#1f77b4",
    "dsr": "#d62728",
    "sr": "#9467bd",
    "sda": "#8c564b",
    "sw": "#17becf",
    "off": "#7f7f7f",
}

#: Legend label per controller.
LABELS: dict[str, str] = {
    "sw-wie": "SW + Wie",
    "dsr": "DSR",
    "sr": "SR",
    "sda": "SDA",
    "sw": "SW",
    "off": "CMGs off",
}


_DASH: tuple[Literal["-", "--", ":", "-."], ...] = ("-", "--", ":", "-.")
_LATEX = {
    "M_u": "M_u", "M_v": "M_v", "M_w": "M_w",
    "theta_1": "θ₁", "theta_2": "θ₂", "theta_3": "θ₃",
    "gamma_1": "γ₁", "gamma_2": "γ₂", "u_1": "u₁", "u_2": "u₂", "p_1": "p₁", "p_2": "p₂",
    "delta_O": "δ_O", "delta_sat": "δ_sat", "delta_uns": "δ_uns",
}  # fmt: skip


def _color(controller: str) -> str:
    return CONTROLLER_COLORS.get(controller, "#ff7f0e")


#: (y label, channels, title, in degrees) of Fig. 5's panels, top to bottom.
FIG5_PANELS: tuple[tuple[str, tuple[str, ...], str, bool], ...] = (
    ("M [N m]", ("M_u", "M_v", "M_w"), "Moment on the CMGs (the human gets −M)", False),
    ("θ [deg]", ("theta_1", "theta_2", "theta_3"), "Human attitude, Euler 3-2-3", True),
    ("γ [rad]", ("gamma_1", "gamma_2"), "Gimbal angles", False),
    ("u [N m]", ("u_1", "u_2"), "Gimbal motor torques, eq. (3)", False),
    ("p [W]", ("p_1", "p_2"), "Gimbal motor powers", False),
    ("δ_O [1]", ("delta_O",), "Directional singularity measure δ_O, eq. (6)", False),
    ("δ_sat [1]", ("delta_sat",), "Saturation singularity measure δ_sat, eq. (7)", False),
    ("δ_uns [1]", ("delta_uns",), "Unsaturated singularity measure δ_uns, eq. (8)", False),
)


def _style_legend(ax: Axes, labels: Sequence[str], handles: Sequence[Line2D]) -> None:
    # Above the panel's top right corner: outside the data, whatever the curves do.
    ax.legend(list(handles), list(labels), loc="lower right", bbox_to_anchor=(1.0, 1.0),
              ncol=len(labels), frameon=False, fontsize=7, handlelength=2.4,
              borderaxespad=0.1, borderpad=0.1, columnspacing=1.2)  # fmt: skip


def fig5_backpack(runs: Sequence[tuple[str, Columns]], title: str) -> Figure:
    """Return the paper's Fig. 5 for one or more runs, overlaid.

    Panels, top to bottom: M_u, M_v, M_w (solid, dashed, dotted; M_ref,v thin black), θ₁..θ₃ in
    degrees, γ₁, γ₂, u₁, u₂, p₁, p₂ (solid, dashed), then δ_O, δ_sat and δ_uns each on its own
    axis. One colour per controller (legend below the panels; later runs drawn thinner, so a run
    under another shows), one line style per component (legend above each panel, never on
    the data). Every panel spans the run.

    Args:
        runs: (controller, columns) pairs.
        title: Figure title.

    Returns:
        The figure (Agg canvas attached).
    """
    with mpl.rc_context(cast(Any, FIGURE_RC)):
        fig = Figure(figsize=(7.0, 11.0), layout="constrained")
        FigureCanvasAgg(fig)
        n_delta = sum(1 for p in FIG5_PANELS if p[0].startswith("δ"))
        axes = fig.subplots(len(FIG5_PANELS), 1, sharex=True, gridspec_kw={
            "height_ratios": [1.0] * (len(FIG5_PANELS) - n_delta) + [0.62] * n_delta})
        for ax, (ylabel, names, what, degrees) in zip(axes, FIG5_PANELS, strict=True):
            for k, (controller, cols) in enumerate(runs):
                for j, name in enumerate(names):
                    if name in cols:
                        y = np.degrees(cols[name]) if degrees else cols[name]
                        ax.plot(cols["t"], y, color=_color(controller), linestyle=_DASH[j],
                                linewidth=max(0.7, 1.6 - 0.6 * k))
            proxies = [Line2D([], [], color="0.3", linestyle=_DASH[j]) for j in range(len(names))]
            labels = [_LATEX.get(n, n) for n in names]
            if names[0] == "M_u":
                proxies.append(Line2D([], [], color="k", linewidth=0.7))
                labels.append("M_ref,v")
            if len(names) > 1:
                _style_legend(ax, labels, proxies)
            ax.set_ylabel(ylabel)
            ax.set_title(what, loc="left")
            if ylabel.startswith("δ"):
                lo, hi = ax.dataLim.y0, ax.dataLim.y1
                if np.isfinite(lo) and lo >= -1e-6 and hi <= 1.0 + 1e-6:
                    ax.set_ylim(-0.06, 1.12)  # a measure at 1 stays a visible line
        if runs:
            cols0 = runs[0][1]
            axes[0].plot(cols0["t"], cols0["M_ref_v"], color="k", linewidth=0.7)
            t_end = max(float(c["t"][-1]) for _, c in runs)
            axes[-1].set_xlim(min(float(c["t"][0]) for _, c in runs), t_end)
            fig.legend(
                [Line2D([], [], color=_color(c), linewidth=2.0) for c, _ in runs],
                [LABELS.get(c, c) for c, _ in runs],
                loc="outside lower center", ncol=len(runs), frameon=False, fontsize=8,
            )  # fmt: skip
        axes[-1].set_xlabel("t [s]")
        fig.suptitle(title, fontsize=10)
        return fig


def fig3_measures(
    cols: Columns,
    normalised: Mapping[str, FloatArray],
    minima: Mapping[str, Sequence[float]],
    title: str,
) -> Figure:
    """Return the paper's Fig. 3: M_v, γ, and the normalised δ_SR, δ_SDA, δ_O.

    Args:
        cols: The run's columns.
        normalised: Measure name → normalised series (same length as ``cols["t"]``).
        minima: Measure name → times of its minima (marked).
        title: Figure title.

    Returns:
        The figure.
    """
    with mpl.rc_context(cast(Any, FIGURE_RC)):
        fig = Figure(figsize=(7.0, 6.0))
        FigureCanvasAgg(fig)
        ax_m, ax_g, ax_d = fig.subplots(3, 1, sharex=True)
        t = cols["t"]
        ax_m.plot(t, cols["M_v"], color="#1f77b4", label="M_v")
        ax_m.plot(t, cols["M_ref_v"], color="k", linewidth=0.7, linestyle="--", label="M_ref,v")
        ax_m.set_ylabel("M_v [N m]")
        ax_g.plot(t, cols["gamma_1"], color="#1f77b4", label="γ₁")
        ax_g.plot(t, cols["gamma_2"], color="#1f77b4", linestyle="--", label="γ₂")
        ax_g.set_ylabel("γ [rad]")
        colors = {"delta_SR": "#8c564b", "delta_SDA": "#e377c2", "delta_O": "#2ca02c"}
        labels = {"delta_SR": "δ_SR", "delta_SDA": "δ_SDA", "delta_O": "δ_O"}
        for k, (name, y) in enumerate(normalised.items()):
            c = colors.get(name, "#7f7f7f")
            ax_d.plot(t, y, color=c, linestyle=_DASH[k % len(_DASH)], label=labels.get(name, name))
            for tm in minima.get(name, ()):
                ax_d.axvline(tm, color=c, linewidth=0.6, alpha=0.6)
        ax_d.set_ylabel("δ / max δ [1]")
        ax_d.set_xlabel("t [s]")
        for ax in (ax_m, ax_g, ax_d):
            handles, labels_ = ax.get_legend_handles_labels()
            _style_legend(ax, labels_, handles)  # above the panel: never on the data
        fig.suptitle(title)
        fig.tight_layout()
        return fig


def save(fig: Figure, path: Path, dpi: int = 150, formats: Sequence[str] = ()) -> Path:
    """Write ``fig`` as PNG to ``path`` (and beside it in each of ``formats``: pdf, svg).

    Returns:
        The PNG's path.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    with mpl.rc_context(cast(Any, FIGURE_RC)):
        fig.savefig(path, dpi=dpi)
        for fmt in dict.fromkeys(formats):
            if fmt != "png":
                fig.savefig(path.with_suffix(f".{fmt}"), dpi=dpi, format=fmt)
    return path
