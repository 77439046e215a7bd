"""Ordinary processes get their CPU beside a running bench: ``exo-rt bench --dashboard PORT`` serves
the browser dashboard (``exo-telemetry serve``, SCHED_OTHER) next to the real-time processes, and
Debian's headless Chromium, outside the bench's private namespace (through the loopback relay),
loads the page during the walk and sees the joint values change."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from dashboards.chromium import Chromium
from exo_rt.telemetry.testing import free_port

pytestmark = [pytest.mark.netns, pytest.mark.slow,
              pytest.mark.skipif(os.environ.get("EXO_RT_BROWSER_TESTS", "1") == "0",
                                 reason="EXO_RT_BROWSER_TESTS=0")]

READ = """(() => {
  const seqEl = document.getElementById('state-seq');
  const qEl = document.getElementById('q-hip_l');
  return {seq: seqEl && seqEl.dataset.value !== '' ? Number(seqEl.dataset.value) : null,
          q_hip_l_deg: qEl && qEl.dataset.value !== '' ? Number(qEl.dataset.value) : null,
          points: Number(document.getElementById('plot-tracking').dataset.points)};
})()"""


class _Lines:
    """The bench's output, line by line, read by a thread (a pipe read must not block the test)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._th = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._th.start()

    def _read(self, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self.lines.append(line)

    def wait_for(self, text: str, timeout: float, proc: subprocess.Popen) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            hit = next((ln for ln in self.lines if text in ln), None)
            if hit is not None:
                return hit
            if proc.poll() is not None:
                break
            time.sleep(0.1)
        raise AssertionError(f"{text!r} not in the bench's output:\n{''.join(self.lines[-40:])}")


@pytest.mark.timeout(600)
def test_dashboard_in_chromium_shows_joint_values_changing_during_a_bench_walk(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "bench"
    proc = subprocess.Popen([sys.executable, "-m", "exo_rt.cli", "bench", "--seconds", "30", "--out", str(out),
                             "--dashboard", str(port), "--no-offline", "--no-figures", "--no-can-log"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines = _Lines(proc)
    t0 = time.monotonic()
    times: dict[str, float] = {}
    try:
        lines.wait_for(f"dashboard on http://127.0.0.1:{port}/", 300, proc)
        lines.wait_for("controller enabled", 180, proc)
        times["enabled"] = time.monotonic() - t0
        with Chromium() as browser:
            times["browser"] = time.monotonic() - t0
            browser.navigate(f"http://127.0.0.1:{port}/")
            browser.wait_for("document.getElementById('q-hip_l') !== null "
                             "&& Number(document.getElementById('plot-tracking').dataset.points) > 3",
                             timeout=30)
            first = browser.evaluate(READ)
            times["page"] = time.monotonic() - t0
            time.sleep(1.5)
            second = browser.evaluate(READ)
        assert first["seq"] is not None and second["seq"] > first["seq"], (first, second)
        assert second["q_hip_l_deg"] != first["q_hip_l_deg"], (first, second)  # the leg walks
        assert -90 < second["q_hip_l_deg"] < 90
        assert second["points"] > first["points"]
        # seen: the rest of the walk would only cost suite time; SIGINT stops the bench, which
        # still writes its (partial) report and stops every process it started
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=120) == 130, "".join(lines.lines[-40:])
        times["stopped"] = time.monotonic() - t0
        print("dashboard test times (s):", {k: round(v, 1) for k, v in times.items()})
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    rep = json.loads((out / "report.json").read_text())
    assert rep["stopped_by"].startswith("SIGINT") and not rep["complete"], rep["failures"]
    assert rep["exit_codes"]["daemon"] == 0 and rep["exit_codes"]["plant"] == 0, rep["exit_codes"]
