"""Acceptance: the paper's pi and pi/2 experiments on the mock backend, lockstep, SW against DSR.

Each run goes the whole way (preflight, arm, move, spin-up, profile, arrest, spin-down) through
the real drivers, the virtual CAN bus, the ptys and the device simulators.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import can
import numpy as np
import pyarrow.parquet as pq
import pytest

from rig.experiments.runner import RunRequest, RunResult, run_request
from rig.experiments.session import Phase

U_MAX = 10.0
P_MAX = 150.0


def _run(out: Path, experiment: str, controller: str | None = None, seed: int = 0,
         faults: list[str] | None = None) -> list[RunResult]:
    req = RunRequest.from_cli(
        experiment=experiment, controller=controller, rig="mock", backend=None, lockstep=True,
        duration=None, seed=seed, out=out, view=False, serve=False, bind="127.0.0.1",
        faults=faults or [],
    )
    return run_request(req, echo=lambda s: None)


def _profile(run_dir: Path) -> dict[str, np.ndarray]:
    table = pq.read_table(run_dir / "telemetry.parquet").to_pydict()
    cols = {k: np.asarray(v, dtype=float) for k, v in table.items()}
    sel = cols["phase"] == float(Phase.PROFILE)
    return {k: v[sel] for k, v in cols.items()}


def _wrap(x: np.ndarray) -> np.ndarray:
    return (x + math.pi) % (2 * math.pi) - math.pi


@pytest.fixture(scope="module")
def runs(reference_runs: dict[str, RunResult]) -> dict[str, RunResult]:
    """The π and π/2 runs of SW and DSR (shared with the same-values test: tests/app/conftest)."""
    return {k: reference_runs[k] for k in ("pi/sw", "pi/dsr", "pi-half/sw", "pi-half/dsr")}


def test_every_run_completed(runs: dict[str, RunResult]) -> None:
    for key, r in runs.items():
        assert r.outcome == "completed", (key, r.reason)
        assert r.run_dir.name.endswith(key.replace("/", "_"))


def test_pi_sw_stays_locked(runs: dict[str, RunResult]) -> None:
    p = _profile(runs["pi/sw"].run_dir)
    assert np.max(np.abs(p["M_est"])) < 0.5  # the moment stays near zero: locked
    assert np.max(np.abs(_wrap(p["gamma"] - math.pi))) < 0.05
    assert runs["pi/sw"].metrics["escape_time_10_s"] is None


def test_pi_dsr_escapes_and_tracks(runs: dict[str, RunResult]) -> None:
    m = runs["pi/dsr"].metrics
    assert m["escape_time_50_s"] is not None and m["escape_time_50_s"] < 0.5
    p = _profile(runs["pi/dsr"].run_dir)
    window = (p["t_profile"] > 0.5) & (p["t_profile"] < 1.5)
    assert np.mean(p["M_est"][window]) > 9.0  # tracks 10 N m after the escape
    # ... and, with all the momentum used, ends near saturation at rest.
    assert abs(_wrap(p["gamma"])[-1]) < 0.15
    assert abs(p["gamma_dot"][-1]) < 0.1


def test_pi_half_dsr_comes_to_rest_without_passing(runs: dict[str, RunResult]) -> None:
    p = _profile(runs["pi-half/dsr"].run_dir)
    g = _wrap(p["gamma"])
    assert np.min(np.abs(g)) < 0.15  # arrives at saturation ...
    assert np.all(g > 0)  # ... from the positive side and never passes it
    last = p["t_profile"] > p["t_profile"][-1] - 1.0
    assert np.max(np.abs(p["gamma_dot"][last])) < 0.1  # at rest
    assert runs["pi-half/dsr"].metrics["gamma_dot_sign_changes_last_s"] == 0


def test_pi_half_sw_overshoots_and_swings(runs: dict[str, RunResult]) -> None:
    m = runs["pi-half/sw"].metrics
    assert m["t_saturation_s"] is not None
    assert m["overshoot_rad"] is not None and m["overshoot_rad"] > 0.05
    assert m["gamma_dot_sign_changes_last_s"] >= 3
    p = _profile(runs["pi-half/sw"].run_dir)
    assert np.min(_wrap(p["gamma"])) < -0.05  # went past saturation


def test_limits_respected_in_every_phase(runs: dict[str, RunResult]) -> None:
    for key, r in runs.items():
        table = pq.read_table(r.run_dir / "telemetry.parquet").to_pydict()
        u_cmd = np.asarray(table["u_cmd"], dtype=float)
        gd = np.asarray(table["gamma_dot"], dtype=float)
        u_est = np.asarray(table["u_est"], dtype=float)
        assert np.nanmax(np.abs(u_cmd)) <= U_MAX + 1e-9, key
        assert np.nanmax(np.abs(u_cmd * gd)) <= P_MAX + 1e-6, key
        assert np.nanmax(np.abs(u_est)) <= U_MAX * 1.05, key  # estimate: filtered, noisy


def test_run_folders_complete(runs: dict[str, RunResult]) -> None:
    for r in runs.values():
        names = {p.name for p in r.run_dir.iterdir()}
        assert {"manifest.json", "telemetry.parquet", "telemetry.arrows", "can.asc",
                "serial.log", "recording.rrd"} <= names
        m = json.loads((r.run_dir / "manifest.json").read_text())
        assert m["outcome"] == "completed"
        assert m["backend"] == "mock" and m["clock"] == "lockstep"
        assert m["profiles"]["rig"]["values"]["limits"]["u_max_nm"] == U_MAX
        assert m["packages"]["numpy"] != "not installed"
        assert m["metrics"] == r.metrics
        table = pq.read_table(r.run_dir / "telemetry.parquet")
        for col in ("t", "M_ref", "M_est", "gamma", "gamma_dot", "gamma_dot_ref", "u_est",
                    "p_est", "u_meas", "Omega", "delta_O", "delta_sat", "delta_uns",
                    "tick_late_s", "tick_compute_s"):
            assert col in table.column_names
        ticks = np.asarray(table.column("tick").to_pylist())
        np.testing.assert_array_equal(ticks, np.arange(ticks.size))  # one row per tick


def test_can_log_replays(runs: dict[str, RunResult]) -> None:
    r = runs["pi/dsr"]
    frames = list(can.LogReader(str(r.run_dir / "can.asc")))
    ids = {f.arbitration_id for f in frames}
    assert 0x00E in ids  # Set_Input_Torque, node 0, every tick
    assert 0x009 in ids and 0x001 in ids  # encoder estimates and heartbeat
    n_torque = sum(1 for f in frames if f.arbitration_id == 0x00E)
    table = pq.read_table(r.run_dir / "telemetry.parquet")
    assert n_torque >= table.num_rows  # one setpoint per tick (plus those sent while arming)
    serial = (r.run_dir / "serial.log").read_text().splitlines()
    assert any(" esc tx 02 " in ln for ln in serial) and any(" encoder rx " in ln for ln in serial)


def _same(x: Path, y: Path) -> bool:
    a = pq.read_table(x / "telemetry.parquet").to_pydict()
    b = pq.read_table(y / "telemetry.parquet").to_pydict()
    return a.keys() == b.keys() and all(
        np.array_equal(np.asarray(a[k], float), np.asarray(b[k], float), equal_nan=True)
        for k in a)


@pytest.fixture(scope="module")
def linked(tmp_path_factory: pytest.TempPathFactory) -> dict[str, RunResult]:
    """The reference run of ``pi/dsr`` (seed 0) again, through socket pairs and through ptys
    (``[backend] serial_link``); the reference run itself went through the in-process buffers."""
    out = tmp_path_factory.mktemp("links")
    runs = {}
    for link in ("socket", "pty"):
        req = RunRequest.from_cli(
            experiment="pi", controller="dsr", rig="mock", backend=None, lockstep=True,
            duration=None, seed=0, out=out / link, view=False, serve=False,
            bind="127.0.0.1", faults=[],
        )
        req.rig = req.rig.model_copy(
            update={"backend": req.rig.backend.model_copy(update={"serial_link": link})})
        runs[link] = run_request(req, echo=lambda s: None)[0]
    return runs


def test_lockstep_same_seed_same_log(tmp_path: Path, runs: dict[str, RunResult],
                                     linked: dict[str, RunResult]) -> None:
    # The same request again: the run through socket pairs (the serial link carries the same
    # bytes, next test), so the suite does not run pi/dsr a fourth time.
    again = linked["socket"]
    assert _same(runs["pi/dsr"].run_dir, again.run_dir)  # bit for bit, NaN where NaN
    other = _run(tmp_path, "pi", "dsr", seed=1)[0]
    assert not _same(runs["pi/dsr"].run_dir, other.run_dir)  # the seed drives the noise


def test_lockstep_logs_are_the_same_through_memory_sockets_and_ptys(
        runs: dict[str, RunResult], linked: dict[str, RunResult]) -> None:
    """The serial link (``[backend] serial_link``) carries the same bytes: the same run, bit for
    bit, with its serial log line for line, through the in-process buffers (``memory``, the
    lockstep default of ``auto``), socket pairs (real time's) and ptys."""
    memory = runs["pi/dsr"]
    a = pq.read_table(memory.run_dir / "telemetry.parquet").to_pydict()
    links = [json.loads((memory.run_dir / "manifest.json").read_text())["backend_details"]
             ["serial_link"]]
    for link in ("socket", "pty"):
        other = linked[link]
        assert other.outcome == "completed"
        b = pq.read_table(other.run_dir / "telemetry.parquet").to_pydict()
        assert a.keys() == b.keys()
        for k in a:
            assert np.array_equal(np.asarray(a[k], float), np.asarray(b[k], float),
                                  equal_nan=True), (link, k)
        assert ((memory.run_dir / "serial.log").read_text()
                == (other.run_dir / "serial.log").read_text()), link
        links.append(json.loads((other.run_dir / "manifest.json").read_text())
                     ["backend_details"]["serial_link"])
    assert links == ["memory", "socket", "pty"]


def test_cli_list_check_logs(runs: dict[str, RunResult]) -> None:
    from typer.testing import CliRunner

    from rig.cli import app

    r = CliRunner().invoke(app, ["list"])
    assert r.exit_code == 0
    for word in ("pi ", "pi-half", "sw ", "dsr ", "sr ", "sda ", "mock ", "backend=hardware"):
        assert word in r.output
    r = CliRunner().invoke(app, ["check"])
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    assert lines[0].startswith("backend: MOCK (no hardware)")  # never reads as real hardware
    rows = [ln for ln in lines[1:] if not ln.startswith("  ")]
    assert len(rows) >= 7 and all(ln.startswith("sim  ") for ln in rows), rows
    assert any("firmware version" in ln and "0.6.10" in ln for ln in rows)
    out = runs["pi/sw"].run_dir.parent
    r = CliRunner().invoke(app, ["logs", "--out", str(out)])
    assert r.exit_code == 0
    # The folder holds every reference run of tests/app/conftest (8 complete, 1 with a fault).
    assert sum("completed" in ln for ln in r.output.splitlines()) == 8
    assert runs["pi/dsr"].run_dir.name in r.output
