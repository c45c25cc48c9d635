"""From ``pip install`` to the first run: where profiles and logs are found, ``rig init``,
``rig --version``, ``python -m rig``, and the built wheel run from an empty folder.

The wheel test builds the wheel from a copy of the sources (``pip wheel --no-build-isolation``:
no network, the test extra's setuptools), installs it without dependencies into a fresh venv
that sees this interpreter's site-packages through a ``.pth`` file, and runs
``rig run experiment pi`` from an empty folder, as a new user would.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

import rig
from rig.cli import app
from rig.config import PROFILES_DIR, RigProfile, finding, load_experiment
from rig.config.finding import find_profiles, resolve_profile, user_profiles_dir
from rig.telemetry.run_folder import git_revision

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ("balance.toml", "fall.toml", "pi-half.toml", "pi.toml", "rig-mock-free.toml",
           "rig-mock.toml", "rig.toml", "sweep-backpack-asymmetry.toml",
           "sweep-rig-friction-noise.toml")


def _write_experiment(folder: Path, name: str, description: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    text = (PROFILES_DIR / "pi.toml").read_text(encoding="utf-8")
    text = re.sub(r"(?m)^description = .*$", f'description = "{description}"', text)
    path = folder / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture
def work(tmp_path, monkeypatch) -> Path:
    """An empty working folder as the cwd, and an empty user folder in ``$RIG_PROFILES``."""
    cwd: Path = tmp_path / "work"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("RIG_PROFILES", str(tmp_path / "user"))
    monkeypatch.delenv("RIG_LOGS", raising=False)
    return cwd


# ------------------------------------------------------------------------- (a) resolution


def test_shipped_profiles_are_package_data() -> None:
    assert PROFILES_DIR == Path(str(rig.__file__)).parent / "profiles"
    assert sorted(p.name for p in PROFILES_DIR.glob("*.toml")) == list(SHIPPED)
    # One copy: in the source tree rig/profiles is the repository's profiles/ folder.
    assert (ROOT / "profiles").is_dir()
    assert PROFILES_DIR.samefile(ROOT / "profiles")


def test_a_name_resolves_path_then_cwd_then_user_then_shipped(work, tmp_path) -> None:
    user = tmp_path / "user"
    cwd_pi = _write_experiment(work / "profiles", "pi", "from cwd")
    user_pi = _write_experiment(user, "pi", "from user")
    user_half = _write_experiment(user, "pi-half", "from user")
    elsewhere = _write_experiment(tmp_path / "elsewhere", "pi", "from a path")

    assert resolve_profile(str(elsewhere)) == elsewhere  # a path wins over every folder
    assert resolve_profile("pi").samefile(cwd_pi)
    assert resolve_profile("pi-half") == user_half
    assert resolve_profile("mock", prefix="rig-") == PROFILES_DIR / "rig-mock.toml"
    assert load_experiment("pi")[0].description == "from cwd"

    found = {p.name: p for p in find_profiles("experiment")}
    assert found["pi"].folder.source == "cwd"
    assert [f.source for f in found["pi"].shadows] == ["user", "shipped"]
    assert found["pi-half"].folder.source == "user"
    assert {p.name: p.folder.source for p in find_profiles("rig")} == {
        "mock": "shipped", "mock-free": "shipped", "rig": "shipped"}
    r = CliRunner().invoke(app, ["list"])
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    folders = lines[1:4]
    assert [ln.split()[0] for ln in folders] == ["./profiles", "user", "shipped"]
    assert "$RIG_PROFILES" in folders[1]
    assert re.search(r"pi +from cwd \[\./profiles; hides user folder, shipped\]", r.output)
    assert re.search(r"pi-half +from user \[user folder; hides shipped\]", r.output)
    assert re.search(r"mock +backend=mock \(rig-mock\.toml\) \[shipped\]", r.output)

    cwd_pi.unlink()
    assert resolve_profile("pi") == user_pi
    user_pi.unlink()
    assert resolve_profile("pi") == PROFILES_DIR / "pi.toml"


def test_the_user_folder_is_platformdirs_unless_rig_profiles(work, monkeypatch) -> None:
    import platformdirs

    monkeypatch.delenv("RIG_PROFILES")
    path, how = user_profiles_dir()
    assert path == Path(platformdirs.user_config_dir("cmg-rig", appauthor=False)) / "profiles"
    assert "platformdirs" in how
    monkeypatch.setenv("RIG_PROFILES", "~/my-profiles")
    assert user_profiles_dir() == (Path.home() / "my-profiles", "$RIG_PROFILES")


def test_an_unknown_name_is_one_line_naming_the_folders(work) -> None:
    r = CliRunner().invoke(app, ["run", "experiment", "nope"])
    assert r.exit_code == 2
    lines = r.output.strip().splitlines()
    assert len(lines) == 1, r.output
    assert "no profile named 'nope' in ./profiles" in lines[0]
    assert str(work / "profiles") in lines[0] and str(PROFILES_DIR) in lines[0]
    assert lines[0].endswith("(known: balance, fall, pi, pi-half)")
    r = CliRunner().invoke(app, ["check", "--rig", "nope"])
    assert r.exit_code == 2 and "(known: mock, mock-free, rig)" in r.output


def test_list_says_why_a_section_is_empty(work, tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(finding, "PROFILES_DIR", tmp_path / "missing")
    r = CliRunner().invoke(app, ["list"])
    assert r.exit_code == 0, r.output
    assert "(none: no experiment profile" in r.output
    assert "(none: no rig profile" in r.output
    assert "the shipped profiles are missing" in r.output
    assert "sw " in r.output  # the controllers are listed all the same


# ---------------------------------------------------------------------------- (b) rig init


def test_init_writes_refuses_and_forces(work, tmp_path) -> None:
    r = CliRunner().invoke(app, ["init", "site"])
    assert r.exit_code == 0, r.output
    target = work / "site" / "profiles"
    assert sorted(p.name for p in target.iterdir()) == list(SHIPPED)
    for name in SHIPPED:
        assert (target / name).read_bytes() == (PROFILES_DIR / name).read_bytes()

    (target / "pi.toml").write_text("# mine\n", encoding="utf-8")
    r = CliRunner().invoke(app, ["init", "site"])
    assert r.exit_code == 2
    assert r.output.strip().splitlines() == [
        f"error: {Path('site/profiles/balance.toml')}: exists; rig init overwrites nothing "
        "(--force to replace it)"]
    assert (target / "pi.toml").read_text(encoding="utf-8") == "# mine\n"

    r = CliRunner().invoke(app, ["init", "site", "--force"])
    assert r.exit_code == 0, r.output
    assert (target / "pi.toml").read_bytes() == (PROFILES_DIR / "pi.toml").read_bytes()

    # The default folder is the working folder, whose ./profiles then comes first.
    r = CliRunner().invoke(app, ["init"])
    assert r.exit_code == 0, r.output
    assert resolve_profile("pi").samefile(work / "profiles" / "pi.toml")


def test_init_never_overwrites_the_shipped_profiles(tmp_path) -> None:
    # In the source tree ROOT/profiles is the shipped folder itself: refused even with --force.
    before = {p.name: p.read_bytes() for p in PROFILES_DIR.glob("*.toml")}
    r = CliRunner().invoke(app, ["init", str(ROOT), "--force"])
    assert r.exit_code == 2
    assert "is the shipped profile itself" in r.output
    assert {p.name: p.read_bytes() for p in PROFILES_DIR.glob("*.toml")} == before


def test_init_into_a_file_is_one_line(work) -> None:
    Path("afile").write_text("x", encoding="utf-8")
    r = CliRunner().invoke(app, ["init", "afile"])
    assert r.exit_code == 2
    assert r.output.strip() == "error: afile: exists and is not a folder"


def test_the_hardware_template_has_every_field_with_a_comment() -> None:
    lines = (PROFILES_DIR / "rig.toml").read_text(encoding="utf-8").splitlines()
    keys: dict[str, set[str]] = {}
    section = ""
    for i, line in enumerate(lines):
        if m := re.match(r"^\[([a-z_.]+)\]", line):
            section = m.group(1)
            continue
        m = re.match(r"^(# )?([A-Za-z0-9_]+) = ", line)
        if not m:
            continue
        keys.setdefault(section, set()).add(m.group(2))
        commented = m.group(1) is not None or "#" in line or lines[i - 1].startswith("#")
        assert commented, f"rig.toml line {i + 1}: {line!r} has no comment"
    data = tomllib.loads("\n".join(lines))
    assert data["backend"]["kind"] == "hardware"
    for name, field in RigProfile.model_fields.items():
        sub = getattr(field.annotation, "model_fields", None)
        if name == "backend" or sub is None:
            continue
        missing = set(sub) - keys.get(name, set())
        assert not missing, f"rig.toml [{name}] lacks {sorted(missing)}"


# --------------------------------------------------------------- (c), (d) version, -m rig


def test_version() -> None:
    r = CliRunner().invoke(app, ["--version"])
    assert r.exit_code == 0
    assert r.output == f"cmg-rig {rig.__version__}\n"
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert meta["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "rig.__version__"}


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "RIG_LOGS", "RIG_PROFILES", "VIRTUAL_ENV")}
    env.update(extra)
    return env


def test_python_m_rig(tmp_path) -> None:
    r = subprocess.run([sys.executable, "-m", "rig", "--help"], cwd=tmp_path,
                       env=_clean_env(PYTHONPATH=str(ROOT)), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "Usage: rig " in r.stdout and "init" in r.stdout


def test_git_revision_is_the_packages_checkout() -> None:
    # This package runs from ROOT: a revision exactly when ROOT is a git work tree.
    in_checkout = (ROOT / ".git").exists() and shutil.which("git") is not None
    assert (git_revision() is not None) == in_checkout


def test_logs_default_to_the_working_folder_or_rig_logs(work, monkeypatch) -> None:
    from rig.experiments.request import RunOptions

    def out_of(args: list[str]) -> Path:
        seen: list[Path] = []

        def fake(**options: object) -> None:
            out = options["out"]
            assert isinstance(out, Path)
            seen.append(out)
            raise typer.Exit(0)

        monkeypatch.setattr("rig.experiments.runner.RunRequest.from_cli", fake)
        CliRunner().invoke(app, ["run", "experiment", "pi", *args])
        return seen[0]

    assert out_of([]) == Path("logs")  # relative: the working folder at run time
    monkeypatch.setenv("RIG_LOGS", "/tmp/somewhere")
    assert out_of([]) == Path("/tmp/somewhere")
    assert out_of(["--out", "mine"]) == Path("mine")
    assert RunOptions.model_fields["out"].default == Path("logs")


# ------------------------------------------------------------------------ (e) the wheel


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with the wheel built from this source tree; returns the venv."""
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    skip = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ("rig", "drivers", "profiles"):
        shutil.copytree(ROOT / name, src / name, symlinks=True, ignore=skip)
    dist = base / "dist"
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
         "-q", "-w", str(dist), str(src)],
        env=_clean_env(), capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, (
        f"{build.stdout}\n{build.stderr}\n(the wheel is built with this interpreter's "
        "setuptools: pip install -e '.[test]')")
    (wheel,) = dist.glob("cmg_rig-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert {f"rig/profiles/{n}" for n in SHIPPED} <= set(names)
    assert "rig/__main__.py" in names and "rig/py.typed" in names
    assert not [n for n in names if n.startswith("profiles/")]

    venv = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    py = venv / "bin" / "python"
    site_dir = Path(subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True, text=True, check=True, timeout=60).stdout.strip())
    install = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index",
         "-q", str(wheel)], env=_clean_env(), capture_output=True, text=True, timeout=300)
    assert install.returncode == 0, install.stdout + install.stderr
    # The dependencies: this interpreter's site-packages, as plain paths (no .pth file of
    # theirs runs, so an editable install of this tree stays out). That venv may well live
    # inside the checkout (CI's .ci-venv), so no path is excluded for where it lies.
    deps = [p for p in sys.path if p.endswith(("site-packages", "dist-packages"))
            and Path(p).is_dir()]
    (site_dir / "zz-test-deps.pth").write_text("\n".join(deps) + "\n", encoding="utf-8")
    return venv


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if p.is_file()}


