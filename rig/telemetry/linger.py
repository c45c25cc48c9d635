"""A served viewer that outlives its runs: ``rig run experiment ... --serve`` serves until Ctrl-C.

When the runs of a served request have ended, the web viewer's server still holds their
recordings; :func:`linger` keeps it running (and says so: ``viewer still serving at URL — Ctrl-C
to stop``) until Ctrl-C, SIGTERM or the server's own exit, so that the browser keeps the runs
instead of falling back to rerun's welcome page.

Lingering is for a person at a terminal. :func:`lingers` decides: ``--linger``/``--no-linger``
when given, else only when both stdin and stdout are terminals, so that tests, CI and scripts
(``rig run ... --serve | tee``, a pipe, no terminal) never wait for a Ctrl-C nobody will press.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable
from types import FrameType
from typing import Protocol


class _Served(Protocol):
    """What :func:`linger` needs of a :class:`~rig.telemetry.rerun_live.LiveSink`."""

    @property
    def web_url(self) -> str | None: ...

    def end_run(self, timeout_s: float | None = None) -> None: ...

    def wait_server(self) -> int | None: ...


def stdio_is_terminal() -> bool:
    """True when stdin and stdout are both terminals (a person can press Ctrl-C and read)."""
    try:
        return sys.stdin.isatty() and sys.stdout.isatty()
    except (AttributeError, ValueError):  # closed or replaced streams
        return False


def lingers(option: bool | None, *, serve: bool, terminal: Callable[[], bool] = stdio_is_terminal
            ) -> bool:  # fmt: skip
    """Whether a served request keeps serving after its runs.

    Args:
        option: ``--linger`` (True), ``--no-linger`` (False), or None (neither).
        serve: ``--serve`` was given (nothing lingers without it).
        terminal: Whether stdin and stdout are terminals (:func:`stdio_is_terminal`).
    """
    if not serve:
        return False
    return option if option is not None else terminal()


def still_serving_line(url: str) -> str:
    """What the console says while the viewer lingers."""
    return f"viewer still serving at {url} — Ctrl-C to stop"


def linger(sink: _Served, echo: Callable[[str], None]) -> str:
    """Keep the served viewer running until Ctrl-C, SIGTERM, or the server's exit.

    Ends the sink's current run first (what was queued is sent), says where the viewer is, then
    waits. SIGTERM is turned into the same stop as Ctrl-C while it waits (the previous handler
    is put back after). The caller closes the sink.

    Returns:
        Why it stopped: ``"stopped"`` (Ctrl-C / SIGTERM) or ``"the viewer server exited"``.
    """
    sink.end_run()
    previous = signal.getsignal(signal.SIGTERM)

    def _term(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _term)
    try:
        echo(still_serving_line(sink.web_url or "(unknown address)"))
        sink.wait_server()
        return "the viewer server exited"
    except KeyboardInterrupt:
        return "stopped"
    finally:
        signal.signal(signal.SIGTERM, previous)
