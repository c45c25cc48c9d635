from __future__ import annotations

import json
import re

import matplotlib.image as mpimg
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from rig.telemetry.errors import RunFolderError
from rig.telemetry.report import angle_label, write_report
from rig.telemetry.run_folder import METRIC_KEYS, load_run

from ._support import write_run


def _table_values(md: str) -> dict[str, list[str]]:
    rows = {}
    for line in md.splitlines():
        m = re.match(r"\| `(\w+)` \|[^|]*\|(?:[^|\\]|\\\|)*\|(.*)\|$", line)
        if m and m.group(1) in METRIC_KEYS:
            rows[m.group(1)] = [c.strip() for c in m.group(2).split("|")]
    return rows


def test_report_on_two_start_angles(runs_pi, tmp_path):
    sw_half = write_run(tmp_path / "sw_half", controller="sw", start_angle_rad=np.pi / 2,
                        metrics={"overshoot_rad": 0.61, "gamma_dot_sign_changes_last_s": 6})
    dsr_half = write_run(tmp_path / "dsr_half", controller="dsr", start_angle_rad=np.pi / 2,
                         escape=False, metrics={"overshoot_rad": 0.0123,
                                                "gamma_dot_sign_changes_last_s": 0})
    runs = [*runs_pi, sw_half, dsr_half]
    out = tmp_path / "report"
    paths = write_report(runs, out)
    figs = [p for p in paths if p.suffix == ".png"]
    assert [p.name for p in figs] == ["report_start_3.1416.png", "report_start_1.5708.png"]
    images = [mpimg.imread(p) for p in figs]
    for p, img in zip(figs, images, strict=True):
        assert img.shape[:2] == (int(10.5 * 150), 7 * 150)  # 7 x 10.5 in at 150 dpi
        assert p.stat().st_size > 50_000
        assert np.std(img[..., :3]) > 0.05  # not blank
    assert images[0].shape == images[1].shape and not np.array_equal(images[0], images[1])

    md = (out / "report.md").read_text(encoding="utf-8")
    assert "![report_start_3.1416](report_start_3.1416.png)" in md
    values = _table_values(md)
    for j, run_dir in enumerate(runs):
        metrics = load_run(run_dir).metrics
        for key in METRIC_KEYS:
            cell = values[key][j]
            want = metrics.get(key)
            if want is None:
                assert cell == "–", (key, cell)
            else:
                assert float(cell) == pytest.approx(want, rel=1e-5), (key, cell, want)


def test_a_report_goes_next_to_its_runs_named_after_them_and_is_never_overwritten(tmp_path):
    logs = tmp_path / "logs"
    sw = write_run(logs / "20260101T120000Z_pi-half_sw", controller="sw",
                   start_angle_rad=np.pi / 2, experiment="pi-half")
    dsr = write_run(logs / "20260101T120140Z_pi-half_dsr", controller="dsr",
                    start_angle_rad=np.pi / 2, experiment="pi-half", escape=False)
    a = write_report([sw])
    b = write_report([sw, dsr], formats=["svg", "pdf"])
    assert a[0].parent == logs / "report_20260101T120000Z_pi-half_sw"
    assert b[0].parent == logs / "report_20260101T120000Z-120140Z_pi-half_sw+dsr"
    assert [p.name for p in b] == ["report_pi-half.png", "report_pi-half.svg",
                                   "report_pi-half.pdf", "report.md"]
    assert b[1].read_text(encoding="utf-8").lstrip().startswith("<?xml")
    assert b[2].read_bytes().startswith(b"%PDF")
    img_a, img_b = mpimg.imread(a[0]), mpimg.imread(b[0])
    assert img_a.shape == img_b.shape
    assert np.mean(np.abs(img_a - img_b)) > 1e-3  # the second run is drawn too
    before = b[-1].read_text(encoding="utf-8")
    with pytest.raises(RunFolderError, match="holds a report already; --force"):
        write_report([sw, dsr])
    assert b[-1].read_text(encoding="utf-8") == before
    again = write_report([sw, dsr], force=True)
    assert again[-1] == b[-1]
    with pytest.raises(RunFolderError, match="figure format 'eps'"):
        write_report([sw], tmp_path / "x", formats=["eps"])


