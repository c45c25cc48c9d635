"""Moment references: ramp-and-hold, step, sine, evaluated into a preallocated array."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import TypeAdapter, ValidationError

from rig.control import (
    RampHold,
    RampHoldSpec,
    ReferenceSpec,
    Sine,
    SineSpec,
    Step,
    StepSpec,
    make_reference,
    paper_ramp_exp,
    paper_ramp_sim,
)


@pytest.mark.parametrize(
    ("t", "expected"),
    [(-1.0, 0.0), (0.0, 0.0), (0.01, 2.8), (1 / 28, 10.0), (0.02, 5.6), (0.5, 10.0), (100.0, 10.0)],
)
def test_paper_ramp_exp(t, expected) -> None:
    ref = make_reference(paper_ramp_exp())
    out = np.full(3, np.nan)
    assert ref.evaluate(t, out) is out
    np.testing.assert_allclose(out, [expected, 0.0, 0.0], rtol=1e-12, atol=1e-12)


def test_paper_ramp_sim_reaches_100_nm_after_35_ms() -> None:
    ref = make_reference(paper_ramp_sim())
    out = np.zeros(3)
    np.testing.assert_allclose(ref.evaluate(0.025, out), [0, 70.0, 0], atol=1e-12)
    np.testing.assert_allclose(ref.evaluate(100 / 2800, out), [0, 100.0, 0], atol=1e-12)
    np.testing.assert_allclose(ref.evaluate(0.3, out), [0, 100.0, 0], atol=1e-12)


def test_negative_peak_and_direction_normalised_and_start() -> None:
    ref = RampHold(RampHoldSpec(rate_nm_s=10.0, peak_nm=-2.0, direction=(0, 3.0, 4.0), start_s=1.0))
    out = np.zeros(3)
    np.testing.assert_allclose(ref.evaluate(0.9, out), 0.0, atol=0)
    np.testing.assert_allclose(ref.evaluate(1.1, out), [0, -0.6, -0.8], atol=1e-12)
    np.testing.assert_allclose(ref.evaluate(5.0, out), [0, -1.2, -1.6], atol=1e-12)


def test_step_and_sine() -> None:
    out = np.zeros(3)
    step = Step(StepSpec(peak_nm=3.0, start_s=0.5))
    np.testing.assert_allclose(step.evaluate(0.49, out), 0.0)
    np.testing.assert_allclose(step.evaluate(0.5, out), [3.0, 0, 0])
    sine = Sine(
        SineSpec(
            peak_nm=2.0, frequency_hz=4.0, direction=(0, 0, -1.0), offset_nm=1.0, phase_rad=0.5
        )
    )
    for t in (0.0, 0.1, 0.37):
        m = 1.0 + 2.0 * math.sin(2 * math.pi * 4.0 * t + 0.5)
        np.testing.assert_allclose(sine.evaluate(t, out), [0, 0, -m], atol=1e-12)


def test_specs_by_kind_and_validation() -> None:
    adapter: TypeAdapter[RampHoldSpec | StepSpec | SineSpec] = TypeAdapter(ReferenceSpec)
    spec = adapter.validate_python({"kind": "sine", "peak_nm": 1.0, "frequency_hz": 2.0})
    assert isinstance(make_reference(spec), Sine)
    assert isinstance(
        make_reference(adapter.validate_python({"kind": "step", "peak_nm": 1.0})), Step
    )
    with pytest.raises(ValidationError):
        adapter.validate_python({"kind": "square", "peak_nm": 1.0})
    with pytest.raises(ValidationError, match="non-zero"):
        RampHoldSpec(rate_nm_s=1.0, peak_nm=1.0, direction=(0.0, 0.0, 0.0))
    with pytest.raises(ValidationError):
        RampHoldSpec(rate_nm_s=0.0, peak_nm=1.0)
    with pytest.raises(ValidationError, match="Extra inputs"):
        StepSpec.model_validate({"peak_nm": 1.0, "rate_nm_s": 3.0})
