from __future__ import annotations

import pytest

import rig.telemetry


@pytest.mark.parametrize("name", rig.telemetry.__all__)
def test_every_public_name_resolves(name):
    obj = getattr(rig.telemetry, name)
    assert obj.__name__ == name
