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
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from rig.telemetry.style import FIGURE_RC

__all__ = ["CONTROLLER_COLORS", "LABELS", "fig3_measures", "fig5_backpack", "save"]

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


def fig5_backpack(runs: Sequence[tuple[str, Columns]], title: str) -> Figure:
    """Return the paper's Fig. 5 for one or more runs, overlaid.

    Panels, top to bottom: M_u, M_v, M_w (solid, dashed, dotted; M_ref,v thin black), θ₁..θ₃ in
    degrees, γ₁, γ₂, u₁, u₂, p₁, p₂ (solid, dashed), δ_O, δ_sat, δ_uns (solid, dashed, dotted).
    One colour per controller (legend at the top), one line style per component (per panel).

    Args:
        runs: (controller, columns) pairs.
        title: Figure title.

    Returns:
        The figure (Agg canvas attached).
    """
    with mpl.rc_context(cast(Any, FIGURE_RC)):
        fig = Figure(figsize=(7.0, 10.0))
        FigureCanvasAgg(fig)
        axes = fig.subplots(6, 1, sharex=True)
        panels: list[tuple[str, tuple[str, ...], str, float]] = [
            ("M [N m]", ("M_u", "M_v", "M_w"), "moment on the CMGs (human gets −M)", 1.0),
            ("θ [deg]", ("theta_1", "theta_2", "theta_3"), "human attitude, Euler 3-2-3", 0.0),
            ("γ [rad]", ("gamma_1", "gamma_2"), "gimbal angles", 1.0),
            ("u [N m]", ("u_1", "u_2"), "gimbal motor torques, eq. (3)", 1.0),
            ("p [W]", ("p_1", "p_2"), "gimbal motor powers", 1.0),
            ("δ [1]", ("delta_O", "delta_sat", "delta_uns"), "singularity measures", 1.0),
        ]
        for ax, (ylabel, names, what, scale) in zip(axes, panels, strict=True):
            for controller, cols in runs:
                for k, name in enumerate(names):
                    if name in cols:
                        y = cols[name] if scale else np.degrees(cols[name])
                        ax.plot(cols["t"], y, color=_color(controller), linestyle=_DASH[k])
            # one legend for the line styles (components) per panel, one for the colours (laws)
            proxies = [Line2D([], [], color="0.3", linestyle=_DASH[k]) for k in range(len(names))]
            labels = [_LATEX.get(n, n) for n in names]
            if ylabel.startswith("M"):
                proxies.append(Line2D([], [], color="k", linewidth=0.7))
                labels.append("M_ref,v")
            ax.legend(proxies, labels, loc="upper right", ncol=len(labels), frameon=False)
            ax.set_ylabel(ylabel)
            ax.set_title(what, loc="left", fontsize=8)
        if runs:
            cols0 = runs[0][1]
            axes[0].plot(cols0["t"], cols0["M_ref_v"], color="k", linewidth=0.7)
            fig.legend(
                [Line2D([], [], color=_color(c)) for c, _ in runs],
                [LABELS.get(c, c) for c, _ in runs],
                loc="upper center", ncol=len(runs), frameon=False, bbox_to_anchor=(0.5, 0.965),
            )  # fmt: skip
        axes[-1].set_xlabel("t [s]")
        fig.suptitle(title)
        fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.95))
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
            ax.legend(loc="upper right", frameon=False, ncol=3)
        fig.suptitle(title)
        fig.tight_layout()
        return fig


def save(fig: Figure, path: Path, dpi: int = 150) -> Path:
    """Write ``fig`` as PNG to ``path`` and return the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
