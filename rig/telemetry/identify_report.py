"""``rig report`` of an identification run: the measured response against the model's.

An ``identify-gimbal`` run draws the torque it applied, the gimbal's rate as measured and as
the fitted model ``J γ̈ + b γ̇ + c sign γ̇ = u`` predicts it under that torque (from the first
tick of the chirp on, never corrected by a measurement), and the difference; an
``identify-rotor`` run the rotor's speed as measured and as ``J_Ws Ω̇ + b Ω + c = K_t I``
predicts it from the ESC's current, and the current. The fitted values with their standard
errors come from the run's manifest (``identification``, written by ``rig identify``); a run
whose fit failed is drawn without a model, its error in the title.

:func:`is_identification` tells these runs from the experiments; :mod:`rig.telemetry.report`
draws them with :func:`identification_figure` and lists their estimates with
:func:`identification_table`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.figure import Figure

from rig.identify.fit import FloatArray
from rig.identify.predict import rms, simulate_gimbal, simulate_rotor
from rig.telemetry.run_folder import Run

#: The procedures whose runs are identifications.
IDENTIFY_PROCEDURES = ("identify-gimbal", "identify-rotor")
_MOVE = 1.0  # Phase.MOVE (the procedures' own steps), as logged


def is_identification(run: Run) -> bool:
    """Whether ``run`` is a run of ``rig identify``."""
    proc = run.manifest.get("procedure")
    return isinstance(proc, dict) and proc.get("name") in IDENTIFY_PROCEDURES


def _result(run: Run) -> dict[str, Any]:
    ident = run.manifest.get("identification")
    return ident if isinstance(ident, dict) else {}


def _values(ident: dict[str, Any]) -> dict[str, float]:
    out: dict[str, float] = {}
    for e in ident.get("estimates", []):
        if isinstance(e, dict) and isinstance(e.get("value"), int | float):
            out[str(e.get("name"))] = float(e["value"])
    return out


def gimbal_prediction(run: Run) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None:
    """``(t, u, γ̇ measured, γ̇ predicted)`` over the chirp, or None without a fit."""
    ident = _result(run)
    v = _values(ident)
    window = ident.get("window")
    if not {"J_Tg", "gimbal_viscous_nm_s_rad", "gimbal_coulomb_nm"} <= set(v) or not (
            isinstance(window, list) and len(window) == 2):
        return None
    c = run.columns
    t = c["t"]
    sel = (c["phase"] == _MOVE) & (t >= window[0]) & (t <= window[1])
    u, gd = c["u_cmd"][sel], c["gamma_dot"][sel]
    if gd.size < 2:
        return None
    dt = float(t[sel][1] - t[sel][0])
    lat = int(ident.get("extra", {}).get("latency_ticks", 0))
    pred = simulate_gimbal(u, float(gd[0]), dt, v["J_Tg"], v["gimbal_viscous_nm_s_rad"],
                           v["gimbal_coulomb_nm"], lat)
    return t[sel], u, gd, pred


def rotor_prediction(run: Run) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None:
    """``(t, current, Ω measured, Ω predicted)`` over the rotor's segments, or None."""
    ident = _result(run)
    v = _values(ident)
    segs = ident.get("segments")
    kt = ident.get("kt_nm_a")
    if not {"J_Ws", "rotor_viscous_nm_s_rad", "rotor_coulomb_nm"} <= set(v) or not segs or not (
            isinstance(kt, int | float)):
        return None
    c = run.columns
    age = c["age_esc_s"]
    prev = np.concatenate([[np.inf], age[:-1]])
    fresh = (c["phase"] == _MOVE) & np.isfinite(age) & (age < prev) & np.isfinite(c["Omega"])
    ts = (c["t"] - age)[fresh]
    keep = ts >= float(segs[0][0])
    ts, om = ts[keep], c["Omega"][fresh][keep]
    cur = np.nan_to_num(c["esc_current_a"][fresh][keep], nan=0.0)
    if ts.size < 2:
        return None
    pred = simulate_rotor(ts, cur, float(om[0]), float(kt), v["J_Ws"],
                          v["rotor_viscous_nm_s_rad"], v["rotor_coulomb_nm"])
    return ts, cur, om, pred


def _title(run: Run) -> str:
    ident = _result(run)
    name = run.manifest.get("procedure", {}).get("name", "identify")
    if "error" in ident:
        return f"{name}: the fit failed: {ident['error']}"
    parts = []
    for e in ident.get("estimates", []):
        if isinstance(e, dict):
            parts.append(f"{e.get('name')} = {e.get('value', float('nan')):.4g} ± "
                         f"{e.get('se', float('nan')):.2g}")
    return f"{name}: " + ("; ".join(parts) if parts else "no fit in the manifest")


def identification_figure(run: Run) -> Figure:
    """The measured and the predicted response of one identification run."""
    fig = Figure(figsize=(7.0, 7.5))
    axes = fig.subplots(3, 1, sharex=True)
    gimbal = run.manifest.get("procedure", {}).get("name") == "identify-gimbal"
    data = gimbal_prediction(run) if gimbal else rotor_prediction(run)
    c = run.columns
    if data is None:  # no fit: draw what was measured
        sel = c["phase"] == _MOVE
        t = c["t"][sel]
        first = c["u_cmd"][sel] if gimbal else c["esc_current_a"][sel]
        meas = c["gamma_dot"][sel] if gimbal else c["Omega"][sel]
        pred = np.full(t.size, np.nan)
    else:
        t, first, meas, pred = data
    if gimbal:
        labels = ("torque u [N m]", "γ̇ [rad/s]", "γ̇ measured − model [rad/s]")
    else:
        labels = ("ESC current [A]", "Ω [rad/s]", "Ω measured − model [rad/s]")
    axes[0].plot(t, first, color="0.3", linewidth=0.8)
    axes[0].set_ylabel(labels[0])
    axes[1].plot(t, meas, color="tab:blue", linewidth=0.9, label="measured")
    axes[1].plot(t, pred, color="tab:orange", linewidth=0.9, linestyle="--",
                 label=f"model (RMS difference {rms(meas, pred):.3g})")
    axes[1].set_ylabel(labels[1])
    axes[1].legend(loc="upper right", fontsize=8)
    axes[2].plot(t, meas - pred, color="tab:red", linewidth=0.7)
    axes[2].set_ylabel(labels[2])
    axes[2].set_xlabel("t [s] (run clock)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(_title(run), fontsize=8, wrap=True)
    fig.tight_layout()
    return fig


def identification_table(run: Run) -> str:
    """The run's estimates as a Markdown table (or the fit's error)."""
    ident = _result(run)
    head = f"### {run.path.name}\n\n"
    if "error" in ident:
        return head + f"The fit failed: {ident['error']}\n"
    rows = ["| parameter | estimate | standard error | unit |", "|---|---|---|---|"]
    for e in ident.get("estimates", []):
        if isinstance(e, dict):
            rows.append(f"| `{e.get('name')}` | {e.get('value', float('nan')):.6g} | "
                        f"{e.get('se', float('nan')):.2g} | {e.get('unit', '')} |")
    fit = (f"\nFit: {ident.get('rows')} rows, residual RMS {ident.get('residual_rms', 0):.3g} "
           f"({ident.get('residual_rel', 0):.1%} of the signal).\n") if ident else ""
    return head + "\n".join(rows) + "\n" + fit
