"""Starting and stopping the ``rerun`` command-line binary (viewer and servers) as a child process.

We run the binary that ships inside the ``rerun-sdk`` wheel (``rerun_cli/rerun``) directly rather
than through the ``rerun`` Python entry point, so that the process we stop is the server itself
and not a wrapper that would leave it orphaned.
"""

from __future__ import annotations

import contextlib
import importlib.util
import ipaddress
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from rig.telemetry.errors import ViewerUnavailableError

_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def rerun_binary() -> Path:
    """Path of the ``rerun`` binary (``$RERUN_CLI_PATH``, the wheel's, or the one on ``$PATH``).

    Raises:
        ViewerUnavailableError: No binary was found.
    """
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return Path(override)
    spec = importlib.util.find_spec("rerun_cli")  # the CLI part of the rerun-sdk wheel
    if spec is not None and spec.submodule_search_locations:
        for folder in spec.submodule_search_locations:
            bundled = Path(folder) / ("rerun.exe" if os.name == "nt" else "rerun")
            if bundled.exists():
                return bundled
    found = shutil.which("rerun")
    if found is None:
        raise ViewerUnavailableError(
            "the rerun binary was not found (rerun-sdk's rerun_cli, or `rerun` on PATH)"
        )
    return Path(found)


def display_problem() -> str | None:
    """Why a native window cannot open here, or None when it probably can."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return "no display: neither $DISPLAY nor $WAYLAND_DISPLAY is set"
    return None


def connect_host(bind: str) -> str:
    """The host a local client should use to reach a server bound to ``bind``."""
    try:
        addr = ipaddress.ip_address(bind)
    except ValueError:
        return bind  # a host name
    if addr.is_unspecified:
        return "127.0.0.1" if addr.version == 4 else "::1"
    return bind


def url_host(host: str) -> str:
    """``host`` as it appears in a URL (IPv6 literals in brackets)."""
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def free_port(bind: str) -> int:
    """A TCP port that is free on ``bind`` right now (the OS picks it)."""
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((bind, 0))
        port: int = s.getsockname()[1]
        return port


def _port_open(host: str, port: int) -> bool:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


class RerunProcess:
    """A running ``rerun`` child process, its output going to a log file.

    Args:
        args: Arguments after the binary.
        detach: Start in a new session, so it outlives this process and Ctrl-C (native viewer).
        log_path: Where its stdout/stderr go (default: a temporary file).

    Raises:
        ViewerUnavailableError: The binary is missing or cannot be started.
    """

    def __init__(
        self, args: Sequence[str], *, detach: bool = False, log_path: Path | None = None
    ) -> None:
        binary = rerun_binary()
        if log_path is None:
            fd, name = tempfile.mkstemp(prefix="rerun-", suffix=".log")
            os.close(fd)
            log_path = Path(name)
        self.log_path = log_path
        self.args = [str(binary), *args]
        env = dict(os.environ)
        env.setdefault("RERUN_APP_ONLY", "true")  # what rr.spawn sets: no first-run analytics text
        with self.log_path.open("wb") as log:
            try:
                self.proc = subprocess.Popen(
                    self.args,
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env=env,
                    start_new_session=detach,
                )
            except OSError as err:
                raise ViewerUnavailableError(f"cannot start {binary}: {err}") from err

    @property
    def pid(self) -> int:
        """Process id."""
        return self.proc.pid

    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc.poll() is None

    def log_tail(self, max_chars: int = 400) -> str:
        """The gist of the process's output, for an error message.

        Its last ``Error:`` line, or else the end of the output (colour codes removed).
        """
        try:
            text = _ANSI.sub("", self.log_path.read_text(encoding="utf-8", errors="replace"))
        except OSError:
            return ""
        errors = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("Error")]
        if errors:
            return errors[-1][-max_chars:]
        return " ".join(text[-max_chars:].split())

    def wait_listening(self, host: str, ports: Sequence[int], timeout_s: float = 15.0) -> None:
        """Wait until every port accepts connections.

        Raises:
            ViewerUnavailableError: The process exited, or the ports did not open in time.
        """
        deadline = time.monotonic() + timeout_s
        pending = list(ports)
        while pending:
            if not self.alive():
                raise ViewerUnavailableError(
                    f"rerun exited with code {self.proc.returncode} before listening on "
                    f"{host}:{pending}: {self.log_tail()}"
                )
            pending = [p for p in pending if not _port_open(host, p)]
            if not pending:
                return
            if time.monotonic() > deadline:
                self.stop()
                raise ViewerUnavailableError(
                    f"rerun did not listen on {host}:{pending} within {timeout_s:.0f} s: "
                    f"{self.log_tail()}"
                )
            time.sleep(0.05)

    def wait_alive(self, seconds: float) -> None:
        """Check that the process is still running after ``seconds`` (an early crash is an error).

        Raises:
            ViewerUnavailableError: The process exited.
        """
        try:
            code = self.proc.wait(timeout=seconds)
        except subprocess.TimeoutExpired:
            return
        raise ViewerUnavailableError(
            f"the rerun viewer exited at once (code {code}): {self.log_tail()}"
        )

    def stop(self, timeout_s: float = 3.0) -> None:
        """Terminate (then kill) the process; idempotent."""
        if self.proc.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                self.proc.kill()
            self.proc.wait(timeout=timeout_s)
