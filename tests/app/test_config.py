"""Profiles: every shipped file validates; bad values give one line naming file, key and range."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from rig.cli import app
from rig.config import (
    PROFILES_DIR,
    ExperimentProfile,
    RigProfile,
    load_experiment,
    load_rig,
    read_toml,
    validate,
)
from rig.errors import ConfigError
from rig.experiments.request import RunOptions, RunRequest, bind_address, bind_warning


@pytest.mark.parametrize("path", sorted(PROFILES_DIR.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_profile_validates(path: Path) -> None:
    data = read_toml(path)
    if path.stem.startswith("rig"):
        validate(RigProfile, data, str(path))
    elif path.stem.startswith("sweep-"):  # rig sweep's profiles (tests/app/test_sweep.py)
        from rig.sweep.profile import SweepProfile

        validate(SweepProfile, data, str(path))
    else:
        data.setdefault("name", path.stem)
        validate(ExperimentProfile, data, str(path))


def test_paper_values_in_the_shipped_profiles() -> None:
    rig, _ = load_rig("mock")
    assert (rig.cmg.Omega_rad_s, rig.cmg.J_Ws, rig.cmg.J_Ts, rig.cmg.J_Tt, rig.cmg.J_Tg) == (
        419.0, 0.02, 0.04, 0.0224, 0.0397)
    assert (rig.limits.u_max_nm, rig.limits.p_max_w, rig.loop.rate_hz) == (10.0, 150.0, 500.0)
    pi, _ = load_experiment("pi")
    half, _ = load_experiment("pi-half")
    assert pi.start_angle_rad == pytest.approx(3.141592653589793)
    assert half.start_angle_rad == pytest.approx(1.5707963267948966)
    for e in (pi, half):
        assert (e.moment.kind, e.moment.rate_nm_s, e.moment.peak_nm) == ("ramp", 280.0, 10.0)
        assert e.controllers == ["sw", "dsr"]


def _write(tmp_path: Path, text: str, name: str = "rig-bad.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[limits]\nu_max_nm = 25.0\n", "key limits.u_max_nm = 25.0"),
        ("[limits]\nu_max_nm = 'ten'\n", "key limits.u_max_nm = 'ten'"),
        ("[cmg]\nJ_Tg = -0.1\n", "key cmg.J_Tg = -0.1: Input should be greater than 0"),
        ("[loop]\nrate_hz = 3000\n", "key loop.rate_hz = 3000.0: the period"),
        ("[esc]\npoll_rate_hz = 300\n", "key esc.poll_rate_hz = 300.0: must divide"),
        ("[loop]\nrealtime_priority = 50\nspin_s = 0.002\n",
         "key loop.spin_s = 0.002: with realtime_priority = 50 (SCHED_FIFO; 50 by default) the "
         "loop must sleep part of each "
         "period: allowed 0 to 0.001 s (half of 1/rate_hz)"),
        ("[drive]\nnode = 3\n", "unknown key drive.node (allowed: bitrate"),
        ("[drive]\nnode_id = 64\n",
         "key drive.node_id = 64: Input should be less than or equal to 63"),
        ("limitz = 1\n", "unknown key limitz"),
        ("[encoder]\ngimbal_address = 0x55\n", "must be a multiple of 4"),
        ("this is = not toml [", "not valid TOML"),
    ],
)
def test_bad_rig_profile_one_line(tmp_path: Path, text: str, expected: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_rig(str(path))
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(path))
    assert expected in msg


def test_missing_key_in_experiment(tmp_path: Path) -> None:
    path = _write(tmp_path, "duration_s = 3.0\n", "exp.toml")
    with pytest.raises(ConfigError, match=r"exp.toml: key start_angle_rad is missing"):
        load_experiment(str(path))


def test_unknown_controller(tmp_path: Path) -> None:
    path = _write(tmp_path, "start_angle_rad = 1.0\ncontrollers = ['sw', 'pid']\n", "e.toml")
    with pytest.raises(ConfigError, match=r"key controllers = 'pid': allowed: sw, dsr"):
        load_experiment(str(path))


def test_cli_bad_profile_exit_2_one_line(tmp_path: Path) -> None:
    path = _write(tmp_path, "[limits]\np_max_w = -5\n")
    result = CliRunner().invoke(app, ["run", "experiment", "pi", "--rig", str(path)])
    assert result.exit_code == 2
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1, result.output
    assert "limits.p_max_w = -5" in lines[0]
    assert "Traceback" not in result.output


def test_cli_unknown_experiment(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["run", "experiment", "nope"])
    assert result.exit_code == 2
    assert "no profile named 'nope'" in result.output
    assert "known: balance, fall, pi, pi-half" in result.output


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--duration", "-1"], "--duration = -1.0"),
        (["--duration", "1e9"], "--duration = 1000000000.0"),
        (["--seed", "-3"], "--seed = -3"),
        (["--controller", "pid"], "--controller = 'pid'"),
        (["--backend", "fpga"], "--backend = 'fpga'"),
        (["--view", "--serve"], "choose one"),
        (["--fault", "meteor@1.0"], "--fault = 'meteor@1.0'"),
    ],
)
def test_cli_bad_arguments(args: list[str], expected: str) -> None:
    result = CliRunner().invoke(app, ["run", "experiment", "pi", *args])
    assert result.exit_code == 2, result.output
    assert expected in result.output
    assert "Traceback" not in result.output


# --bind: a bad address is one line and exit 2 before any run; a non-loopback one is a warning.
# 203.0.113.0/24 (TEST-NET-3) is never an address of this machine; binding to it sends nothing.
@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("nonsense", "not an IP address"),
        ("example.com", "not an IP address"),
        ("256.1.1.1", "not an IP address"),
        ("203.0.113.7", "not an address of this machine"),
        ("224.0.0.1", "a multicast address"),
        ("", "give an address"),
    ],
)
def test_cli_bad_bind_is_one_line_and_exit_2_before_any_run(
    value: str, expected: str, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    result = CliRunner().invoke(
        app, ["run", "experiment", "pi", "--bind", value, "--serve", "--duration", "0.1",
              "--out", str(out)],
    )  # fmt: skip
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1, result.output
    assert f"--bind = {value!r}: {expected}" in lines[0]
    assert "Traceback" not in result.output
    if expected != "give an address":
        assert "allowed: a loopback address (127.0.0.1, ::1, localhost), 0.0.0.0 or ::" in lines[0]
    assert not out.exists()  # refused before the first run folder


@pytest.mark.parametrize(
    ("value", "address"),
    [("127.0.0.1", "127.0.0.1"), ("localhost", "127.0.0.1"), ("LocalHost", "127.0.0.1"),
     (" 127.0.0.1 ", "127.0.0.1"), ("127.0.0.2", "127.0.0.2"), ("::1", "::1"),
     ("0.0.0.0", "0.0.0.0"), ("::", "::")],
)  # fmt: skip
def test_bind_accepts_loopback_localhost_and_the_wildcards(value: str, address: str) -> None:
    assert bind_address(value) == address
    assert RunOptions.parse(experiment="pi", bind=value).bind == value
    req = RunRequest.from_cli(experiment="pi", serve=True, bind=value)
    assert req.bind == address  # rerun is given the IP address, never the name


def test_bind_accepts_an_address_of_this_machine(monkeypatch: pytest.MonkeyPatch) -> None:
    """An address the OS lets us bind to is this machine's (the test machine may have none)."""
    bound: list[object] = []

    class _Socket:
        def __init__(self, family: int, kind: int) -> None:
            self.family = family

        def __enter__(self) -> _Socket:
            return self

        def __exit__(self, *exc: object) -> None:
            return None

        def bind(self, address: tuple[str, int]) -> None:
            bound.append((self.family, address))

    monkeypatch.setattr(socket, "socket", _Socket)
    assert bind_address("192.0.2.2") == "192.0.2.2"
    assert bind_address("fd00::2") == "fd00::2"
    assert bound == [(socket.AF_INET, ("192.0.2.2", 0)), (socket.AF_INET6, ("fd00::2", 0))]


