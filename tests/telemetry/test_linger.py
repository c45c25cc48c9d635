"""A served run serves on after it ends until Ctrl-C (on a terminal only); ``rig view``'s checks."""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rig.cli import app
from rig.telemetry import linger as linger_mod
from rig.telemetry import viewer
from rig.telemetry.linger import linger, lingers, still_serving_line
from rig.telemetry.rerun_live import LiveSink


class _FakeSink:
    """What linger uses of a LiveSink; ``wait_server`` does what the test says."""

    web_url = "http://127.0.0.1:9090/?url=x"

    def __init__(self, wait: Callable[[], int | None]) -> None:
        self._wait = wait
        self.ended = 0

    def end_run(self, timeout_s: float | None = None) -> None:
        self.ended += 1

    def wait_server(self) -> int | None:
        return self._wait()


def _interrupt() -> int:
    raise KeyboardInterrupt


def test_lingers_only_with_serve_and_by_default_only_on_a_terminal():
    assert lingers(None, serve=True, terminal=lambda: True)
    assert not lingers(None, serve=True, terminal=lambda: False)  # tests, CI, pipes
    assert lingers(True, serve=True, terminal=lambda: False)
    assert not lingers(False, serve=True, terminal=lambda: True)
    assert not lingers(True, serve=False, terminal=lambda: True)
    assert not linger_mod.stdio_is_terminal()  # pytest captures stdout: never a terminal here


def test_ctrl_c_stops_the_lingering_viewer():
    lines: list[str] = []
    sink = _FakeSink(_interrupt)
    assert linger(sink, lines.append) == "stopped"
    assert lines == [still_serving_line(sink.web_url)]
    assert lines[0] == "viewer still serving at http://127.0.0.1:9090/?url=x — Ctrl-C to stop"
    assert sink.ended == 1  # the run's queue was sent first


def test_sigterm_stops_it_too_and_the_old_handler_comes_back():
    before = signal.getsignal(signal.SIGTERM)
    lines: list[str] = []

    def echo(line: str) -> None:  # the signal arrives right after the line
        lines.append(line)
        os.kill(os.getpid(), signal.SIGTERM)

    def wait_forever() -> int:
        signal.pause()  # only the signal ends this
        return 0

    assert linger(_FakeSink(wait_forever), echo) == "stopped"
    assert len(lines) == 1
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_server_that_exits_ends_the_wait():
    assert linger(_FakeSink(lambda: 0), lambda _: None) == "the viewer server exited"


def _serve_on_loopback_and_record(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Track the served sink; its wait_server delivers a real SIGINT (a fake Ctrl-C)."""
    calls: list[str] = []

    def fake_ctrl_c(self: LiveSink) -> int | None:
        calls.append("wait")
        assert self.process is not None and self.process.alive()  # still serving meanwhile
        os.kill(os.getpid(), signal.SIGINT)
        signal.pause()
        return None

    monkeypatch.setattr(LiveSink, "wait_server", fake_ctrl_c)
    return calls


def _run(out: Path, *extra: str):
    return CliRunner().invoke(app, [
        "run", "experiment", "pi", "--serve", "--lockstep", "--controller", "sw",
        "--duration", "0.1", "--out", str(out), *extra])  # fmt: skip


def test_a_served_lockstep_run_off_a_terminal_ends_without_waiting(tmp_path, monkeypatch):
    calls = _serve_on_loopback_and_record(monkeypatch)
    result = _run(tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert "live web viewer: http://127.0.0.1:" in result.output
    assert "still serving" not in result.output and calls == []


def test_linger_serves_until_ctrl_c_then_exits_with_the_runs_outcome(tmp_path, monkeypatch):
    calls = _serve_on_loopback_and_record(monkeypatch)
    result = _run(tmp_path / "out", "--linger")
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    (still,) = [ln for ln in lines if "still serving" in ln]
    assert still.startswith("viewer still serving at http://127.0.0.1:")
    assert still.endswith(" — Ctrl-C to stop")
    assert lines[-1] == "viewer: stopped" and calls == ["wait"]
    assert lines.index(still) > next(i for i, ln in enumerate(lines) if "outcome" in ln)


@pytest.mark.parametrize(
    ("args", "message"),
    [(["--linger"], "--linger: only with --serve"),
     (["--no-linger", "--view"], "--no-linger: only with --serve")],
)  # fmt: skip
def test_linger_without_serve_is_one_line_and_exit_2(tmp_path, args, message):
    result = CliRunner().invoke(app, ["run", "experiment", "pi", "--out", str(tmp_path), *args])
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [f"error: command line: {message} (the native "
                                                  "viewer of --view stays open by itself)"]


@pytest.mark.parametrize(
    ("args", "message"),
    [(["--bind", "not-an-address"], "--bind = 'not-an-address': not an IP address"),
     (["--bind", "224.0.0.1"], "--bind = '224.0.0.1': a multicast address"),
     (["--port", "70000"], "--port = 70000: allowed: 1 <= port <= 65535"),
     (["--port", "0"], "--port = 0: allowed: 1 <= port <= 65535")],
)  # fmt: skip
def test_rig_view_checks_bind_and_port_before_anything(runs_pi, args, message):
    result = CliRunner().invoke(app, ["view", str(runs_pi[0]), "--serve", *args])
    assert result.exit_code == 2, result.output
    (line,) = result.output.strip().splitlines()
    assert line.startswith(f"error: command line: {message}")


def test_rig_view_and_rig_logs_find_runs_in_rig_logs(runs_pi, tmp_path, monkeypatch):
    logs = runs_pi[0].parent
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    monkeypatch.setenv("RIG_LOGS", str(logs))
    listed = CliRunner().invoke(app, ["logs"])
    assert listed.exit_code == 0 and runs_pi[0].name in listed.output
    opened: list[list[Path]] = []
    monkeypatch.setattr(viewer, "open_runs", lambda paths, **kw: opened.append(list(paths)))
    viewed = CliRunner().invoke(app, ["view", runs_pi[0].name, str(runs_pi[1])])
    assert viewed.exit_code == 0, viewed.output
    assert opened == [[logs / runs_pi[0].name, runs_pi[1]]]
    monkeypatch.undo()
    missing = CliRunner().invoke(app, ["view", "nothing", "--serve"])
    assert missing.exit_code == 1
    assert missing.output == "error: nothing: no rerun recording (recording.rrd) there\n"
