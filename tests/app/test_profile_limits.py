"""Profiles are validated whole when they are loaded: one line, exit code 2, no run folder.

The gaps of "Every run ends, and says truly how", section 4: the gains of laws that are not run,
non-finite numbers, booleans read as numbers, the mock's merged parameters, deep nesting and
huge files, unbounded counts and gains, an empty rig profile, a file name with a space.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel
from typer.testing import CliRunner

from rig.cli import app
from rig.config import (
    MAX_PROFILE_BYTES,
    MAX_PROFILE_DEPTH,
    MAX_PROFILE_VALUES,
    PROFILES_DIR,
    ExperimentProfile,
    RigProfile,
    load_experiment,
    load_rig,
    read_toml,
    validate,
)
from rig.config.fields import ProfileModel
from rig.config.mock import MockRigParams
from rig.control.params import TABLE_I_EXP, ControlParams
from rig.errors import ConfigError
from rig.experiments.request import RunRequest


def _write(tmp_path: Path, text: str, name: str) -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def _one_line_exit_2(args: list[str], expected: str, path: Path) -> str:
    result = CliRunner().invoke(app, args)
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert result.exit_code == 2, result.output
    assert len(lines) == 1, result.output
    assert lines[0].startswith(f"error: {path}: "), lines[0]
    assert expected in lines[0], lines[0]
    assert "Traceback" not in result.output and "errors.pydantic.dev" not in result.output
    return lines[0]


def _run(exp: str, out: Path, *extra: str) -> list[str]:
    return ["run", "experiment", exp, "--duration", "0.1", "--out", str(out), *extra]


# -- gains: every law's table, finite, bounded, no booleans ---------------------------------


@pytest.mark.parametrize(
    ("gains", "expected"),
    [
        # A typo in the table of a law that is not run (the run is --controller dsr).
        ("[gains.sw]\nk_gammma_dot = 378.0\n",
         "unknown key gains.sw.k_gammma_dot (allowed: "),
        ("[gains.dsr]\nw_M = inf\n", "key gains.dsr.w_M = inf: Input should be a finite number"),
        ("[gains.dsr]\nk_uns_tau = nan\n", "key gains.dsr.k_uns_tau = nan"),
        ("[gains.dsr]\nk_uns_delta = 1e308\n",
         "key gains.dsr.k_uns_delta = 1e+308: Input should be less than or equal to 100000000"),
        ("[gains.sw]\nk_gamma_dot = 1e6\n", "key gains.sw.k_gamma_dot = 1000000.0"),
        ("[gains.sda]\nsda_mu = 1e7\n", "key gains.sda.sda_mu = 10000000.0"),
        ("[gains.dsr]\nk_uns_tau = true\n",
         "key gains.dsr.k_uns_tau = True: a number is needed, not a boolean"),
        ("[gains.dsr]\nalpha = [true]\n", "key gains.dsr.alpha = [True]: a number is needed"),
        ("[gains.sr]\nalpha = [1.0, 1.0]\n", "key gains.sr.alpha = [1.0, 1.0]: alpha has 2"),
        ("[gains.sw]\nu_max_nm = 5.0\n", "key gains.sw.u_max_nm = 5.0: belongs to the rig"),
    ],
)
def test_gains_of_every_law_checked_before_the_run(tmp_path: Path, gains: str,
                                                  expected: str) -> None:
    path = _write(tmp_path, "start_angle_rad = 1.0\n" + gains, "e.toml")
    out = tmp_path / "logs"
    _one_line_exit_2(_run(str(path), out, "--controller", "dsr"), expected, path)
    assert not out.exists() or not any(out.iterdir())  # no run folder


def test_a_typo_says_what_was_meant(tmp_path: Path) -> None:
    path = _write(tmp_path, "start_angle_rad = 1.0\n[gains.sw]\nk_gammma_dot = 1.0\n", "e.toml")
    line = _one_line_exit_2(_run(str(path), tmp_path / "logs", "--controller", "dsr"),
                            "did you mean k_gamma_dot?", path)
    assert line.endswith("did you mean k_gamma_dot?")


def test_enforce_limits_is_the_boolean_gain() -> None:
    p = ControlParams.model_validate({**TABLE_I_EXP.model_dump(), "enforce_limits": False})
    assert p.enforce_limits is False


def test_rig_list_checks_the_shipped_gains() -> None:
    # rig list reads the shipped profiles only; all of them are valid, gains included.
    result = CliRunner().invoke(app, ["list"])
    assert result.exit_code == 0 and "invalid" not in result.output, result.output


# -- booleans are not numbers, anywhere -------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[limits]\nu_max_nm = true\n", "key limits.u_max_nm = True: a number is needed"),
        ("[drive]\nnode_id = false\n", "key drive.node_id = False: a number is needed"),
        ("[encoder]\nbits = true\n", "key encoder.bits = True"),
        ("[encoder]\ndirection = true\n", "key encoder.direction = True"),
        ("[backend]\nkind = 'mock'\nseed = true\n", "key backend.seed = True"),
        ("[backend]\nkind = 'mock'\n[backend.plant.pendulum]\nmass_kg = true\n",
         "key backend.plant.pendulum.mass_kg = True: a number is needed"),
        ("[backend]\nkind = 'mock'\n[backend.odrive]\nhw_version = [5, true, 0]\n",
         "key backend.odrive.hw_version = [5, True, 0]"),
        ("[backend]\nkind = 'mock'\nfaults = [{kind = 'vesc-fault', at_s = true}]\n",
         "key backend.faults.0.at_s = True: a number is needed"),
    ],
)
def test_booleans_are_not_numbers_in_rig_profiles(tmp_path: Path, text: str,
                                                  expected: str) -> None:
    path = _write(tmp_path, text, "rig-b.toml")
    _one_line_exit_2(["check", "--rig", str(path)], expected, path)


def test_start_angle_true_is_refused(tmp_path: Path) -> None:
    path = _write(tmp_path, "start_angle_rad = true\n", "e.toml")
    _one_line_exit_2(_run(str(path), tmp_path / "logs"),
                     "key start_angle_rad = True: a number is needed, not a boolean (true/false);"
                     " allowed: from -6.28319 up to 6.28319", path)


def test_booleans_where_booleans_are_meant_still_load(tmp_path: Path) -> None:
    path = _write(tmp_path, "[encoder]\necho = true\n[backend]\nkind = 'mock'\n"
                  "[backend.plant.pendulum]\nheld = false\n", "rig-ok.toml")
    prof, _ = load_rig(str(path))
    assert prof.encoder.echo is True and prof.mock_rig_params().plant.pendulum.held is False


def _numeric_keys(model: type[BaseModel], prefix: str = "") -> list[str]:
    """Every numeric key of a profile model, nested models included (dotted)."""
    from rig.config.fields import _numeric_fields

    out = [prefix + k for k in sorted(_numeric_fields(model)[0])]
    for name, info in model.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out += _numeric_keys(ann, f"{prefix}{name}.")
    return out


_RIG_KEYS = _numeric_keys(RigProfile)


def test_the_numeric_keys_are_found() -> None:
    assert {"cmg.J_Ws", "loop.stall_max_s", "encoder.bits", "drive.node_id"} <= set(_RIG_KEYS)


@settings(max_examples=60, derandomize=True, deadline=None)
@given(key=st.sampled_from(_RIG_KEYS), value=st.booleans())
def test_no_boolean_is_a_number_property(key: str, value: bool) -> None:
    *tables, leaf = key.split(".")
    data: dict[str, object] = {leaf: value}
    for t in reversed(tables):
        data = {t: data}
    with pytest.raises(ConfigError) as info:
        validate(RigProfile, data, "gen.toml")
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"gen.toml: key {key} = {value!r}: a number is needed"), msg


@pytest.mark.parametrize("model", [RigProfile, ExperimentProfile, MockRigParams, ControlParams])
def test_profile_models_forbid_non_finite_floats(model: type[BaseModel]) -> None:
    assert model.model_config.get("allow_inf_nan") is False
    assert model is ControlParams or issubclass(model, ProfileModel)


def test_motor_temperature_may_be_nan_and_nothing_else_non_finite(tmp_path: Path) -> None:
    path = _write(tmp_path, "[backend]\nkind = 'mock'\n[backend.odrive]\n"
                  "motor_temperature_c = nan\n", "rig-t.toml")
    prof, _ = load_rig(str(path))
    assert math.isnan(prof.mock_rig_params().odrive.motor_temperature_c)
    path.write_text("[backend]\nkind = 'mock'\n[backend.odrive]\nfet_temperature_c = nan\n",
                    encoding="utf-8")
    with pytest.raises(ConfigError, match=r"key backend.odrive.fet_temperature_c = nan: "
                       r"Input should be a finite number"):
        load_rig(str(path))


# -- the mock's parameters: validated at load, one line naming file and key ------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        # Valid on its own, invalid merged with [cmg] (J_Ws comes from the rig's section).
        ("[cmg]\nJ_Ws = 0.035\n[backend]\nkind = 'mock'\n[backend.plant.cmg]\nJ_Ts = 0.03\n",
         "key backend.plant.cmg.J_Ts = 0.03: must be at least J_Ws = 0.035"),
        ("[backend]\nkind = 'mock'\nfaults = ['meteor@1']\n",
         "key backend.faults.0 = 'meteor@1': unknown kind 'meteor'; valid kinds: can-drop"),
        ("[backend]\nkind = 'mock'\nfaults = ['can-drop@1', {kind = 'can-drop', at_s = -1}]\n",
         "key backend.faults.1.at_s = -1: Input should be greater than or equal to 0"),
        ("[backend]\nkind = 'mock'\nfaults = [{kind = 'vesc-fault', at_s = 1, value = 999}]\n",
         "key backend.faults.0 = {'kind': 'vesc-fault', 'at_s': 1, 'value': 999}: vesc-fault "
         "code must be 1..255"),
        ("[backend]\nkind = 'mock'\n[backend.plant.gimbal]\nbacklash_rad = 0.01\n"
         "motor_inertia_kg_m2 = 0.0\n",
         "key backend.plant.gimbal.motor_inertia_kg_m2 = 0.0: must be above 0 when backlash"),
        ("[backend]\nkind = 'mock'\n[backend.encoders]\n"
         "encoders = [{address = 0x54}, {address = 0x54, measures = 'pendulum'}]\n",
         "key backend.encoders.encoders = ['0x54', '0x54']: the addresses must differ"),
        ("[backend]\nkind = 'mock'\n[backend.encoders]\nencoders = [{address = 0x55}]\n",
         "key backend.encoders.encoders.0.address = 85: 0x55 must have its two low bits clear"),
        ("[backend]\nkind = 'mock'\nseeed = 1\n",
         "unknown key backend.seeed (allowed: devices, encoder_mount, encoders"),
        ("[backend]\nkind = 'mock'\n[backend.odrive]\nhw_version = [300, 0, 0]\n",
         "key backend.odrive.hw_version.0 = 300: Input should be less than or equal to 255"),
        ("[backend]\nkind = 'mock'\n[backend.plant.pendulum]\nmass_kg = inf\n",
         "key backend.plant.pendulum.mass_kg = inf: Input should be a finite number"),
        ("[backend]\nkind = 'mock'\n[backend.vesc]\ntemp_fet_c = 1e9\n",
         "key backend.vesc.temp_fet_c = 1000000000.0"),
    ],
)
def test_mock_errors_at_load_one_line_no_run_folder(tmp_path: Path, text: str,
                                                    expected: str) -> None:
    path = _write(tmp_path, text, "rig-m.toml")
    out = tmp_path / "logs"
    line = _one_line_exit_2(_run("pi", out, "--rig", str(path), "--controller", "dsr"),
                            expected, path)
    assert "backend.mock" not in line and "rig profile" not in line
    assert not out.exists() or not any(out.iterdir())  # no run folder, no "running" manifest
    _one_line_exit_2(["check", "--rig", str(path)], expected, path)


def test_a_typo_in_the_backend_says_what_was_meant(tmp_path: Path) -> None:
    path = _write(tmp_path, "[backend]\nkind = 'mock'\nseeed = 1\n", "rig-m.toml")
    with pytest.raises(ConfigError, match=r"did you mean seed\?$"):
        load_rig(str(path))


def test_mock_params_are_the_profile_method() -> None:
    from rig.hal.mock_backend import mock_params

    prof, _ = load_rig("mock")
    assert mock_params(prof) == prof.mock_rig_params()
    hw, _ = load_rig("rig")
    with pytest.raises(ConfigError, match="kind"):
        mock_params(hw)


def test_the_command_lines_faults_and_backend_are_checked_merged() -> None:
    req = RunRequest.from_cli(experiment="pi", rig="rig", backend="mock",
                              faults=["can-drop@1+0.5"])
    assert req.rig.mock_rig_params().faults[0].kind == "can-drop"


# -- size and depth -----------------------------------------------------------------------------


def _deep_array(n: int) -> str:
    return "[" * n + "]" * n


def _deep_inline(n: int) -> str:
    return "{a = " * n + "1" + "}" * n


@pytest.mark.parametrize(
    ("text", "name", "expected"),
    [
        ("start_angle_rad = 1.0\n[gains.dsr]\nalpha = " + _deep_array(5000) + "\n", "e.toml",
         "nested hundreds of levels deep: allowed: up to 16 levels"),
        ("start_angle_rad = 1.0\nx = " + _deep_inline(3000) + "\n", "e.toml",
         "nested hundreds of levels deep"),
        ("[" + ".".join(["a"] * 400) + "]\nb = 1\n", "rig-d.toml",
         "key a.a.a.a.… nests more than 16 tables or arrays deep"),
        ("start_angle_rad = 1.0\n[" + ".".join(["gains"] + ["sw"] * 399) + "]\nb = 1\n",
         "e.toml", "key gains.sw.sw.sw.… nests more than 16"),
        ("start_angle_rad = 1.0\n[gains.dsr]\nalpha = " + _deep_array(40) + "\n", "e.toml",
         "nests more than 16"),
    ],
)
def test_deep_nesting_one_line_exit_2(tmp_path: Path, text: str, name: str,
                                      expected: str) -> None:
    path = _write(tmp_path, text, name)
    if name.startswith("rig"):
        _one_line_exit_2(["check", "--rig", str(path)], expected, path)
    else:
        _one_line_exit_2(_run(str(path), tmp_path / "logs"), expected, path)


def test_nesting_at_the_limit_is_read(tmp_path: Path) -> None:
    # MAX_PROFILE_DEPTH containers below the top level are fine (then the models decide).
    path = _write(tmp_path, "x = " + _deep_array(MAX_PROFILE_DEPTH) + "\n", "e.toml")
    read_toml(path)
    path.write_text("x = " + _deep_array(MAX_PROFILE_DEPTH + 1) + "\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="nests more than"):
        read_toml(path)


def test_a_huge_profile_is_refused_before_parsing(tmp_path: Path) -> None:
    body = "start_angle_rad = 1.0\n" + ("# padding\n" * (MAX_PROFILE_BYTES // 10 + 1))
    path = _write(tmp_path, body, "e.toml")
    _one_line_exit_2(_run(str(path), tmp_path / "logs"),
                     f"file size > {MAX_PROFILE_BYTES} bytes: allowed: up to", path)


def test_too_many_keys_are_refused(tmp_path: Path) -> None:
    keys = "".join(f"k{i} = 1\n" for i in range(MAX_PROFILE_VALUES + 1))
    path = _write(tmp_path, "start_angle_rad = 1.0\n[gains.sw]\n" + keys, "e.toml")
    assert path.stat().st_size < MAX_PROFILE_BYTES
    _one_line_exit_2(_run(str(path), tmp_path / "logs"),
                     f"more than {MAX_PROFILE_VALUES} keys and array items", path)


@settings(max_examples=30, derandomize=True, deadline=None)
@given(depth=st.integers(MAX_PROFILE_DEPTH + 1, 4000),
       shape=st.sampled_from(["array", "inline", "table"]))
def test_any_deep_nesting_is_one_line_property(tmp_path_factory: pytest.TempPathFactory,
                                               depth: int, shape: str) -> None:
    d = tmp_path_factory.mktemp("deep")
    if shape == "array":
        body = "x = " + _deep_array(depth)
    elif shape == "inline":
        body = "x = " + _deep_inline(depth)
    else:
        body = "[" + ".".join(["t"] * depth) + "]\nb = 1"
    path = d / "rig-deep.toml"
    path.write_text(body + "\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_rig(str(path))
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{path}: ") and "16 levels" in msg
    assert len(msg) < 200


# -- bounds on counts ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[encoder]\ncheckbit_errors_max = 1e23\n",
         "key encoder.checkbit_errors_max = 1e+23: allowed: from 1 up to 100"),
        ("[encoder]\ncheckbit_errors_max = 100000000000000000000000\n",
         "key encoder.checkbit_errors_max = 100000000000000000000000: Input should be less than "
         "or equal to 100"),
        ("[loop]\noverruns_max = 25\n",
         "key loop.overruns_max = 25: replaced by stall_max_s (one long stall), "
         "overrun_share_max and overrun_window_s"),
        ("[loop]\ncpu = 100000\n", "key loop.cpu = 100000"),
        ("[backend]\nkind = 'mock'\nfaults = [{kind = 'encoder-checkbit', at_s = 1, "
         "count = 100000000000}]\n", "key backend.faults.0.count = 100000000000"),
        ("[drive]\nchannel = '" + "c" * 300 + "'\n", "key drive.channel = 'ccccc"),
    ],
)
def test_counts_are_bounded(tmp_path: Path, text: str, expected: str) -> None:
    path = _write(tmp_path, text, "rig-c.toml")
    line = _one_line_exit_2(["check", "--rig", str(path)], expected, path)
    assert len(line) < 300  # a long value is cut


def test_a_whole_float_is_an_integer(tmp_path: Path) -> None:
    path = _write(tmp_path, "[encoder]\ncheckbit_errors_max = 25.0\n", "rig-c.toml")
    prof, _ = load_rig(str(path))
    count = prof.encoder.checkbit_errors_max
    assert count == 25 and isinstance(count, int)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("start_angle_rad = 1.0\ncontrollers = [" + ", ".join(["'sw'"] * 17) + "]\n",
         "key controllers = ["),
        ("start_angle_rad = 1.0\ndescription = '" + "d" * 300 + "'\n", "key description"),
    ],
)
def test_experiment_lists_and_texts_are_bounded(tmp_path: Path, text: str,
                                                expected: str) -> None:
    path = _write(tmp_path, text, "e.toml")
    _one_line_exit_2(_run(str(path), tmp_path / "logs"), expected, path)


# -- an empty rig profile is the shipped mock -------------------------------------------------


def test_empty_rig_profile_is_the_shipped_mock(tmp_path: Path) -> None:
    shipped, _ = load_rig("mock")
    assert RigProfile() == shipped
    empty, _ = load_rig(str(_write(tmp_path, "", "rig-empty.toml")))
    assert empty.model_copy(update={"name": "mock"}) == shipped
    assert empty.name == "empty"  # from the file's name
    assert empty.mock_rig_params() == shipped.mock_rig_params()


def test_a_mock_table_alone_is_the_shipped_mock_too(tmp_path: Path) -> None:
    shipped, _ = load_rig("mock")
    prof, _ = load_rig(str(_write(tmp_path, "[backend]\nkind = 'mock'\n", "rig-m.toml")))
    assert prof.mock_rig_params() == shipped.mock_rig_params()
    hw, _ = load_rig("rig")
    assert hw.with_backend("mock").backend == RigProfile().backend


def test_shipped_mock_file_says_every_default() -> None:
    """Each section of rig-mock.toml is at the defaults (so the two cannot drift apart)."""
    data = read_toml(PROFILES_DIR / "rig-mock.toml")
    for section in ("cmg", "limits", "drive", "esc", "encoder", "loop", "sequence"):
        assert getattr(RigProfile(), section).model_dump() == \
            getattr(validate(RigProfile, {section: data[section]}, "x"), section).model_dump()


# -- experiment names from file names -----------------------------------------------------------


def test_a_file_name_with_a_space_is_a_valid_experiment(tmp_path: Path) -> None:
    text = (PROFILES_DIR / "pi.toml").read_text(encoding="utf-8")
    path = _write(tmp_path, text, "with space.toml")
    exp, _ = load_experiment(str(path))
    assert exp.name == "with-space"
    out = tmp_path / "logs"
    result = CliRunner().invoke(app, _run(str(path), out, "--controller", "sw"))
    assert result.exit_code == 0, result.output
    assert [p.name.split("_", 1)[1] for p in out.iterdir()] == ["with-space_sw"]


def test_an_explicit_bad_name_says_how_to_fix_it(tmp_path: Path) -> None:
    path = _write(tmp_path, "name = 'with space'\nstart_angle_rad = 1.0\n", "e.toml")
    _one_line_exit_2(_run(str(path), tmp_path / "logs"),
                     "key name = 'with space': letters, digits, '-', '_' and '.' only (it names "
                     "the run folders), e.g. 'with-space'", path)


def test_the_drive_torque_constant_is_the_mock_motors(tmp_path: Path) -> None:
    # Unset: the mock motor's; set: the mock motor gets it (the profile and the mock agree).
    shipped, _ = load_rig("mock")
    assert shipped.drive.torque_constant_nm_a is None
    assert shipped.drive_torque_constant_nm_a() == shipped.mock_rig_params().plant.gimbal.\
        motor_kt_nm_a == 0.08
    prof, _ = load_rig(str(_write(tmp_path, "[drive]\ntorque_constant_nm_a = 0.1\n",
                                  "rig-kt.toml")))
    assert prof.drive_torque_constant_nm_a() == prof.mock_rig_params().plant.gimbal.\
        motor_kt_nm_a == 0.1
    hw, _ = load_rig("rig")
    assert hw.drive_torque_constant_nm_a() is None  # torque mode on hardware: not needed
