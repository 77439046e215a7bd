"""`exo-telemetry watch --once` in another process renders the live values of a publisher."""

from __future__ import annotations

import subprocess
import threading

import numpy as np

from exo_rt.telemetry.publisher import TelemetryPublisher
from exo_rt.telemetry.testing import cli_command, exo7_layout, free_port, loopback_config


def test_watch_once_renders_live_values() -> None:
    port = free_port()
    lay = exo7_layout()
    cfg = loopback_config(port, rates={"state": 100, "adapt": 50, "timing": 50, "health": 20})
    q = 0.1 * np.arange(1, 8)  # hip_l = 0.2 rad = 11.46 deg
    z = np.zeros(7)
    f = np.arange(7) * 1.5 + 0.25  # shank_l = 3.25 Nm
    p_true = np.array([50.0, 1.0, 16.0, 5.12])
    p_hat = np.array([45.0, 1.0, 16.0, 5.12])  # m_l -10 %
    stop = threading.Event()

    def produce(pub: TelemetryPublisher) -> None:
        seq = 0
        while not stop.wait(0.001):
            pub.offer_state(seq, seq * 1e-3, q, z, q, q, z, f, z, z)
            pub.offer_adapt(seq, seq * 1e-3, p_hat, np.ones(4), z, np.nan, p_true)
            pub.offer_timing(seq, seq * 1e-3, 1.0e-3, 12e-6, 250e-6, 3)
            pub.offer_health(seq, seq * 1e-3, "RUNNING", 0)
            seq += 1

    with TelemetryPublisher(cfg, "exo-w", lay) as pub:
        th = threading.Thread(target=produce, args=(pub,))
        th.start()
        try:
            r = subprocess.run(
                cli_command("watch", "--once", "--seconds", "20", "--connect",
                            f"tcp/127.0.0.1:{port}", "--device", "exo-w"),
                capture_output=True, text=True, timeout=60,
            )
        finally:
            stop.set()
            th.join()
    out = r.stdout
    assert r.returncode == 0, r.stderr
    assert "lifecycle RUNNING" in out and "alive yes" in out
    rows = {line.split()[0]: line for line in out.splitlines() if line.split()}
    assert "11.46" in rows["hip_l"]           # q of hip_l in degrees, from the live stream
    assert "3.25" in rows["knee_l"]           # f of shank_l, same row
    assert "m_l 45/50 (-10.0%)" in out        # p̂ against the truth
    assert "overruns 3" in out and "compute 250.0 us" in out
    assert "daemon dropped: state 0" in out
