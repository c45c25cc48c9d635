"""Side by side with another checkout: a benchmark's worker process that imports ``rig`` from it.

:class:`Baseline` starts the calling script again as ``SCRIPT --worker PATH`` with
``PYTHONPATH=PATH`` in front, so that the worker's ``rig`` and ``drivers`` are the other
checkout's; the worker answers one JSON line per request on its stdout (:func:`serve`). The
parent then runs its own rounds and the worker's in turn (A B B A …: :func:`order`), so that a
drift of the host's load weighs on both sides equally. Used by ``bench_allocation.py``,
``bench_mock.py`` and ``bench_session.py``.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import drivers
import rig


class Baseline:
    """``script --worker root`` in a worker process that imports ``rig`` from ``root``.

    Args:
        script: The benchmark script to run in the worker (the caller's ``__file__``).
        root: Root of the other checkout.
    """

    def __init__(self, script: str, root: Path) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(root), os.environ.get("PYTHONPATH", "")) if p
        )
        self.proc = subprocess.Popen(
            [sys.executable, script, "--worker", str(root)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            text=True,
        )
        #: Where the worker imported ``rig`` from.
        self.rig_file: str = self.ask({"cmd": "hello"})

    def ask(self, cmd: dict[str, object]) -> Any:
        """Send one request, return the worker's answer."""
        stdin, stdout = self.proc.stdin, self.proc.stdout
        if stdin is None or stdout is None:
            raise SystemExit("baseline worker has no pipes")
        stdin.write(json.dumps(cmd) + "\n")
        stdin.flush()
        line = stdout.readline()
        if not line:
            raise SystemExit(f"baseline worker exited (code {self.proc.wait()})")
        return json.loads(line)["ok"]

    def close(self) -> None:
        """End the worker (it exits at the end of its stdin)."""
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait()


def serve(root: Path, handle: Callable[[dict[str, Any]], Any]) -> None:
    """The worker's side: answer each JSON request on stdin with ``handle``'s JSON on stdout.

    Raises:
        SystemExit: ``rig`` or ``drivers`` was not imported from ``root`` (a stale editable
            install or a PYTHONPATH that wins would measure the wrong tree).
    """
    for pkg in (rig, drivers):
        file = pkg.__file__ or "?"
        if not Path(file).resolve().is_relative_to(root.resolve()):
            raise SystemExit(f"baseline worker: imported {pkg.__name__} from {file}, "
                             f"not from {root}")  # fmt: skip
    # The answers go on the real stdout; whatever the measured code prints goes to stderr.
    out = sys.stdout
    sys.stdout = sys.stderr
    for line in sys.stdin:
        cmd = json.loads(line)
        reply = rig.__file__ if cmd["cmd"] == "hello" else handle(cmd)
        print(json.dumps({"ok": reply}), file=out, flush=True)


def order(rounds: int) -> Iterator[tuple[int, tuple[str, str]]]:
    """``(round, sides)``: ``("new", "old")`` in even rounds, ``("old", "new")`` in odd ones."""
    for r in range(rounds):
        yield r, (("new", "old") if r % 2 == 0 else ("old", "new"))


def ratios(new: Sequence[float], old: Sequence[float]) -> str:
    """``median [min-max]`` of the per-round ratios new/old."""
    per_round = [a / b for a, b in zip(new, old, strict=True) if b]
    if not per_round:
        return "-"
    return (f"{statistics.median(per_round):.3f} "
            f"[{min(per_round):.3f}-{max(per_round):.3f}]")  # fmt: skip
