"""Records of an allocation step: :class:`CmgState` in, :class:`AllocationResult` out.

Both are allocated once and reused every tick. :class:`AllocationResult` keeps every output and
diagnostic in one flat float64 buffer (:attr:`AllocationResult.values`, column names in
:attr:`AllocationResult.names`), so the fast step fills it with a single assignment and a telemetry
row can copy it in one go; named attributes are views into (or scalars read from) that buffer.
"""

from __future__ import annotations

import functools
import struct

import numpy as np
import numpy.typing as npt

__all__ = ["AllocationResult", "CmgState", "result_layout"]

FloatArray = npt.NDArray[np.float64]

#: Fields of the result, in buffer order: (name, length) with length "N", 3 or 1.
_FIELDS: tuple[tuple[str, str | int], ...] = (
    ("gamma_dot_ref", "N"),
    ("gamma_ddot", "N"),
    ("u", "N"),
    ("p", "N"),
    ("M_pred", 3),
    ("tau_ref", 3),
    ("d", 3),
    ("H", 3),
    ("delta_SR", 1),
    ("delta_SDA", 1),
    ("delta_O", 1),
    ("delta_sat", 1),
    ("delta_uns", 1),
    ("p_bin", 1),
    ("w_sat_inv", 1),
    ("w_uns", 1),
    ("eps0", 1),
    ("damping", 1),
    ("gated", 1),
    ("clipped", 1),
    ("kkt_ok", 1),
    ("lin_power_dropped", 1),
    ("gamma_dot_uns", "N"),
    ("gamma_dot_free", "N"),
    ("lo", "N"),
    ("hi", "N"),
    ("active", "N"),
    ("p_lin", "N"),
)


def result_layout(n: int) -> dict[str, slice]:
    """Return the slice of every result field in the flat buffer for N = ``n`` CMGs.

    Args:
        n: Number of CMGs.

    Returns:
        Field name → slice into :attr:`AllocationResult.values`.
    """
    out: dict[str, slice] = {}
    k = 0
    for name, size in _FIELDS:
        m = n if size == "N" else int(size)
        out[name] = slice(k, k + m)
        k += m
    return out


class CmgState:
    """Measured state fed to an allocation step, kept in one flat float64 buffer.

    ``values`` holds [γ (N), γ̇ (N), Ω (N), ω (3), ω̇ (3)]; the named attributes are views into it,
    and assigning to one copies into the buffer (``state.gamma = x`` is ``state.gamma[:] = x``),
    so the record can be updated in place every tick and read by the law with one call.

    Attributes:
        t: Time, s (used by time-varying laws such as Wie's eq. 20).
        gamma: Gimbal angles γ, rad, (N,).
        gamma_dot: Measured gimbal rates γ̇, rad/s, (N,).
        Omega: Rotor speeds Ω, rad/s, (N,).
        omega: Body angular velocity ω, rad/s, (3,) (zero on the rig: the pendulum is held).
        omega_dot: Body angular acceleration ω̇, rad/s², (3,).

    Args:
        n: Number of CMGs.
        Omega_rad_s: Initial rotor speed of every CMG, rad/s.
    """

    __slots__ = ("n", "t", "values", "_gamma", "_gamma_dot", "_Omega", "_omega", "_omega_dot")

    def __init__(self, n: int, Omega_rad_s: float = 0.0) -> None:
        self.n = n
        self.t = 0.0
        self.values: FloatArray = np.zeros(3 * n + 6)
        v = self.values
        self._gamma: FloatArray = v[0:n]
        self._gamma_dot: FloatArray = v[n : 2 * n]
        self._Omega: FloatArray = v[2 * n : 3 * n]
        self._omega: FloatArray = v[3 * n : 3 * n + 3]
        self._omega_dot: FloatArray = v[3 * n + 3 : 3 * n + 6]
        self._Omega[:] = Omega_rad_s

    @property
    def gamma(self) -> FloatArray:
        """Gimbal angles γ, rad, (N,) (a view; assignment copies)."""
        return self._gamma

    @gamma.setter
    def gamma(self, value: npt.ArrayLike) -> None:
        self._gamma[:] = value

    @property
    def gamma_dot(self) -> FloatArray:
        """Measured gimbal rates γ̇, rad/s, (N,)."""
        return self._gamma_dot

    @gamma_dot.setter
    def gamma_dot(self, value: npt.ArrayLike) -> None:
        self._gamma_dot[:] = value

    @property
    def Omega(self) -> FloatArray:
        """Rotor speeds Ω, rad/s, (N,)."""
        return self._Omega

    @Omega.setter
    def Omega(self, value: npt.ArrayLike) -> None:
        self._Omega[:] = value

    @property
    def omega(self) -> FloatArray:
        """Body angular velocity ω, rad/s, (3,)."""
        return self._omega

    @omega.setter
    def omega(self, value: npt.ArrayLike) -> None:
        self._omega[:] = value

    @property
    def omega_dot(self) -> FloatArray:
        """Body angular acceleration ω̇, rad/s², (3,)."""
        return self._omega_dot

    @omega_dot.setter
    def omega_dot(self, value: npt.ArrayLike) -> None:
        self._omega_dot[:] = value

    def copy(self) -> CmgState:
        """Return a deep copy."""
        c = CmgState(self.n)
        c.t = self.t
        c.values[:] = self.values
        return c


