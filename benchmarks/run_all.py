"""Run every benchmark in benchmarks/ and collect their JSON into benchmarks/results/summary.json.

    .venv/bin/python benchmarks/run_all.py            # short runs (about a minute or two)
    .venv/bin/python benchmarks/run_all.py --full     # each benchmark's own defaults
    .venv/bin/python benchmarks/run_all.py --only codec --only laws

Each ``bench_*.py`` runs as its own process, one after another (the 2 cores would otherwise turn
the ratios into measurements of each other). Its result is the JSON object it prints last, or the
results/<name>.json it wrote. A short run would overwrite the committed full-length results with
noisier numbers, so in short mode every results file a benchmark rewrote is put back afterwards;
``--full`` keeps what the benchmarks wrote. Prints a Markdown table of the headline numbers.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
# short arguments per benchmark: enough rounds for a ratio, a fraction of the full run's time
SHORT_ARGS: dict[str, list[str]] = {
    "busload": ["--frames", "5000"],
    "codec": ["--repeat", "100", "--rounds", "5"],
    "emulator": ["--steps", "1000"],
    "laws": ["--rounds", "3", "--cycles", "300"],
    "plant": ["--rounds", "3", "--steps", "500"],
    "telemetry": ["--cycles", "2000", "--json"],
}
FULL_EXTRA: dict[str, list[str]] = {"telemetry": ["--json"]}
TIMEOUT_S = 600.0


def discover() -> list[str]:
    return sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))


def last_json(text: str) -> dict[str, Any] | None:
    """The last top-level JSON object in a benchmark's stdout (some print one line, some indent)."""
    dec = json.JSONDecoder()
    found = None
    i = text.find("{")
    while i >= 0:
        try:
            obj, end = dec.raw_decode(text, i)
        except json.JSONDecodeError:
            i = text.find("{", i + 1)
            continue
        if isinstance(obj, dict):
            found = obj
        i = text.find("{", end)
    return found


def _snapshot() -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in RESULTS.glob("*.json") if p.name != "summary.json"}


def _restore(before: dict[Path, bytes]) -> None:
    for p in RESULTS.glob("*.json"):
        if p.name == "summary.json":
            continue
        if p in before:
            if p.read_bytes() != before[p]:
                p.write_bytes(before[p])
        else:
            p.unlink()


def run_one(name: str, full: bool) -> dict[str, Any]:
    args = FULL_EXTRA.get(name, []) if full else SHORT_ARGS.get(name, [])
    cmd = [sys.executable, str(HERE / f"bench_{name}.py"), *args]
    before = _snapshot()
    t0 = time.monotonic()
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S, cwd=HERE.parent)
    except subprocess.TimeoutExpired:
        return {"name": name, "ok": False, "error": f"timeout after {TIMEOUT_S:g} s", "command": cmd}
    wall = time.monotonic() - t0
    result = last_json(res.stdout)
    written = RESULTS / f"{name}.json"
    if result is None and written.is_file() and written.read_bytes() != before.get(written):
        result = json.loads(written.read_text())
    if not full:
        _restore(before)
    entry: dict[str, Any] = {"name": name, "ok": res.returncode == 0 and result is not None,
                             "returncode": res.returncode, "wall_seconds": round(wall, 2),
                             "command": " ".join(["python", f"benchmarks/bench_{name}.py", *args]),
                             "result": result}
    if not entry["ok"]:
        entry["error"] = res.stderr.strip().splitlines()[-1] if res.stderr.strip() else "no JSON printed"
    return entry


def headline(result: Any, limit: int = 4) -> str:
    """A few numbers of a result: ratios first (what the benchmarks are about), then the rest."""
    flat: list[tuple[str, float]] = []

    def walk(prefix: str, v: Any) -> None:
        if isinstance(v, bool):
            return
        if isinstance(v, (int, float)):
            flat.append((prefix, float(v)))
        elif isinstance(v, dict):
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), x)

    walk("", result)
    flat.sort(key=lambda kv: (0 if "ratio" in kv[0] or "speedup" in kv[0] or "factor" in kv[0] else 1))
    return ", ".join(f"{k} {v:.4g}" for k, v in flat[:limit]) or "-"


def table(entries: list[dict[str, Any]]) -> str:
    lines = ["| benchmark | ok | wall s | headline numbers | command |", "| --- | --- | --- | --- | --- |"]
    for e in entries:
        nums = headline(e.get("result")) if e["ok"] else e.get("error", "")
        lines.append(f"| {e['name']} | {'yes' if e['ok'] else 'no'} | {e.get('wall_seconds', '-')} | "
                     f"{nums} | `{e['command'] if isinstance(e['command'], str) else ' '.join(e['command'])}` |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="each benchmark's own (long) defaults; keep its results file")
    ap.add_argument("--only", action="append", metavar="NAME", help=f"run only these (of {discover()})")
    a = ap.parse_args(argv)
    names = discover()
    if a.only:
        unknown = sorted(set(a.only) - set(names))
        if unknown:
            print(f"run_all: unknown benchmark(s) {unknown}; known: {names}", file=sys.stderr)
            return 2
        names = [n for n in names if n in a.only]
    entries = []
    for n in names:
        print(f"run_all: {n} ...", file=sys.stderr, flush=True)
        entries.append(run_one(n, a.full))
    summary = {"mode": "full" if a.full else "short", "unix_time": time.time(), "python": sys.version.split()[0],
               "benchmarks": entries}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(table(entries))
    return 0 if all(e["ok"] for e in entries) else 1


if __name__ == "__main__":
    sys.exit(main())
