"""Rerun output of a run: the recording file, the live viewer, the blueprint and the 3D scene.

Entities (one per telemetry column, ``t`` excepted):

- ``/<group>/<column>`` scalar series (``Scalars``), groups from :mod:`rig.telemetry.channels`:
  ``moment``, ``gimbal_angle``, ``gimbal_rate``, ``torque``, ``power``, ``singularity``,
  ``rotor``, ``attitude``, ``timing``, ``other``. Every row pushed is one sample.
- ``/cmg/...`` the 3D scene, decimated to ``geometry_rate_hz`` (50 Hz by default): per CMG ``i``
  the gimbal frame (``/cmg/i/gimbal``, rotated by γ about ĝ_g), the rotor disc in it, the rotor
  momentum ``h`` (length Ω/Ω_nom), the transverse axis ĝ_t (the direction a positive γ̇ pushes
  the output moment), the fixed gimbal axis ĝ_g; and for the whole assembly the output moment
  ``/cmg/M`` and the command ``/cmg/tau_ref`` (length M / M_scale).

Two timelines: ``time`` (a duration, from the ``t`` column) and ``tick`` (the row number).

Files never lose data; the live viewer may. :class:`RerunFileSink` logs on the writer thread
(nothing is dropped). :class:`LiveSink` owns a second recording stream with the *same*
recording id, fed by its own thread through a bounded queue: when the viewer falls behind (the
queue is full, or a flush of the gRPC sink takes longer than ``LiveOptions.flush_timeout_s``),
batches are dropped and counted, and the writer thread never waits for it.
"""

from __future__ import annotations

import contextlib
import math
import queue
import threading
import time
import urllib.parse
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr
import rerun.blueprint as rrb

from rig.telemetry._process import (
    RerunProcess,
    connect_host,
    display_problem,
    free_port,
    url_host,
)
from rig.telemetry.channels import GROUPS, channel, per_cmg
from rig.telemetry.errors import ViewerUnavailableError
from rig.telemetry.pacer import TickPacer
from rig.telemetry.ring import FloatArray, TelemetryRing

APPLICATION_ID = "cmg-rig"
TIMELINE = "time"
TICK_TIMELINE = "tick"

#: The views of the paper's Fig. 6 and 7, top to bottom.
PAPER_GROUPS = ("moment", "gimbal_angle", "gimbal_rate", "torque", "power", "singularity")
SIDE_GROUPS = ("rotor", "timing", "attitude", "other")

_TAB10 = [
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
]  # fmt: skip
_COLORS: dict[str, tuple[int, int, int]] = {
    "M_ref": (110, 110, 110), "M_est": _TAB10[0], "M_u": _TAB10[0], "M_v": _TAB10[1],
    "M_w": _TAB10[2], "M_ref_u": (90, 90, 90), "M_ref_v": (150, 150, 150),
    "M_ref_w": (200, 200, 200), "gamma": _TAB10[0], "gamma_dot": _TAB10[1],
    "gamma_dot_ref": (110, 110, 110), "u_est": _TAB10[0], "u_cmd": (110, 110, 110),
    "u_meas": _TAB10[3], "u": _TAB10[0], "p_est": _TAB10[4], "p": _TAB10[4],
    "Omega": _TAB10[9], "delta_O": _TAB10[2], "delta_sat": _TAB10[3], "delta_uns": _TAB10[4],
    "delta_SR": _TAB10[5], "delta_SDA": _TAB10[6], "theta": _TAB10[0],
    "tick_late_s": _TAB10[1], "tick_compute_s": _TAB10[0],
}  # fmt: skip


def entity_path(column: str) -> str:
    """Entity of a telemetry column: ``/<group>/<column>``."""
    return f"/{channel(column).group}/{column}"


def series_color(column: str) -> tuple[int, int, int]:
    """A stable colour for a column (per-CMG channels cycle through tab10)."""
    ch = channel(column)
    base = _COLORS.get(ch.base, _TAB10[hash(ch.base) % len(_TAB10)])
    if ch.cmg is None or ch.cmg == 1:
        return base
    if ch.base in ("M_ref", "gamma_dot_ref", "u_cmd"):
        shade = min(220, 90 + 40 * ch.cmg)
        return (shade, shade, shade)
    return _TAB10[(_TAB10.index(base) + ch.cmg - 1) % len(_TAB10)] if base in _TAB10 else base


