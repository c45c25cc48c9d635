"""``rig sim backpack``: the paper's simulation (Sec. V.A, Fig. 5), one run folder per law.

Every law starts from the same state (Table I 'sim'; the gimbals at the anti-saturation singularity
with the logged ``asymmetry_rad``) and tracks the same ramp about the fall axis. Each run folder
(``<out>/<UTC>_backpack_<law>/``, as for rig runs) holds the telemetry written by
:class:`rig.telemetry.writer.TelemetryWriter` (``telemetry.arrows``, ``telemetry.parquet``,
``recording.rrd`` with its blueprint), ``manifest.json`` (experiment "backpack", the controller,
outcome, metrics, the resolved parameters, seed and asymmetry), and ``fig5.png``; the overlay of
all laws goes to ``<out>/<UTC>_backpack_fig5.png``. The DSR/SW + Wie ratios of the escape delays
(the paper: about 80 % shorter for DSR) are stored in both manifests.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from rig.control.geometry import backpack_geometry
from rig.errors import RigError
from rig.sim.backpack_metrics import backpack_metrics
from rig.sim.figures import LABELS, fig5_backpack, save
from rig.sim.simulate import (
    Controller,
    SimConfig,
    SimResult,
    SimSetup,
    columns_for,
    setup,
    simulate,
)
from rig.telemetry.run_folder import (
    git_revision,
    make_run_dir,
    package_versions,
    utc_stamp,
    write_manifest,
)

__all__ = [
    "DEFAULT_CONTROLLERS",
    "EXPERIMENT",
    "SUMMARY_ROWS",
    "BackpackReport",
    "BackpackRun",
    "compare",
    "result_metrics",
    "run_backpack",
    "summary_table",
]

FloatArray = npt.NDArray[np.float64]
Echo = Callable[[str], object]

#: Experiment name in run folders and manifests.
EXPERIMENT = "backpack"

#: The paper's comparison (Fig. 5).
DEFAULT_CONTROLLERS: tuple[Controller, ...] = ("sw-wie", "dsr")

#: Rows of the printed summary: (metric, label, unit, scale, format).
SUMMARY_ROWS: tuple[tuple[str, str, str, float, str], ...] = (
    ("escape_time_10_s", "escape time 10 %", "ms", 1e3, ".1f"),
    ("escape_time_50_s", "escape time 50 %", "ms", 1e3, ".1f"),
    ("escape_delay_10_s", "escape delay 10 %", "ms", 1e3, ".1f"),
    ("escape_delay_50_s", "escape delay 50 %", "ms", 1e3, ".1f"),
    ("t_saturation_s", "saturation reached", "s", 1.0, ".3f"),
    ("overshoot_rad", "overshoot past saturation", "rad", 1.0, ".3f"),
    ("t_overshoot_s", "overshoot peak at", "s", 1.0, ".3f"),
    ("gamma_dot_sign_changes_after_sat", "γ̇ sign changes after sat.", "1", 1.0, ".0f"),
    ("rms_error_nm", "RMS error (command dir.)", "N m", 1.0, ".2f"),
    ("rms_error_to_sat_nm", "RMS error until sat.", "N m", 1.0, ".2f"),
    ("rms_error_axial_nm", "RMS error (axial plane)", "N m", 1.0, ".2f"),
    ("cross_axis_rms_nm", "cross-axis RMS", "N m", 1.0, ".2f"),
    ("peak_u_nm", "peak |u|", "N m", 1.0, ".2f"),
    ("peak_p_w", "peak |p|", "W", 1.0, ".1f"),
    ("mean_power_w", "mean Σ|p| (gimbals active)", "W", 1.0, ".1f"),
    ("active_time_s", "gimbals active", "s", 1.0, ".3f"),
    ("energy_j", "energy ∫Σ|p|", "J", 1.0, ".2f"),
    ("theta2_max_deg", "max lean θ₂", "deg", 1.0, ".2f"),
    ("t_arrest_s", "fall arrested at (θ̇₂ ≤ 0)", "s", 1.0, ".3f"),
    ("theta2_end_deg", "θ₂ at the end", "deg", 1.0, ".2f"),
)


@dataclass
class BackpackRun:
    """One law's simulated run.

    Attributes:
        controller: The law.
        result: The simulation.
        metrics: Its headline numbers (:func:`rig.sim.backpack_metrics.backpack_metrics`).
        run_dir: Its run folder (None when nothing was written).
        figure: Its own Fig. 5 (None when nothing was written).
    """

    controller: str
    result: SimResult
    metrics: dict[str, float | None]
    run_dir: Path | None = None
    figure: Path | None = None


@dataclass
class BackpackReport:
    """All runs of one ``rig sim backpack``.

    Attributes:
        runs: One per law, in the order asked.
        comparison: DSR vs SW + Wie ratios (empty unless both ran).
        overlay: The overlaid Fig. 5 (None when nothing was written).
    """

    runs: list[BackpackRun]
    comparison: dict[str, float | None] = field(default_factory=dict)
    overlay: Path | None = None

    def by_controller(self) -> dict[str, BackpackRun]:
        """Return the runs keyed by law."""
        return {r.controller: r for r in self.runs}


def result_metrics(result: SimResult) -> dict[str, float | None]:
    """Return the headline numbers of a simulation (with its own reference and geometry)."""
    spec = result.config.reference
    return backpack_metrics(
        result.columns,
        reference_dir=result.reference_dir,
        peak_nm=spec.peak_nm,
        rate_nm_s=spec.rate_nm_s,
        start_s=spec.start_s,
        gamma_sat=result.gamma_sat,
        gimbal_axis=result.plant.g_g[:, 0],
    )


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0.0:
        return None
    return a / b


def compare(metrics: dict[str, dict[str, float | None]]) -> dict[str, float | None]:
    """Return DSR / SW + Wie ratios of the escape times and delays (the paper's "80 % shorter").

    Args:
        metrics: Law → its metrics; needs "dsr" and "sw-wie".

    Returns:
        ``dsr_over_sw_wie_<metric>`` for the escape times and delays, and
        ``dsr_delay_shorter_pct_10`` / ``_50``: 100·(1 − ratio of delays). Empty if a law is
        missing.
    """
    if "dsr" not in metrics or "sw-wie" not in metrics:
        return {}
    d, s = metrics["dsr"], metrics["sw-wie"]
    out: dict[str, float | None] = {}
    for key in ("escape_time_10_s", "escape_time_50_s", "escape_delay_10_s", "escape_delay_50_s"):
        out[f"dsr_over_sw_wie_{key}"] = _ratio(d.get(key), s.get(key))
    for pct in (10, 50):
        r = out[f"dsr_over_sw_wie_escape_delay_{pct}_s"]
        out[f"dsr_delay_shorter_pct_{pct}"] = None if r is None else 100.0 * (1.0 - r)
    return out


def _meta(result: SimSetup) -> dict[str, Any]:
    P = result.plant
    return {
        "experiment": EXPERIMENT,
        "controller": result.config.controller,
        "rate_hz": result.config.rate_hz,
        "gimbal_axes": P.g_g.T.tolist(),
        "spin_axes0": P.g_s0.T.tolist(),
        "J_Ws": P.J_Ws,
        "Omega_nom": float(P.Omega[0]) if float(P.Omega[0]) > 0 else 1.0,
        "M_scale_nm": abs(result.config.reference.peak_nm),
        "command_axis": result.reference_dir.tolist(),
        "asymmetry_rad": result.config.asymmetry_rad,
    }


def _resolved(result: SimResult) -> dict[str, Any]:
    P = result.plant
    return {
        "sim": result.config.model_dump(mode="json"),
        "plant": {
            "J_H_about_pivot_kg_m2": P.J_H.tolist(),
            "inertia_about_in_table": result.config.inertia_about,
            "m_kg": P.m_kg,
            "h_m": P.h_m,
            "g_m_s2": P.g_m_s2,
            "Omega_rad_s": P.Omega.tolist(),
            "gimbal_model": P.gimbal_model,
            "integrator": f"RK4, {result.config.substeps} sub-steps per tick",
        },
        "reference_direction": result.reference_dir.tolist(),
        "gamma0_rad": result.gamma0.tolist(),
        "gamma_anti_saturation_rad": result.gamma_anti.tolist(),
        "gamma_saturation_rad": result.gamma_sat.tolist(),
    }


def _simulate_logged(
    config: SimConfig, run_dir: Path, live: Any | None
) -> tuple[SimResult, dict[str, Any]]:
    """Simulate while a TelemetryWriter writes the run folder's telemetry."""
    from rig.telemetry.ring import TelemetryRing
    from rig.telemetry.writer import TelemetryWriter

    cols = columns_for(backpack_geometry().N)
    n_rows = int(round(config.duration_s * config.rate_hz)) + 1
    # Holds the whole run (never refuses a row); no real time, so nothing to map ahead.
    ring = TelemetryRing(cols, n_rows + 8, resident=False)
    su = setup(config)
    writer = TelemetryWriter(ring, run_dir, meta=_meta(su), live=live)
    writer.start()

    def push(row: FloatArray) -> None:
        ring.push(row)
        writer.check()

    try:
        result = simulate(su, on_row=push)
    finally:
        stats = writer.close()
    telemetry = {
        "rows": stats.rows_written,
        "ring_overflow_rows": stats.ring_overflow_rows,
        "live": None if stats.live is None else vars(stats.live),
        "live_error": stats.live_error,
    }
    return result, telemetry


def run_backpack(
    controllers: Sequence[Controller] = DEFAULT_CONTROLLERS,
    *,
    asymmetry_rad: float | None = None,
    duration_s: float | None = None,
    seed: int | None = None,
    out: Path | None = Path("logs"),
    live: Any | None = None,
    echo: Echo | None = None,
    base: SimConfig | None = None,
    formats: Sequence[str] = (),
) -> BackpackReport:
    """Simulate each law from the same start and write one run folder per law.

    Args:
        controllers: Laws to run (each at most once).
        asymmetry_rad: Initial gimbal asymmetry (default: ``base``'s, 1e-6 rad).
        duration_s: Simulated time (default: ``base``'s, 0.6 s).
        seed: None: perturb along α; an int: a random direction from this seed.
        out: Parent folder of the run folders; None: write nothing (numbers only).
        live: A :class:`rig.telemetry.rerun_live.LiveSink` to stream to, or None.
        echo: Progress lines (default: silent).
        base: Everything else (default: :class:`SimConfig` defaults, the paper's Sec. V.A).
        formats: Figure formats beside PNG (``pdf``, ``svg``).

    Returns:
        The runs, their metrics, the comparison and the figures.

    Raises:
        RigError: A run folder cannot be made, or the telemetry cannot be written.
    """
    say: Echo = echo or (lambda _line: None)
    upd: dict[str, Any] = {"seed": seed}
    if asymmetry_rad is not None:
        upd["asymmetry_rad"] = asymmetry_rad
    if duration_s is not None:
        upd["duration_s"] = duration_s
    stamp = utc_stamp()
    runs: list[BackpackRun] = []
    manifests: dict[str, tuple[Path, dict[str, Any]]] = {}
    for controller in dict.fromkeys(controllers):
        cfg = (base or SimConfig(controller=controller)).model_copy(
            update={**upd, "controller": controller}
        )
        if out is None:
            result = simulate(cfg)
            runs.append(BackpackRun(controller, result, result_metrics(result)))
            continue
        run_dir = make_run_dir(out, EXPERIMENT, controller, stamp)
        started = dt.datetime.now(dt.UTC)
        manifest: dict[str, Any] = {
            "experiment": EXPERIMENT,
            "controller": controller,
            "outcome": "running",
            "reason": None,
            "seed": seed,
            "asymmetry_rad": cfg.asymmetry_rad,
            "duration_s": cfg.duration_s,
            "backend": "sim",
            "clock": "virtual",
            "started_utc": started.isoformat(),
            "ended_utc": None,
            "git_revision": git_revision(),
            "packages": package_versions(),
            "columns": list(columns_for(backpack_geometry().N)),
            "metrics": {},
        }
        write_manifest(run_dir, manifest)
        say(f"sim {run_dir}  [{controller}]")
        try:
            result, telemetry = _simulate_logged(cfg, run_dir, live)
        except RigError as err:
            manifest.update(
                outcome="aborted", reason=str(err), ended_utc=dt.datetime.now(dt.UTC).isoformat()
            )
            write_manifest(run_dir, manifest)
            raise
        metrics = result_metrics(result)
        fig = save(
            fig5_backpack([(controller, result.columns)], _title([controller], cfg)),
            run_dir / "fig5.png", formats=formats,
        )
        manifest.update(
            outcome="completed",
            ended_utc=dt.datetime.now(dt.UTC).isoformat(),
            metrics=metrics,
            parameters=_resolved(result),
            telemetry=telemetry,
            figures=[fig.name],
        )
        manifests[controller] = (run_dir, manifest)
        runs.append(BackpackRun(controller, result, metrics, run_dir, fig))
    report = BackpackReport(runs, compare({r.controller: r.metrics for r in runs}))
    for run_dir, manifest in manifests.values():
        manifest["comparison"] = report.comparison
        write_manifest(run_dir, manifest)
    if out is not None and runs:
        cfg0 = runs[0].result.config
        report.overlay = save(
            fig5_backpack(
                [(r.controller, r.result.columns) for r in runs],
                _title([r.controller for r in runs], cfg0),
            ),
            out / f"{stamp}_{EXPERIMENT}_fig5.png", formats=formats,
        )
    return report


def _title(controllers: Sequence[str], cfg: SimConfig) -> str:
    names = " vs ".join(LABELS.get(c, c) for c in controllers)
    return (
        f"Backpack simulation (Fig. 5): {names}; asymmetry {cfg.asymmetry_rad:.0e} rad, "
        f"gimbal model '{cfg.gimbal_model}'"
    )


def _fmt(value: float | None, scale: float, spec: str) -> str:
    if value is None:
        return "-"
    return format(value * scale, spec)


def summary_table(report: BackpackReport) -> str:
    """Return the summary: one row per headline number, one column per law, then the ratios."""
    names = [LABELS.get(r.controller, r.controller) for r in report.runs]
    label_w = max(len(f"{label} [{unit}]") for _, label, unit, _, _ in SUMMARY_ROWS)
    col_w = max(10, *(len(n) for n in names))
    lines = [" " * label_w + "".join(f"  {n:>{col_w}}" for n in names)]
    for key, label, unit, scale, spec in SUMMARY_ROWS:
        cells = "".join(f"  {_fmt(r.metrics.get(key), scale, spec):>{col_w}}" for r in report.runs)
        lines.append(f"{label + ' [' + unit + ']':<{label_w}}{cells}")
    c = report.comparison
    if c:
        r10 = c.get("dsr_over_sw_wie_escape_delay_10_s")
        p10 = c.get("dsr_delay_shorter_pct_10")
        t50 = c.get("dsr_over_sw_wie_escape_time_50_s")
        lines.append(
            f"DSR / SW + Wie escape delay at 10 %: {_fmt(r10, 1.0, '.2f')} "
            f"({_fmt(p10, 1.0, '.0f')} % shorter; the paper: about 80 % shorter); "
            f"escape time at 50 %: {_fmt(t50, 1.0, '.2f')}"
        )
    return "\n".join(lines)
