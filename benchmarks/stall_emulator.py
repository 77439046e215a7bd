"""Stall a running bench's plant emulator once, as the VM's steal time or a descheduling would:
SIGSTOP, a few ms, SIGCONT (docs/benchmarks.md, "The free emulator catches up missed deadlines").

    exo-rt bench --seconds 20 --no-figures --out DIR > DIR.log &
    python benchmarks/stall_emulator.py --bench-log DIR.log --out DIR --after 8 --stall-ms 18

Waits for the bench's "controller enabled (running)" line in its log, ``--after`` seconds more,
then stops the emulator of that run only (the process whose command line names DIR/plant.toml)
for ``--stall-ms`` and lets it go on; prints what it did as one JSON line. ``--with-daemon``
stops that run's daemon (DIR/daemon.toml) with it, as a stall of the whole VM would. Nothing else
is touched.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

RUNNING = "controller enabled (running)"


def process_pid(module: str, config: Path) -> int | None:
    """The pid of the ``python -m module`` process started with ``--config config``."""
    want = str(config)
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            args = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        argv = [a.decode(errors="replace") for a in args]
        if module in argv and want in argv:
            return int(d.name)
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bench-log", type=Path, required=True, help="the bench's stdout, written as it runs")
    ap.add_argument("--out", type=Path, required=True, help="the bench's --out folder")
    ap.add_argument("--after", type=float, default=8.0, help="seconds after the enable (default 8)")
    ap.add_argument("--stall-ms", type=float, default=18.0, help="how long the emulator stays stopped")
    ap.add_argument("--with-daemon", action="store_true", help="stop the run's daemon too (a VM stall)")
    ap.add_argument("--timeout", type=float, default=180.0)
    a = ap.parse_args(argv)
    end = time.monotonic() + a.timeout
    while time.monotonic() < end:
        if a.bench_log.is_file() and RUNNING in a.bench_log.read_text(errors="replace"):
            break
        time.sleep(0.1)
    else:
        print(f"stall_emulator: no {RUNNING!r} in {a.bench_log} within {a.timeout} s", file=sys.stderr)
        return 2
    time.sleep(a.after)
    out = a.out.resolve()
    pids = [process_pid("plant_emulator.cli", out / "plant.toml")]
    if a.with_daemon:
        pids.append(process_pid("exo_rt.cli", out / "daemon.toml"))
    if None in pids:
        print(f"stall_emulator: the processes of {a.out} are not all running ({pids})", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    for pid in pids:
        os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(a.stall_ms * 1e-3)
    finally:
        for pid in reversed(pids):
            os.kill(pid, signal.SIGCONT)
    stopped = time.monotonic() - t0
    print(json.dumps({"pids": pids, "after_enable_s": a.after, "stopped_ms": round(stopped * 1e3, 3)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
