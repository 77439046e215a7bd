"""The bench's in-run baseline: a bare absolute-deadline sleep loop at the daemon's period and
SCHED_FIFO priority, run beside the daemon during the walk.

    python -m exo_rt.bench.baseline --period-us 1000     # DONE {json} at SIGTERM/SIGINT

It does nothing but sleep to each deadline on the daemon's own clock (``exo_rt.loop.scheduler.
CycleClock``: a wake-up after the next deadline is an overrun, the deadlines passed are
skipped), so its overrun ratio is what this machine, with this load, gives any loop at that
period and priority. The bench's real-time criterion compares the daemon's overrun ratio with it
(at most 3 times; exo_rt.bench.report). Also the wake-up lateness p50/p99/max and the share of
wake-ups more than a quarter period late. Never busy-waits: it sleeps in the kernel.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from typing import Any

import numpy as np

MAX_SAMPLES = 3_600_000  # one hour at 1 kHz; the ring keeps the newest


def run(period_ns: int) -> dict[str, Any]:
    from exo_rt.loop.scheduler import CycleClock, prefaulted

    stop = {"now": False}

    def on_signal(*_: Any) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    late = prefaulted(min(MAX_SAMPLES, 600_000))
    clock = CycleClock(period_ns)
    print("READY", flush=True)
    clock.start()
    n = 0
    while not stop["now"]:
        woke = clock.wait()
        late[n % late.size] = woke - clock.deadline
        n += 1
        clock.advance()
    _leave_fifo()
    kept = late[:min(n, late.size)] / 1e3
    deadlines = clock.k
    return {"period_us": period_ns / 1e3, "executed": n, "deadlines": deadlines,
            "overruns": clock.overruns, "skipped": clock.skipped,
            "overrun_ratio": clock.overruns / n if n else None,
            "late_p50_us": float(np.percentile(kept, 50)) if n else None,
            "late_p99_us": float(np.percentile(kept, 99)) if n else None,
            "late_max_us": float(kept.max()) if n else None,
            "late_over_quarter_period_ratio": float(np.mean(kept > period_ns / 4e3)) if n else None}


def _leave_fifo() -> None:
    """Back to SCHED_OTHER before the summary and the interpreter's exit: at the daemon's FIFO
    priority on its core, that work (tens of ms) ran before the daemon's cycles (FIFO does not
    time-slice equal priorities): measured, a 38-54 ms gap in the SYNCs at the end of every free
    walk, the free plant running on held commands meanwhile."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m exo_rt.bench.baseline")
    ap.add_argument("--period-us", type=float, default=1000.0)
    a = ap.parse_args(argv)
    if not 50.0 <= a.period_us <= 1e6:
        print(f"baseline: --period-us must be in [50, 1e6], got {a.period_us}", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    res = run(int(a.period_us * 1000))
    res["seconds"] = round(time.monotonic() - t0, 3)
    print("DONE " + json.dumps(res), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
