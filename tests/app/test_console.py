"""What a researcher reads on the console: plain text off a terminal, the summary, the bars, the
levels of the events."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import pytest
from rich.cells import cell_len
from rich.console import Console
from rich.progress import TaskID
from typer.testing import CliRunner

from rig.cli import app
from rig.config import ExperimentProfile, RigProfile
from rig.experiments.console import (
    RequestBars,
    format_metric,
    phase_lengths_s,
    summary_rows,
    time_left_s,
)
from rig.experiments.runner import RunRequest, run_request
from rig.experiments.states import Phase
from rig.terminal import Terminal, plain_table

METRICS = {"escape_time_10_s": 0.14, "escape_time_50_s": math.nan, "rms_error_nm": 6.446,
           "overshoot_rad": None, "gamma_dot_sign_changes_last_s": 12.0,
           "m_est_p2p_last_s": 0.1642, "late_p50_s": 1e-5, "overruns": 0.0}


@pytest.mark.parametrize("lockstep", [True, False])
def test_summary_is_aligned_with_units_and_a_dash_for_missing(lockstep: bool) -> None:
    lines = plain_table(*summary_rows("pi", lockstep, [
        ("sw", "completed", {"rms_error_nm": 9.962}),
        ("dsr", "aborted", METRICS),
    ]))
    head, rule, *rows = lines
    assert head.split() == ["pi:", "metric", "[unit]", "sw", "dsr"]
    assert len({cell_len(x) for x in lines}) == 1, lines  # γ̇ is one cell wide
    by_name = {r[:36].strip(): r[36:].split() for r in rows}
    assert by_name["outcome"] == ["completed", "aborted"]
    assert by_name["escape time 50 % [s]"] == ["-", "-"]  # NaN and missing
    assert by_name["overshoot past saturation [rad]"] == ["-", "-"]  # None
    assert by_name["γ̇ sign changes, last 1 s"] == ["-", "12"]
    assert by_name["M_est peak-to-peak, last 1 s [N m]"] == ["-", "0.1642"]
    late = " ".join(by_name["tick lateness p50 [s]"])
    assert late == ("n/a (lockstep) n/a (lockstep)" if lockstep else "- 1e-05")
    assert "nan" not in "\n".join(lines)


@pytest.mark.parametrize(("v", "text"), [(None, "-"), (math.nan, "-"), (math.inf, "-"),
                                         (True, "-"), ("x", "-"), (0.0, "0"), (3, "3"),
                                         (1.23456e-5, "1.235e-05")])
def test_format_metric(v: object, text: str) -> None:
    assert format_metric(v) == text


def test_time_left_from_the_phases() -> None:
    rig = RigProfile()
    exp = ExperimentProfile.model_validate({
        "name": "pi", "description": "", "start_angle_rad": math.pi, "duration_s": 3.0,
        "controllers": ["dsr"], "move_rate_rad_s": 1.0, "settle_time_s": 0.3,
        "moment": {"kind": "ramp", "rate_nm_s": 280.0, "peak_nm": 10.0,
                   "direction": [1.0, 0.0, 0.0]}})
    lengths = phase_lengths_s(rig, exp, 3.0)
    spin = rig.cmg.Omega_rad_s / rig.esc.spin_up_rate_rad_s2
    assert lengths[Phase.MOVE] == pytest.approx(math.pi + 0.3)
    assert lengths[Phase.SPINUP] == lengths[Phase.SPINDOWN] == pytest.approx(spin)
    total = time_left_s(lengths, None, 0.0)
    assert total == pytest.approx(0.1 + math.pi + 0.3 + 2 * spin + rig.esc.steady_time_s + 3.0
                                  + rig.sequence.rest_time_s)
    left = time_left_s(lengths, Phase.PROFILE, 1.0)
    assert left == pytest.approx(2.0 + rig.sequence.rest_time_s + spin)
    assert time_left_s(lengths, Phase.PROFILE, 99.0) == pytest.approx(left - 2.0)  # late: 0
    assert time_left_s(lengths, Phase.SAFE_STOP, 1.0) == pytest.approx(spin - 1.0)
    assert time_left_s(lengths, Phase.DONE, 0.0) == 0.0


class _Bars(Terminal):
    """Records the bars' updates instead of drawing them."""

    def __init__(self) -> None:
        super().__init__(lambda s: None)
        self.seen: dict[int, list[object]] = {}
        self.n = 0

    def add_bar(self, description: str, total: float) -> TaskID | None:
        self.n += 1
        return TaskID(self.n)

    def update_bar(self, bar: TaskID | None, done: float, total: float, *,
                   left_s: float | None = None, phase: str = "") -> None:
        assert bar is not None
        self.seen[bar] = [done, total, left_s, phase]


