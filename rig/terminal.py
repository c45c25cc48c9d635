"""What the ``rig`` command prints: rich on a terminal, plain lines everywhere else.

On a terminal (stdout a tty, ``NO_COLOR`` unset, ``TERM`` not ``dumb``) lines are coloured by
their level, tables are drawn by rich and a run shows progress bars. Otherwise (a pipe, a CI log,
typer's ``CliRunner``) every line is printed as it is, without ANSI codes or bar redraws, and
tables are aligned plain text with an ASCII rule under the header.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Literal, TextIO

from rich import box
from rich.console import Console
from rich.progress import (
    BarColumn,
    Progress,
    TaskID,
    TaskProgressColumn,
    TextColumn,
)
from rich.table import Table
from rich.text import Text

__all__ = ["Cell", "Column", "Echo", "Level", "Terminal", "plain_output"]

Echo = Callable[[str], None]
Level = Literal["info", "dim", "ok", "warning", "error"]

#: The colour of each level on a terminal (nothing in plain output).
STYLES: dict[Level, str] = {
    "info": "", "dim": "dim", "ok": "green", "warning": "yellow", "error": "bold red",
}

#: A header rule of dashes, no borders: the plain tables (and ``box.SIMPLE`` in ASCII).
ASCII_RULE = box.Box("    \n    \n -- \n    \n    \n    \n    \n    \n", ascii=True)


@dataclass(frozen=True)
class Column:
    """A table column: its name, the unit shown in the header, and which side it is aligned to.

    Plain tables have ``name [unit]`` on one line; on a terminal the unit goes on a second
    header line, which keeps the columns of numbers narrow.
    """

    name: str
    unit: str = ""
    justify: Literal["left", "right"] = "right"
    #: On a terminal, wrap this column's text to fit the width (the others never wrap).
    wrap: bool = False

    @property
    def header(self) -> str:
        """``name [unit]``, or the name alone."""
        return f"{self.name} [{self.unit}]" if self.unit else self.name


@dataclass(frozen=True)
class Cell:
    """A table cell with a level (its colour on a terminal)."""

    text: str
    level: Level = "info"


def plain_output(stream: TextIO | None = None, environ: dict[str, str] | None = None) -> bool:
    """Whether output to ``stream`` (stdout) must be plain text.

    Plain when the stream is not a terminal, ``NO_COLOR`` is set to anything but the empty
    string (no-color.org), or ``TERM`` is ``dumb``.
    """
    stream = sys.stdout if stream is None else stream
    env = os.environ if environ is None else environ
    if env.get("NO_COLOR", "") != "" or env.get("TERM") == "dumb":
        return True
    try:
        return not stream.isatty()
    except (AttributeError, ValueError):  # closed, or not a real stream
        return True


class Terminal:
    """Lines with a level, aligned tables and progress bars, rich or plain.

    Args:
        echo: Where plain lines go (one call per line, no newline); ``typer.echo`` in the CLI,
            ``list.append`` in tests.
        console: A rich console for a terminal; ``None`` for plain output through ``echo``.
    """

    def __init__(self, echo: Echo, console: Console | None = None) -> None:
        self.echo = echo
        self.console = console
        self._bars: Progress | None = None
        #: True once a write failed because the terminal hung up (or the pipe closed): the
        #: lines after it are dropped (a run's record is in its folder, not on the terminal).
        self.gone = False

    @classmethod
    def for_stdout(cls, echo: Echo) -> Terminal:
        """Rich on a terminal, plain through ``echo`` otherwise (see :func:`plain_output`)."""
        if plain_output():
            return cls(echo)
        return cls(echo, Console(highlight=False))

    @property
    def plain(self) -> bool:
        """True when the output is plain text."""
        return self.console is None

    def line(self, text: str, level: Level = "info", *, shorten: bool = False) -> None:
        """Print one line (coloured by its level on a terminal).

        ``shorten``: on a terminal, cut at its width with ``…`` instead of wrapping (for
        descriptions; plain output always has the whole line).
        """
        if self.gone:
            return
        try:
            if self.console is None:
                self.echo(text)
            elif shorten:
                self.console.print(text, style=STYLES[level], markup=False, highlight=False,
                                   no_wrap=True,
                                   overflow="ellipsis", crop=True)
            else:
                self.console.print(text, style=STYLES[level], markup=False, highlight=False,
                                   soft_wrap=True)
        except OSError as err:
            self._lost(err)

    def _lost(self, err: OSError) -> None:
        """A write failed: a terminal that hung up, a pipe closed: print nothing more."""
        if err.errno not in _GONE:
            raise err
        self.gone = True

    # ------------------------------------------------------------------ tables

    def table(self, columns: Sequence[Column], rows: Sequence[Sequence[str | Cell]]) -> None:
        """Print an aligned table with the units in the header.

        On a terminal rich fits it to the width (wrapping the columns marked ``wrap``); plain
        tables are never wrapped and have no trailing blanks.
        """
        if self.gone:
            return
        try:
            if self.console is None:
                for text in plain_table(columns, rows):
                    self.echo(text)
            else:
                self.console.print(_table(columns, rows, plain=False))
        except OSError as err:
            self._lost(err)

    # ------------------------------------------------------------------ progress bars

    @contextlib.contextmanager
    def progress(self, refresh_hz: float = 5.0) -> Iterator[None]:
        """Show progress bars (terminal only) while inside; lines printed meanwhile go above.

        ``refresh_hz``: how often rich redraws them, from a thread of its own (a redraw costs
        a few ms of the interpreter; a real-time run asks for fewer).
        """
        if self.console is None or self._bars is not None:
            yield
            return
        bars = Progress(
            TextColumn("{task.description}", markup=False), BarColumn(bar_width=30),
            TaskProgressColumn(), TextColumn("{task.fields[left]}", markup=False),
            TextColumn("{task.fields[phase]}", style="cyan", markup=False),
            console=self.console, transient=True, refresh_per_second=refresh_hz)
        self._bars = bars
        try:
            bars.start()
            try:
                yield
            finally:
                try:
                    bars.stop()
                except OSError as err:
                    self._lost(err)
        finally:
            self._bars = None

    def add_bar(self, description: str, total: float) -> TaskID | None:
        """A new bar (``None`` when no bars are shown)."""
        if self._bars is None:
            return None
        return self._bars.add_task(description, total=max(total, 1e-9), phase="",
                                   left=format_left(None))

    def update_bar(self, bar: TaskID | None, done: float, total: float, *,
                   left_s: float | None = None, phase: str = "") -> None:
        """Move a bar: ``done`` of ``total`` (any unit), about ``left_s`` (wall time) to go."""
        if self._bars is not None and bar is not None:
            self._bars.update(bar, completed=done, total=max(total, done, 1e-9), phase=phase,
                              left=format_left(left_s))

    def remove_bar(self, bar: TaskID | None) -> None:
        """Remove a bar."""
        if self._bars is not None and bar is not None:
            self._bars.remove_task(bar)


#: Write errors of a terminal that is gone (hung up: EIO) or of a closed pipe (EPIPE).
_GONE = (errno.EIO, errno.EPIPE)


def terminal_fds() -> tuple[int, ...]:
    """Which of standard output and error are a terminal.

    Ask before it can hang up: after, ``isatty`` says no.
    """
    out = []
    for fd in (1, 2):
        with contextlib.suppress(OSError, ValueError):
            if os.isatty(fd):
                out.append(fd)
    return tuple(out)


def detach_from_terminal(fds: Sequence[int]) -> None:
    """Point ``fds`` (from :func:`terminal_fds`) at ``/dev/null``.

    For after SIGHUP (the terminal, or the SSH session it was in, is gone): every write to it
    would fail with EIO, in the middle of a safe stop or of writing the logs. Output that goes to
    a file or a pipe is not among ``fds`` and stays as it is. The run's record is in its folder
    (events.jsonl, the manifest), not on the terminal.
    """
    try:
        null = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        return
    try:
        for fd in fds:
            with contextlib.suppress(OSError):
                os.dup2(null, fd)
    finally:
        os.close(null)


def format_left(seconds: float | None) -> str:
    """``1:05 left`` (``-:-- left`` when not known yet); hours as ``2:01:05``."""
    if seconds is None or not seconds >= 0 or seconds == float("inf"):
        return "-:-- left"
    s = round(seconds)
    h, rest = divmod(s, 3600)
    return (f"{h}:{rest // 60:02d}:{rest % 60:02d}" if h else f"{rest // 60}:{rest % 60:02d}"
            ) + " left"


def _table(columns: Sequence[Column], rows: Sequence[Sequence[str | Cell]], *,
           plain: bool) -> Table:
    table = Table(box=ASCII_RULE if plain else box.SIMPLE_HEAD, show_edge=False,
                  header_style="" if plain else "bold", pad_edge=False)
    for c in columns:
        header = c.header if plain or not c.unit else f"{c.name}\n[{c.unit}]"
        table.add_column(Text(header), justify=c.justify, no_wrap=plain or not c.wrap)
    for row in rows:
        cells = [c if isinstance(c, Cell) else Cell(c) for c in row]
        table.add_row(*(Text(c.text, style="" if plain else STYLES[c.level]) for c in cells))
    return table


def plain_table(columns: Sequence[Column], rows: Sequence[Sequence[str | Cell]]) -> list[str]:
    """The lines of a plain table: aligned, a rule of dashes under the header, no ANSI codes."""
    buf = io.StringIO()
    console = Console(file=buf, width=100_000, color_system=None, force_terminal=False,
                      no_color=True, highlight=False, markup=False, emoji=False)
    console.print(_table(columns, rows, plain=True))
    return [ln.rstrip() for ln in buf.getvalue().splitlines()]