def test_the_table_gives_units_meanings_and_lockstep_lateness_as_n_a(tmp_path):
    run = write_run(tmp_path / "r", controller="dsr", start_angle_rad=np.pi, experiment="pi",
                    metrics={"late_p99_s": 0.0, "rms_error_nm": 6.4, "rms_error_axial_nm": 1.0,
                             "mystery_j": 2.0}, manifest_extra={"clock": "lockstep"})
    md = write_report([run], tmp_path / "out")[-1].read_text(encoding="utf-8")
    assert ("| `rms_error_nm` | N m | RMS of M_ref − M̂ in the command direction over the "
            "profile | 6.4 |") in md
    assert "| `late_p99_s` | s | tick lateness, 99th percentile | n/a (lockstep) |" in md
    assert "| `rms_error_axial_nm` | N m | RMS of abs(P (M_ref − M)) over the profile" in md
    assert "| `mystery_j` | J |  | 2 |" in md


def test_report_from_a_killed_run_without_manifest_or_parquet(runs_pi, tmp_path):
    sw, _ = runs_pi
    (sw / "telemetry.parquet").unlink()
    (sw / "manifest.json").unlink()
    paths = write_report([sw], tmp_path / "out")
    assert paths[0].name == "report_start_unknown.png"
    assert "unknown" in paths[-1].read_text(encoding="utf-8")


def test_report_needs_runs(tmp_path):
    with pytest.raises(RunFolderError):
        write_report([])
    with pytest.raises(RunFolderError):
        write_report([tmp_path / "nope"])


@pytest.mark.parametrize(
    ("angle", "text", "ascii_"),
    [(np.pi, "π rad", "pi"), (np.pi / 2, "π/2 rad", "pi-2"), (3 * np.pi / 2, "3π/2 rad", "3pi-2"),
     (0.0, "0 rad", "0"), (1.2345, "1.234 rad", "1.234rad"), (None, "an unknown angle", "unknown")],
)  # fmt: skip
def test_angle_labels(angle, text, ascii_):
    assert angle_label(angle) == text
    assert angle_label(angle, ascii_only=True) == ascii_


def test_report_leaves_unreadable_runs_out_with_one_line_each(runs_pi, tmp_path):
    sw, dsr = runs_pi
    strings = write_run(tmp_path / "strings", controller="sr", start_angle_rad=np.pi)
    table = pq.read_table(strings / "telemetry.parquet")
    pq.write_table(table.set_column(0, "t", pa.array([str(i) for i in range(table.num_rows)])),
                   strings / "telemetry.parquet")
    (strings / "telemetry.arrows").unlink()
    (sw / "manifest.json").write_bytes(b"\xff")  # the telemetry is fine: kept without it
    m = json.loads((dsr / "manifest.json").read_text())
    m["metrics"]["rms_error_nm"] = "3.14"
    (dsr / "manifest.json").write_text(json.dumps(m))
    notes: list[str] = []
    paths = write_report([sw, strings, dsr, tmp_path / "nope"], tmp_path / "out",
                         echo=notes.append)
    assert notes == [
        f"{sw}/manifest.json is not UTF-8: byte 0xff at offset 0; {sw} reported without its "
        "manifest",
        f"left out {strings}: {strings}/telemetry.parquet: column 't' holds string, not "
        "numbers: a damaged run",
        f'{dsr}: manifest.json: metrics.rms_error_nm is "3.14", not a number; those values are '
        "left out",
        f"left out {tmp_path / 'nope'}: {tmp_path / 'nope'}: no such run folder",
    ]
    assert [p.name for p in paths] == ["report_start_3.1416.png", "report_start_unknown.png",
                                       "report.md"]
    md = paths[-1].read_text(encoding="utf-8")
    assert f"| quantity | unit | meaning | `{sw.name}` | `{dsr.name}` |" in md
    assert _table_values(md)["rms_error_nm"] == ["–", "–"]
    assert "## Runs left out or damaged" in md and "column 't' holds string" in md


def test_report_fails_with_one_line_when_no_run_is_usable(tmp_path):
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "manifest.json").write_text("{}")
    with pytest.raises(RunFolderError) as info:
        write_report([tmp_path / "a", tmp_path / "b"])
    assert str(info.value) == (
        f"none of the 2 run folders can be reported: {tmp_path / 'a'}: no telemetry.parquet or "
        f"telemetry.arrows: not a run folder?; {tmp_path / 'b'}: no telemetry.parquet or "
        "telemetry.arrows: not a run folder?")
    assert "\n" not in str(info.value)
    assert not (tmp_path / "report").exists()
