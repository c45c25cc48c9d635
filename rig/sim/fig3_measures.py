"""``rig sim measures``: the paper's Fig. 3, the singularity measures on the way to saturation.

The run: the static-weight law ("sw", eq. 9-19: the weighted least-squares allocation of [3]
with the hard limits; no escape aid) on the falling human of :mod:`rig.sim.human`, starting near
the anti-saturation singularity (the default asymmetry of 1e-6 rad along α, so the scissor grows
by itself in about 20 ms) and running on into saturation. The measures are the ones the law
computes every tick (eq. 4-6 on A normalised by √N·J_Ws·Ω and projected on the axial plane,
PAPER-NOTES 2), each divided by its largest value over the run, as in Fig. 3.

Half-way, the spin axes are anti-parallel and normal to the command (γ = (π/2, 3π/2)): A has rank
one, so δ_SR and δ_SDA drop to zero, but its column space holds the command, so δ_O stays at its
maximum: the unaligned singularity that δ_O ignores (Sec. III.B). All three vanish at the start
(the command is still below the small-command gate, δ_O = 0) and at saturation.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from rig.errors import ConfigError
from rig.sim.figures import fig3_measures, save
from rig.sim.simulate import SimConfig, SimResult, simulate
from rig.telemetry.run_folder import utc_stamp

__all__ = [
    "MEASURES",
    "MINIMUM_LEVEL",
    "MeasuresReport",
    "measure_minima",
    "measures_config",
    "normalise",
    "run_measures",
]

FloatArray = npt.NDArray[np.float64]

#: The measures of Fig. 3, in plotting order.
MEASURES: tuple[str, ...] = ("delta_SR", "delta_SDA", "delta_O")

#: A normalised measure below this is "at a singularity"; each run of such samples is one minimum.
MINIMUM_LEVEL = 0.05


def measures_config(duration_s: float = 0.4) -> SimConfig:
    """Return the run of Fig. 3: law "sw" on the human from (near) anti-saturation."""
    return SimConfig(controller="sw", duration_s=duration_s)


def normalise(columns: Mapping[str, FloatArray]) -> dict[str, FloatArray]:
    """Return each measure of :data:`MEASURES` divided by its largest value over the run."""
    out: dict[str, FloatArray] = {}
    for name in MEASURES:
        y = np.nan_to_num(np.asarray(columns[name], dtype=float))
        peak = float(np.max(y))
        out[name] = y / peak if peak > 0 else y
    return out


def measure_minima(t: FloatArray, y: FloatArray, level: float = MINIMUM_LEVEL) -> list[float]:
    """Return the time of the minimum of every stretch where y < level.

    Args:
        t: Times, s.
        y: A normalised measure.
        level: Threshold.

    Returns:
        One time per stretch, in order.
    """
    below = y < level
    out: list[float] = []
    i = 0
    n = len(y)
    while i < n:
        if not below[i]:
            i += 1
            continue
        j = i
        while j < n and below[j]:
            j += 1
        k = i + int(np.argmin(y[i:j]))
        out.append(float(t[k]))
        i = j
    return out


@dataclass
class MeasuresReport:
    """The Fig. 3 run.

    Attributes:
        result: The simulation.
        normalised: Measure → normalised series.
        minima: Measure → times of its minima, s.
        figure: The PNG (None when nothing was written).
    """

    result: SimResult
    normalised: dict[str, FloatArray]
    minima: dict[str, list[float]]
    figure: Path | None = None

    def lines(self) -> list[str]:
        """Return one line per measure with the times of its minima."""
        out = []
        for name in MEASURES:
            times = ", ".join(f"{t:.3f}" for t in self.minima[name]) or "none"
            out.append(f"{name:<10} minima at t = {times} s")
        return out


def run_measures(
    out: Path | None = Path("logs"), *, duration_s: float = 0.4, config: SimConfig | None = None
) -> MeasuresReport:
    """Simulate the Fig. 3 run, find the minima of the measures and write the PNG.

    Args:
        out: Folder for ``<UTC>_measures_fig3.png``; None: no file.
        duration_s: Simulated time, s.
        config: Another run instead of :func:`measures_config`.

    Returns:
        The report.

    Raises:
        ConfigError: ``out`` exists and is not a folder.
    """
    cfg = config or measures_config(duration_s)
    result = simulate(cfg)
    norm = normalise(result.columns)
    t = result.columns["t"]
    minima = {name: measure_minima(t, norm[name]) for name in MEASURES}
    report = MeasuresReport(result, norm, minima)
    if out is not None:
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out}: exists and is not a folder")
        fig = fig3_measures(
            result.columns,
            norm,
            minima,
            "Singularity measures (Fig. 3): SW from the anti-saturation singularity",
        )
        report.figure = save(fig, out / f"{utc_stamp()}_measures_fig3.png")
    return report
