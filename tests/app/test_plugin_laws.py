"""Your own law (issue 22, section 1): found by entry point or ``module:Class``, its own
parameters validated and recorded, and the framework's limits around it.

The entry-point path is tested without installing anything: a temporary ``.dist-info`` folder on
``sys.path`` declares entry points in ``cmg_rig.laws`` (importlib.metadata finds it as it finds
an installed distribution). The laws are those of :mod:`tests.app.plugin_laws`.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from rig.cli import app
from rig.config import load_experiment
from rig.config.experiment import LAW_ENTRY_POINT_GROUP, plugin_law_names
from rig.control import TABLE_I_EXP, AllocationLaw, make_law, rig_geometry
from rig.control.plugins import (
    ENTRY_POINT_GROUP,
    LawProtocol,
    build_law,
    installed_laws,
    resolve_law,
)
from rig.errors import ConfigError
from rig.experiments.request import RunOptions
from rig.experiments.runner import RunRequest, RunResult, run_one
from rig.experiments.session import Phase

ROOT = Path(__file__).resolve().parents[2]
MOD = "tests.app.plugin_laws"


def _dist(site: Path, name: str, version: str, entry_points: dict[str, str]) -> None:
    """A distribution's metadata, as pip would install it, declaring ``cmg_rig.laws`` entries."""
    info = site / f"{name.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    lines = [f"[{ENTRY_POINT_GROUP}]", *(f"{k} = {v}" for k, v in entry_points.items())]
    (info / "entry_points.txt").write_text("\n".join(lines) + "\n")