# --- geometry -------------------------------------------------------------------------------


def _unit_rows(a: Any, n: int, what: str) -> npt.NDArray[np.float64]:
    arr = np.asarray(a, dtype=np.float64).reshape(n, 3)
    norms = np.linalg.norm(arr, axis=1, keepdims=True)
    if np.any(norms < 1e-9):
        raise ValueError(f"meta[{what!r}] has a zero vector")
    out: npt.NDArray[np.float64] = arr / norms
    return out


@dataclass(frozen=True)
class CmgGeometry:
    """Where the CMGs are and how they turn (from the run's ``meta``).

    ``meta`` keys: ``gimbal_axes`` (N×3), ``spin_axes0`` (N×3, spin axes at γ = 0), ``J_Ws``
    [kg m²]; optional ``cmg_positions`` (N×3, scene units), ``command_axis`` (3, the axis of a
    scalar ``M_est``/``M_ref``; default +x, the rig's tracked axis), ``Omega_nom`` [rad/s] (the
    ``h`` arrow is 1 long at this speed; default 419), ``M_scale_nm`` (moment arrows are 1 long at
    this moment; default 10). For N = 1 without axes, the rig's geometry of
    ``docs/architecture.md`` is assumed: ĝ_g = +z, ĝ_s(0) = +x.
    """

    gimbal_axes: npt.NDArray[np.float64]
    spin_axes0: npt.NDArray[np.float64]
    transverse0: npt.NDArray[np.float64]
    positions: npt.NDArray[np.float64]
    command_axis: npt.NDArray[np.float64]
    J_Ws: float
    Omega_nom: float
    M_scale_nm: float

    @property
    def n(self) -> int:
        """Number of CMGs."""
        return int(self.gimbal_axes.shape[0])

    @classmethod
    def from_meta(cls, meta: Mapping[str, Any], n: int) -> CmgGeometry | None:
        """The geometry of ``n`` CMGs, or None when ``meta`` lacks it (and N != 1).

        Raises:
            ValueError: The axes in ``meta`` have the wrong shape or are degenerate.
        """
        if n < 1:
            return None
        if "gimbal_axes" in meta and "spin_axes0" in meta:
            g = _unit_rows(meta["gimbal_axes"], n, "gimbal_axes")
            s0 = _unit_rows(meta["spin_axes0"], n, "spin_axes0")
            # keep only the part of s0 normal to g
            s0 = s0 - np.sum(s0 * g, axis=1, keepdims=True) * g
            s0 = _unit_rows(s0, n, "spin_axes0")
        elif n == 1:
            g = np.array([[0.0, 0.0, 1.0]])
            s0 = np.array([[1.0, 0.0, 0.0]])
        else:
            return None
        t0 = np.cross(g, s0)  # Schaub: ĝ_t = ĝ_g × ĝ_s
        if "cmg_positions" in meta:
            pos = np.asarray(meta["cmg_positions"], dtype=np.float64).reshape(n, 3)
        else:
            pos = np.zeros((n, 3))
            pos[:, 1] = (np.arange(n) - (n - 1) / 2.0) * 1.3
        axis = np.asarray(meta.get("command_axis", (1.0, 0.0, 0.0)), dtype=np.float64).reshape(3)
        return cls(
            gimbal_axes=g,
            spin_axes0=s0,
            transverse0=t0,
            positions=pos,
            command_axis=axis / max(float(np.linalg.norm(axis)), 1e-12),
            J_Ws=float(meta.get("J_Ws", 0.02)),
            Omega_nom=float(meta.get("Omega_nom", 419.0)),
            M_scale_nm=float(meta.get("M_scale_nm", 10.0)),
        )


# --- blueprint ------------------------------------------------------------------------------


def _grouped(columns: Sequence[str]) -> dict[str, list[str]]:
    groups: dict[str, list[str]] = defaultdict(list)
    for c in columns:
        if c != "t":
            groups[channel(c).group].append(entity_path(c))
    return groups


