"""Writing into a user's rig profile (rig/config/editing.py): comments and layout kept, a diff
shown, and every refusal one line with nothing written."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from rig.config import PROFILES_DIR, load_rig
from rig.config.editing import ProfileEdit
from rig.errors import ConfigError


@pytest.fixture
def profile(tmp_path: Path) -> Path:
    path = tmp_path / "rig-lab.toml"
    shutil.copy(PROFILES_DIR / "rig-mock.toml", path)
    return path


def test_a_change_keeps_every_comment_and_other_line(profile: Path) -> None:
    before = profile.read_text(encoding="utf-8").splitlines()
    edit = ProfileEdit.open(profile)
    edit.set("encoder", "angle_offset_rad", 0.0123456789)  # its own comment stays
    edit.set("encoder", "direction", -1, comment="rig calibrate encoder")
    assert edit.changes == [("encoder.angle_offset_rad", 0.0, 0.0123456789),
                            ("encoder.direction", 1, -1)]
    diff = edit.diff()
    lines = diff.splitlines()[2:]  # after the ---/+++ header
    assert sum(ln.startswith("+") for ln in lines) == sum(ln.startswith("-") for ln in lines) == 2
    edit.write()
    after = profile.read_text(encoding="utf-8").splitlines()
    assert len(after) == len(before)
    changed = [(a, b) for a, b in zip(before, after, strict=True) if a != b]
    assert len(changed) == 2
    assert changed[0][1].startswith("angle_offset_rad = 0.0123456789")
    assert "# gamma = 0 at the saturation singularity" in changed[0][1]
    assert changed[1][1].startswith("direction = -1") and "rig calibrate encoder" in changed[1][1]
    assert load_rig(str(profile))[0].encoder.angle_offset_rad == pytest.approx(0.0123456789)


def test_a_new_section_goes_at_the_end_with_its_comment(profile: Path) -> None:
    edit = ProfileEdit.open(profile)
    edit.set("zz_new.inner", "x", 1.5)
    text = edit.text()
    assert text.rstrip().endswith("x = 1.5")
    assert "[zz_new.inner]" in text
    with pytest.raises(ConfigError, match=r"unknown key .*zz_new.*nothing written"):
        edit.write()  # the rig profile has no such section: refused, nothing written
    assert "zz_new" not in profile.read_text(encoding="utf-8")


def test_a_file_changed_on_disk_is_not_overwritten(profile: Path) -> None:
    edit = ProfileEdit.open(profile)
    edit.set("encoder", "angle_offset_rad", 0.5)
    profile.write_text(profile.read_text(encoding="utf-8") + "\n# edited elsewhere\n",
                       encoding="utf-8")
    with pytest.raises(ConfigError, match="changed on disk since it was read; nothing written"):
        edit.write()
    assert "# edited elsewhere" in profile.read_text(encoding="utf-8")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes read-only files")
def test_a_read_only_profile_is_one_line(profile: Path) -> None:
    edit = ProfileEdit.open(profile)
    edit.set("encoder", "angle_offset_rad", 0.5)
    profile.parent.chmod(0o555)
    profile.chmod(0o444)
    try:
        with pytest.raises(ConfigError, match=r"read-only\); nothing written"):
            edit.write()
    finally:
        profile.parent.chmod(0o755)
        profile.chmod(0o644)


def test_a_read_only_folder_is_refused_even_as_root(profile: Path, monkeypatch) -> None:
    edit = ProfileEdit.open(profile)
    edit.set("encoder", "angle_offset_rad", 0.5)
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if mode == os.W_OK
                        else real_access(p, mode))
    with pytest.raises(ConfigError, match="read-only"):
        edit.write()
    assert "0.5" not in profile.read_text(encoding="utf-8").split("angle_offset_rad")[1][:8]


def test_shipped_profiles_and_bad_values_are_refused(profile: Path) -> None:
    with pytest.raises(ConfigError, match="a shipped profile is not edited.*rig init"):
        ProfileEdit.open(PROFILES_DIR / "rig-mock.toml")
    edit = ProfileEdit.open(profile)
    with pytest.raises(ConfigError, match="not a finite number"):
        edit.set("encoder", "angle_offset_rad", float("nan"))
    with pytest.raises(ConfigError, match="cannot read"):
        ProfileEdit.open(profile.parent / "missing.toml")
