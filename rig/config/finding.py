"""Where a profile is found: a path, ``./profiles``, the user's folder, the shipped ones.

A profile is given by path (``lab/rig-bench.toml``: a name with a ``.toml`` suffix or a folder
in it, used as it is) or by a bare name (``pi``; ``mock`` for a rig profile, meaning
``rig-mock.toml``), looked up in these folders in order, the first match winning:

1. ``./profiles/`` of the working folder (the copies ``rig init`` writes);
2. the user's profile folder: ``$RIG_PROFILES`` if set, else ``profiles/`` in the user's
   config folder (platformdirs: ``~/.config/cmg-rig/profiles`` on Linux);
3. the profiles shipped with the package (``rig/profiles/``, package data: found the same way
   in a source checkout, an editable install, a wheel or a pipx install).

``rig list`` shows the folders in this order and where each profile came from. A folder that is
the same as a later one (``./profiles`` in the source checkout is the shipped folder) counts once,
as the later one.
"""

from __future__ import annotations

import importlib.resources
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from rig.errors import ConfigError

ProfileKind = Literal["rig", "experiment", "sweep"]
Source = Literal["cwd", "user", "shipped"]

#: Environment variable naming the user's profile folder (instead of the platformdirs one).
PROFILES_ENV = "RIG_PROFILES"


def shipped_profiles_dir() -> Path:
    """The folder of the profiles shipped inside the package (``rig/profiles/``).

    In the source tree ``rig/profiles`` is a link to the repository's ``profiles/`` (the one
    copy); a built wheel holds the files themselves (``[tool.setuptools.package-data]``).
    """
    return Path(str(importlib.resources.files("rig").joinpath("profiles")))


#: Folder of the profiles that ship with the package.
PROFILES_DIR = shipped_profiles_dir()


def user_profiles_dir() -> tuple[Path, str]:
    """The user's profile folder and how it was chosen (``$RIG_PROFILES`` or platformdirs)."""
    env = os.environ.get(PROFILES_ENV, "").strip()
    if env:
        return Path(env).expanduser(), f"${PROFILES_ENV}"
    import platformdirs  # only here: nothing else of the package needs it

    base = platformdirs.user_config_dir("cmg-rig", appauthor=False)
    return Path(base) / "profiles", f"platformdirs; set ${PROFILES_ENV} to change"


@dataclass(frozen=True)
class ProfileFolder:
    """One folder of the search, in the order they are searched.

    Attributes:
        source: ``cwd``, ``user`` or ``shipped``.
        label: How ``rig list`` and the errors name it (``./profiles``, ``user folder``,
            ``shipped``).
        path: The folder (it need not exist).
        how: How it was chosen, or "" (``$RIG_PROFILES``, platformdirs).
    """

    source: Source
    label: str
    path: Path
    how: str = ""

    def describe(self, how: bool = False, width: int = 0) -> str:
        """``<label> <path>``, whether it exists and (``how``) how it was chosen.

        Args:
            how: Say how the folder was chosen.
            width: Pad the label to this width.
        """
        notes = [n for n in (self.how if how else "", "" if self.path.is_dir() else "absent")
                 if n]
        return f"{self.label:<{width}} {self.path}" + (f" ({'; '.join(notes)})" if notes else "")


def search_folders(cwd: Path | None = None) -> list[ProfileFolder]:
    """The folders a bare name is looked up in, in order (see the module's docstring).

    Args:
        cwd: The working folder (default: the process's, at the time of the call).
    """
    here = (cwd if cwd is not None else Path.cwd()) / "profiles"
    user, how = user_profiles_dir()
    folders = [
        ProfileFolder("cwd", "./profiles", here.absolute()),
        ProfileFolder("user", "user folder", user, how),
        ProfileFolder("shipped", "shipped", PROFILES_DIR),
    ]
    return [f for i, f in enumerate(folders)
            if not any(_same_dir(f.path, later.path) for later in folders[i + 1:])]


def _same_dir(a: Path, b: Path) -> bool:
    try:
        return a.is_dir() and b.is_dir() and a.samefile(b)
    except OSError:
        return False


def profile_kind(stem: str) -> ProfileKind:
    """The kind of a profile by its file's name.

    ``rig`` for ``rig.toml`` and ``rig-*.toml``, ``sweep`` for ``sweep-*.toml`` (``rig
    sweep``), ``experiment`` for every other file.
    """
    if stem.startswith("sweep-"):
        return "sweep"
    return "rig" if stem == "rig" or stem.startswith("rig-") else "experiment"


