"""Typed models of the profiles under ``profiles/`` and their loading (the package's API).

Two kinds of profile:

* a **rig profile** (``rig-mock.toml``, ``rig.toml``): the hardware, Table I's physical
  parameters, limits, links, the loop rate, the time limits of a run's phases, and the backend
  (``[backend]``, a table whose ``kind`` says which: ``hardware`` or ``mock``, the mock's
  plant, simulators, faults, serial links and seed typed in :mod:`rig.config.mock`);
* an **experiment profile** (``pi.toml``, ``pi-half.toml``): the start angle, the moment profile,
  the duration and the controllers with their gains.

Every model forbids unknown keys, refuses a boolean where a number is meant and a non-finite
float (:class:`~rig.config.fields.ProfileModel`), and bounds every number, counts and gains
included. A bad value becomes one :class:`~rig.errors.ConfigError` line that names the file, the
key, the value and what is allowed, before anything runs: the mock's parameters as the backend
will use them (:meth:`RigProfile.mock_rig_params`) when the rig profile is loaded, and a file
too large or nested too deeply (:data:`MAX_PROFILE_BYTES`, :data:`MAX_PROFILE_DEPTH`,
:data:`MAX_PROFILE_VALUES`) before it is validated.

An empty rig profile is the shipped mock: every default of :class:`RigProfile` is the value of
``profiles/rig-mock.toml`` (a test holds them equal), so a profile needs to say only where it
differs. Requiring every key was the alternative; it would make a three-line profile that changes
one limit impossible and gains nothing over a file that says what it changes.
"""

from __future__ import annotations

from pathlib import Path

from rig.config.experiment import (
    CONTROLLERS,
    BalanceSection,
    ExperimentProfile,
    MomentProfile,
    safe_name,
)

# Where profiles are found (a path, ./profiles, the user's folder, the shipped ones): finding.py.
from rig.config.finding import PROFILES_DIR as PROFILES_DIR
from rig.config.finding import list_profiles as list_profiles
from rig.config.finding import resolve_profile as resolve_profile
from rig.config.loading import (
    MAX_PROFILE_BYTES,
    MAX_PROFILE_DEPTH,
    MAX_PROFILE_VALUES,
    M,
    format_validation_error,
    read_toml,
    validate,
)
from rig.config.rig import (
    BACKEND_KINDS,
    MOCK_PROFILE_DEFAULTS,
    BackendConfig,
    HardwareConfig,
    MockConfig,
    RigProfile,
)
from rig.config.sections import (
    CmgSection,
    DriveSection,
    EncoderSection,
    EscSection,
    Finite,
    LimitsSection,
    LoopSection,
    NonNegFloat,
    PendulumSection,
    PositiveFloat,
    SequenceSection,
)

__all__ = [
    "BACKEND_KINDS",
    "BackendConfig",
    "BalanceSection",
    "CONTROLLERS",
    "CmgSection",
    "DriveSection",
    "EncoderSection",
    "EscSection",
    "ExperimentProfile",
    "Finite",
    "HardwareConfig",
    "LimitsSection",
    "LoopSection",
    "M",
    "MAX_PROFILE_BYTES",
    "MAX_PROFILE_DEPTH",
    "MAX_PROFILE_VALUES",
    "MOCK_PROFILE_DEFAULTS",
    "MockConfig",
    "MomentProfile",
    "NonNegFloat",
    "PROFILES_DIR",
    "PendulumSection",
    "PositiveFloat",
    "RigProfile",
    "SequenceSection",
    "format_validation_error",
    "list_profiles",
    "load_experiment",
    "load_rig",
    "read_toml",
    "resolve_profile",
    "safe_name",
    "validate",
]


def load_rig(name_or_path: str) -> tuple[RigProfile, Path]:
    """Load and validate a rig profile, the mock's merged parameters included.

    The name defaults to the file's (``rig-lab.toml`` → ``lab``).

    Raises:
        ConfigError: One line naming the file, the key, the value and what is allowed.
    """
    path = resolve_profile(name_or_path, prefix="rig-")
    data = read_toml(path)
    data.setdefault("name", path.stem.removeprefix("rig-")[:64] or "rig")
    return validate(RigProfile, data, str(path)), path


def load_experiment(name_or_path: str) -> tuple[ExperimentProfile, Path]:
    """Load and validate an experiment profile (the gains' values: see ``check_gains``).

    The name defaults to the file's, made safe for a folder name (``with space.toml`` →
    ``with-space``); a ``name`` the file gives must be safe already.

    Raises:
        ConfigError: One line naming the file, the key, the value and what is allowed.
    """
    path = resolve_profile(name_or_path)
    data = read_toml(path)
    data.setdefault("name", safe_name(path.stem))
    return validate(ExperimentProfile, data, str(path)), path
