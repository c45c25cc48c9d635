"""Telemetry test helpers: synthetic runs, the socket table, a tiny headless-Chromium driver."""

from __future__ import annotations

import base64
import contextlib
import errno
import json
import os
import select
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rig.telemetry.ring import TelemetryRing
from rig.telemetry.writer import TelemetryWriter

# 24 columns, as the runner would log them for the rig (N = 1), plus a sequence number
COLUMNS_N1: tuple[str, ...] = (
    "t", "seq", "M_ref", "M_est", "gamma", "gamma_dot", "gamma_dot_ref", "gamma_ddot_f",
    "u_est", "u_cmd", "u_meas", "p_est", "Omega", "delta_O", "delta_sat", "delta_uns",
    "delta_SR", "tick_late_s", "tick_compute_s", "w_sat", "w_uns", "enc_age_s", "iq_a", "vbus_v",
)  # fmt: skip
META_N1: dict[str, Any] = {
    "rate_hz": 500.0,
    "gimbal_axes": [[0.0, 0.0, 1.0]],
    "spin_axes0": [[1.0, 0.0, 0.0]],
    "J_Ws": 0.02,
}


def synthetic_rows(
    n: int,
    columns: Sequence[str] = COLUMNS_N1,
    *,
    start_angle_rad: float = np.pi,
    escape: bool = True,
    seed: int = 0,
) -> np.ndarray:
    """Plausible rig telemetry: the paper's ramp, a gimbal that moves (or not) towards 2π."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    t = k / 500.0
    m_ref = np.minimum(280.0 * t, 10.0)
    travel = (2 * np.pi - start_angle_rad) if escape else 0.05
    gamma = start_angle_rad + travel * (1 - np.exp(-t / 0.6)) + 0.002 * rng.standard_normal(n)
    gamma_dot = np.gradient(gamma, t) if n > 1 else np.zeros(n)
    omega = np.full(n, 419.0)
    m_est = 0.02 * omega * gamma_dot * -np.sin(gamma)
    u = 0.0397 * np.gradient(gamma_dot, t) if n > 1 else np.zeros(n)
    values = {
        "t": t, "seq": k.astype(float), "M_ref": m_ref, "M_est": m_est, "gamma": gamma,
        "gamma_dot": gamma_dot, "gamma_dot_ref": gamma_dot * 1.05, "gamma_ddot_f": u / 0.0397,
        "u_est": u, "u_cmd": u * 1.02, "u_meas": u + 0.01 * rng.standard_normal(n),
        "p_est": u * gamma_dot, "Omega": omega, "delta_O": np.sin(gamma) ** 2,
        "delta_sat": np.clip(np.cos(gamma), 0, 1), "delta_uns": np.clip(-np.cos(gamma), 0, 1),
        "delta_SR": np.sin(gamma) ** 2, "tick_late_s": np.abs(2e-6 * rng.standard_normal(n)),
        "tick_compute_s": np.full(n, 150e-6),
    }  # fmt: skip
    out = np.zeros((n, len(columns)))
    for j, c in enumerate(columns):
        out[:, j] = values.get(c, np.sin(t * (j + 1)))
    return out


def write_run(
    run_dir: Path,
    *,
    controller: str,
    start_angle_rad: float,
    metrics: dict[str, float | None] | None = None,
    n: int = 1500,
    escape: bool = True,
    columns: Sequence[str] = COLUMNS_N1,
    meta: dict[str, Any] | None = None,
    outcome: str = "completed",
    experiment: str | None = None,
    manifest_extra: dict[str, Any] | None = None,
) -> Path:
    """A run folder written the real way (ring -> TelemetryWriter) plus a manifest."""
    ring = TelemetryRing(columns, n + 10)
    rows = synthetic_rows(n, columns, start_angle_rad=start_angle_rad, escape=escape)
    with TelemetryWriter(ring, run_dir, meta=meta or META_N1, flush_period_s=0.01) as w:
        for r in rows:
            assert ring.push(r)
    manifest = {
        "experiment": experiment or f"start_{start_angle_rad:.4f}",
        "controller": controller,
        "start_angle_rad": start_angle_rad,
        "backend": "mock",
        "seed": 0,
        "outcome": outcome,
        "reason": None if outcome == "completed" else "operator stop",
        "started_utc": "2026-12-13T20:00:00Z",
        "ended_utc": "2026-12-13T20:00:03Z",
        "metrics": metrics or {},
        **(manifest_extra or {}),
    }
    (run_dir / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    assert w.stats.rows_written == n
    return run_dir


# --- the socket table -------------------------------------------------------------------------


def listening_sockets(port: int) -> list[tuple[str, int, int]]:
    """(local address, port, inode) of every TCP socket in LISTEN state on ``port``."""
    out = []
    for name, family in (("/proc/net/tcp", 4), ("/proc/net/tcp6", 6)):
        with contextlib.suppress(FileNotFoundError):
            for line in Path(name).read_text().splitlines()[1:]:
                parts = line.split()
                local, state, inode = parts[1], parts[3], int(parts[9])
                if state != "0A":  # LISTEN
                    continue
                addr_hex, port_hex = local.split(":")
                if int(port_hex, 16) != port:
                    continue
                raw = bytes.fromhex(addr_hex)
                if family == 4:
                    addr = ".".join(str(b) for b in raw[::-1])
                else:  # four little-endian 32-bit words
                    words = [raw[i : i + 4][::-1] for i in range(0, 16, 4)]
                    addr = ":".join(b"".join(words).hex()[i : i + 4] for i in range(0, 32, 4))
                out.append((addr, port, inode))
    return out


def socket_inodes_of(pid: int) -> set[int]:
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        with contextlib.suppress(OSError):
            target = os.readlink(fd)
            if target.startswith("socket:["):
                inodes.add(int(target[8:-1]))
    return inodes


# --- headless Chromium over the DevTools protocol (pipe transport) -----------------------------

CHROMIUM = "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else shutil.which("chromium")


class HeadlessChromium:
    """Chromium with ``--remote-debugging-pipe``: commands on fd 3, replies on fd 4 (NUL-framed).

    A screenshot flag alone is not enough: the web viewer compiles its wasm bundle in real time,
    which ``--virtual-time-budget`` does not wait for, so we poll screenshots instead.
    """

    def __init__(self, binary: str, size: tuple[int, int] = (1280, 800)) -> None:
        to_r, self._w = os.pipe()
        self._r, from_w = os.pipe()
        self._profile = tempfile.mkdtemp(prefix="chromium-")

        def fds() -> None:  # in the child: the pipe ends become fds 3 and 4 (inheritable)
            os.dup2(to_r, 3)
            os.dup2(from_w, 4)

        self.proc = subprocess.Popen(
            [binary, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
             "--no-first-run", "--disable-background-networking", "--disable-component-update",
             "--disable-sync", f"--user-data-dir={self._profile}",
             f"--window-size={size[0]},{size[1]}", "--remote-debugging-pipe", "about:blank"],
            preexec_fn=fds, close_fds=False,
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        os.close(to_r)
        os.close(from_w)
        self._buf = b""
        self._id = 0

    def call(self, method: str, params: dict[str, Any] | None = None, *,
             session: str | None = None, timeout_s: float = 30.0) -> dict[str, Any]:  # fmt: skip
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while True:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    result: dict[str, Any] = reply["result"]
                    return result
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"chromium: no reply to {method}")
            ready, _, _ = select.select([self._r], [], [], left)
            if ready:
                chunk = os.read(self._r, 1 << 20)
                if not chunk:
                    raise RuntimeError("chromium exited")
                self._buf += chunk

    def open(self, url: str) -> str:
        target = self.call("Target.createTarget", {"url": url})["targetId"]
        session: str = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
            "sessionId"
        ]
        return session

    def screenshot(self, session: str) -> bytes:
        data = self.call("Page.captureScreenshot", {"format": "png"}, session=session)["data"]
        return base64.b64decode(data)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.call("Browser.close", timeout_s=5)
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        os.close(self._w)
        os.close(self._r)
        shutil.rmtree(self._profile, ignore_errors=True)


class FailingWrites:
    """A text file whose ``write`` raises ENOSPC when ``full(len(text))`` says so.

    Stands in for the file ``Path.open`` returned, in tests that fill the disk under one
    writer; every attempted write's length is appended to ``attempts``.
    """

    def __init__(self, f: Any, full: Callable[[int], bool], attempts: list[int]) -> None:
        self.f, self.full, self.attempts = f, full, attempts

    def write(self, text: str) -> int:
        self.attempts.append(len(text))
        if self.full(len(text)):
            raise OSError(errno.ENOSPC, "No space left on device")
        return int(self.f.write(text))

    def __getattr__(self, name: str) -> Any:
        return getattr(self.f, name)

    def __enter__(self) -> FailingWrites:
        return self

    def __exit__(self, *exc: object) -> None:
        self.f.close()
