"""The mock's parameter models live in rig.config.mock, apart from the simulators."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import BaseModel, ValidationError

import rig.mock
from rig.config import mock as cm


def test_the_models_import_without_the_mock_or_the_rest_of_the_app() -> None:
    code = ("import sys, rig.config.mock; print(' '.join(m for m in sys.modules "
            "if m.startswith(('rig.mock', 'rig.hal', 'rig.experiments', 'rig.telemetry'))))")
    root = str(Path(rig.mock.__file__).resolve().parents[2])  # this checkout, not another
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env).stdout
    assert out.strip() == ""


def _nested(model: type[BaseModel]) -> set[type[BaseModel]]:
    out = {model}
    for field in model.model_fields.values():
        for arg in (field.annotation, *getattr(field.annotation, "__args__", ())):
            if isinstance(arg, type) and issubclass(arg, BaseModel) and arg not in out:
                out |= _nested(arg)
    return out


def test_every_nested_model_is_in_rig_config_mock_and_forbids_unknown_keys() -> None:
    models = _nested(cm.MockRigParams)
    assert {m.__name__ for m in models} >= {
        "MockRigParams", "PlantParams", "CmgParams", "GimbalDriveParams", "RotorParams",
        "PendulumParams", "SupplyParams", "InitialState", "OdriveSimParams", "CyclicRates",
        "VescSimParams", "Amt21SimParams", "Amt21EncoderParams", "FaultSpec"}
    for model in models:
        assert model.__module__ in ("rig.config.mock", "rig.config.faults"), model
        assert model.model_config.get("extra") == "forbid", model
    # rig.mock re-exports the same classes.
    for name in ("MockRigParams", "PlantParams", "OdriveSimParams", "CyclicRates",
                 "VescSimParams", "Amt21SimParams", "Amt21EncoderParams", "FaultSpec"):
        assert getattr(rig.mock, name) is getattr(cm, name)


@pytest.mark.parametrize("data", [
    {"odrive": {"node_id": 1, "nod_id": 2}},
    {"plant": {"cmg": {"J_Wss": 0.02}}},
    {"encoders": {"encoders": [{"address": 0x54, "bit": 14}]}},
    {"faults": [{"kind": "can-drop", "at_s": 1.0, "duration": 1.0}]},
    {"serial_lnk": "pty"},
])
def test_an_unknown_key_anywhere_is_refused(data: dict[str, object]) -> None:
    with pytest.raises((ValidationError, ValueError)):
        cm.MockRigParams.model_validate(data)
