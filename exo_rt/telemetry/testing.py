"""Helpers shared by the telemetry tests and benchmark: ports, processes, paced producers.

Real components only: these start real `exo-telemetry` processes and real Zenoh sessions.
"""

from __future__ import annotations

import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from .config import TelemetryConfig
from .schema import Layout

EXO7_JOINTS = ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r")
EXO7_LINKS = ("torso", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")


def exo7_layout() -> Layout:
    return Layout(7, 7, joint_names=EXO7_JOINTS, link_names=EXO7_LINKS)


def free_port() -> int:
    """A TCP port free right now on loopback (bind to 0), so parallel tests do not collide."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_config(port: int, **table: object) -> TelemetryConfig:
    zen = {"listen": [f"tcp/127.0.0.1:{port}"]}
    return TelemetryConfig.from_dict({**table, "zenoh": zen})


def cli_command(*args: str) -> list[str]:
    """Run the console script through this interpreter (works without the venv on PATH)."""
    return [sys.executable, "-m", "exo_rt.telemetry.cli", *args]


@contextmanager
def running(cmd: list[str], stdout: Path | int = subprocess.DEVNULL) -> Iterator[subprocess.Popen]:
    """Start a process; on exit SIGINT it, then kill it if it does not stop, always reaped."""
    out = open(stdout, "wb") if isinstance(stdout, Path) else stdout
    proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.PIPE)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if proc.stderr:
            proc.stderr.close()
        if isinstance(stdout, Path):
            out.close()


def wait_for_line(proc: subprocess.Popen, text: str, timeout: float = 20.0) -> str:
    """Read the process's stderr until a line contains `text`; raise with what was seen."""
    assert proc.stderr is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stderr, selectors.EVENT_READ)
    seen = b""
    deadline = time.monotonic() + timeout
    fd = proc.stderr.fileno()
    while time.monotonic() < deadline:
        if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
            break
        chunk = os.read(fd, 4096)
        if not chunk:
            break
        seen += chunk
        if text.encode() in seen:
            sel.close()
            return seen.decode(errors="replace")
    sel.close()
    raise TimeoutError(f"{text!r} not seen on stderr of {proc.args}; got {seen.decode()[-2000:]!r}")


class StateSource:
    """Deterministic per-cycle values so receivers can check every field exactly."""

    def __init__(self, lay: Layout) -> None:
        n, m = lay.n_joints, lay.n_cuffs
        self.n, self.m = n, m
        self.q = np.zeros(n)
        self.v = np.zeros(n)
        self.q0 = np.zeros(n)
        self.q_d = np.zeros(n)
        self.e = np.zeros(n)
        self.f = np.zeros(m)
        self.u_d = np.zeros(n)
        self.u_a = np.zeros(n)
        self._j = np.arange(n, dtype=float)
        self._k = np.arange(m, dtype=float)

    def fill(self, seq: int) -> None:
        s = float(seq)
        np.multiply(self._j, 0.1, out=self.q)
        self.q += np.sin(s * 1e-3)
        np.multiply(self._j, s * 1e-4, out=self.v)
        self.q0[:] = self.q
        self.q0 -= 0.01
        np.add(self.q, 0.001, out=self.q_d)
        np.subtract(self.q, self.q_d, out=self.e)
        np.multiply(self._k, np.cos(s * 1e-3), out=self.f)
        np.multiply(self._j, s, out=self.u_d)
        np.clip(self.u_d, -100.0, 100.0, out=self.u_a)

    def expected(self, seq: int) -> dict[str, list[float]]:
        self.fill(seq)
        return {"q": self.q.tolist(), "v": self.v.tolist(), "q0": self.q0.tolist(),
                "q_d": self.q_d.tolist(), "e": self.e.tolist(), "f": self.f.tolist(),
                "u_desired": self.u_d.tolist(), "u_applied": self.u_a.tolist()}


def paced(n_cycles: int, period: float, body: Callable[[int, float], None]) -> None:
    """Call body(seq, t) on absolute deadlines (no drift), sleeping between cycles."""
    t0 = time.monotonic()
    for seq in range(n_cycles):
        deadline = t0 + seq * period
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        body(seq, time.monotonic())
