"""Law classes for the plugin tests, named as ``tests.app.plugin_laws:<Class>`` or through a
temporary entry point (tests/app/test_plugin_laws.py): a law that asks for far too much, one that
raises, and classes that are broken in every way a plugin can be.
"""

from __future__ import annotations

import time

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from rig.control import AllocationResult, CmgGeometry, CmgState, ControlParams, SwLaw
from rig.control.plugins import FloatArray


class GreedyLaw:
    """Asks for 1000 N m and 1000 rad/s every step, whatever the state."""

    name = "greedy"

    def __init__(self, params: ControlParams, geometry: CmgGeometry) -> None:
        self.N = geometry.N
        self.params = params
        self.result = AllocationResult(self.N)

    def new_state(self) -> CmgState:
        return CmgState(self.N, self.params.Omega_rad_s)

    def step(self, state: CmgState, M_ref: FloatArray,
             out: AllocationResult | None = None) -> AllocationResult:
        out = self.result if out is None else out
        out.u[:] = 1000.0
        out.gamma_dot_ref[:] = 1000.0
        out.gamma_ddot[:] = 1e6
        return out


class RaisingParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    raise_at_s: float = Field(0.2, ge=0, le=10)
    label: str = "x"


class RaisingLaw(SwLaw):
    """SW until ``raise_at_s`` into the profile, then its step raises (a subclass of a built-in)."""

    Params = RaisingParams

    def __init__(self, params: ControlParams, geometry: CmgGeometry,
                 law_params: RaisingParams) -> None:
        super().__init__(params, geometry)
        self.raise_at_s = law_params.raise_at_s

    def step(self, state: CmgState, M_ref: FloatArray,
             out: AllocationResult | None = None) -> AllocationResult:
        if state.t > self.raise_at_s:
            raise RuntimeError("the law broke")
        return super().step(state, M_ref, out)


class SlowLaw(SwLaw):
    """SW, but every step takes at least 1.5 ms (three quarters of the 2 ms period)."""

    def step(self, state: CmgState, M_ref: FloatArray,
             out: AllocationResult | None = None) -> AllocationResult:
        time.sleep(0.0015)
        return super().step(state, M_ref, out)


NOT_A_LAW = 42


class NoStep:
    """Has no step method."""

    def new_state(self) -> None:
        return None


class BadInit(GreedyLaw):
    """Its constructor raises."""

    def __init__(self, params: ControlParams, geometry: CmgGeometry) -> None:
        raise RuntimeError("boom")


class BadFirstStep(GreedyLaw):
    """Its step raises on any state."""

    def step(self, state: CmgState, M_ref: FloatArray,
             out: AllocationResult | None = None) -> AllocationResult:
        raise ZeroDivisionError("division by zero")


class WrongRecord(GreedyLaw):
    """Its step returns something other than an AllocationResult."""

    def step(self, state: CmgState, M_ref: FloatArray,  # type: ignore[override]
             out: AllocationResult | None = None) -> FloatArray:
        return np.zeros(3)


class BadParamsModel(GreedyLaw):
    """Its Params is not a pydantic model."""

    Params = dict


class BuildsNothing:
    """A class with step and new_state whose instances lack the rest of the protocol."""

    def __init__(self, params: ControlParams, geometry: CmgGeometry) -> None:
        pass

    def new_state(self) -> None:
        return None

    def step(self) -> None:
        return None


class KillsItsProcess(GreedyLaw):
    """SIGKILLs the process it runs in: a sweep's worker that dies (tests/app/test_sweep.py).

    Its first step (the check of a plugin law makes one, at rest) is the greedy law's; the
    next ends the process: only for a sweep's worker, a run of it anywhere else ends that
    process.
    """

    name = "kills-its-process"

    def __init__(self, params: ControlParams, geometry: CmgGeometry) -> None:
        super().__init__(params, geometry)
        self.steps = 0

    def step(self, state: CmgState, M_ref: FloatArray,
             out: AllocationResult | None = None) -> AllocationResult:
        self.steps += 1
        if self.steps > 1:
            import os
            import signal

            os.kill(os.getpid(), signal.SIGKILL)
        return super().step(state, M_ref, out)
