"""``rig sweep``: the plan and its validation, the runs on a pool (and Dask), resuming, the table.

Every run is a short lockstep run of the mock (``--duration 0.2``, the steady start), so the
values are deterministic; no test asserts a time.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from rig.cli import app
from rig.config import PROFILES_DIR
from rig.errors import ConfigError
from rig.sweep.cli import build_spec
from rig.sweep.execute import SweepResult, _executor, read_rows, run_sweep
from rig.sweep.spec import Job, SweepSpec, make_plan, parse_axis
from rig.sweep.warm import start_pool
from rig.sweep.worker import WORKER_PID, run_job
from rig.terminal import Terminal


def _drop(_line: str) -> None:
    """A console that prints nothing."""



def _spec(*sets: str, experiment: str = "pi", controller: str = "dsr",
          seeds: str | None = None, max_runs: int | None = None) -> SweepSpec:
    spec, _, _ = build_spec(experiment, controller=controller, sets=list(sets), seeds=seeds,
                            random_n=None, random_seed=None, steady_start=True, duration=0.2,
                            rig=None, max_runs=max_runs, keep=None)
    assert isinstance(spec, SweepSpec)
    return spec


# ------------------------------------------------------------------------------ the grid


def test_axis_forms() -> None:
    assert parse_axis("mock.plant.gimbal.coulomb_nm=0:0.3:7").values == pytest.approx(
        (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3))
    assert parse_axis("control.k_uns_tau=1e3,1e4,1e5").values == (1e3, 1e4, 1e5)
    assert parse_axis("control.k_uns_tau=1:100:3:log").values == pytest.approx((1, 10, 100))
    assert parse_axis("control.k_uns_tau=1,2.5").values == (1.0, 2.5)  # one column type
    a = parse_axis("control.k_uns_tau=1:5")
    assert a.values is None and (a.low, a.high) == (1.0, 5.0)


def test_plan_is_the_product_in_a_stable_order() -> None:
    spec = _spec("control.k_uns_tau=1,5", "mock.plant.gimbal.coulomb_nm=0,0.15",
                 controller="dsr,sw", seeds="2")
    plan = make_plan(spec)
    assert len(plan.jobs) == 2 * 2 * 2 * 2
    assert [j.index for j in plan.jobs] == list(range(16))
    first = plan.jobs[0]
    assert (first.controller, first.seed, first.values) == (
        "dsr", 0, {"control.k_uns_tau": 1, "mock.plant.gimbal.coulomb_nm": 0.0})
    assert make_plan(spec).jobs[7].values == plan.jobs[7].values
    assert spec.fingerprint() == _spec("control.k_uns_tau=1,5",
                                       "mock.plant.gimbal.coulomb_nm=0,0.15",
                                       controller="dsr,sw", seeds="2").fingerprint()


@pytest.mark.parametrize(("args", "expect"), [
    (["--set", "control.k_uns=1e3,1e4"], "unknown key gains.dsr.k_uns"),
    (["--set", "mock.plant.gimbal.coulomb_nm=-1,0.1"], "--set mock.plant.gimbal.coulomb_nm=-1"),
    (["--set", "mock.plant.gimbal.coulomb=0.1"], "unknown key backend.plant.gimbal.coulomb"),
    (["--set", "experiment.duration_s=0,1"], "experiment.duration_s"),
    (["--set", "control.k_uns_tau=0:1:0"], "an empty grid"),
    (["--set", "nothing.here=1"], "unknown key 'nothing.here'"),
    (["--set", "control.k_uns_tau=1:5"], "for --random N"),
    (["--set", "control.k_uns_tau=1,2,3", "--seeds", "10", "--max-runs", "20"],
     "30 runs"),
    (["--controller", "nope"], "--controller = 'nope'"),
    (["--controller", "tests.app.no_such_module:Law"], "tests.app.no_such_module"),
    (["--controller", "tests.app.plugin_laws:NoStep"], "NoStep"),
    (["--seeds", "0"], "no seeds"),
    (["--keep", "some"], "--keep = 'some'"),
    (["--set", "sim.asymmetry_rad=1"], "not for experiment 'pi'"),
])
def test_bad_input_is_one_line_and_exit_2_before_any_run(tmp_path: Path, args: list[str],
                                                          expect: str) -> None:
    out = tmp_path / "logs"
    result = CliRunner().invoke(app, ["sweep", "pi", "--controller", "dsr", "--steady-start",
                                      "--out", str(out), *args])
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert expect in lines[0], lines[0]
    assert "Traceback" not in result.output
    assert not out.exists()  # nothing ran, nothing was written


def test_a_backpack_value_out_of_range_names_the_key(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["sweep", "sim:backpack", "--set",
                                      "sim.asymmetry_rad=0,0.9", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "asymmetry_rad" in result.output and "0.9" in result.output


# ------------------------------------------------------------------------------ the runs


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SweepSpec, SweepResult]:
    """A sweep of four runs (two friction values, DSR and SW; ``--keep metrics``): its parent
    folder, its spec and its result; the resume test and the report test read the same one."""
    out = tmp_path_factory.mktemp("swept")
    spec = _spec("mock.plant.gimbal.coulomb_nm=0,0.15", controller="dsr,sw")
    return out, spec, run_sweep(make_plan(spec), out, Terminal(_drop), workers=2,
                                keep="metrics")


def test_sweep_runs_records_and_resumes(swept: tuple[Path, SweepSpec, SweepResult]) -> None:
    out, spec, res = swept
    lines: list[str] = []
    assert res.ran == 4 and not res.interrupted
    table = pq.read_table(res.folder / "sweep.parquet")
    names = table.column_names
    assert names[:5] == ["index", "experiment", "controller", "seed",
                         "mock.plant.gimbal.coulomb_nm"]
    for col in ("outcome", "reason", "run_dir", "wall_s", "cpu_s", "escape_time_50_s",
                "rms_error_nm"):
        assert col in names
    rows = table.to_pylist()
    assert all(r["cpu_s"] > 0 for r in rows)
    assert [r["outcome"] for r in rows] == ["completed"] * 4
    assert [r["controller"] for r in rows] == ["dsr", "sw", "dsr", "sw"]
    assert [r["mock.plant.gimbal.coulomb_nm"] for r in rows] == [0.0, 0.0, 0.15, 0.15]
    # --keep metrics: the manifest (with the steady start and the swept value) and the events.
    run_dir = res.folder / rows[2]["run_dir"]
    assert sorted(p.name for p in run_dir.iterdir()) == ["events.jsonl", "manifest.json"]
    manifest = json.loads((run_dir / "manifest.json").read_text())
    backend = manifest["profiles"]["rig"]["values"]["backend"]
    assert backend["steady_start"] is True
    assert backend["plant"]["gimbal"]["coulomb_nm"] == 0.15
    assert manifest["rotor_at_end"]["state"] == "simulated"
    assert manifest["metrics"]["rms_error_nm"] == rows[2]["rms_error_nm"]
    # An interrupted sweep: two rows lost (and a line cut short by a kill). The same sweep
    # again runs only those two.
    log = res.folder / "rows.jsonl"
    kept = log.read_text().splitlines()
    lost = {json.loads(line)["index"] for line in kept[2:]}
    log.write_text("\n".join(kept[:2]) + '\n{"index": 3, "outc')
    again = run_sweep(make_plan(spec), out, Terminal(lines.append), workers=2,
                      keep="metrics")
    assert again.folder == res.folder
    assert (again.resumed, again.ran) == (2, 2)
    assert set(read_rows(res.folder)) == {0, 1, 2, 3}
    rows2 = pq.read_table(again.folder / "sweep.parquet").to_pylist()
    assert [r["index"] for r in rows2] == [0, 1, 2, 3]
    # Same seed, same run: the rerun points give the same values.
    for i in lost:
        assert rows2[i]["rms_error_nm"] == rows[i]["rms_error_nm"]
    assert any("resuming" in ln for ln in lines)
    # Once done, nothing runs.
    assert run_sweep(make_plan(spec), out, Terminal(lines.append), workers=1).ran == 0


def _worker_state() -> dict[str, Any]:
    """What a pool worker had before its first job (run in the worker)."""
    return {"preloaded": "rig.sweep.preload" in sys.modules,
            "runner": "rig.experiments.runner" in sys.modules, "ppid": os.getppid()}


def test_the_local_pool_forks_warm_workers_from_one_forkserver() -> None:
    # The workers are forked from a forkserver that imported the run path once (it ran
    # rig.sweep.preload), not spawned to import it each: they are not this process's children.
    executor, client = _executor(2, None)
    assert client is None
    with executor:
        states = [f.result() for f in [executor.submit(_worker_state) for _ in range(4)]]
    assert all(s["preloaded"] and s["runner"] for s in states)
    assert {s["ppid"] for s in states} != {os.getpid()}
    assert len({s["ppid"] for s in states}) == 1  # one forkserver for every worker


def test_start_pool_starts_the_forkserver_the_sweeps_workers_are_forked_from() -> None:
    # `rig sweep` starts it before it validates the points, so that its imports overlap them.
    from multiprocessing import forkserver

    start_pool()
    pid = forkserver._forkserver._forkserver_pid  # type: ignore[attr-defined]
    assert pid is not None
    start_pool()  # idempotent: the same forkserver
    assert forkserver._forkserver._forkserver_pid == pid  # type: ignore[attr-defined]
    executor, _ = _executor(1, None)
    with executor:
        state = executor.submit(_worker_state).result()
    assert state["ppid"] == pid
    assert state["preloaded"]


def test_a_failing_run_is_recorded_and_the_sweep_goes_on(tmp_path: Path) -> None:
    # The drive arms after 5 s, the run's arming limit is 2 s: that run aborts (its safe
    # stop); the other point completes.
    spec = _spec("mock.odrive.arm_delay_s=0.01,5")
    res = run_sweep(make_plan(spec), tmp_path, Terminal(_drop), workers=2)
    rows = pq.read_table(res.folder / "sweep.parquet").to_pylist()
    assert [r["outcome"] for r in rows] == ["completed", "aborted"]
    assert "not armed" in rows[1]["reason"]
    # A run that cannot even be built (a value no plan would let through) is "failed".
    plan = make_plan(_spec())
    bad = Job(0, plan.jobs[0].target, "dsr", None, {"mock.plant.gimbal.coulomb_nm": -1.0})
    row = run_job(bad, tmp_path / "direct", steady_start=True, duration_s=0.2, keep="all")
    assert row["outcome"] == "failed"
    assert "coulomb_nm" in row["reason"]


def _pool_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate()
            if type(t).__name__ == "_ExecutorManagerThread" and t.is_alive()]


def test_a_worker_that_dies_fails_its_run_only_and_the_sweep_goes_on(tmp_path: Path) -> None:
    # The plugin law SIGKILLs its worker: the pool breaks, and fails every run on it. That run
    # is failed with the dead worker's reason; the DSR run in flight beside it (or done before
    # the break: which, depends on the machine) runs again on a new pool and completes. The
    # broken pool's other worker ignores the SIGTERM the pool sends it (a sweep's workers do):
    # the sweep kills it, so that nothing of that pool is left waiting (its manager thread
    # would wait for it for ever, and the interpreter's exit with it).
    before = set(_pool_threads())
    spec = _spec("mock.plant.gimbal.coulomb_nm=0.1",
                 controller="tests.app.plugin_laws:KillsItsProcess,dsr")
    res = run_sweep(make_plan(spec), tmp_path, Terminal(_drop), workers=2)
    rows = pq.read_table(res.folder / "sweep.parquet").to_pylist()
    assert [(r["index"], r["controller"]) for r in rows] == [
        (0, "tests.app.plugin_laws:KillsItsProcess"), (1, "dsr")]
    for r in rows:
        if r["controller"] == "dsr":
            assert r["outcome"] == "completed", r["reason"]
        else:
            assert r["outcome"] == "failed"
            assert re.fullmatch(r"its worker process \(pid \d+\) ended: killed by SIGKILL "
                                r"\(the kernel's out-of-memory killer sends it\)",
                                r["reason"]), r["reason"]
    assert not list((res.folder / "runs").glob(f"*/{WORKER_PID}"))  # the runs' markers
    for t in set(_pool_threads()) - before:
        t.join(60.0)
        assert not t.is_alive(), "a broken pool still waits for its workers"


def test_sweep_on_a_dask_local_cluster(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    spec = _spec("control.k_uns_tau=1,5")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        res = run_sweep(make_plan(spec), tmp_path, Terminal(_drop),
                        dask=cluster.scheduler_address)
    rows = pq.read_table(res.folder / "sweep.parquet").to_pylist()
    assert [r["outcome"] for r in rows] == ["completed", "completed"]
    # DSR's escape term: with k_uns_tau = 5 it escapes (10 %) at 0.14 s, within the 0.2 s
    # profile; with 1 it takes 0.6 s.
    assert rows[1]["escape_time_10_s"] is not None and rows[1]["escape_time_10_s"] < 0.2
    assert rows[0]["escape_time_10_s"] is None


def test_sweep_report_draws_each_key(swept: tuple[Path, SweepSpec, SweepResult]) -> None:
    _, _, res = swept
    result = CliRunner().invoke(app, ["report", str(res.folder)])
    assert result.exit_code == 0, result.output
    assert (res.folder / "sweep_mock.plant.gimbal.coulomb_nm.png").stat().st_size > 10_000
    md = (res.folder / "sweep.md").read_text()
    assert "| pi | 0 | dsr | 1 |" in md and "| pi | 0.15 | sw | 1 |" in md
    again = CliRunner().invoke(app, ["report", str(res.folder)])
    assert again.exit_code != 0 and "--force" in again.output


def test_backpack_target(tmp_path: Path) -> None:
    spec, _, _ = build_spec("sim:backpack", controller="sw-wie,dsr",
                            sets=["sim.asymmetry_rad=0,1e-6"], seeds=None, random_n=None,
                            random_seed=None, steady_start=None, duration=0.05, rig=None,
                            max_runs=None, keep="metrics")
    res = run_sweep(make_plan(spec), tmp_path, Terminal(_drop), workers=1, keep="metrics")
    rows = pq.read_table(res.folder / "sweep.parquet").to_pylist()
    assert [(r["controller"], r["sim.asymmetry_rad"]) for r in rows] == [
        ("sw-wie", 0.0), ("dsr", 0.0), ("sw-wie", 1e-6), ("dsr", 1e-6)]
    assert all(r["outcome"] == "completed" for r in rows)
    assert all(r["peak_u_nm"] is not None for r in rows)


@pytest.mark.parametrize("path", sorted(PROFILES_DIR.glob("sweep-*.toml")),
                         ids=lambda p: p.stem)
def test_shipped_sweep_profiles_plan(path: Path) -> None:
    spec, keep, description = build_spec(str(path), controller=None, sets=[], seeds=None,
                                         random_n=None, random_seed=None, steady_start=None,
                                         duration=None, rig=None, max_runs=None, keep=None)
    assert description
    plan = make_plan(spec)
    assert len(plan.jobs) >= 8
    assert keep in ("all", "metrics")


def test_the_plan_refuses_a_hardware_rig(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="runs on the mock"):
        make_plan(SweepSpec(targets=("pi",), rig="rig", controllers=("dsr",)))


def test_a_plugin_law_is_swept_like_a_built_in() -> None:
    spec = _spec("mock.plant.gimbal.coulomb_nm=0,0.15",
                 controller="dsr,tests.app.plugin_laws:GreedyLaw")
    assert spec.controllers == ("dsr", "tests.app.plugin_laws:GreedyLaw")


def test_keep_metrics_writes_only_what_the_metrics_need(tmp_path: Path) -> None:
    # --keep metrics: the run writes no rerun recording, no traffic logs and no Parquet table
    # (the sweep would delete them); its table (the Arrow stream) and metrics are a full run's,
    # value for value.
    from rig.experiments.runner import run_one
    from rig.telemetry.run_folder import load_run

    job = make_plan(_spec("mock.plant.gimbal.coulomb_nm=0.15")).jobs[0]
    tables, metrics = [], []
    for keep in ("all", "metrics"):
        req = job.target.build(job.values, job.controller, job.seed, steady_start=True,
                               duration_s=0.2, out=tmp_path / keep, label=job.label())
        req = dataclasses.replace(req, keep=keep)
        res = run_one(req, job.controller, _drop)
        assert res.outcome == "completed"
        names = {p.name for p in res.run_dir.iterdir()}
        if keep == "all":
            assert {"recording.rrd", "can.asc", "serial.log"} <= names
        else:
            assert names == {"manifest.json", "events.jsonl", "telemetry.arrows"}
        assert json.loads((res.run_dir / "manifest.json").read_text())["keep"] == keep
        tables.append(load_run(res.run_dir).columns)
        metrics.append(res.metrics)
    assert list(tables[0]) == list(tables[1])
    for name, col in tables[0].items():  # bit for bit (NaN where NaN)
        np.testing.assert_array_equal(col, tables[1][name])
    assert json.dumps(metrics[0]) == json.dumps(metrics[1])
