"""Acceptance of issue 11 item 6: N consecutive ``exo-rt bench`` runs from a fresh clone, all success.

    .venv/bin/python benchmarks/bench_repeat.py [--runs 10] [--seconds 20] [--clone] [-- bench args]

``--clone``: first ``git clone`` this repository's HEAD into a temporary folder and run
``scripts/bootstrap`` there (a fresh clone, as a new user would), then run the bench from that
clone's venv; without it, from this checkout. Each run writes its own folder; after each run the
script keeps ``report.json`` (nothing else) under benchmarks/results/bench_repeat/<stamp>/run-<i>.json
and a summary (``summary.json``): per run success, the problems, mode, plant/wall, executed ratio,
incomplete-feedback ratio, overrun ratio and its baseline, busy p50/p99, and the load average
before and after each run. Exit 0 only if every run succeeded.

The numbers are real time on a shared machine: run it when ``uptime`` shows a low load (the
script refuses to start above ``--max-load`` unless ``--force``), and read the load averages next
to the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "bench_repeat"
KEYS = ("mode", "plant_wall_ratio", "executed_ratio", "incomplete_feedback_ratio", "running_overrun_ratio",
        "baseline_late_ratio", "baseline_late_threshold_us", "overrun_vs_baseline", "busy_p50_us",
        "busy_p99_us", "rate_hz", "daemon_slow_total")
EMULATOR_KEYS = ("deadlines_caught_up", "deadlines_skipped", "catchup_max_periods", "step_late_max_us")


def _clone(tmp: Path) -> Path:
    dst = tmp / "exo-rt"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(dst)], check=True)
    subprocess.run(["scripts/bootstrap"], cwd=dst, check=True)
    return dst


def _row(i: int, rep: dict[str, Any] | None, rc: int, load0: tuple, load1: tuple, wall: float) -> dict[str, Any]:
    t = (rep or {}).get("timing") or {}
    return {"run": i, "exit_code": rc, "success": bool(rep and rep.get("success")),
            "problems": (rep or {}).get("success_problems"), "walked_s": ((rep or {}).get("seconds") or {}).get("walked"),
            **{k: t.get(k) for k in KEYS},
            "max_rel_diff": {k: ((rep or {}).get("comparison") or {}).get(f"{k}_max_rel_diff")
                             for k in ("interface_moment_rms", "tracking_rms_deg")},
            "frames_lost": ((rep or {}).get("bus") or {}).get("frames_lost"),
            "emulator": {k: ((rep or {}).get("emulator") or {}).get(k) for k in EMULATOR_KEYS},
            "steal_ms_during_walk": (rep or {}).get("steal_ms_during_walk"),
            "loadavg_before": load0, "loadavg_after": load1, "wall_s": round(wall, 1)}


def _summary(a: argparse.Namespace, head: str, rows: list[dict[str, Any]], out: Path) -> dict[str, Any]:
    ok = len(rows) == a.runs and all(r["success"] for r in rows)
    summary = {"command": " ".join(["python", "benchmarks/bench_repeat.py", *sys.argv[1:]]),
               "commit": head, "fresh_clone": a.clone, "runs_done": len(rows), "runs_asked": a.runs,
               "runs": rows, "all_success": ok, "successes": sum(r["success"] for r in rows),
               "cpus": os.cpu_count()}
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--clone", action="store_true", help="run from a fresh clone of HEAD (bootstrapped)")
    ap.add_argument("--max-load", type=float, default=1.5, help="refuse to start above this 1-min load")
    ap.add_argument("--force", action="store_true")
    ap.add_argument("extra", nargs="*", help="more exo-rt bench arguments (after --)")
    a = ap.parse_args()
    load = os.getloadavg()
    if load[0] > a.max_load and not a.force:
        print(f"bench_repeat: load average {load[0]:.2f} > {a.max_load} (uptime): the machine is busy; "
              "run it on a quiet machine or pass --force", file=sys.stderr)
        return 2
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = OUT / stamp
    out.mkdir(parents=True)
    tmp = Path(tempfile.mkdtemp(prefix="bench-repeat-"))
    rows = []
    head = ""
    try:
        root = _clone(tmp) if a.clone else ROOT
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True).stdout.strip()
        exo = root / ".venv" / "bin" / "exo-rt"
        for i in range(1, a.runs + 1):
            run_dir = tmp / f"run-{i}"
            load0, t0 = os.getloadavg(), time.monotonic()
            res = subprocess.run([str(exo), "bench", "--seconds", str(a.seconds), "--out", str(run_dir), *a.extra],
                                 cwd=root, capture_output=True, text=True)
            wall = time.monotonic() - t0
            rep_path = run_dir / "report.json"
            rep = json.loads(rep_path.read_text()) if rep_path.is_file() else None
            if rep_path.is_file():
                shutil.copyfile(rep_path, out / f"run-{i}.json")
            (out / f"run-{i}.out").write_text(res.stdout[-20000:] + "\n--- stderr ---\n" + res.stderr[-20000:])
            row = _row(i, rep, res.returncode, load0, os.getloadavg(), wall)
            rows.append(row)
            print(json.dumps(row), flush=True)
            shutil.rmtree(run_dir, ignore_errors=True)
            summary = _summary(a, head, rows, out)  # after every run: an interrupted series keeps its rows
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    summary = _summary(a, head, rows, out)
    ok = summary["all_success"]
    print(f"{summary['successes']}/{a.runs} successful; wrote {out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
