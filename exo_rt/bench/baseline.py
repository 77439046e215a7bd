"""The bench's in-run baseline: a bare absolute-deadline sleep loop on the daemon's CPU, run
beside the daemon during the walk, that measures what this machine does to any loop there.

    python -m exo_rt.bench.baseline --period-us 4000 [--probe-us 500]   # DONE {json} at SIGTERM

It does nothing but sleep to each deadline of its own clock (``exo_rt.loop.scheduler.CycleClock``)
and note how late it woke. The deadlines are ``--probe-us`` apart, a fraction of the daemon's
period: a machine stall (the VM's vCPU descheduled by its host, seen here as 2-35 ms gaps in which
no interrupt of the guest runs) shows as a late wake-up whenever it happens, not only when it
covers the one instant a period a loop at the daemon's period wakes at. Each daemon period (a
group of probes) keeps its latest wake-up: ``period_late_top_us`` are the largest of them, so that
the report can count the periods in which a stall was longer than the time the daemon's cycle
leaves free (exo_rt.bench.report: the overrun criterion). Also the probes' lateness p50/p99/max
and, per period, the share late by more than a period and a quarter period.

The bench runs it one SCHED_FIFO priority above the daemon's loop, on the loop's CPU: it measures
the machine, not the daemon (at an equal priority it would wait behind each cycle's work). Its
cost: about 25 us of that CPU a wake-up, 2.5 % of it at the default 1 ms probe of a 250 Hz bench
(measured, docs/benchmarks.md). Never busy-waits: it sleeps in the kernel.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from typing import Any

import numpy as np

MAX_SAMPLES = 600_000  # probes kept (the ring keeps the newest): 5 min at a 500 us probe
TOP_KEPT = 64  # the latest periods kept with their lateness


def per_period_late(late_ns: np.ndarray, probes_per_period: int) -> np.ndarray:
    """Each period's latest probe wake-up (ns), over the whole periods of ``late_ns``."""
    n = late_ns.size // probes_per_period * probes_per_period
    if n == 0:
        return np.zeros(0)
    return late_ns[:n].reshape(-1, probes_per_period).max(axis=1)


def summary(late_ns: np.ndarray, period_ns: int, probe_ns: int) -> dict[str, Any]:
    """The DONE document's figures from the probes' lateness (ns, in probe order)."""
    per = max(1, period_ns // probe_ns)
    p = per_period_late(late_ns, per) / 1e3
    us = late_ns / 1e3
    top = np.sort(p)[::-1][:TOP_KEPT]
    n = int(p.size)
    return {"period_us": period_ns / 1e3, "probe_us": probe_ns / 1e3, "probes": int(late_ns.size),
            "periods": n,
            "late_p50_us": float(np.percentile(us, 50)) if us.size else None,
            "late_p99_us": float(np.percentile(us, 99)) if us.size else None,
            "late_max_us": float(us.max()) if us.size else None,
            "period_late_top_us": [round(float(v), 1) for v in top],
            # the reading of "late" until session 5: woke more than a whole period late
            "late_over_period_ratio": float(np.mean(p > period_ns / 1e3)) if n else None,
            "late_over_quarter_period_ratio": float(np.mean(p > period_ns / 4e3)) if n else None}


def late_ratio_over(doc: dict[str, Any], threshold_us: float) -> float | None:
    """The share of the baseline's periods whose latest wake-up was more than ``threshold_us``
    late (from ``period_late_top_us``; exact while fewer than TOP_KEPT periods pass it)."""
    n = doc.get("periods")
    top = doc.get("period_late_top_us")
    if not n or top is None:
        return None
    return sum(1 for v in top if v > threshold_us) / n


def run(period_ns: int, probe_ns: int) -> dict[str, Any]:
    from exo_rt.loop.scheduler import CycleClock, prefaulted

    stop = {"now": False}

    def on_signal(*_: Any) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    late = prefaulted(MAX_SAMPLES)
    clock = CycleClock(probe_ns)
    print("READY", flush=True)
    clock.start()
    while not stop["now"]:
        woke = clock.wait()
        k = clock.k
        late[k % late.size] = woke - clock.deadline
        clock.advance()
        # the deadlines a stall ran past count too, each as late as this wake-up found it: a
        # stall is seen in every period it covered
        for j in range(k + 1, clock.k):
            late[j % late.size] = woke - (clock.t0 + j * probe_ns)
    _leave_fifo()
    n = clock.k
    if n > late.size:  # the ring wrapped: the newest, in order
        start = n % late.size
        kept = np.concatenate((late[start:], late[:start]))
    else:
        kept = late[:n]
    return summary(np.maximum(kept, 0), period_ns, probe_ns)


def _leave_fifo() -> None:
    """Back to SCHED_OTHER before the summary and the interpreter's exit: on the daemon's core at
    a real-time priority, that work (tens of ms) would stall the daemon (measured: a 38-54 ms gap
    in the SYNCs at the end of every free walk while it ran at the daemon's priority)."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


def default_probe_us(period_us: float) -> float:
    """A quarter of the period, at least 500 us (2,000 wake-ups a second at most: each costs the
    daemon's CPU about 25 us, and preempts the daemon's cycle when it falls in one)."""
    return min(period_us, max(500.0, period_us / 4))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m exo_rt.bench.baseline")
    ap.add_argument("--period-us", type=float, default=1000.0, help="the daemon's period")
    ap.add_argument("--probe-us", type=float, default=None,
                    help="the sleep loop's own period (default: a quarter of --period-us, >= 500)")
    a = ap.parse_args(argv)
    if not 50.0 <= a.period_us <= 1e6:
        print(f"baseline: --period-us must be in [50, 1e6], got {a.period_us}", file=sys.stderr)
        return 2
    probe = default_probe_us(a.period_us) if a.probe_us is None else a.probe_us
    if not 50.0 <= probe <= a.period_us:
        print(f"baseline: --probe-us must be in [50, --period-us {a.period_us:g}], got {probe:g}",
              file=sys.stderr)
        return 2
    t0 = time.monotonic()
    res = run(int(a.period_us * 1000), int(probe * 1000))
    res["seconds"] = round(time.monotonic() - t0, 3)
    print("DONE " + json.dumps(res), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
