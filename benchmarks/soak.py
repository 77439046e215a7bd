"""Soak: daemon (``exo-rt run``) + emulator (``exo-plant``) + panel peer on the bench buses
(udp_multicast in a private namespace, configs/exo7-bench-fd.toml lockstep + plant-bench.toml),
armed and walking for ``--minutes`` (default 60; not part of CI).

    .venv/bin/python benchmarks/soak.py [--minutes 60] [--every 10] [--law ls_safeguarded]

Every ``--every`` seconds it samples the RSS (VmRSS of /proc/PID/status) of each process, the
daemon's overrun count (its ``timing`` telemetry key at 10 Hz, read by an ``exo-telemetry echo
timing`` client inside the namespace), its lifecycle state (``health``) and the emulator's step
counters (control channel). Results, with per-process RSS growth (last - first sample, and the
slope of a least-squares line over the second half of the run), go to
benchmarks/results/soak.json.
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

from _procs import arm, rt_prefix, wait_log

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "soak.json"
PRIO = 20
ZPORT = 47690


def _configs(tmp: Path, law: str) -> tuple[Path, Path]:
    text = (ROOT / "exo_rt" / "data" / "configs" / "exo7-bench-fd.toml").read_text().replace('"../dbc/', f'"{ROOT}/exo_rt/data/dbc/')
    text = re.sub(r'(?m)^law = ".*"$', f'law = "{law}"', text)
    # the bench lockstep (exo_rt.bench.configs): the loop waits up to 50 periods for its feedback
    from exo_rt.bench.configs import COLLECT_FRACTION

    text = re.sub(r"(?m)^collect_fraction = .*$", f"collect_fraction = {COLLECT_FRACTION}", text)
    text = text.replace("[telemetry]\nenabled = false\n",
                        "[telemetry]\nenabled = true\n[telemetry.rates]\nstate = 0.0\nadapt = 0.0\n"
                        "timing = 10.0\nbus = 0.0\nhealth = 2.0\n[telemetry.zenoh]\n"
                        f'listen = ["tcp/127.0.0.1:{ZPORT}"]\n')
    d = tmp / "soak-daemon.toml"
    d.write_text(text)
    ptext = (ROOT / "exo_rt" / "data" / "configs" / "plant-bench.toml").read_text()
    ptext = re.sub(r"(?m)^watchdog_ms = .*$", "watchdog_ms = 250.0", ptext)
    ptext = re.sub(r"(?m)^free_run_after_periods = .*$", "free_run_after_periods = 200", ptext)
    p = tmp / "soak-plant.toml"
    p.write_text(ptext)
    return d, p


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _last_sample(text: str) -> dict | None:
    for line in reversed(text.splitlines()):
        try:
            return json.loads(line)["sample"]
        except (json.JSONDecodeError, KeyError):
            continue
    return None


def growth(t: list[float], kib: list[int]) -> dict[str, float]:
    """First/last/max RSS and the slope (KiB per minute) over the run's second half."""
    a, b = np.asarray(t, dtype=float), np.asarray(kib, dtype=float)
    half = a >= a[-1] / 2
    slope = float(np.polyfit(a[half], b[half], 1)[0] * 60.0) if half.sum() >= 3 else float("nan")
    return {"first_kib": int(b[0]), "last_kib": int(b[-1]), "max_kib": int(b.max()),
            "growth_kib": int(b[-1] - b[0]), "growth_pct": float(100.0 * (b[-1] - b[0]) / b[0]),
            "slope_second_half_kib_per_min": slope}