@pytest.mark.parametrize("address", ["127.0.0.1", "127.0.0.2", "::1", "localhost"])
def test_no_warning_on_loopback(address: str) -> None:
    assert bind_warning(address) is None


@pytest.mark.parametrize(
    ("address", "where"),
    [("0.0.0.0", "every network interface"), ("::", "every network interface"),
     ("192.0.2.2", "not loopback")],
)  # fmt: skip
def test_warning_beyond_loopback(address: str, where: str) -> None:
    text = bind_warning(address)
    assert text is not None
    assert text.startswith(f"the live viewer listens on {address} ({where}")
    assert "can watch the run" in text and "--bind 127.0.0.1" in text


def test_the_manifest_warns_of_a_viewer_beyond_loopback() -> None:
    from rig.experiments.runner import _live_warnings

    served = RunRequest.from_cli(experiment="pi", serve=True, bind="0.0.0.0")
    assert _live_warnings(served) == [bind_warning("0.0.0.0")]
    viewed = RunRequest.from_cli(experiment="pi", view=True, bind="::")
    assert _live_warnings(viewed) == [bind_warning("::")]
    unused = RunRequest.from_cli(experiment="pi", bind="0.0.0.0")  # no viewer: nothing listens
    assert _live_warnings(unused) == []
    assert _live_warnings(RunRequest.from_cli(experiment="pi", serve=True)) == []


