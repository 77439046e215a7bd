"""Receive cost per frame of a CanPort: virtual (in-process) and udp_multicast (two processes in a
private network namespace), as ratios against an in-run baseline (queue.Queue put+get).

    .venv/bin/python benchmarks/bench_busload.py [--frames 22000]

Also prints the bus load of configs/busload-example.toml. Absolute microseconds are noisy on the
shared 2-core machine; the ratios are what to compare between runs.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time
from pathlib import Path

import can

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from exo_rt.can.bus import BusConfig, open_bus  # noqa: E402
from exo_rt.can.busload import compute_load, load_budget_config  # noqa: E402


def baseline_us(n: int) -> float:
    q: queue.Queue = queue.Queue()
    m = can.Message(arbitration_id=1, data=bytes(8))
    t = time.perf_counter()
    for _ in range(n):
        q.put_nowait(m)
    for _ in range(n):
        q.get_nowait()
    return (time.perf_counter() - t) / n * 1e6


def virtual_recv_us(n: int) -> tuple[float, float]:
    with open_bus(BusConfig(name="tx", interface="virtual", channel="bench")) as tx, \
         open_bus(BusConfig(name="rx", interface="virtual", channel="bench")) as rx:
        m = can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8))
        t = time.perf_counter()
        for _ in range(n):
            tx.send(m)
        t_send = time.perf_counter() - t
        t = time.perf_counter()
        got = 0
        while got < n:
            got += len(rx.drain(256))
        return t_send / n * 1e6, (time.perf_counter() - t) / n * 1e6


def _multicast_child(n: int) -> int:
    """Inside the namespace: a sender process paced at 22 frames/ms, this process receives."""
    import subprocess

    rx = open_bus(BusConfig(name="rx", interface="udp_multicast", fd=False))
    sender = subprocess.Popen([sys.executable, str(ROOT / "tests" / "netns_helpers.py"), "sender",
                               "--cycles", str(n // 22), "--per-cycle", "22"],
                              stdout=subprocess.DEVNULL)
    got, busy, idle_since = 0, 0.0, time.monotonic()
    try:
        while got < (n // 22) * 22 and time.monotonic() - idle_since < 3.0:
            if rx.recv(0.1) is None:  # the wait is not receive cost; only count the drain
                continue
            idle_since = time.monotonic()
            t = time.perf_counter()
            frames = 1 + len(rx.drain(256))
            busy += time.perf_counter() - t
            got += frames
    finally:
        sender.wait(timeout=30)
        rx.shutdown()
    print(json.dumps({"frames": got, "drain_us_per_frame": busy / max(got - 1, 1) * 1e6}))
    return 0


def multicast_recv_us(n: int) -> dict:
    from exo_rt.can.netns import run_in_netns

    res = run_in_netns([sys.executable, __file__, "--child", "--frames", str(n)], timeout=120)
    if res.returncode != 0:
        raise SystemExit(f"multicast child failed: {res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=22000)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        return _multicast_child(a.frames)
    base = baseline_us(a.frames)
    v_send, v_recv = virtual_recv_us(a.frames)
    mc = multicast_recv_us(a.frames)
    print(f"baseline queue put+get      {base:7.2f} us/frame  (1.00)")
    print(f"virtual send                {v_send:7.2f} us/frame  ({v_send / base:.1f}x)")
    print(f"virtual recv (drain)        {v_recv:7.2f} us/frame  ({v_recv / base:.1f}x)")
    print(f"udp_multicast recv (drain)  {mc['drain_us_per_frame']:7.2f} us/frame  "
          f"({mc['drain_us_per_frame'] / base:.1f}x), {mc['frames']} frames received")
    for bl in (compute_load(b) for b in load_budget_config(ROOT / "exo_rt" / "data" / "configs" / "busload-example.toml")):
        print(f"load {bl.name:<14} {bl.load:6.1%} of limit {bl.limit:.0%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