def soak(minutes: float, every: float, law: str, tmp: Path) -> dict[str, Any]:
    from exo_rt.can.netns import NetnsSession
    from plant_emulator.faults.control import send_control

    dcfg, pcfg = _configs(tmp, law)
    cmd, sock, stats = tmp / "panel.cmd", tmp / "plant.sock", tmp / "stats.json"
    cmd.write_text("")
    press = lambda w: cmd.open("a").write(w + "\n")  # noqa: E731
    py = sys.executable
    samples: list[dict[str, Any]] = []
    with NetnsSession() as ns:
        procs: dict[str, Any] = {}
        try:
            procs["plant"] = ns.spawn([*rt_prefix(PRIO), py, "-m", "plant_emulator.cli", "--config", str(pcfg),
                                       "--control", str(sock)], name="plant", cwd=str(ROOT))
            procs["plant"].wait_for_output("READY", timeout=60)
            procs["peer"] = ns.spawn([*rt_prefix(10), py, str(ROOT / "tests" / "daemon_peers.py"), str(dcfg),
                                      "--commands", str(cmd), "--out", str(tmp / "listen.jsonl")],
                                     name="peer", cwd=str(ROOT))
            procs["peer"].wait_for_output("READY", timeout=60)
            d = procs["daemon"] = ns.spawn([*rt_prefix(PRIO), py, "-m", "exo_rt.cli", "run", "--config", str(dcfg),
                                            "--stats-json", str(stats)], name="daemon", cwd=str(ROOT))
            pos = wait_log(d, "buses open", 60)
            echo = {k: ns.spawn([py, "-m", "exo_rt.telemetry.cli", "echo", k, "--mode", "client",
                                 "--connect", f"tcp/127.0.0.1:{ZPORT}"], name=f"echo-{k}", cwd=str(ROOT))
                    for k in ("timing", "health")}
            arm(d, press, pos)
            t0 = time.monotonic()
            end = t0 + minutes * 60.0
            while True:
                now = time.monotonic()
                emu = send_control(sock, {"cmd": "status"})
                tim = _last_sample(echo["timing"].output())
                hea = _last_sample(echo["health"].output())
                samples.append({
                    "t_s": round(now - t0, 2),
                    "rss_kib": {n: rss_kib(h.pid) for n, h in procs.items()},
                    "daemon_overruns": None if tim is None else int(tim["overruns"]),
                    "daemon_cycle": None if tim is None else int(tim["seq"]),
                    "state": None if hea is None else hea.get("state"),
                    "emulator": {k: emu["stats"][k] for k in ("sync_steps", "free_steps", "syncs_partial")},
                })
                print(json.dumps(samples[-1]), flush=True)
                if now >= end or any(h.poll() is not None for h in procs.values()):
                    break
                time.sleep(max(0.0, min(every, end - time.monotonic())))
        finally:
            for h in [*procs.values()][::-1]:
                if h.poll() is None:
                    os.kill(h.pid, signal.SIGTERM)
                    try:
                        h.wait(timeout=20)
                    except Exception:
                        h.kill()
        exits = {n: h.poll() for n, h in procs.items()}
        st = json.loads(stats.read_text()) if stats.exists() else {}
    ts = [s["t_s"] for s in samples]
    mem = {n: growth(ts, [s["rss_kib"][n] for s in samples])
           for n in procs if all(s["rss_kib"][n] is not None for s in samples)}
    ov = [s["daemon_overruns"] for s in samples if s["daemon_overruns"] is not None]
    cyc = [s["daemon_cycle"] for s in samples if s["daemon_cycle"] is not None]
    tm = st.get("timing", {})
    bus = st.get("bus") or {}
    nodes = (bus.get("rx_accounting") or {}).get("e2e_nodes") or {}
    hist, need = bus.get("frames_per_cycle_hist"), bus.get("expected_per_cycle")
    return {"feedback_lost_at_daemon": sum(c["lost"] for n, c in nodes.items() if n != "1"),  # 1: panel
            "cycles_feedback_incomplete": int(sum(hist[:need])) if hist and need else None,
            "compute_p50_us": tm.get("compute_p50_us"), "compute_p99_us": tm.get("compute_p99_us"),
            "e2e_errors": int(sum(st.get("e2e_errors") or [])),"minutes": minutes, "every_s": every, "law": law, "samples": samples, "rss": mem,
            "overruns_first": ov[0] if ov else None, "overruns_last": ov[-1] if ov else None,
            "overruns_total": tm.get("overruns"), "cycles": tm.get("cycles"),
            "overrun_rate": tm.get("overrun_rate"), "rate_hz": tm.get("rate_hz"),
            "cycle_number_last": cyc[-1] if cyc else None,
            "transitions": st.get("transitions"), "exit_codes": exits,
            "states_seen": sorted({s["state"] for s in samples if s["state"]})}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--every", type=float, default=10.0, help="sampling period (s)")
    ap.add_argument("--law", default="ls_safeguarded", help="default: the shipped bench law")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args()
    if a.minutes <= 0 or a.every <= 0:
        ap.error("--minutes and --every must be > 0")
    import tempfile

    with tempfile.TemporaryDirectory(prefix="exo-soak-") as tmp:
        res = soak(a.minutes, a.every, a.law, Path(tmp))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(res, indent=1))
    summary = {k: res[k] for k in ("minutes", "law", "rss", "overruns_first", "overruns_last", "overruns_total",
                                   "cycles", "overrun_rate", "rate_hz", "compute_p50_us", "compute_p99_us",
                                   "feedback_lost_at_daemon", "cycles_feedback_incomplete", "e2e_errors",
                                   "transitions", "states_seen", "exit_codes")}
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
