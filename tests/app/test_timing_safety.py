"""The fault matrix under the ``typical`` link timing: the safety checks still see stale samples.

With timed links (rig.mock.timing) a frame or a reply reaches the host up to a few ticks later
than in the ``ideal`` mock, so a fault is seen later by at most the link's delay; the rows of
``tests/app/test_safety.py`` must still stop safely with the same reason, within the ideal bound
plus that delay. Lost frames (one in 10⁴ at ``typical``) and the USB frames' jitter must not
stop a run on their own.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rig.experiments.runner import RunRequest, run_one
from tests.app.test_safety import (
    _assert_safe_stop,
    _detect_ticks,
    _table,
    assert_ended_at_the_coast_limit,
    short_safe_stop,
)

ROOT = Path(__file__).resolve().parents[2]


def _profile(tmp_path: Path, timing: str) -> Path:
    text = (ROOT / "profiles" / "rig-mock.toml").read_text(encoding="utf-8")
    text = text.replace('\ntiming = "ideal"', '\n# timing = "ideal"', 1)  # the table replaces it
    path = tmp_path / f"rig-mock-{timing}.toml"
    path.write_text(text + f'\n[backend.timing]\npreset = "{timing}"\n', encoding="utf-8")
    return path


def _request(tmp_path: Path, timing: str, faults: list[str],
             experiment: str = "pi") -> RunRequest:
    return RunRequest.from_cli(
        experiment=experiment, controller="dsr", rig=str(_profile(tmp_path, timing)),
        backend=None, lockstep=True, duration=None, seed=0, out=tmp_path / "runs", view=False,
        serve=False, bind="127.0.0.1", faults=faults,
    )


# (fault, reason contains, detection bound in ticks: the ideal bound + the link's delay)
# At typical the CAN link delivers within a tick and a USB frame (2 ticks), a serial reply
# within 2.3 + 2 + 1 ms of its request (3 ticks at 500 Hz). An axis error or a disarm shows in
# the heartbeat, every 100 ms (50 ticks): in the ideal mock a heartbeat falls due on the very
# tick of the fault (its clock is the loop's, and the fault is at a whole 100 ms), on the drive's
# own clock it can come up to a period later, as on the rig.
TYPICAL = [
    ("encoder-missing@16", "encoder: 10 consecutive failed reads", 10 + 2),
    ("odrive-error@16", "drive: axis error DRV_FAULT", 50 + 2),
    ("odrive-disarm@16", "drive: axis left closed-loop control", 50 + 2),
    ("can-drop@16+1", "drive: encoder estimates stale", 5 + 2),
    ("vesc-fault@16:2", "ESC: fault UNDER_VOLTAGE", 27 + 3),
]


@pytest.mark.parametrize(("fault", "reason", "bound"), TYPICAL, ids=[r[0] for r in TYPICAL])
def test_fault_matrix_at_typical_timing(tmp_path: Path, fault: str, reason: str,
                                        bound: int) -> None:
    req = _request(tmp_path, "typical", [fault])
    coasts = fault.startswith("vesc-fault")  # the rotor coasts: a shorter safe stop (test_safety)
    if coasts:
        req = short_safe_stop(req)
    r = run_one(req, "dsr", echo=lambda s: None)
    assert r.reason is not None and reason in r.reason, r.reason
    m = _assert_safe_stop(r)
    assert 0 <= _detect_ticks(m) <= bound, (fault, _detect_ticks(m))
    if coasts:
        assert_ended_at_the_coast_limit(m)


def test_a_typical_run_completes_and_its_ages_show_the_usb_frames(tmp_path: Path) -> None:
    r = run_one(_request(tmp_path, "typical", [], "pi-half"), "dsr", echo=lambda s: None)
    assert r.outcome == "completed", r.reason
    cols = _table(r.run_dir)
    prof = np.isfinite(cols["t_profile"])
    age = cols["age_drive_s"][prof]
    # Delivered in USB frames, not at the tick: the drive's age at the read varies (the ideal
    # mock's is exactly 0 at every tick), and stays inside the stale limit (6 ms).
    assert np.ptp(age) > 0.0005 and np.max(age) < 0.006
    # The serial devices' ages count from the requests their replies answer: the encoder's γ
    # is read a tick after its request (the reply within the tick: 18 µs + a USB frame), the
    # ESC's Ω at least the VESC's 2.3 ms turnaround and transfer after its poll (the reply is
    # read one or two ticks later: the first read after a reply shows 4 or 6 ms, never the
    # receive time's 0).
    enc = cols["age_encoder_s"][prof]
    np.testing.assert_allclose(enc, 0.002, atol=1e-9)
    esc = cols["age_esc_s"][prof]
    fresh = esc[1:][np.diff(esc) < 0]  # the first read after each new reply
    assert fresh.size > 100 and np.min(fresh) >= 0.0023, np.unique(np.round(fresh, 4))
    manifest = json.loads((r.run_dir / "manifest.json").read_text())
    assert manifest["outcome"] == "completed"