@pytest.fixture
def plugins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Entry points ``greedy``, ``broken`` and ``dsr`` (shadowed by the built-in) installed."""
    site = tmp_path / "site"
    _dist(site, "fake-laws", "0.3", {"greedy": f"{MOD}:GreedyLaw",
                                     "broken": f"{MOD}:NoSuchClass",
                                     "dsr": f"{MOD}:GreedyLaw"})
    monkeypatch.syspath_prepend(str(site))
    return site


def _exp(tmp_path: Path, text: str = "", controllers: str = "['sw']") -> Path:
    path = tmp_path / "exp.toml"
    path.write_text(f"start_angle_rad = 3.141592653589793\ncontrollers = {controllers}\n{text}")
    return path


def _one_line_exit_2(args: list[str], expected: str, out: Path) -> str:
    r = CliRunner().invoke(app, ["run", "experiment", *args, "--out", str(out)])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1, r.output
    assert expected in lines[0], lines[0]
    assert "Traceback" not in r.output
    assert not out.exists() or not any(out.iterdir())  # no run folder
    return lines[0]


def _run(out: Path, controller: str, experiment: str = "pi", rig: str = "mock",
         duration: float = 1.0) -> RunResult:
    req = RunRequest.from_cli(
        experiment=experiment, controller=controller, rig=rig, backend=None, lockstep=True,
        duration=duration, seed=0, out=out, view=False, serve=False, bind="127.0.0.1",
        faults=[])
    return run_one(req, controller, echo=lambda s: None)


def _manifest(r: RunResult) -> dict[str, Any]:
    m = json.loads((r.run_dir / "manifest.json").read_text())
    assert isinstance(m, dict)
    return m


def _telemetry(r: RunResult) -> dict[str, np.ndarray[Any, Any]]:
    t = pq.read_table(r.run_dir / "telemetry.parquet").to_pydict()
    return {k: np.asarray(v, dtype=float) for k, v in t.items()}


# -- the protocol and the names ---------------------------------------------------------------


def test_the_built_in_laws_satisfy_the_protocol() -> None:
    law: LawProtocol = make_law("dsr", TABLE_I_EXP, rig_geometry())  # mypy checks the types
    assert isinstance(law, LawProtocol)
    spec = resolve_law("sw")
    assert spec.kind == "built-in" and spec.origin == "built-in" and spec.Params is None
    assert issubclass(spec.cls, AllocationLaw)


def test_config_and_control_name_the_same_group() -> None:
    assert LAW_ENTRY_POINT_GROUP == ENTRY_POINT_GROUP == "cmg_rig.laws"


def test_module_class_path() -> None:
    spec = resolve_law(f"{MOD}:RaisingLaw")
    assert spec.kind == "module" and spec.target == f"{MOD}:RaisingLaw"
    assert spec.Params is not None and spec.origin == f"module {MOD}"
    own = spec.Params()
    law = build_law(spec, TABLE_I_EXP, rig_geometry(), own, probe=True)
    assert law.N == 1
    assert spec.describe(own)["params"] == {"raise_at_s": 0.2, "label": "x"}


def test_entry_point_path(plugins: Path) -> None:
    spec = resolve_law("greedy")
    assert spec.kind == "entry-point" and spec.target == f"{MOD}:GreedyLaw"
    assert "fake-laws 0.3" in spec.origin and spec.description.startswith("Asks for 1000 N m")
    assert resolve_law("dsr").kind == "built-in"  # a built-in name is never a plugin's
    with pytest.raises(ConfigError, match=r"law 'broken' \(entry point 'broken' = "
                       r"tests.app.plugin_laws:NoSuchClass of fake-laws 0.3\): cannot be loaded"):
        resolve_law("broken")
    # (CI also has examples/custom-law installed: its ``dls`` is listed too.)
    entries = {e.name: e for e in installed_laws()}
    assert {"broken", "dsr", "greedy"} <= set(entries)
    assert entries["greedy"].spec is not None and entries["greedy"].dist == "fake-laws 0.3"
    assert entries["broken"].spec is None and "AttributeError" in (entries["broken"].error or "")
    assert entries["dsr"].shadowed
    assert {"broken", "greedy"} <= set(plugin_law_names()) and "dsr" not in plugin_law_names()
    # The profile may name it (rig.config checks only the name; the runner builds it).
    path = plugins.parent / "e.toml"
    path.write_text("start_angle_rad = 1.0\ncontrollers = ['greedy', 'dsr']\n")
    exp, _ = load_experiment(str(path))
    assert exp.controllers == ["greedy", "dsr"]
    # --controller all keeps its meaning: the four built-in laws.
    assert RunOptions.parse(experiment="pi", controller="all").controllers(exp) == [
        "sw", "dsr", "sr", "sda"]


def test_two_plugins_with_one_name_are_refused(plugins: Path) -> None:
    _dist(plugins, "other-laws", "1.0", {"greedy": f"{MOD}:RaisingLaw"})
    with pytest.raises(ConfigError, match=r"2 installed entry points .* have that name"):
        resolve_law("greedy")


def test_rig_list_shows_the_plugins(plugins: Path) -> None:
    r = CliRunner().invoke(app, ["list"])
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    greedy = next(ln for ln in lines if ln.strip().startswith("greedy "))
    assert "Asks for 1000 N m" in greedy and f"[{MOD}:GreedyLaw from fake-laws 0.3]" in greedy
    broken = next(ln for ln in lines if ln.strip().startswith("broken "))
    assert "(broken: " in broken and "cannot be loaded" in broken
    assert any(ln.strip().startswith("dsr ") and "hidden by the built-in" in ln for ln in lines)


def test_the_example_package_entry_point_without_installing_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """examples/custom-law's own pyproject.toml entry point, its src on sys.path."""
    example = ROOT / "examples" / "custom-law"
    meta = tomllib.loads((example / "pyproject.toml").read_text())
    eps = meta["project"]["entry-points"][ENTRY_POINT_GROUP]
    assert list(eps) == ["dls"]
    _dist(tmp_path / "site", meta["project"]["name"], meta["project"]["version"], eps)
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    monkeypatch.syspath_prepend(str(example / "src"))
    spec = resolve_law("dls")
    assert spec.Params is not None and spec.kind == "entry-point"
    law = build_law(spec, TABLE_I_EXP, rig_geometry(), spec.Params(), probe=True)
    state = law.new_state()
    state.gamma[0] = 1.0
    res = law.step(state, np.array([5.0, 0.0, 0.0]))
    # At γ = 1 a +x moment needs γ̇ < 0 (A_x = −J_Ws·Ω·sin γ); the predicted moment follows.
    assert res.gamma_dot_ref[0] < 0 and res.M_pred[0] > 0
    assert abs(res.u[0]) <= TABLE_I_EXP.u_max_nm


# -- bad names, broken plugins, bad parameters: one line, exit 2, no run folder -----------------


