"""Fill the telemetry row of one tick (the columns of :mod:`rig.telemetry.schema`).

One function, called once per tick after the command went out: what the backend measured, what
was commanded, and, when they ran this tick, the law's result and the estimate. The row is the
ring's preallocated array, filled in place; a column with nothing to say this tick stays NaN.
"""

from __future__ import annotations

import math
from collections.abc import MutableSequence
from typing import cast

import numpy as np
import numpy.typing as npt

from rig.experiments.estimator import Estimate
from rig.experiments.law_adapter import LawAdapter
from rig.experiments.moment_source import BalanceSource
from rig.hal.base import Command, Measurements
from rig.telemetry.schema import COL

FloatArray = npt.NDArray[np.float64]

_T, _T_PROFILE, _PHASE, _TICK = COL["t"], COL["t_profile"], COL["phase"], COL["tick"]
_M_REF, _M_EST, _GAMMA, _GAMMA_DOT = COL["M_ref"], COL["M_est"], COL["gamma"], COL["gamma_dot"]
_GDR, _GDDF, _U_EST, _U_CMD = (COL["gamma_dot_ref"], COL["gamma_ddot_f"], COL["u_est"],
                               COL["u_cmd"])
_U_MEAS, _P_EST, _P_CMD = COL["u_meas"], COL["p_est"], COL["p_cmd"]
_OMEGA, _OMEGA_REF = COL["Omega"], COL["Omega_ref"]
_D_O, _D_SAT, _D_UNS, _D_SR = (COL["delta_O"], COL["delta_sat"], COL["delta_uns"],
                               COL["delta_SR"])
_W_SAT_INV, _W_UNS, _LIMIT = COL["w_sat_inv"], COL["W_uns"], COL["limit_active"]
_BUS_V, _IQ_A, _LATE = COL["bus_v"], COL["iq_a"], COL["tick_late_s"]
_AGE_ENC, _AGE_DRIVE, _AGE_ESC = COL["age_encoder_s"], COL["age_drive_s"], COL["age_esc_s"]
_G_TRUE, _GD_TRUE, _O_TRUE, _M_TRUE = (COL["gamma_true"], COL["gamma_dot_true"],
                                       COL["Omega_true"], COL["M_true"])
_THETA, _THETA_DOT, _AGE_THETA = COL["theta"], COL["theta_dot"], COL["age_theta_s"]
_TH_TRUE, _THD_TRUE = COL["theta_true"], COL["theta_dot_true"]
_M_DEMAND, _M_AVAIL, _H_X, _UNMET = COL["M_demand"], COL["M_avail"], COL["h_x"], COL["unmet"]
#: Filled by the session last, just before the push (it measures the tick up to there).
_G_DRIVE, _ESC_I = COL["gamma_drive"], COL["esc_current_a"]
COMPUTE = COL["tick_compute_s"]


def fill_row(row: FloatArray, *, t: float, tick: int, phase: int, t_profile0: float | None,
             m: Measurements, cmd: Command, omega_ref: float, late_s: float,
             law: LawAdapter | None, est: Estimate | None) -> None:
    """Write one tick into ``row`` (every column but ``tick_compute_s``).

    Args:
        row: The row, ``len(schema.COLUMNS)`` float64 values; overwritten whole.
        t: Run clock at the tick's deadline, s.
        tick: Tick number.
        phase: The phase whose logic ran this tick.
        t_profile0: When the profile began (None before).
        m: The tick's measurements (the mock's truth included).
        cmd: The command sent this tick.
        omega_ref: The rotor speed reference of the ramps, rad/s.
        late_s: How late the tick started, s.
        law: The law, when it stepped this tick (its result and the filtered acceleration it
            used are logged), else None.
        est: The estimate, when the estimator ran this tick, else None.
    """
    row.fill(math.nan)
    # The values go in through a memoryview of the row: the same float64 bits, at two thirds
    # of the cost of NumPy's item assignment (about 40 a tick).
    r = cast("MutableSequence[float]", row.data)  # its memoryview, format "d": float items
    r[_T] = t
    r[_T_PROFILE] = (t - t_profile0) if t_profile0 is not None else math.nan
    r[_PHASE] = float(phase)
    r[_TICK] = float(tick)
    if law is not None:
        r[_M_REF] = law.M_ref
        r[_GDR] = law.gamma_dot_ref
        r[_D_O] = law.delta_O
        r[_D_SAT] = law.delta_sat
        r[_D_UNS] = law.delta_uns
        r[_D_SR] = law.delta_SR
        r[_W_SAT_INV] = law.w_sat_inv
        r[_W_UNS] = law.W_uns
        r[_LIMIT] = 1.0 if law.limit_active else 0.0
        src = law.source
        if isinstance(src, BalanceSource):
            bl = src.loop
            r[_M_DEMAND] = bl.M_demand
            r[_M_AVAIL] = bl.M_avail
            r[_H_X] = bl.h_x
            r[_UNMET] = 1.0 if bl.unmet else 0.0
        if est is not None:
            r[_GDDF] = est.gamma_ddot_f
    if est is not None:
        r[_M_EST] = est.M_est
        r[_U_EST] = est.u_est
        r[_P_EST] = est.p_est
    r[_GAMMA] = m.gamma
    r[_GAMMA_DOT] = m.gamma_dot
    r[_OMEGA] = m.Omega
    r[_OMEGA_REF] = omega_ref
    r[_U_MEAS] = m.torque_meas
    r[_BUS_V] = m.bus_v
    r[_IQ_A] = m.iq_a
    r[_G_DRIVE] = m.gamma_drive
    r[_ESC_I] = m.esc_current_a
    r[_AGE_ENC] = m.age_encoder_s
    r[_AGE_DRIVE] = m.age_drive_s
    r[_AGE_ESC] = m.age_esc_s
    r[_U_CMD] = cmd.gimbal_torque_nm
    r[_P_CMD] = cmd.gimbal_torque_nm * m.gamma_dot
    r[_LATE] = late_s
    r[_G_TRUE] = m.gamma_true
    r[_GD_TRUE] = m.gamma_dot_true
    r[_O_TRUE] = m.Omega_true
    r[_M_TRUE] = m.M_true
    r[_THETA] = m.theta
    r[_THETA_DOT] = m.theta_dot
    r[_AGE_THETA] = m.age_theta_s
    r[_TH_TRUE] = m.theta_true
    r[_THD_TRUE] = m.theta_dot_true
