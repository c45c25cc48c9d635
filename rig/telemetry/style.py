"""How runs look when compared: a label and a colour per run (report figures and viewer)."""

from __future__ import annotations

from collections.abc import Sequence

from rig.errors import ConfigError
from rig.telemetry.run_folder import Run

RGB = tuple[int, int, int]

#: Resolution of every figure the project writes (reports, simulation figures).
DPI = 150

#: Figure formats beside the PNG every figure is written as (``--format``).
VECTOR_FORMATS = ("pdf", "svg")


def parse_formats(values: Sequence[str] | None) -> list[str]:
    """The formats of ``--format`` (repeatable, or comma lists): ``png`` first, then pdf/svg.

    Raises:
        ConfigError: A format not png, pdf or svg.
    """
    out = ["png"]
    for item in values or ():
        for f in item.split(","):
            f = f.strip().lower()
            if not f:
                continue
            if f != "png" and f not in VECTOR_FORMATS:
                raise ConfigError(f"--format {item!r}: unknown format {f!r}; valid: png, "
                                  + ", ".join(VECTOR_FORMATS) + " (repeatable, or a comma list)")
            out.append(f)
    return list(dict.fromkeys(out))


#: Matplotlib settings of every figure, applied only while one is drawn (``mpl.rc_context``);
#: figures are built on the Agg canvas directly (no pyplot, no global backend, no display).
FIGURE_RC: dict[str, object] = {
    "font.size": 8.5,
    "axes.titlesize": 9,
    "axes.labelsize": 8.5,
    "legend.fontsize": 7,
    "xtick.labelsize": 7.5,
    "ytick.labelsize": 7.5,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "lines.linewidth": 1.1,
    "savefig.dpi": DPI,
    "pdf.fonttype": 42,  # TrueType in PDFs, as journals ask (not Type 3)
}

#: tab10 colours by controller name (lower case); other controllers take the spares in order.
CONTROLLER_COLORS: dict[str, RGB] = {
    "sw": (31, 119, 180),  # blue
    "dsr": (214, 39, 40),  # red
    "wie": (44, 160, 44),  # green
    "sr": (148, 103, 189),  # purple
    "sda": (140, 86, 75),  # brown
}
SPARE_COLORS: tuple[RGB, ...] = (
    (255, 127, 14),  # orange
    (23, 190, 207),  # cyan
    (188, 189, 34),  # olive
    (227, 119, 194),  # pink
    (127, 127, 127),  # grey
)


def run_labels(runs: Sequence[Run]) -> list[str]:
    """``SW``, ``DSR``, ... (the folder name added where a controller repeats; ``[aborted]``)."""
    labels = [r.controller.upper() if r.controller != "?" else r.path.name for r in runs]
    out = []
    for i, r in enumerate(runs):
        label = labels[i]
        if labels.count(label) > 1:
            label = f"{label} ({r.path.name})"
        if r.outcome == "aborted":
            label += " [aborted]"
        out.append(label)
    return out


def run_colors(runs: Sequence[Run]) -> list[RGB]:
    """The controller's colour; a repeated or unknown controller gets the next spare colour."""
    colors: list[RGB] = []
    k = 0
    for r in runs:
        c = CONTROLLER_COLORS.get(r.controller.lower())
        if c is None or c in colors:
            c = SPARE_COLORS[k % len(SPARE_COLORS)]
            k += 1
        colors.append(c)
    return colors


def hex_color(rgb: RGB) -> str:
    """``#rrggbb`` for matplotlib."""
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def lighter(rgb: RGB, towards_white: float) -> RGB:
    """``rgb`` blended towards white by ``towards_white`` (0..1)."""
    r, g, b = (int(c + (255 - c) * towards_white) for c in rgb)
    return (r, g, b)