@pytest.mark.parametrize(
    ("controller", "expected"),
    [
        ("nosuch", "--controller = 'nosuch': allowed: sw, dsr, sr, sda, all, an installed "
                   "plugin law"),
        ("no_such_module:Law", "cannot import module 'no_such_module'"),
        (f"{MOD}:NoSuchClass", f"module '{MOD}' has no attribute 'NoSuchClass'"),
        (f"{MOD}:NOT_A_LAW", "42 is not a class"),
        (f"{MOD}:NoStep", "class NoStep has no step method"),
        (f"{MOD}:BadParamsModel", "BadParamsModel.Params = <class 'dict'> is not a pydantic"),
        (f"{MOD}:BadInit", "cannot be built: RuntimeError: boom"),
        (f"{MOD}:BadFirstStep", "its first step (at rest, M_ref = 0) failed: ZeroDivisionError"),
        (f"{MOD}:WrongRecord", "step() must return an AllocationResult for N = 1, not ndarray"),
        (f"{MOD}:BuildsNothing", "lacks name, N, result"),
    ],
)
def test_a_bad_controller_is_one_line_before_any_run(tmp_path: Path, controller: str,
                                                    expected: str) -> None:
    _one_line_exit_2(["pi", "--controller", controller], expected, tmp_path / "logs")


def test_a_broken_entry_point_is_one_line(plugins: Path, tmp_path: Path) -> None:
    _one_line_exit_2(["pi", "--controller", "broken"], "cannot be loaded: AttributeError",
                     tmp_path / "logs")


RAISING = f'"{MOD}:RaisingLaw"'


@pytest.mark.parametrize(
    ("table", "expected"),
    [
        (f"[controller.params.{RAISING}]\nraise_at_s = 99.0\n",
         f"key controller.params.{RAISING}.raise_at_s = 99.0: Input should be less than or "
         "equal to 10 (allowed: from 0 up to 10)"),
        (f"[controller.params.{RAISING}]\nraise_at = 1.0\n",
         f"unknown key controller.params.{RAISING}.raise_at (allowed: label, raise_at_s); did "
         "you mean raise_at_s?"),
        (f"[controller.params.{RAISING}]\nraise_at_s = true\n",
         f"key controller.params.{RAISING}.raise_at_s = True: a number is needed, not a boolean"),
        ("[controller.params.sw]\nk = 1.0\n",
         "key controller.params.sw = {'k': 1.0}: law 'sw' declares no parameters"),
        ("[controller.params.nosuch]\nk = 1.0\n", "key controller.params = 'nosuch': allowed: "),
    ],
)
def test_a_bad_law_parameter_names_file_key_value_and_range(tmp_path: Path, table: str,
                                                            expected: str) -> None:
    path = _exp(tmp_path, table, controllers=f"['sw', {RAISING}]")
    line = _one_line_exit_2([str(path), "--controller", "sw"], expected, tmp_path / "logs")
    assert line.startswith(f"error: {path}: "), line


# -- in a run: the limits hold, a raising law is a safe stop, the manifest says what ran -----


def test_a_law_asking_for_1000_nm_cannot_pass_the_limits(plugins: Path, tmp_path: Path) -> None:
    """Torque mode, through the entry point: u and p held; the gimbal's rate trips the stop."""
    r = _run(tmp_path / "logs", "greedy")
    m = _manifest(r)
    assert m["law"]["kind"] == "entry-point" and m["law"]["class"] == f"{MOD}:GreedyLaw"
    assert "fake-laws 0.3" in m["law"]["origin"] and m["law"]["version"] == "0.3"
    t = _telemetry(r)
    law_ran = np.isfinite(t["gamma_dot_ref"])  # its columns are NaN where the law did not run
    assert law_ran.sum() > 10 and np.all(t["phase"][law_ran] == int(Phase.PROFILE))
    assert np.all(t["gamma_dot_ref"][law_ran] == 1000.0)  # what the law asked for, logged
    u_max, p_max = 10.0, 150.0  # the shipped mock's [limits]
    assert np.nanmax(np.abs(t["u_cmd"])) <= u_max
    assert np.nanmax(np.abs(t["u_meas"])) <= u_max * (1 + 1e-9)  # the drive got no more
    assert np.nanmax(np.abs(t["p_cmd"])) <= p_max
    # The gimbal speeds up within those limits until the rate check stops the run safely.
    assert m["outcome"] == "aborted" and "gimbal rate" in m["reason"], m["reason"]
    assert [p["phase"] for p in m["phases"]][-3:] == ["PROFILE", "SAFE_STOP", "DONE"]
    stop = np.flatnonzero(t["phase"] == int(Phase.SAFE_STOP))
    assert np.all(t["u_cmd"][stop] == 0.0)  # gimbal torque zero from the fault's tick on
    assert m["rotor_at_end"]["state"] == "stopped"
    assert any("the last guard clipped" in w for w in m["warnings"]), m["warnings"]
    assert m["metrics"]["guard_clipped_ticks"] > 0


