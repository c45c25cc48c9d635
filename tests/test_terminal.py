"""The console's two faces: rich on a terminal, plain text (no ANSI) everywhere else."""

from __future__ import annotations

import io

import pytest
from rich.cells import cell_len
from rich.console import Console

from rig.terminal import Cell, Column, Terminal, format_left, plain_output, plain_table


class _Stream(io.StringIO):
    def __init__(self, tty: bool) -> None:
        super().__init__()
        self.tty = tty

    def isatty(self) -> bool:
        if self.closed:
            raise ValueError("I/O operation on closed file")
        return self.tty


@pytest.mark.parametrize(
    ("tty", "env", "plain"),
    [
        (True, {"TERM": "xterm-256color"}, False),
        (False, {"TERM": "xterm-256color"}, True),  # a pipe, a CI log, CliRunner
        (True, {"TERM": "xterm", "NO_COLOR": "1"}, True),
        (True, {"TERM": "xterm", "NO_COLOR": ""}, False),  # no-color.org: empty is unset
        (True, {"TERM": "dumb"}, True),
        (True, {}, False),
    ],
)
def test_plain_output(tty: bool, env: dict[str, str], plain: bool) -> None:
    assert plain_output(_Stream(tty), env) is plain


def test_plain_output_of_a_closed_stream_is_plain() -> None:
    s = _Stream(True)
    s.close()
    assert plain_output(s, {})


def test_plain_terminal_prints_lines_and_tables_as_text() -> None:
    lines: list[str] = []
    term = Terminal(lines.append)
    assert term.plain
    term.line("  [dsr] warning: something", "warning")
    with term.progress():
        bar = term.add_bar("[dsr]", 10.0)
        term.update_bar(bar, 5.0, 10.0, left_s=3.0, phase="x")  # no bars in plain output
        term.remove_bar(bar)
    assert bar is None
    term.table([Column("metric", justify="left"), Column("sw", "s"), Column("dsr", "s")],
               [["γ̇ sign changes", "0", Cell("12.5", "error")], ["overshoot [rad]", "-", "1"]])
    assert lines == [
        "  [dsr] warning: something",
        "metric            sw [s]   dsr [s]",
        "----------------------------------",
        "γ̇ sign changes         0      12.5",
        "overshoot [rad]        -         1",
    ]
    assert all("\x1b" not in ln for ln in lines)
    assert len({cell_len(ln) for ln in lines[1:]}) == 1


def test_plain_tables_never_wrap_and_have_no_trailing_blanks() -> None:
    rows = [["a", "x" * 300], ["b", ""]]
    lines = plain_table([Column("k", justify="left"), Column("notes", justify="left")], rows)
    assert lines[2] == "a   " + "x" * 300 and lines[3] == "b"


def test_rich_terminal_colours_by_level() -> None:
    buf = io.StringIO()
    term = Terminal(lambda s: None, Console(file=buf, force_terminal=True, width=60,
                                            color_system="standard"))
    assert not term.plain
    term.line("warning: spinning", "warning")
    term.line("ABORTED", "error")
    term.line("x" * 100, "dim", shorten=True)
    out = buf.getvalue()
    assert "\x1b[33mwarning: spinning" in out and "\x1b[1;31mABORTED" in out
    assert "…" in out and "x" * 100 not in out


@pytest.mark.parametrize(("s", "text"), [(None, "-:-- left"), (float("nan"), "-:-- left"),
                                         (0.4, "0:00 left"), (65.2, "1:05 left"),
                                         (7265, "2:01:05 left")])
def test_format_left(s: float | None, text: str) -> None:
    assert format_left(s) == text


def test_rich_tables_put_the_unit_under_the_name_and_wrap_only_what_may_wrap() -> None:
    buf = io.StringIO()
    term = Terminal(lambda s: None, Console(file=buf, width=56, color_system=None))
    term.table([Column("run", justify="left"), Column("RMS error", "N m"),
                Column("notes", justify="left", wrap=True)],
               [["20261217T080227Z_pi_dsr", "6.45", "drive: not armed 2 s after the request"]])
    lines = [ln.rstrip() for ln in buf.getvalue().splitlines()]
    assert lines[0].split() == ["RMS", "error"] and lines[1].split() == ["run", "[N", "m]", "notes"]
    assert lines[3].startswith("20261217T080227Z_pi_dsr        6.45   drive: not")
    assert all(cell_len(ln) <= 56 for ln in lines) and len(lines) > 4  # the notes wrapped
