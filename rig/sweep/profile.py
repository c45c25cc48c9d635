"""Sweep profiles: a ``[sweep]`` table that says what ``rig sweep`` runs (``sweep-*.toml``).

A sweep profile names its experiments (or ``sim:backpack``), the laws, the seeds and the
``[sweep.set]`` axes, so that a sweep of the docs is one command, ``rig sweep
sweep-rig-friction``; options given on the command line win over the profile's::

    description = "pi and pi/2 on the mock: Coulomb friction and gimbal rate noise"
    [sweep]
    experiments = ["pi", "pi-half"]   # experiment profiles, or ["sim:backpack"]
    rig = "mock"
    controllers = ["sw", "dsr"]
    seeds = 3                         # seeds 0, 1, 2 (or a list: [0, 7])
    steady_start = true
    keep = "metrics"
    [sweep.set]                       # key = a list, or the text of --set ("0:0.3:4")
    "mock.plant.gimbal.coulomb_nm" = [0.0, 0.05, 0.15, 0.3]
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from rig.config.fields import ProfileModel
from rig.errors import ConfigError

#: A swept value in a profile.
_Value = bool | int | float | str


class SweepSection(ProfileModel):
    """The ``[sweep]`` table (see the module docstring; every field is optional).

    Attributes:
        experiments: Experiment profiles (names or paths) or ``sim:backpack``.
        rig: The rig profile of the experiments (the mock).
        controllers: The laws (default: each experiment's own).
        seeds: A count N (seeds 0 … N−1) or a list of seeds.
        random: N random points instead of the grid (0: the grid).
        random_seed: Seed of those draws.
        steady_start: The mock starts at the steady rotor speed and the start angle.
        keep: ``all`` run folders, or their ``metrics`` only.
        duration_s: The profile's duration (default: each profile's).
        max_runs: Most runs the sweep may have.
        set: The swept keys: a list of values, or the text of ``--set`` after its ``=``.
    """

    experiments: list[str] = Field(min_length=1, max_length=16)
    rig: str = "mock"
    controllers: list[str] | None = Field(None, min_length=1, max_length=16)
    seeds: int | list[int] = 1
    random: int = Field(0, ge=0, le=1_000_000)
    random_seed: int = Field(0, ge=0, lt=2**32)
    steady_start: bool = False
    keep: Literal["all", "metrics"] = "all"
    duration_s: float | None = Field(None, gt=0, le=600)
    max_runs: int = Field(10_000, ge=1, le=1_000_000)
    set: dict[str, list[_Value] | str] = Field(default_factory=dict)


class SweepProfile(ProfileModel):
    """A sweep profile: a description and its ``[sweep]`` table."""

    description: str = Field("", max_length=200)
    sweep: SweepSection


def is_sweep_profile(name: str) -> Path | None:
    """The file of a sweep profile ``name`` names (``sweep-*`` or a ``.toml`` with ``[sweep]``).

    Returns None when ``name`` is no sweep profile (an experiment, ``sim:backpack``).
    """
    from rig.config import read_toml, resolve_profile

    p = Path(name)
    if p.suffix == ".toml" and p.is_file():
        return p if "sweep" in read_toml(p) else None
    if not name.startswith("sweep-") or len(p.parts) > 1:
        return None
    try:
        return resolve_profile(name)
    except ConfigError:
        return None


def load_sweep_profile(path: Path) -> SweepProfile:
    """Read and validate a sweep profile.

    Raises:
        ConfigError: One line naming the file, the key, the value and what is allowed.
    """
    from rig.config import read_toml, validate

    return validate(SweepProfile, read_toml(path), str(path))