def test_velocity_mode_holds_the_rate_limit(tmp_path: Path) -> None:
    """Velocity mode, through module:Class: every rate setpoint clipped to the rate limit."""
    rig = tmp_path / "rig-velocity.toml"
    rig.write_text('[drive]\ncontrol_mode = "velocity"\n')
    r = _run(tmp_path / "logs", f"{MOD}:GreedyLaw", rig=str(rig), duration=0.5)
    m = _manifest(r)
    t = _telemetry(r)
    law_ran = np.isfinite(t["gamma_dot_ref"])
    assert law_ran.sum() > 200 and np.all(t["gamma_dot_ref"][law_ran] == 1000.0)
    rate_max = 12.0  # [limits] gimbal_rate_max_rad_s of the shipped mock
    assert m["metrics"]["rate_clipped_ticks"] >= law_ran.sum() - 1
    # The drive's velocity loop overshoots its setpoint by a few per cent, well inside the
    # 1.25 × trip.
    assert np.nanmax(np.abs(t["gamma_dot_true"])) <= 1.1 * rate_max
    assert m["outcome"] == "completed", m["reason"]
    # Its torque is that loop's: the run set the drive's current limit to u_max / (gear ×
    # Kt) = 10 / (10 × 0.08) = 12.5 A (Kt: the mock motor's, the profile giving none), so the
    # drive's own torque reaches u_max and no more (with the profile's 60 A it reached the
    # drive's 1.2 N m motor limit, 12 N m).
    u_meas = np.abs(t["u_meas"][np.isfinite(t["u_meas"])])
    assert 9.5 <= u_meas.max() <= 10.0 + 1e-6


def test_velocity_mode_on_hardware_needs_the_torque_constant(tmp_path: Path) -> None:
    rig = tmp_path / "rig-velocity.toml"
    rig.write_text('[backend]\nkind = "hardware"\n[drive]\ncontrol_mode = "velocity"\n')
    result = CliRunner().invoke(app, ["run", "experiment", "pi", "--rig", str(rig),
                                      "--out", str(tmp_path / "logs")])
    assert result.exit_code == 2
    line = result.output.strip()
    assert "\n" not in line and "Traceback" not in line
    assert "drive.torque_constant_nm_a" in line and "velocity" in line
    assert not (tmp_path / "logs").exists()


def test_a_law_that_raises_ends_in_the_safe_stop_and_its_params_are_recorded(
        tmp_path: Path) -> None:
    path = _exp(tmp_path, f"[controller.params.{RAISING}]\nraise_at_s = 0.1\nlabel = 'run-7'\n",
                controllers=f"[{RAISING}]")
    r = _run(tmp_path / "logs", f"{MOD}:RaisingLaw", experiment=str(path))
    m = _manifest(r)
    assert m["law"] == {"name": f"{MOD}:RaisingLaw", "kind": "module",
                        "class": f"{MOD}:RaisingLaw", "origin": f"module {MOD}",
                        "version": None, "params": {"raise_at_s": 0.1, "label": "run-7"}}
    assert m["outcome"] == "aborted"
    assert m["reason"] == (f"law {MOD}:RaisingLaw: its step raised RuntimeError: the law broke")
    assert [p["phase"] for p in m["phases"]][-3:] == ["PROFILE", "SAFE_STOP", "DONE"]
    t_stop = next(p["t"] for p in m["phases"] if p["phase"] == "SAFE_STOP")
    t_prof = next(p["t"] for p in m["phases"] if p["phase"] == "PROFILE")
    assert math.isclose(t_stop - t_prof, 0.102, abs_tol=0.0021)  # the first tick past 0.1 s
    assert m["rotor_at_end"]["state"] == "stopped"
    t = _telemetry(r)
    stop = t["phase"] == int(Phase.SAFE_STOP)
    assert np.all(t["u_cmd"][stop] == 0.0)


def test_a_law_too_slow_for_the_period_is_named_in_lockstep(tmp_path: Path) -> None:
    """Lockstep waits for any law: the run still times its steps and says when they would not
    fit the rig's period (here each sleeps 1.5 ms of the 2 ms)."""
    r = _run(tmp_path / "logs", f"{MOD}:SlowLaw", duration=0.2)
    m = _manifest(r)
    assert m["outcome"] == "completed", m["reason"]
    timing = m["law_step"]
    assert timing["steps"] >= 100 and timing["p50_s"] >= 0.0015
    slow = [w for w in m["warnings"] if "would overrun" in w]
    assert len(slow) == 1 and slow[0].startswith(f"law {MOD}:SlowLaw: its step took ")
    assert "of the 2 ms period" in slow[0]
