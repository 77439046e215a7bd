"""Cost of telemetry on the control cycle, and delivery at full rate (a benchmark, not a test).

Same run, two phases of paced 1 kHz cycles doing the same representative work (state fill plus
a 7x7 solve): A with a disabled publisher (the no-op API), B with full-rate state, adapt,
timing, bus, health and a subscriber in another process (`exo-telemetry stats`). Reports the
producer-side per-cycle cost p50/p99/max in both phases and their ratio, the offer() cost alone,
delivery ratio and one-way latency (receive minus the cycle's time.monotonic()).

    .venv/bin/python benchmarks/bench_telemetry.py [--cycles 5000] [--json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

from exo_rt.telemetry.config import TelemetryConfig
from exo_rt.telemetry.publisher import TelemetryPublisher
from exo_rt.telemetry.testing import (
    StateSource, cli_command, exo7_layout, free_port, loopback_config, running, wait_for_line,
)


def run_phase(pub: TelemetryPublisher, n: int, src: StateSource) -> tuple[np.ndarray, np.ndarray]:
    """Per-cycle (work + offers) and offers-only durations in seconds."""
    cycle = np.empty(n)
    offer = np.empty(n)
    rng = np.random.default_rng(0)
    a = rng.standard_normal((7, 7)) + 7 * np.eye(7)
    b = rng.standard_normal(7)
    p4 = np.array([50.0, 1.0, 16.0, 5.12])
    ones = np.ones(4)
    t0 = time.monotonic()
    for seq in range(n):
        deadline = t0 + seq * 1e-3
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        c0 = time.perf_counter()
        now = time.monotonic()
        src.fill(seq)
        np.linalg.solve(a, b)  # stand-in for the control law's work
        o0 = time.perf_counter()
        pub.offer_state(seq, now, src.q, src.v, src.q0, src.q_d, src.e, src.f, src.u_d, src.u_a)
        pub.offer_adapt(seq, now, p4, ones, src.e, p4, p4)
        pub.offer_timing(seq, now, 1e-3, 1e-5, 2e-4, 0)
        pub.offer_bus(seq, now, 0.4, seq, seq, 0, 0)
        pub.offer_health(seq, now, "RUNNING", 0)
        c1 = time.perf_counter()
        cycle[seq] = c1 - c0
        offer[seq] = c1 - o0
    return cycle, offer


def pct_us(x: np.ndarray) -> dict[str, float]:
    return {"p50": float(np.percentile(x, 50) * 1e6), "p99": float(np.percentile(x, 99) * 1e6),
            "max": float(x.max() * 1e6)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--switch-interval", type=float, default=None,
                    help="sys.setswitchinterval for the run (CPython default 0.005 s)")
    args = ap.parse_args()
    if args.switch_interval:
        sys.setswitchinterval(args.switch_interval)
    lay = exo7_layout()
    src = StateSource(lay)
    off = TelemetryPublisher(TelemetryConfig.from_dict({"enabled": False}), "bench", lay)
    cyc_a, off_a = run_phase(off, args.cycles, src)

    port = free_port()
    cfg = loopback_config(port, rates={"state": 1000, "adapt": 1000, "timing": 1000,
                                       "bus": 1000, "health": 1000})
    with TelemetryPublisher(cfg, "bench", lay) as pub:
        with running(cli_command("stats", "state", "--connect", f"tcp/127.0.0.1:{port}",
                                 "--device", "bench", "--count", str(args.cycles),
                                 "--seconds", str(args.cycles / 1000 + 30)),
                     stdout=subprocess.PIPE) as sub:
            wait_for_line(sub, "ready")
            assert pub.wait_for_subscribers("state")
            cyc_b, off_b = run_phase(pub, args.cycles, src)
            pub.flush()
            out, _ = sub.communicate(timeout=60)
        stats = pub.stats()
    recv = json.loads(out)
    result = {
        "cycles": args.cycles,
        "cycle_without_telemetry_us": pct_us(cyc_a),
        "cycle_with_telemetry_us": pct_us(cyc_b),
        "p99_ratio_with_over_without": pct_us(cyc_b)["p99"] / pct_us(cyc_a)["p99"],
        "offer_calls_us_enabled": pct_us(off_b),
        "offer_calls_us_disabled": pct_us(off_a),
        "state_delivery_ratio": recv["received"] / args.cycles,
        "state_in_order": recv["in_order"],
        "state_latency_ms": recv["latency_ms"],
        "publisher": {k: stats[k] for k in ("state", "put_errors")},
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