def make_blueprint(columns: Sequence[str], *, with_geometry: bool = True) -> rrb.Blueprint:
    """The layout of the paper's Fig. 6/7 plus the 3D scene and the housekeeping plots.

    Left column, top to bottom: M (estimate vs reference), γ, γ̇_ref vs γ̇, u (û, command,
    drive), p, δ (δ_O, δ_sat, δ_uns, ...). Right column: the 3D CMG scene, Ω, tick lateness and
    compute time, attitude (N = 2 sim) and any other channel. Views without data are left out.
    """
    groups = _grouped(columns)
    left: list[rrb.View] = [
        rrb.TimeSeriesView(name=GROUPS[g], origin="/", contents=groups[g])
        for g in PAPER_GROUPS
        if groups.get(g)
    ]
    right: list[rrb.View] = []
    if with_geometry:
        right.append(
            rrb.Spatial3DView(
                name="CMG geometry (h, ĝ_t, M, τ_ref)",
                origin="/cmg",
                eye_controls=rrb.EyeControls3D(
                    position=[2.4, -2.9, 1.7], look_target=[0.0, 0.0, -0.2], eye_up=[0.0, 0.0, 1.0]
                ),
            )
        )
    right += [
        rrb.TimeSeriesView(name=GROUPS[g], origin="/", contents=groups[g])
        for g in SIDE_GROUPS
        if groups.get(g)
    ]
    right_shares = [3.0 if with_geometry and i == 0 else 1.0 for i in range(len(right))]
    if left and right:
        root: rrb.Container = rrb.Horizontal(
            rrb.Vertical(*left), rrb.Vertical(*right, row_shares=right_shares), column_shares=[3, 2]
        )
    else:
        root = rrb.Vertical(*(left or right))
    return rrb.Blueprint(
        root,
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


# --- logging one run to one recording stream ------------------------------------------------


class RerunLogger:
    """Logs a run's telemetry batches to one :class:`rerun.RecordingStream` with ``send_columns``.

    Args:
        rec: The stream (file or live).
        columns: The run's columns (``t`` becomes the ``time`` timeline).
        meta: The run's meta (``rate_hz`` and the geometry keys of :class:`CmgGeometry`).
        geometry_rate_hz: Rate of the 3D scene (decimated by row number).
        pacer: Slices the logging between the control loop's ticks (default: no pacing).
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        columns: Sequence[str],
        meta: Mapping[str, Any],
        *,
        geometry_rate_hz: float = 50.0,
        pacer: TickPacer | None = None,
    ) -> None:
        self.rec = rec
        self.pacer = pacer or TickPacer(None)
        self.columns = tuple(columns)
        idx = {c: j for j, c in enumerate(self.columns)}
        self._t = idx.get("t")
        self._rate_hz = float(meta.get("rate_hz", 500.0))
        self._signals = [(j, entity_path(c)) for j, c in enumerate(self.columns) if c != "t"]
        gammas = per_cmg(self.columns, "gamma")
        self._gamma = [idx[c] for c in gammas]
        omegas = per_cmg(self.columns, "Omega")
        self._omega = [idx[c] for c in omegas] if len(omegas) == len(gammas) else []
        self.geometry = CmgGeometry.from_meta(meta, len(gammas))
        self._geo_step = max(1, round(self._rate_hz / geometry_rate_hz))

        def pick(*names: str) -> list[int | None]:
            return [idx.get(n) for n in names]

        # the output moment and the command as 3-vectors (components, or a scalar on an axis)
        self._m_vec = pick("M_u", "M_v", "M_w") if "M_u" in idx or "M_v" in idx else None
        self._m_ref_vec = (
            pick("M_ref_u", "M_ref_v", "M_ref_w") if "M_ref_u" in idx or "M_ref_v" in idx else None
        )
        self._m_scalar = idx.get("M_est")
        self._m_ref_scalar = idx.get("M_ref")

    @property
    def has_geometry(self) -> bool:
        """True when the 3D scene is logged."""
        return self.geometry is not None

    def log_static(self) -> None:
        """Series names and colours, and the fixed parts of the 3D scene (log once, first)."""
        rec = self.rec
        for j, path in self._signals:
            col = self.columns[j]
            style = rr.SeriesLines(
                names=[channel(col).label], colors=[series_color(col)], widths=[1.5]
            )
            rec.log(path, style, static=True)
        geo = self.geometry
        if geo is None:
            return
        rec.log("/cmg", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for i in range(geo.n):
            k = i + 1
            base = f"/cmg/{k}"
            frame0 = np.column_stack([geo.spin_axes0[i], geo.transverse0[i], geo.gimbal_axes[i]])
            rec.log(base, rr.Transform3D(translation=geo.positions[i], mat3x3=frame0), static=True)
            # in the gimbal frame: local x = ĝ_s, y = ĝ_t, z = ĝ_g
            rec.log(
                f"{base}/gimbal_axis",
                rr.Arrows3D(vectors=[[0.0, 0.0, 0.8]], colors=[(120, 120, 120)],
                            labels=[f"ĝ_g{k}"], radii=[0.012]),
                static=True,
            )  # fmt: skip
            rec.log(
                f"{base}/gimbal/frame",
                rr.Boxes3D(half_sizes=[[0.12, 0.45, 0.45]], colors=[(150, 150, 150)],
                           fill_mode="majorwireframe", radii=[0.006]),
                static=True,
            )  # fmt: skip
            rec.log(
                f"{base}/gimbal/rotor",
                rr.Boxes3D(half_sizes=[[0.04, 0.36, 0.36]], colors=[(70, 130, 180, 200)],
                           fill_mode="solid"),
                static=True,
            )  # fmt: skip
            rec.log(
                f"{base}/gimbal/g_t",
                rr.Arrows3D(vectors=[[0.0, 0.7, 0.0]], colors=[_TAB10[2]], labels=[f"ĝ_t{k}"],
                            radii=[0.015]),
                static=True,
            )  # fmt: skip
            rec.log(
                f"{base}/gimbal/h",
                rr.Arrows3D.from_fields(colors=[_TAB10[0]], labels=[f"h{k}"], radii=[0.025]),
                static=True,
            )
        rec.log(
            "/cmg/M",
            rr.Arrows3D.from_fields(colors=[_TAB10[3]], labels=["M"], radii=[0.03]),
            static=True,
        )
        rec.log(
            "/cmg/tau_ref",
            rr.Arrows3D.from_fields(colors=[(60, 60, 60)], labels=["τ_ref"], radii=[0.02]),
            static=True,
        )

    def log_batch(self, rows: FloatArray, first_seq: int) -> None:
        """Log ``rows`` (row ``k`` has sequence number ``first_seq + k``).

        Raises:
            Exception: Whatever rerun raises (strict mode); the caller decides what it means.
        """
        n = rows.shape[0]
        if n == 0:
            return
        seq = np.arange(first_seq, first_seq + n, dtype=np.int64)
        t = rows[:, self._t] if self._t is not None else seq / self._rate_hz
        indexes = [rr.TimeColumn(TIMELINE, duration=t), rr.TimeColumn(TICK_TIMELINE, sequence=seq)]
        for j, path in self._signals:
            self.rec.send_columns(
                path, indexes=indexes, columns=rr.Scalars.columns(scalars=rows[:, j]), strict=True
            )
            self.pacer.checkpoint()  # each call holds the GIL for ~50-100 µs
        if self.geometry is not None:
            keep = np.flatnonzero(seq % self._geo_step == 0)
            if keep.size:
                self._log_geometry(self.geometry, rows[keep], t[keep], seq[keep])

    @staticmethod
    def _vector(
        geo: CmgGeometry, rows: FloatArray, comps: list[int | None] | None, scalar: int | None
    ) -> npt.NDArray[np.float64] | None:
        if comps is not None:
            out = np.zeros((rows.shape[0], 3))
            for a, j in enumerate(comps):
                if j is not None:
                    out[:, a] = rows[:, j]
            return out
        if scalar is not None:
            return rows[:, scalar : scalar + 1] * geo.command_axis[None, :]
        return None

    def _log_geometry(
        self, geo: CmgGeometry, rows: FloatArray, t: FloatArray, seq: npt.NDArray[np.int64]
    ) -> None:
        rec = self.rec
        indexes = [rr.TimeColumn(TIMELINE, duration=t), rr.TimeColumn(TICK_TIMELINE, sequence=seq)]
        zeros = np.zeros(rows.shape[0])
        for i, jg in enumerate(self._gamma):
            k = i + 1
            half = 0.5 * np.nan_to_num(rows[:, jg])
            # rotation by γ about the local z axis (= ĝ_g), as quaternions (x, y, z, w)
            quats = np.column_stack([zeros, zeros, np.sin(half), np.cos(half)])
            rec.send_columns(
                f"/cmg/{k}/gimbal",
                indexes=indexes,
                columns=rr.Transform3D.columns(quaternion=quats),
                strict=True,
            )
            self.pacer.checkpoint()
            if self._omega:
                h_len = np.nan_to_num(rows[:, self._omega[i]]) / geo.Omega_nom
            else:
                h_len = np.ones(rows.shape[0])
            rec.send_columns(
                f"/cmg/{k}/gimbal/h",
                indexes=indexes,
                columns=rr.Arrows3D.columns(vectors=np.column_stack([h_len, zeros, zeros])),
                strict=True,
            )
            self.pacer.checkpoint()
        for path, vec in (
            ("/cmg/M", self._vector(geo, rows, self._m_vec, self._m_scalar)),
            ("/cmg/tau_ref", self._vector(geo, rows, self._m_ref_vec, self._m_ref_scalar)),
        ):
            if vec is None:
                continue
            origins = np.tile([0.0, 0.0, -0.7], (rows.shape[0], 1))
            rec.send_columns(
                path,
                indexes=indexes,
                columns=rr.Arrows3D.columns(
                    vectors=np.nan_to_num(vec) / geo.M_scale_nm, origins=origins
                ),
                strict=True,
            )
            self.pacer.checkpoint()


# --- the recording file -----------------------------------------------------------------------


class RerunFileSink:
    """``<run_dir>/recording.rrd``: one :class:`rerun.RecordingStream` per run, every row.

    Args:
        path: The ``.rrd`` file (overwritten).
        columns: The run's columns.
        meta: The run's meta.
        recording_id: Shared with the live stream, so the viewer treats both as one recording.
        geometry_rate_hz: Rate of the 3D scene.
        pacer: Slices the logging between the control loop's ticks.
    """

    def __init__(
        self,
        path: Path,
        columns: Sequence[str],
        meta: Mapping[str, Any],
        *,
        recording_id: str,
        geometry_rate_hz: float = 50.0,
        pacer: TickPacer | None = None,
    ) -> None:
        self.path = Path(path)
        self.rec = rr.RecordingStream(
            application_id=APPLICATION_ID, recording_id=recording_id, send_properties=True
        )
        self.logger = RerunLogger(
            self.rec, columns, meta, geometry_rate_hz=geometry_rate_hz, pacer=pacer
        )
        self.rec.set_sinks(
            rr.FileSink(self.path),
            default_blueprint=make_blueprint(columns, with_geometry=self.logger.has_geometry),
        )
        self.logger.log_static()
        self._closed = False

    def log_batch(self, rows: FloatArray, first_seq: int) -> None:
        """Log one batch (see :meth:`RerunLogger.log_batch`)."""
        self.logger.log_batch(rows, first_seq)

    def close(self) -> None:
        """Flush everything and finish the file (footer); idempotent."""
        if self._closed:
            return
        self._closed = True
        self.rec.flush()
        self.rec.disconnect()


# --- the live viewer --------------------------------------------------------------------------


@dataclass
class LiveStats:
    """Counters of a :class:`LiveSink` (since it was created).

    Each counter has one writing thread: ``offered``/``queue_full_*`` the writer thread, the
    others the live thread.
    """

    offered_batches: int = 0
    queue_full_batches: int = 0
    queue_full_rows: int = 0
    sent_batches: int = 0
    stalled_batches: int = 0
    stalled_rows: int = 0
    stalls: int = 0
    errors: int = 0
    last_error: str | None = None

    @property
    def dropped_batches(self) -> int:
        """Batches the viewer never got (queue full, viewer stalled, or a send error)."""
        return self.queue_full_batches + self.stalled_batches + self.errors

    @property
    def dropped_rows(self) -> int:
        """Rows in the batches dropped because of a full queue or a stalled viewer."""
        return self.queue_full_rows + self.stalled_rows


_Batch = tuple[FloatArray, int]  # (rows, sequence number of the first row)
_Queue = queue.Queue[_Batch | None]  # None: the end of the run


def _consecutive(items: list[_Batch]) -> list[tuple[FloatArray, int, int]]:
    """Join queued ``(rows, first_seq)`` batches that follow each other without a gap."""
    groups: list[tuple[list[FloatArray], int, int]] = []  # (parts, first_seq, next_seq)
    for rows, first_seq in items:
        if groups and groups[-1][2] == first_seq:
            parts, start, _ = groups[-1]
            parts.append(rows)
            groups[-1] = (parts, start, first_seq + rows.shape[0])
        else:
            groups.append(([rows], first_seq, first_seq + rows.shape[0]))
    return [
        (parts[0] if len(parts) == 1 else np.concatenate(parts), start, len(parts))
        for parts, start, _ in groups
    ]


@dataclass(frozen=True)
class LiveOptions:
    """How a :class:`LiveSink` feeds its viewer.

    Attributes:
        backlog_batches: Queue length between the writer thread and the live thread (32
            batches: 1.6 s at the writer's default 50 ms); a batch offered to a full queue is
            dropped.
        flush_timeout_s: A gRPC flush slower than this marks the viewer as stalled; batches
            are then dropped until a flush succeeds again.
        end_timeout_s: How long the end of a run waits for the live thread to send what is
            queued (then it leaves the daemon thread behind).
        min_period_s: The live thread sends at most this often, joining the batches queued
            meanwhile (the viewer needs no more than ~10 updates a second).
        geometry_rate_hz: Rate of the 3D scene.
    """

    backlog_batches: int = 32
    flush_timeout_s: float = 0.25
    end_timeout_s: float = 2.0
    min_period_s: float = 0.1
    geometry_rate_hz: float = 50.0


class LiveSink:
    """A live rerun viewer fed from the writer thread, never slowing it and never blocking it.

    Build one with :meth:`serve_web` (``--serve``), :meth:`spawn_viewer` (``--view``) or
    :meth:`connect` (an existing viewer or server); hand it to
    :class:`~rig.telemetry.writer.TelemetryWriter` (which calls :meth:`begin_run`, :meth:`offer`
    and :meth:`end_run`); :meth:`close` it when the session ends. One LiveSink can serve several
    runs in a row: each run is one recording in the viewer.

    Args:
        url: gRPC URL of the server (``rerun+http://HOST:PORT/proxy``).
        process: The ``rerun`` process we started for it, if any.
        web_url: Web viewer URL to show the user (``--serve``).
        own_process: Stop ``process`` on :meth:`close` (served viewer: yes; native viewer: no,
            the window stays open for the user).
        options: Queue length, timeouts and rates (:class:`LiveOptions`).
    """

    def __init__(
        self,
        url: str,
        *,
        process: RerunProcess | None = None,
        web_url: str | None = None,
        own_process: bool = True,
        options: LiveOptions | None = None,
    ) -> None:
        self.url = url
        self.web_url = web_url
        self.process = process
        self._own_process = own_process
        self.options = opts = options or LiveOptions()
        self._backlog = max(1, opts.backlog_batches)
        self._flush_timeout_s = opts.flush_timeout_s
        self._end_timeout_s = opts.end_timeout_s
        self._min_period_s = opts.min_period_s
        self._geometry_rate_hz = opts.geometry_rate_hz
        self.stats = LiveStats()
        self._queue: _Queue | None = None
        self._thread: threading.Thread | None = None
        self._pacer = TickPacer(None)
        self._stalled = False

    # --- constructors ---------------------------------------------------------------------

    @classmethod
    def serve_web(
        cls,
        *,
        bind: str = "127.0.0.1",
        grpc_port: int | None = None,
        web_port: int | None = None,
        server_memory_limit: str = "1GiB",
        log_path: Path | None = None,
        timeout_s: float = 15.0,
        options: LiveOptions | None = None,
    ) -> LiveSink:
        """Start ``rerun --serve-web --bind BIND`` (gRPC proxy + web viewer) and connect to it.

        ``rr.serve_grpc``/``rr.serve_web_viewer`` of rerun-sdk 0.41 listen on every interface
        and take no address; the CLI does, so the server is the ``rerun`` binary as a child
        process. Ports default to free ones.

        Raises:
            ViewerUnavailableError: The server did not start or listen.
        """
        grpc_port = grpc_port or free_port(bind)
        web_port = web_port or free_port(bind)
        proc = RerunProcess(
            [
                "--serve-web",
                "--bind", bind,
                "--port", str(grpc_port),
                "--web-viewer-port", str(web_port),
                "--server-memory-limit", server_memory_limit,
            ],
            log_path=log_path,
        )  # fmt: skip
        host = connect_host(bind)
        proc.wait_listening(host, [grpc_port, web_port], timeout_s=timeout_s)
        url = f"rerun+http://{url_host(host)}:{grpc_port}/proxy"
        web_url = f"http://{url_host(host)}:{web_port}/?url={urllib.parse.quote(url, safe='')}"
        return cls(url, process=proc, web_url=web_url, own_process=True, options=options)

    @classmethod
    def spawn_viewer(
        cls,
        *,
        bind: str = "127.0.0.1",
        port: int | None = None,
        memory_limit: str = "75%",
        timeout_s: float = 15.0,
        options: LiveOptions | None = None,
    ) -> LiveSink:
        """Open the native viewer (its gRPC server on ``bind``) and connect to it.

        The viewer is detached: it stays open after the run for the user to explore.

        Raises:
            ViewerUnavailableError: No display, or the viewer did not start.
        """
        problem = display_problem()
        if problem is not None:
            raise ViewerUnavailableError(
                f"cannot open the native viewer: {problem}; use --serve (web viewer) instead"
            )
        port = port or free_port(bind)
        proc = RerunProcess(
            ["--bind", bind, "--port", str(port), "--memory-limit", memory_limit,
             "--expect-data-soon"],
            detach=True,
        )  # fmt: skip
        host = connect_host(bind)
        proc.wait_listening(host, [port], timeout_s=timeout_s)
        url = f"rerun+http://{url_host(host)}:{port}/proxy"
        return cls(url, process=proc, own_process=False, options=options)

    @classmethod
    def connect(cls, url: str, *, options: LiveOptions | None = None) -> LiveSink:
        """Stream to an existing viewer or server at gRPC ``url``."""
        return cls(url, process=None, own_process=False, options=options)

    # --- per run (writer thread) ----------------------------------------------------------

    def begin_run(
        self,
        recording_id: str,
        columns: Sequence[str],
        meta: Mapping[str, Any],
        *,
        ring: TelemetryRing | None = None,
    ) -> None:
        """Start the live thread for one run (returns at once).

        The recording stream is opened on the live thread: connecting a gRPC sink to a server
        that does not answer blocks for about 5 s in rerun 0.41, which must not delay the run.

        Args:
            recording_id: The run's recording id (the same as its ``.rrd`` file's).
            columns: The run's columns.
            meta: The run's meta.
            ring: The run's ring: the live thread then works between the loop's ticks
                (:class:`~rig.telemetry.pacer.TickPacer`).
        """
        self.end_run()
        self._stalled = False
        self._queue = queue.Queue(maxsize=self._backlog)
        self._pacer = TickPacer(ring)
        self._thread = threading.Thread(
            target=self._run,
            args=(recording_id, tuple(columns), dict(meta), self._queue, self._pacer),
            name="telemetry-live",
            daemon=True,
        )
        self._thread.start()

    def offer(self, rows: FloatArray, first_seq: int) -> bool:
        """Queue a batch for the viewer without waiting; False (and counted) when dropped."""
        q = self._queue
        self.stats.offered_batches += 1
        if q is None:
            return False
        try:
            q.put_nowait((rows, first_seq))
        except queue.Full:
            self.stats.queue_full_batches += 1
            self.stats.queue_full_rows += rows.shape[0]
            return False
        return True

    def end_run(self, timeout_s: float | None = None) -> None:
        """Send what is queued (within ``timeout_s``, default ``end_timeout_s``), close the run."""
        timeout_s = self._end_timeout_s if timeout_s is None else timeout_s
        q, th = self._queue, self._thread
        self._queue = None
        self._thread = None
        if q is None or th is None:
            return
        self._pacer.stop()  # the run's loop has ended: send what is left without waiting
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                q.put(None, timeout=0.05)
                break
            except queue.Full:
                if time.monotonic() > deadline:
                    self._drop_queued(q)
        th.join(max(0.0, deadline - time.monotonic()))
        # a thread still stuck in a gRPC disconnect is a daemon; it cannot hold up the run

    def _drop_queued(self, q: _Queue) -> None:
        with contextlib.suppress(queue.Empty):
            while True:
                item = q.get_nowait()
                if item is not None:
                    self.stats.queue_full_batches += 1
                    self.stats.queue_full_rows += item[0].shape[0]

    def _run(
        self,
        recording_id: str,
        columns: tuple[str, ...],
        meta: dict[str, Any],
        q: _Queue,
        pacer: TickPacer,
    ) -> None:
        try:
            rec = rr.RecordingStream(application_id=APPLICATION_ID, recording_id=recording_id)
            logger = RerunLogger(
                rec, columns, meta, geometry_rate_hz=self._geometry_rate_hz, pacer=pacer
            )
            rec.set_sinks(
                rr.GrpcSink(self.url),
                default_blueprint=make_blueprint(columns, with_geometry=logger.has_geometry),
            )
            logger.log_static()
        except Exception as err:  # noqa: BLE001 - no live view for this run, the run goes on
            self.stats.last_error = f"cannot open the live stream: {type(err).__name__}: {err}"
            self._dead_run(q)
            return
        stop = False
        last_send = -math.inf
        while not stop:
            item = q.get()
            if item is None:
                break
            # at most one send per min_period_s: fewer, bigger send_columns calls, less GIL time
            wait = last_send + self._min_period_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            items = [item]
            with contextlib.suppress(queue.Empty):
                while True:
                    more = q.get_nowait()
                    if more is None:
                        stop = True
                        break
                    items.append(more)
            for rows, first_seq, n_batches in _consecutive(items):
                pacer.wait_for_tick()
                self._send(rec, logger, rows, first_seq, n_batches)
            last_send = time.monotonic()
        with contextlib.suppress(Exception):
            rec.flush(timeout_sec=1.0)
        with contextlib.suppress(Exception):
            rec.disconnect()

    def _send(
        self,
        rec: rr.RecordingStream,
        logger: RerunLogger,
        rows: FloatArray,
        first_seq: int,
        n_batches: int,
    ) -> None:
        if self._stalled:
            try:
                rec.flush(timeout_sec=0.02)
                self._stalled = False
            except Exception:  # noqa: BLE001 - rerun raises RuntimeError on timeout
                self.stats.stalled_batches += n_batches
                self.stats.stalled_rows += rows.shape[0]
                return
        try:
            logger.log_batch(rows, first_seq)
            self.stats.sent_batches += n_batches
        except Exception as err:  # noqa: BLE001 - the live view must never stop a run
            self.stats.errors += n_batches
            self.stats.last_error = f"{type(err).__name__}: {err}"
            return
        try:
            rec.flush(timeout_sec=self._flush_timeout_s)
        except Exception as err:  # noqa: BLE001
            self._stalled = True
            self.stats.stalls += 1
            self.stats.last_error = f"{type(err).__name__}: {err}"

    def _dead_run(self, q: _Queue) -> None:
        """Swallow (and count) the batches of a run whose live stream could not be opened."""
        while True:
            item = q.get()
            if item is None:
                return
            self.stats.stalled_batches += 1
            self.stats.stalled_rows += item[0].shape[0]

    # --- session --------------------------------------------------------------------------

    @property
    def viewer_pid(self) -> int | None:
        """Pid of the ``rerun`` process we started, if any."""
        return None if self.process is None else self.process.pid

    def describe(self) -> str:
        """One line for the user: where to look."""
        if self.web_url is not None:
            return f"rerun web viewer: {self.web_url}"
        return f"rerun viewer at {self.url}"

    def close(self) -> None:
        """End the current run, then stop the server we own (idempotent)."""
        self.end_run()
        if self.process is not None and self._own_process:
            self.process.stop()

    def __enter__(self) -> LiveSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