def profile_name(stem: str) -> str:
    """The name a profile is given by: ``rig-mock`` → ``mock``; others unchanged."""
    return stem.removeprefix("rig-") if profile_kind(stem) == "rig" else stem


@dataclass(frozen=True)
class FoundProfile:
    """A profile a bare name finds.

    Attributes:
        name: The bare name (``pi``, ``mock``).
        path: The file that name finds.
        folder: The folder it is in.
        shadows: Later folders with a profile of the same name, which this one hides.
    """

    name: str
    path: Path
    folder: ProfileFolder
    shadows: tuple[ProfileFolder, ...] = ()


def find_profiles(kind: ProfileKind, cwd: Path | None = None) -> list[FoundProfile]:
    """Every profile of one kind a bare name finds, sorted by name, each with its folder."""
    found: dict[str, FoundProfile] = {}
    for folder in search_folders(cwd):
        if not folder.path.is_dir():
            continue
        for path in sorted(folder.path.glob("*.toml")):
            if profile_kind(path.stem) != kind:
                continue
            name = profile_name(path.stem)
            first = found.get(name)
            if first is None:
                found[name] = FoundProfile(name, path, folder)
            elif first.folder != folder and folder not in first.shadows:
                found[name] = FoundProfile(name, first.path, first.folder,
                                           (*first.shadows, folder))
    return [found[n] for n in sorted(found)]


def list_profiles(kind: ProfileKind) -> list[str]:
    """Names of the profiles of one kind, from every folder of the search."""
    return [p.name for p in find_profiles(kind)]


def resolve_profile(name_or_path: str, prefix: str = "") -> Path:
    """Find a profile by path, or by bare name in the folders of :func:`search_folders`.

    Args:
        name_or_path: A bare name or a path to a ``.toml`` file.
        prefix: Prefix of bare names (``"rig-"`` for rig profiles: ``mock`` → ``rig-mock.toml``;
            the name without it is tried next in the same folder, ``rig`` → ``rig.toml``).

    Raises:
        ConfigError: No such file, or no such profile in any folder; the message names the
            folders and the profiles that exist.
    """
    p = Path(name_or_path)
    if p.suffix == ".toml" or len(p.parts) > 1:
        if not p.is_file():
            raise ConfigError(f"{p}: no such profile")
        return p
    folders = search_folders()
    for folder in folders:
        for candidate in (folder.path / f"{prefix}{name_or_path}.toml",
                          folder.path / f"{name_or_path}.toml"):
            if candidate.is_file():
                return candidate
    kind: ProfileKind = "rig" if prefix else "experiment"
    known = ", ".join(list_profiles(kind)) or f"no {kind} profile in any of them"
    where = "; ".join(f.describe() for f in folders)
    raise ConfigError(f"no profile named {name_or_path!r} in {where} (known: {known})")


def copy_shipped_profiles(dest: Path, force: bool = False) -> list[Path]:
    """Write editable copies of every shipped profile into ``dest/profiles/`` (``rig init``).

    Args:
        dest: The working folder (made if missing).
        force: Replace files that exist.

    Returns:
        The files written.

    Raises:
        ConfigError: A file exists (and not ``force``; nothing is written then), it is the
            shipped profile itself, the shipped profiles are missing, or a folder or file
            cannot be written.
    """
    sources = sorted(PROFILES_DIR.glob("*.toml"))
    if not sources:
        raise ConfigError(f"{PROFILES_DIR}: no shipped profiles (a broken install: reinstall "
                          "cmg-rig)")
    if dest.exists() and not dest.is_dir():
        raise ConfigError(f"{dest}: exists and is not a folder")
    target_dir = dest / "profiles"
    if target_dir.exists() and not target_dir.is_dir():
        raise ConfigError(f"{target_dir}: exists and is not a folder")
    targets = [(src, target_dir / src.name) for src in sources]
    for src, dst in targets:
        if dst.exists() and _same_file(src, dst):
            raise ConfigError(f"{dst}: is the shipped profile itself (run rig init in another "
                              "folder)")
        if dst.exists() and not force:
            raise ConfigError(f"{dst}: exists; rig init overwrites nothing (--force to replace "
                              "it)")
    written = []
    try:
        target_dir.mkdir(parents=True, exist_ok=True)
        for src, dst in targets:
            shutil.copyfile(src, dst)
            written.append(dst)
    except OSError as err:
        raise ConfigError(f"{err.filename or target_dir}: cannot write ({err.strerror})") from err
    return written


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.samefile(b)
    except OSError:
        return False