class AllocationResult:
    """Outputs and diagnostics of one allocation step, all in one preallocated float64 buffer.

    Command outputs (both come out of every step; the runner picks the drive mode):

    - ``gamma_dot_ref`` (N,) rad/s: reference gimbal rate, for the drive's velocity mode.
    - ``gamma_ddot`` (N,) rad/s²: γ̈ = k_γ̇·(γ̇_ref − γ̇), eq. (9).
    - ``u`` (N,) N·m: gimbal motor torque of eq. (3) with that γ̈, for torque mode.

    Diagnostics:

    - ``p`` (N,) W: true power γ̇_i·u_i with the measured γ̇ (Sec. II); ``p_lin`` (N,) W: the
      linearised predicted power E_p·γ̇_ref − f_p of eq. (16).
    - ``M_pred`` (3,) N·m: predicted moment on the CMG assembly, eq. (10).
    - ``tau_ref`` (3,) N·m: τ_ref = M_ref − d; ``d`` (3,) N·m: parasitic moment, eq. (2);
      ``H`` (3,) N·m·s: net rotor momentum.
    - ``delta_SR``, ``delta_SDA``, ``delta_O``, ``delta_sat``, ``delta_uns``: the measures of
      eq. (4)-(8) (from A normalised by √N·J_Ws·|Ω| and projected on the tracked subspace);
      ``p_bin``: p of eq. (7)-(8) (1.0 or 0.0); ``gated``: the small-command gate was closed.
    - ``w_sat_inv`` (w_sat^# of eq. 27, floored), ``w_uns`` (eq. 24), ``gamma_dot_uns`` (N,) rad/s
      (eq. 23): DSR's terms, computed for every law (only "dsr" uses them).
    - ``eps0``: ε₀ of eq. (20) ("sw-wie", else 0); ``damping``: λ of "sr"/"sda" (else 0).
    - ``gamma_dot_free`` (N,): the unconstrained optimum (eq. 18/26); ``lo``, ``hi`` (N,) rad/s: the
      feasible interval of γ̇_ref per gimbal (±inf with limits off); ``active`` (N,): −1 at the
      lower bound, +1 at the upper, 0 free; ``clipped``: any bound active; ``kkt_ok``: the KKT
      conditions of the chosen active set hold; ``lin_power_dropped``: the linearised power bound
      was dropped for some gimbal because it did not intersect the torque/true-power interval.

    Args:
        n: Number of CMGs.
    """

    __slots__ = (
        "n",
        "names",
        "values",
        "gamma_dot_ref",
        "gamma_ddot",
        "u",
        "p",
        "M_pred",
        "tau_ref",
        "d",
        "H",
        "gamma_dot_uns",
        "gamma_dot_free",
        "lo",
        "hi",
        "active",
        "p_lin",
        "_idx",
        "_pack",
    )

    def __init__(self, n: int) -> None:
        self.n = n
        layout = result_layout(n)
        size = max(s.stop for s in layout.values())
        self.values: FloatArray = np.zeros(size)
        names: list[str] = []
        for name, sl in layout.items():
            m = sl.stop - sl.start
            names.extend([name] if m == 1 else [f"{name}[{i}]" for i in range(m)])
        self.names: tuple[str, ...] = tuple(names)
        v = self.values
        self.gamma_dot_ref: FloatArray = v[layout["gamma_dot_ref"]]
        self.gamma_ddot: FloatArray = v[layout["gamma_ddot"]]
        self.u: FloatArray = v[layout["u"]]
        self.p: FloatArray = v[layout["p"]]
        self.M_pred: FloatArray = v[layout["M_pred"]]
        self.tau_ref: FloatArray = v[layout["tau_ref"]]
        self.d: FloatArray = v[layout["d"]]
        self.H: FloatArray = v[layout["H"]]
        self.gamma_dot_uns: FloatArray = v[layout["gamma_dot_uns"]]
        self.gamma_dot_free: FloatArray = v[layout["gamma_dot_free"]]
        self.lo: FloatArray = v[layout["lo"]]
        self.hi: FloatArray = v[layout["hi"]]
        self.active: FloatArray = v[layout["active"]]
        self.p_lin: FloatArray = v[layout["p_lin"]]
        self._idx = {k: s.start for k, s in layout.items() if s.stop - s.start == 1}
        #: Writes all fields at once: ``_pack(*values)`` (precompiled, into the buffer's memory).
        self._pack = functools.partial(
            struct.Struct(f"={size}d").pack_into, memoryview(v.data), 0
        )

    def set_scalar(self, name: str, value: float) -> None:
        """Set scalar field ``name`` (used by the reference implementation)."""
        self.values[self._idx[name]] = value

    def _get(self, name: str) -> float:
        return float(self.values[self._idx[name]])

    @property
    def delta_SR(self) -> float:
        """Manipulability measure δ_SR, eq. (4), of the normalised tracked A."""
        return self._get("delta_SR")

    @property
    def delta_SDA(self) -> float:
        """Squared smallest singular value δ_SDA, eq. (5), of the normalised tracked A."""
        return self._get("delta_SDA")

    @property
    def delta_O(self) -> float:
        """Orthogonality index δ_O in [0, 1], eq. (6)."""
        return self._get("delta_O")

    @property
    def delta_sat(self) -> float:
        """Saturation measure δ_sat, eq. (7)."""
        return self._get("delta_sat")

    @property
    def delta_uns(self) -> float:
        """Unsaturated-singularity measure δ_uns, eq. (8)."""
        return self._get("delta_uns")

    @property
    def p_bin(self) -> int:
        """Binary p of eq. (7)-(8): 1 when every h_iᵀ·τ_ref ≥ 0."""
        return int(self._get("p_bin"))

    @property
    def w_sat_inv(self) -> float:
        """w_sat^# = k_sat,1⁻¹·δ_sat^k_sat,2 (eq. 27), floored at ``w_sat_inv_floor``."""
        return self._get("w_sat_inv")

    @property
    def w_uns(self) -> float:
        """Scalar of W_uns = w_uns·I, eq. (24)."""
        return self._get("w_uns")

    @property
    def eps0(self) -> float:
        """ε₀ of Wie's modulation, eq. (20) (0 for other laws)."""
        return self._get("eps0")

    @property
    def damping(self) -> float:
        """Damping λ added by "sr"/"sda" (0 for other laws)."""
        return self._get("damping")

    @property
    def gated(self) -> bool:
        """The small-command gate was closed (‖P·τ_ref‖ < small_command_nm)."""
        return self._get("gated") != 0.0

    @property
    def clipped(self) -> bool:
        """At least one limit was active."""
        return self._get("clipped") != 0.0

    @property
    def kkt_ok(self) -> bool:
        """The KKT conditions of the chosen active set hold (within ``kkt_tol``)."""
        return self._get("kkt_ok") != 0.0

    @property
    def lin_power_dropped(self) -> bool:
        """The linearised power bound was dropped for some gimbal (empty intersection)."""
        return self._get("lin_power_dropped") != 0.0

    def copy(self) -> AllocationResult:
        """Return an independent copy."""
        r = AllocationResult(self.n)
        r.values[:] = self.values
        return r
