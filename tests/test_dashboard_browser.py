"""The browser dashboard in real headless Chromium shows live values that change during a run.

Real parts only: a TelemetryPublisher at 200 Hz over Zenoh on a free loopback port, `exo-telemetry
serve` as a subprocess, Debian's chromium driven over the DevTools protocol.
"""

from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest

from dashboards.chromium import Chromium
from exo_rt.telemetry.publisher import TelemetryPublisher
from exo_rt.telemetry.testing import (cli_command, exo7_layout, free_port, loopback_config,
                                      running, wait_for_line)

# scripts/bootstrap installs chromium unless EXO_RT_BROWSER_TESTS=0; a missing browser otherwise
# fails (in Chromium()) instead of silently skipping the only end-to-end check of the page
pytestmark = pytest.mark.skipif(os.environ.get("EXO_RT_BROWSER_TESTS", "1") == "0",
                                reason="EXO_RT_BROWSER_TESTS=0")

ARTIFACTS = Path(__file__).resolve().parent.parent / "artifacts"
CYCLE_HZ = 200.0
DEVICE = "exo-dash"
P_TRUE = np.array([50.0, 1.0, 16.0, 5.12])


def q_of(seq: int) -> np.ndarray:
    """Joint angles as a function of the cycle number, so the page's q can be checked exactly."""
    t = seq / CYCLE_HZ
    return 0.3 * np.sin(2 * math.pi * 0.5 * t + np.arange(7))


def produce(pub: TelemetryPublisher, stop: threading.Event) -> None:
    z = np.zeros(7)
    seq = 0
    t0 = time.monotonic()
    while not stop.is_set():
        delay = t0 + seq / CYCLE_HZ - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        t = seq / CYCLE_HZ
        q = q_of(seq)
        q_d = q + 0.02 * np.cos(t)
        f = 5.0 * np.sin(2 * math.pi * 0.5 * t + 0.5 * np.arange(7))
        p_hat = P_TRUE * (1.0 - 0.5 * math.exp(-t))
        pub.offer_state(seq, t, q, z, q, q_d, q - q_d, f, z, z)
        pub.offer_adapt(seq, t, p_hat, np.ones(4), z, np.nan, P_TRUE)
        pub.offer_timing(seq, t, 1 / CYCLE_HZ, 20e-6 * (1 + math.sin(t)), 300e-6, 0)
        pub.offer_health(seq, t, "RUNNING", 0)
        seq += 1


@pytest.fixture
def live_run() -> Iterator[str]:
    """A publisher thread and `exo-telemetry serve`; yields the dashboard URL."""
    zport, http = free_port(), free_port()
    cfg = loopback_config(zport, rates={"state": 200, "adapt": 50, "timing": 50, "bus": 0,
                                        "health": 5})
    stop = threading.Event()
    with TelemetryPublisher(cfg, DEVICE, exo7_layout(), cycle_hz=CYCLE_HZ) as pub:
        th = threading.Thread(target=produce, args=(pub, stop), daemon=True)
        th.start()
        try:
            cmd = cli_command("serve", "--connect", f"tcp/127.0.0.1:{zport}", "--port", str(http),
                              "--device", DEVICE, "--rate", "30")
            with running(cmd) as proc:
                wait_for_line(proc, "ready")
                yield f"http://127.0.0.1:{http}/"
        finally:
            stop.set()
            th.join(timeout=10)


READ = """(() => {
  const seqEl = document.getElementById('state-seq');
  const qEl = document.getElementById('q-hip_l');
  const plot = document.getElementById('plot-tracking');
  return {seq: seqEl.dataset.value === '' ? null : Number(seqEl.dataset.value),
          q_hip_l_deg: qEl && qEl.dataset.value !== '' ? Number(qEl.dataset.value) : null,
          points: Number(plot.dataset.points), last_x: plot.dataset.lastX ?? null,
          traces: plot.querySelectorAll('.scatterlayer .trace').length,
          lifecycle: document.getElementById('lifecycle').textContent,
          skipped_state: document.querySelector('#count-state td:nth-child(4)')?.textContent,
          plotly: typeof Plotly === 'undefined' ? null : Plotly.version};
})()"""


def test_dashboard_shows_changing_live_values(live_run: str) -> None:
    with Chromium() as browser:
        browser.navigate(live_run)
        browser.wait_for("document.getElementById('q-hip_l') !== null "  # names from info
                         "&& Number(document.getElementById('plot-tracking').dataset.points) > 3 "
                         "&& Number(document.getElementById('plot-params').dataset.points) > 3 "
                         "&& Number(document.getElementById('plot-timing').dataset.points) > 3",
                         timeout=30)
        first = browser.evaluate(READ)
        time.sleep(1.0)
        second = browser.evaluate(READ)
        ARTIFACTS.mkdir(exist_ok=True)
        browser.screenshot(ARTIFACTS / "dashboard.png")

    assert first["plotly"], "plotly.js did not load from the local server"
    assert second["seq"] > first["seq"], (first, second)
    assert second["q_hip_l_deg"] != first["q_hip_l_deg"]
    assert second["last_x"] != first["last_x"] and second["points"] > first["points"]
    # the number on the page is the published q of hip_l for the sequence number shown with it
    assert second["q_hip_l_deg"] == pytest.approx(math.degrees(q_of(second["seq"])[1]), abs=1e-9)
    assert second["traces"] == 4  # q and q_d of the two default joints, drawn by plotly
    assert second["lifecycle"] == "RUNNING"
    # 200 Hz in, 30 frames/s out: the page says how many state samples it never saw
    assert int(second["skipped_state"]) > 0
    assert (ARTIFACTS / "dashboard.png").stat().st_size > 10_000
