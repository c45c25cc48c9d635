from __future__ import annotations

import numpy as np
import pytest

from ._support import write_run


@pytest.fixture
def runs_pi(tmp_path):
    """SW locked at the anti-saturation singularity and DSR escaping, both from π."""
    sw = write_run(tmp_path / "sw_pi", controller="sw", start_angle_rad=np.pi, escape=False,
                   metrics={"escape_time_10_s": None, "rms_error_nm": 8.25, "peak_u_nm": 0.4,
                            "peak_p_w": 0.01, "energy_j": 0.002, "overruns": 0})
    dsr = write_run(tmp_path / "dsr_pi", controller="dsr", start_angle_rad=np.pi,
                    metrics={"escape_time_10_s": 0.1234567, "escape_time_50_s": 0.35,
                             "rms_error_nm": 3.1415926, "peak_u_nm": 9.87654321,
                             "peak_p_w": 42.0, "energy_j": 1.5e-3, "late_max_s": 2.5e-5,
                             "overruns": 3})
    return sw, dsr