def test_the_wheel_runs_pi_from_an_empty_folder(installed, tmp_path) -> None:
    here = tmp_path / "empty"
    here.mkdir()
    env = _clean_env(RIG_PROFILES=str(tmp_path / "no-user-profiles"))
    before = _snapshot(installed)
    r = subprocess.run(
        [str(installed / "bin" / "rig"), "run", "experiment", "pi", "--controller", "dsr",
         "--duration", "0.2"], cwd=here, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    (run_dir,) = (here / "logs").iterdir()
    assert [p.name for p in here.iterdir()] == ["logs"]
    manifest = json.loads((run_dir / "manifest.json").read_text(encoding="utf-8"))
    assert manifest["outcome"] == "completed"
    assert manifest["packages"]["cmg-rig"] == rig.__version__
    assert manifest["git_revision"] is None
    shipped = installed.resolve()
    for kind, name in (("experiment", "pi.toml"), ("rig", "rig-mock.toml")):
        path = Path(manifest["profiles"][kind]["path"])
        assert path.name == name and path.resolve().is_relative_to(shipped)
    assert _snapshot(installed) == before, "the run wrote into the install"


def test_the_wheel_lists_checks_and_knows_its_version(installed, tmp_path) -> None:
    here = tmp_path / "repo"
    here.mkdir()
    env = _clean_env(RIG_PROFILES=str(tmp_path / "no-user-profiles"))
    rig_exe = str(installed / "bin" / "rig")

    def run(*args: str) -> str:
        r = subprocess.run(args, cwd=here, env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stdout + r.stderr
        return r.stdout

    assert run(rig_exe, "--version") == f"cmg-rig {rig.__version__}\n"
    out = run(rig_exe, "list")
    assert re.search(r"pi +start at pi .*\[shipped\]", out)
    assert re.search(r"mock +backend=mock \(rig-mock\.toml\) \[shipped\]", out)
    assert str(installed) in out
    check = run(rig_exe, "check")
    assert check.startswith("backend: MOCK (no hardware)")
    assert "sim  ODrive        firmware version" in check
    assert "Usage: rig " in run(str(installed / "bin" / "python"), "-m", "rig", "--help")
    # An installed package has no git revision, even run from inside some git repository.
    if shutil.which("git"):
        subprocess.run(["git", "init", "-q", str(here)], check=True, timeout=60)
        code = ("import rig, importlib.metadata as m; "
                "from rig.telemetry.run_folder import git_revision as g; "
                "print(rig.__file__, g(), m.version('cmg-rig'))")
        path, rev, version = run(str(installed / "bin" / "python"), "-c", code).split()
        assert Path(path).resolve().is_relative_to(installed.resolve())
        assert (rev, version) == ("None", rig.__version__)
