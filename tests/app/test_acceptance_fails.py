"""The hardware acceptance tests can fail: on a mock rig with the faults they look for, they do.

A mock whose ODrive has no watchdog, whose VESC has no command timeout and whose encoder is
mounted the other way round fails exactly the three checks that find those (the others pass).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from rig.config.finding import PROFILES_DIR

ROOT = Path(__file__).resolve().parents[2]


def test_the_checklist_finds_a_missing_watchdog_timeout_and_a_flipped_encoder(
        tmp_path: Path) -> None:
    text = (PROFILES_DIR / "rig-mock.toml").read_text(encoding="utf-8")
    broken = tmp_path / "rig-broken.toml"
    broken.write_text(text + "\n[backend.odrive]\nwatchdog_timeout_s = 0.0\n"
                      "[backend.vesc]\ntimeout_ms = 0\n"
                      "[backend.encoder_mount]\ndirection = -1\n", encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", "0",
         "--rig", str(broken),
         "-k", "watchdog or coast or jog or firmware", str(ROOT / "tests" / "hardware")],
        capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600, check=False)
    out = proc.stdout
    assert proc.returncode == 1, out
    failed = sorted(line.split("::")[1].split(" ")[0] for line in out.splitlines()
                    if line.startswith("FAILED"))
    assert failed == ["test_drive_watchdog_disarms_when_setpoints_stop",
                      "test_encoder_and_drive_agree_on_a_jog",
                      "test_esc_timeout_lets_the_rotor_coast"], out
    assert "1 passed" in out  # each device still answers with its firmware
