"""The 3D CMG scene of a run in rerun: where the CMGs are, and how they turn, under ``/cmg``.

Decimated to ``geometry_rate_hz`` (50 Hz by default): per CMG ``i`` the gimbal frame
(``/cmg/i/gimbal``, rotated by γ about ĝ_g), the rotor disc in it, the rotor momentum ``h``
(length Ω/Ω_nom), the transverse axis ĝ_t (the direction a positive γ̇ pushes the output
moment), the fixed gimbal axis ĝ_g; and for the whole assembly the output moment ``/cmg/M`` and
the command ``/cmg/tau_ref`` (length M / M_scale).

:class:`SceneGeometry` is what the scene needs to know of the geometry, read from the run's
``meta``; the control law's geometry is :class:`rig.control.geometry.CmgGeometry`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr

from rig.telemetry.channels import per_cmg
from rig.telemetry.pacer import TickPacer
from rig.telemetry.rerun_blueprint import TAB10, TICK_TIMELINE, TIMELINE
from rig.telemetry.ring import FloatArray


def _unit_rows(a: Any, n: int, what: str) -> npt.NDArray[np.float64]:
    arr = np.asarray(a, dtype=np.float64).reshape(n, 3)
    norms = np.linalg.norm(arr, axis=1, keepdims=True)
    if np.any(norms < 1e-9):
        raise ValueError(f"meta[{what!r}] has a zero vector")
    out: npt.NDArray[np.float64] = arr / norms
    return out


@dataclass(frozen=True)
class SceneGeometry:
    """Where the CMGs are and how they turn (from the run's ``meta``).

    ``meta`` keys: ``gimbal_axes`` (N×3), ``spin_axes0`` (N×3, spin axes at γ = 0), ``J_Ws``
    [kg m²]; optional ``cmg_positions`` (N×3, scene units), ``command_axis`` (3, the axis of a
    scalar ``M_est``/``M_ref``; default +x, the rig's tracked axis), ``Omega_nom`` [rad/s] (the
    ``h`` arrow is 1 long at this speed; default 419), ``M_scale_nm`` (moment arrows are 1 long at
    this moment; default 10), ``pendulum_length`` (scene units: the CMGs ride on a pendulum
    whose pivot lies this far below them, tilted by the ``theta`` column about +x; default none).
    For N = 1 without axes, the rig's geometry of ``docs/architecture.md`` is assumed: ĝ_g = +z,
    ĝ_s(0) = +x.
    """

    gimbal_axes: npt.NDArray[np.float64]
    spin_axes0: npt.NDArray[np.float64]
    transverse0: npt.NDArray[np.float64]
    positions: npt.NDArray[np.float64]
    command_axis: npt.NDArray[np.float64]
    J_Ws: float
    Omega_nom: float
    M_scale_nm: float
    pendulum_length: float | None = None

    @property
    def n(self) -> int:
        """Number of CMGs."""
        return int(self.gimbal_axes.shape[0])

    @classmethod
    def from_meta(cls, meta: Mapping[str, Any], n: int) -> SceneGeometry | None:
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
            pendulum_length=(float(meta["pendulum_length"]) if "pendulum_length" in meta
                             else None),
        )


class CmgScene:
    """Logs the 3D scene of one run to a recording stream.

    Args:
        geometry: The CMGs' geometry.
        columns: The run's columns (``gamma_i``, ``Omega_i``, ``M_u``/``M_v``/``M_w`` or
            ``M_est``, ``M_ref_u``/``M_ref_v``/``M_ref_w`` or ``M_ref``: those present).
        every: Log the moving parts on the rows whose sequence number is a multiple of this.
    """

    def __init__(self, geometry: SceneGeometry, columns: Sequence[str], *, every: int) -> None:
        self.geometry = geometry
        self._every = every
        columns = tuple(columns)
        idx = {c: j for j, c in enumerate(columns)}
        gammas = per_cmg(columns, "gamma")
        self._gamma = [idx[c] for c in gammas]
        omegas = per_cmg(columns, "Omega")
        self._omega = [idx[c] for c in omegas] if len(omegas) == len(gammas) else []

        def pick(*names: str) -> list[int | None]:
            return [idx.get(n) for n in names]

        # the output moment and the command as 3-vectors (components, or a scalar on an axis)
        self._m_vec = pick("M_u", "M_v", "M_w") if "M_u" in idx or "M_v" in idx else None
        self._m_ref_vec = (
            pick("M_ref_u", "M_ref_v", "M_ref_w") if "M_ref_u" in idx or "M_ref_v" in idx else None
        )
        self._m_scalar = idx.get("M_est")
        self._m_ref_scalar = idx.get("M_ref")
        # the free pendulum: the CMGs' frames tilt with θ about the pivot
        self._theta = idx.get("theta") if geometry.pendulum_length is not None else None

    @classmethod
    def for_run(
        cls, columns: Sequence[str], meta: Mapping[str, Any], *, every: int
    ) -> CmgScene | None:
        """The scene of a run with these columns and ``meta``, or None when it has no geometry.

        Raises:
            ValueError: The axes in ``meta`` have the wrong shape or are degenerate.
        """
        geometry = SceneGeometry.from_meta(meta, len(per_cmg(tuple(columns), "gamma")))
        return None if geometry is None else cls(geometry, columns, every=every)

    def log_static(self, rec: rr.RecordingStream) -> None:
        """The fixed parts of the scene (log once, before any batch)."""
        geo = self.geometry
        rec.log("/cmg", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for i in range(geo.n):
            k = i + 1
            base = f"/cmg/{k}"
            frame0 = np.column_stack([geo.spin_axes0[i], geo.transverse0[i], geo.gimbal_axes[i]])
            if self._theta is None:  # else its transform follows θ (_log_rows)
                rec.log(base, rr.Transform3D(translation=geo.positions[i], mat3x3=frame0),
                        static=True)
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
                rr.Arrows3D(vectors=[[0.0, 0.7, 0.0]], colors=[TAB10[2]], labels=[f"ĝ_t{k}"],
                            radii=[0.015]),
                static=True,
            )  # fmt: skip
            rec.log(
                f"{base}/gimbal/h",
                rr.Arrows3D.from_fields(colors=[TAB10[0]], labels=[f"h{k}"], radii=[0.025]),
                static=True,
            )
        if self._theta is not None and geo.pendulum_length is not None:
            length = geo.pendulum_length
            # the arm from the pivot to the CMG, in the pendulum's frame (origin at the pivot)
            rec.log(
                "/cmg/pendulum/arm",
                rr.Boxes3D(centers=[[0.0, 0.0, 0.5 * (length - 0.5)]],
                           half_sizes=[[0.05, 0.05, 0.5 * (length - 0.5)]],
                           colors=[(110, 90, 70)], fill_mode="solid"),
                static=True,
            )  # fmt: skip
            rec.log(
                "/cmg/pivot",
                rr.Boxes3D(centers=[[0.0, 0.0, -length]], half_sizes=[[0.3, 0.08, 0.08]],
                           colors=[(60, 60, 60)], fill_mode="solid"),
                static=True,
            )  # fmt: skip
        rec.log(
            "/cmg/M",
            rr.Arrows3D.from_fields(colors=[TAB10[3]], labels=["M"], radii=[0.03]),
            static=True,
        )
        rec.log(
            "/cmg/tau_ref",
            rr.Arrows3D.from_fields(colors=[(60, 60, 60)], labels=["τ_ref"], radii=[0.02]),
            static=True,
        )

    def log_batch(
        self,
        rec: rr.RecordingStream,
        rows: FloatArray,
        t: FloatArray,
        seq: npt.NDArray[np.int64],
        pacer: TickPacer,
    ) -> None:
        """The moving parts at the rows of ``rows`` kept by the decimation.

        Args:
            rec: The stream.
            rows: The batch, one row per tick.
            t: The rows' times [s].
            seq: The rows' sequence numbers.
            pacer: Slices the logging between the control loop's ticks.
        """
        keep = np.flatnonzero(seq % self._every == 0)
        if keep.size:
            self._log_rows(rec, rows[keep], t[keep], seq[keep], pacer)

    @staticmethod
    def _vector(
        geo: SceneGeometry, rows: FloatArray, comps: list[int | None] | None, scalar: int | None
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

    def _log_rows(
        self,
        rec: rr.RecordingStream,
        rows: FloatArray,
        t: FloatArray,
        seq: npt.NDArray[np.int64],
        pacer: TickPacer,
    ) -> None:
        geo = self.geometry
        indexes = [rr.TimeColumn(TIMELINE, duration=t), rr.TimeColumn(TICK_TIMELINE, sequence=seq)]
        zeros = np.zeros(rows.shape[0])
        if self._theta is not None:
            self._log_pendulum(rec, indexes, np.nan_to_num(rows[:, self._theta]))
            pacer.checkpoint()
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
            pacer.checkpoint()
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
            pacer.checkpoint()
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
            pacer.checkpoint()

    def _log_pendulum(self, rec: rr.RecordingStream, indexes: list[Any],
                      theta: FloatArray) -> None:
        """The pendulum tilted by θ about +x through its pivot, the CMGs' frames with it."""
        geo = self.geometry
        length = geo.pendulum_length or 0.0
        n = theta.size
        c, s = np.cos(theta), np.sin(theta)
        rot = np.zeros((n, 3, 3))
        rot[:, 0, 0] = 1.0
        rot[:, 1, 1], rot[:, 1, 2] = c, -s
        rot[:, 2, 1], rot[:, 2, 2] = s, c
        pivot = np.array([0.0, 0.0, -length])
        rec.send_columns(
            "/cmg/pendulum",
            indexes=indexes,
            columns=rr.Transform3D.columns(translation=np.tile(pivot, (n, 1)), mat3x3=rot),
            strict=True,
        )
        for i in range(geo.n):
            frame0 = np.column_stack([geo.spin_axes0[i], geo.transverse0[i], geo.gimbal_axes[i]])
            mats = rot @ frame0
            trans = (rot @ (geo.positions[i] - pivot)) + pivot
            rec.send_columns(
                f"/cmg/{i + 1}",
                indexes=indexes,
                columns=rr.Transform3D.columns(translation=trans, mat3x3=mats),
                strict=True,
            )
