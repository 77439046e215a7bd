"""Measure the CPU share of `exo-telemetry serve` (one SSE client) and `exo-telemetry foxglove`
(no client, no MCAP) fed by a 1 kHz publisher: `.venv/bin/python -m dashboards.bench_cpu`."""

from __future__ import annotations

import os
import threading
import time
import urllib.request

import numpy as np

from exo_rt.telemetry.publisher import TelemetryPublisher
from exo_rt.telemetry.testing import (cli_command, exo7_layout, free_port, loopback_config,
                                      running, wait_for_line)

SECONDS = 10.0


def cpu_seconds(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def produce(pub: TelemetryPublisher, stop: threading.Event) -> None:
    z, one = np.zeros(7), np.ones(4)
    seq, t0 = 0, time.monotonic()
    while not stop.is_set():
        delay = t0 + seq * 1e-3 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        t = seq * 1e-3
        pub.offer_state(seq, t, z, z, z, z, z, z, z, z)
        pub.offer_adapt(seq, t, one, one, z, np.nan, one)
        pub.offer_timing(seq, t, 1e-3, 1e-5, 3e-4, 0)
        pub.offer_health(seq, t, "RUNNING", 0)
        seq += 1


def drain(url: str, stop: threading.Event) -> None:
    with urllib.request.urlopen(url, timeout=10) as r:
        while not stop.is_set() and r.readline():
            pass


def main() -> None:
    zport = free_port()
    cfg = loopback_config(zport, rates={"state": 1000, "adapt": 100, "timing": 100, "health": 2,
                                        "bus": 10})
    stop = threading.Event()
    with TelemetryPublisher(cfg, "bench", exo7_layout()) as pub:
        th = threading.Thread(target=produce, args=(pub, stop))
        th.start()
        try:
            for name in ("serve", "foxglove"):
                port = free_port()
                cmd = cli_command(name, "--connect", f"tcp/127.0.0.1:{zport}", "--port", str(port))
                with running(cmd) as proc:
                    wait_for_line(proc, "ready")
                    if name == "serve":
                        threading.Thread(target=drain, daemon=True,
                                         args=(f"http://127.0.0.1:{port}/stream", stop)).start()
                    time.sleep(1.0)
                    c0, t0 = cpu_seconds(proc.pid), time.monotonic()
                    time.sleep(SECONDS)
                    share = (cpu_seconds(proc.pid) - c0) / (time.monotonic() - t0)
                    print(f"{name}: {100 * share:.1f} % of one core", flush=True)
        finally:
            stop.set()
            th.join()


if __name__ == "__main__":
    main()