def test_bars_turn_run_time_into_wall_time_left() -> None:
    term = _Bars()
    now = [100.0]
    bars = RequestBars(term, ["sw", "dsr"], 20.0, wall=lambda: now[0])
    bars.start("sw")
    bars.update(0.0, 20.0, "arming")
    assert term.seen[2] == [0.0, 20.0, None, "arming"]  # no rate yet
    now[0] += 1.0  # opening the backend: no run time
    bars.update(0.25, 19.75, "arming")  # the first tick: the run's rate starts here
    now[0] += 2.0  # lockstep: 8 s of run time in 2 s
    bars.update(8.25, 11.75, "spinning the rotor up")
    assert term.seen[2] == [8.25, 20.0, 11.75 / 4, "spinning the rotor up"]
    assert term.seen[1] == [8.25, 40.0, 31.75 / 4, "run 1 of 2"]
    bars.finish(20.0)
    now[0] += 3.0
    bars.start("dsr")
    bars.update(0.0, 20.0, "arming")  # the request's rate until this run has one
    assert term.seen[1] == [20.0, 40.0, 20.0 / (20.0 / 6.0), "run 2 of 2"]


def _events(run_dir: Path) -> list[dict[str, object]]:
    return [json.loads(x) for x in (run_dir / "events.jsonl").read_text().splitlines()]


def test_cli_output_off_a_terminal_is_plain_and_events_have_levels(tmp_path: Path) -> None:
    """An ODrive fault in the spin-up: NO_COLOR, no tty (CliRunner): plain lines, one per
    phase change; the safe stop and the end at WARNING in events.jsonl."""
    r = CliRunner().invoke(app, ["run", "experiment", "pi", "--controller", "dsr", "--out",
                                 str(tmp_path), "--fault", "odrive-error@5"],
                           env={"NO_COLOR": "1", "TERM": "xterm-256color"})
    assert r.exit_code == 3, r.output
    assert "\x1b" not in r.output and "\r" not in r.output
    lines = r.output.splitlines()
    (run_dir,) = tmp_path.iterdir()
    assert lines[1] == f"run {run_dir}"
    assert lines[2] == "  [dsr] backend: mock; clock: lockstep"
    assert lines[3].startswith("  [dsr]   real drivers on a virtual CAN bus")
    phases = [x for x in lines if x.startswith("  [dsr] t=")]
    assert [x.split(" s  ", 1)[1] for x in phases] == [
        "arming the gimbal drive", "moving the gimbal to the start angle",
        "spinning the rotor up", "SAFE STOP: gimbal torque zero, rotor spinning down", "done"]
    assert any(x.startswith("  [dsr] ABORTED: drive: axis error") for x in lines)
    summary = lines[lines.index("") + 1:]
    assert len({cell_len(x) for x in summary}) == 1, summary
    assert "nan" not in r.output
    assert summary[3].split()[-1] == "-"  # escape time 10 %: no profile ran
    events = _events(run_dir)
    levels = {str(e["text"]).split(":")[0]: e["level"] for e in events}
    assert levels["arming the gimbal drive"] == "INFO"
    assert levels["SAFE STOP"] == "WARNING"
    assert events[-1]["level"] == "WARNING"
    assert str(events[-1]["text"]).startswith("aborted: drive: axis error")


def test_on_a_terminal_lines_are_coloured_and_the_bars_are_gone_at_the_end(
        tmp_path: Path) -> None:
    req = RunRequest.from_cli(
        experiment="pi", controller="dsr", rig="mock", backend=None, lockstep=True,
        duration=None, seed=0, out=tmp_path, view=False, serve=False, bind="127.0.0.1",
        faults=["odrive-error@5"])
    buf = io.StringIO()
    console = Console(file=buf, force_terminal=True, width=100, color_system="standard")
    (res,) = run_request(req, Terminal(lambda s: None, console))
    assert res.outcome == "aborted"
    out = buf.getvalue()
    assert "\x1b[1;31m  [dsr] t=" in out  # the safe stop in red
    assert "\x1b[1;31m  [dsr] ABORTED: drive: axis error" in out
    assert "metric [unit]" in out and "n/a (lockstep)" in out
    assert _events(res.run_dir)[-1]["level"] == "WARNING"