# Property test: random corruptions of a valid rig profile never escape as a traceback.
_KEYS = [
    ("limits", "u_max_nm"), ("limits", "p_max_w"), ("cmg", "J_Ws"), ("cmg", "Omega_rad_s"),
    ("loop", "rate_hz"), ("drive", "node_id"), ("drive", "gear_ratio"), ("esc", "pole_pairs"),
    ("esc", "poll_rate_hz"), ("encoder", "bits"), ("encoder", "gimbal_address"),
]
_values = st.one_of(
    st.integers(-10**9, 10**9), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8), st.booleans(), st.lists(st.integers(), max_size=3),
)


@settings(max_examples=150, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(_KEYS), value=_values, extra=st.booleans())
def test_invalid_profiles_property(key: tuple[str, str], value: object, extra: bool) -> None:
    data: dict[str, dict[str, object]] = {key[0]: {key[1]: value}}
    if extra:
        data[key[0]]["not_a_key"] = 1
    try:
        validate(RigProfile, data, "gen.toml")
    except ConfigError as err:
        msg = str(err)
        assert msg.startswith("gen.toml: ")
        assert "\n" not in msg
        assert key[0] in msg or "not_a_key" in msg
    else:
        assert not extra


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if v != v:
            return "nan"
        if v in (float("inf"), float("-inf")):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


_bad_values = st.one_of(
    st.integers(-10**6, -1), st.floats(min_value=1e7, max_value=1e12),
    st.sampled_from([float("nan"), float("inf"), -0.5]),
    st.text(alphabet="abcxyz", min_size=1, max_size=5), st.lists(st.integers(0, 3), max_size=2),
)


@settings(max_examples=40, derandomize=True, deadline=None)
@given(key=st.sampled_from([k for k in _KEYS if k != ("encoder", "bits")]), value=_bad_values,
       unknown=st.booleans())
def test_cli_invalid_profile_property(tmp_path_factory: pytest.TempPathFactory,
                                      key: tuple[str, str], value: object,
                                      unknown: bool) -> None:
    """Through the command line: always one line, exit code 2, never a traceback."""
    d = tmp_path_factory.mktemp("p")
    body = f"[{key[0]}]\n{key[1]} = {_toml_value(value)}\n"
    if unknown:
        body += "no_such_key = 1\n"
    path = d / "rig-gen.toml"
    path.write_text(body, encoding="utf-8")
    result = CliRunner().invoke(app, ["check", "--rig", str(path)])
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and lines[0].startswith(f"error: {path}: "), result.output
    assert "Traceback" not in result.output


def test_out_that_is_a_file(tmp_path: Path) -> None:
    f = tmp_path / "not-a-folder"
    f.write_text("x")
    result = CliRunner().invoke(app, ["run", "experiment", "pi", "--out", str(f)])
    assert result.exit_code == 2
    assert f"--out {f}: exists and is not a folder" in result.output
    assert "Traceback" not in result.output


@pytest.mark.parametrize(
    ("name", "safe"),
    [("pi", "pi"), ("../../etc/passwd", "etc-passwd"), ("a b/c", "a-b-c"), ("..", "run"),
     ("x" * 100, "x" * 64)],
)
def test_run_folder_names_are_sanitised(name: str, safe: str) -> None:
    from rig.telemetry.run_folder import sanitize

    assert sanitize(name) == safe
    assert "/" not in sanitize(name) and sanitize(name) not in (".", "..")


def test_experiment_gains_are_validated(tmp_path: Path) -> None:
    path = tmp_path / "e.toml"
    path.write_text("start_angle_rad = 1.0\n[gains.dsr]\nk_uns_tau = -1.0\n", encoding="utf-8")
    result = CliRunner().invoke(app, ["run", "experiment", str(path)])
    assert result.exit_code == 2, result.output
    assert "gains.dsr" in result.output and "k_uns_tau" in result.output
    path.write_text("start_angle_rad = 1.0\n[gains.sw]\nk_foo = 1.0\n", encoding="utf-8")
    result = CliRunner().invoke(app, ["run", "experiment", str(path)])
    assert result.exit_code == 2 and "unknown key" in result.output and "k_foo" in result.output
    path.write_text("start_angle_rad = 1.0\n[gains.sw]\nu_max_nm = 50.0\n", encoding="utf-8")
    result = CliRunner().invoke(app, ["run", "experiment", str(path)])
    assert result.exit_code == 2 and "belongs to the rig profile" in result.output
