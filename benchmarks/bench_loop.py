"""HIL loop timing: the daemon (``exo-rt run``) against the emulator (``exo-plant``) over the bench
buses (udp_multicast in a private namespace), armed from the panel peer, at 1 kHz (CAN FD
layout, configs/exo7-bench-fd.toml + plant-bench.toml) and 500 Hz (classic layout,
configs/exo7-classic.toml + plant-bench-classic.toml), with the shipped collection window.

    .venv/bin/python benchmarks/bench_loop.py [--seconds 60] [--rates 1000,500] [--law NAME]

Per rate: achieved loop rate, jitter p50/p99 (wake-up after the deadline), compute p50/p99
(decode to commands sent), overrun ratio, the cycles whose feedback was complete, and, as the
in-run baseline, the wake-up lateness of a bare sleep loop at the same period and priority
(what the machine gives any 1 kHz loop). Results go to benchmarks/results/loop.json.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from _procs import arm, rt_prefix

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "loop.json"
LAYOUTS = {1000: ("exo7-bench-fd.toml", "plant-bench.toml"), 500: ("exo7-classic.toml", "plant-bench-classic.toml")}
PRIO = 20
WATCHDOG_MS = 250.0  # VM stalls of 15-100 ms (configs/exo7-bench-fd.toml): not drive faults here


def baseline(period_s: float, seconds: float) -> dict[str, float]:
    """Wake-up lateness of a bare absolute-deadline sleep loop (this process, same priority)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PRIO))
        policy = "SCHED_FIFO"
    except (OSError, PermissionError):
        policy = "SCHED_OTHER"
    period = int(period_s * 1e9)
    n = max(10, int(seconds / period_s))
    late = np.zeros(n)
    t0 = time.monotonic_ns()
    for k in range(1, n + 1):
        dl = t0 + k * period
        d = dl - time.monotonic_ns()
        if d > 0:
            time.sleep(d * 1e-9)
        late[k - 1] = (time.monotonic_ns() - dl) / 1e3
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return {"policy": policy, "samples": n, "late_p50_us": float(np.percentile(late, 50)),
            "late_p99_us": float(np.percentile(late, 99)), "late_max_us": float(late.max()),
            "late_over_15ms": int(np.count_nonzero(late > 15e3))}


def _configs(tmp: Path, rate: int, law: str | None) -> tuple[Path, Path]:
    dcfg, pcfg = LAYOUTS[rate]
    text = (ROOT / "exo_rt" / "data" / "configs" / dcfg).read_text().replace('"../dbc/', f'"{ROOT}/exo_rt/data/dbc/')
    if law:
        text = re.sub(r'(?m)^law = ".*"$', f'law = "{law}"', text)
    d = tmp / f"daemon-{rate}.toml"
    d.write_text(text)
    ptext = (ROOT / "exo_rt" / "data" / "configs" / pcfg).read_text()
    ptext = re.sub(r"(?m)^watchdog_ms = .*$", f"watchdog_ms = {WATCHDOG_MS}", ptext)
    p = tmp / f"plant-{rate}.toml"
    p.write_text(ptext)
    return d, p


def run_rate(rate: int, seconds: float, law: str | None, tmp: Path) -> dict[str, Any]:
    from exo_rt.can.netns import NetnsSession
    from plant_emulator.faults.control import send_control

    dcfg, pcfg = _configs(tmp, rate, law)
    cmd, sock, stats = tmp / f"panel-{rate}.cmd", tmp / f"plant-{rate}.sock", tmp / f"stats-{rate}.json"
    cmd.write_text("")
    press = lambda w: cmd.open("a").write(w + "\n")  # noqa: E731
    py, rt = sys.executable, rt_prefix(PRIO)
    with NetnsSession() as ns:
        plant = ns.spawn([*rt, py, "-m", "plant_emulator.cli", "--config", str(pcfg), "--control", str(sock)],
                         name="plant", cwd=str(ROOT))
        plant.wait_for_output("READY", timeout=60)
        peer = ns.spawn([*(rt[:2] + ["10"] if rt else []), py, str(ROOT / "tests" / "daemon_peers.py"), str(dcfg),
                         "--commands", str(cmd), "--out", str(tmp / f"listen-{rate}.jsonl")], name="peer", cwd=str(ROOT))
        peer.wait_for_output("READY", timeout=60)
        d = ns.spawn([*rt, py, "-m", "exo_rt.cli", "run", "--config", str(dcfg), "--stats-json", str(stats)],
                     name="daemon", cwd=str(ROOT))
        try:
            arm(d, press)
            time.sleep(seconds)
            emu = send_control(sock, {"cmd": "status"})["stats"]
        finally:
            for h in (d, peer, plant):
                if h.poll() is None:
                    os.kill(h.pid, signal.SIGTERM)
                    h.wait(timeout=20)
        st = json.loads(stats.read_text())
    tm = st["timing"]
    hist = st["bus"]["frames_per_cycle_hist"]
    return {"rate_hz_target": rate, "seconds": seconds, "law": law or "config",
            "rate_hz": tm.get("rate_hz"), "cycles": tm["cycles"], "overruns": tm["overruns"],
            "overrun_ratio": tm["overrun_rate"], "jitter_p50_us": tm.get("jitter_p50_us"),
            "jitter_p99_us": tm.get("jitter_p99_us"), "compute_p50_us": tm.get("compute_p50_us"),
            "compute_p99_us": tm.get("compute_p99_us"), "latency_p50_us": tm.get("latency_p50_us"),
            "latency_p99_us": tm.get("latency_p99_us"),
            "complete_cycle_ratio": hist[st["bus"]["expected_per_cycle"]] / max(1, sum(hist)),
            "late_frames": st["bus"]["late_frames"], "transitions": st["transitions"],
            "emulator": {k: emu[k] for k in ("sync_steps", "free_steps", "syncs_partial", "syncs_old",
                                             "fresh_cmds_hist")}}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rates", default="1000,500")
    ap.add_argument("--law", default=None, help="override the configs' law")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args()
    import tempfile

    rates = [int(r) for r in a.rates.split(",")]
    bad = [r for r in rates if r not in LAYOUTS]
    if bad:
        print(f"bench_loop: --rates {bad}: only {sorted(LAYOUTS)} (the DBC layouts' SYNC periods)", file=sys.stderr)
        return 2
    out: dict[str, Any] = {"command": " ".join([Path(sys.executable).name, *sys.argv]),
                           "cpus": os.cpu_count(), "loadavg_start": os.getloadavg(), "runs": {}}
    with tempfile.TemporaryDirectory(prefix="bench-loop-") as tmp:
        for rate in rates:
            base = baseline(1.0 / rate, min(5.0, a.seconds))
            res = run_rate(rate, a.seconds, a.law, Path(tmp))
            res["baseline_sleep_loop"] = base
            res["jitter_p99_over_baseline_p99"] = (res["jitter_p99_us"] or 0.0) / max(base["late_p99_us"], 1e-9)
            out["runs"][str(rate)] = res
            print(json.dumps({str(rate): res}, default=float), flush=True)
    out["loadavg_end"] = os.getloadavg()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1, default=float) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
