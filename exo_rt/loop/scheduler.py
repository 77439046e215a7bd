"""Absolute-deadline cycle timing and the loop's timing statistics.

Deadlines are ``t0 + k * period`` on ``time.monotonic_ns``: a late cycle never shifts the ones after
it (no drift). The sleep is the kernel's (``time.sleep`` is ``clock_nanosleep`` on Linux); no
busy wait. A cycle that ends after the next cycle's deadline is an overrun: it is counted, the
deadlines already passed are dropped and the loop waits for the next one still ahead (we never
run cycles back to back to catch up, and never start a cycle late: a late start would leave it
less than its collection window and the overrun would repeat every cycle).

``TimingStats`` keeps the last ``window`` samples per cycle in preallocated, prefaulted arrays (ns):
period (start to start), jitter (start − deadline), compute (collect end to commands sent),
latency (SYNC sent to commands sent). Percentiles are computed off the loop (``summary``).
"""

from __future__ import annotations

import time

import numpy as np


class CycleClock:
    def __init__(self, period_ns: int) -> None:
        if period_ns <= 0:
            raise ValueError(f"CycleClock: period must be > 0 ns, got {period_ns}")
        self.period_ns = period_ns
        self.t0 = 0
        self.k = 0
        self.deadline = 0
        self.overruns = 0
        self.skipped = 0

    def start(self, now_ns: int | None = None) -> None:
        self.t0 = time.monotonic_ns() if now_ns is None else now_ns
        self.k = 0
        self.deadline = self.t0

    def wait(self) -> int:
        """Sleep until the current deadline; returns the wake-up time (ns)."""
        now = time.monotonic_ns()
        delay = self.deadline - now
        if delay > 0:
            time.sleep(delay * 1e-9)
            now = time.monotonic_ns()
        return now

    def advance(self) -> None:
        """Move to the next deadline; if it has already passed, count an overrun and skip."""
        self.k += 1
        nxt = self.t0 + self.k * self.period_ns
        now = time.monotonic_ns()
        if now > nxt:
            self.overruns += 1
            behind = (now - nxt) // self.period_ns + 1
            self.skipped += behind
            self.k += behind
            nxt = self.t0 + self.k * self.period_ns
        self.deadline = nxt


def prefaulted(n: int) -> np.ndarray:
    """An int64 array of zeros whose pages are already mapped. ``np.zeros`` gets lazily mapped
    pages from calloc: the loop would page-fault (and the RSS creep, measured 2.4 MiB over the
    first 60,000 cycles of a soak) each time the window's write index entered a new page."""
    a = np.empty(n, dtype=np.int64)
    a.fill(0)
    return a


class TimingStats:
    def __init__(self, window: int, period_ns: int) -> None:
        self.window = window
        self.period_ns = period_ns
        self.period = prefaulted(window)
        self.jitter = prefaulted(window)
        self.compute = prefaulted(window)
        self.latency = prefaulted(window)
        self.n = 0
        self._last_start = 0
        self.max_compute = 0
        self.last_period = period_ns  # the last recorded period (ns), a plain int

    def record(self, start: int, deadline: int, compute_ns: int, latency_ns: int) -> None:
        i = self.n % self.window
        self.last_period = p = start - self._last_start if self.n else self.period_ns
        self.period[i] = p
        self._last_start = start
        self.jitter[i] = start - deadline
        self.compute[i] = compute_ns
        self.latency[i] = latency_ns
        if compute_ns > self.max_compute:
            self.max_compute = compute_ns
        self.n += 1

    def summary(self, overruns: int = 0) -> dict[str, float]:
        """Percentiles in microseconds over the kept window (call off the loop)."""
        m = min(self.n, self.window)
        out: dict[str, float] = {"cycles": float(self.n), "overruns": float(overruns),
                                 "overrun_rate": overruns / self.n if self.n else 0.0}
        if m == 0:
            return out
        for name in ("period", "jitter", "compute", "latency"):
            a = getattr(self, name)[:m] / 1000.0
            out[f"{name}_p50_us"] = float(np.percentile(a, 50))
            out[f"{name}_p99_us"] = float(np.percentile(a, 99))
            out[f"{name}_max_us"] = float(a.max())
        per = self.period[:m]
        out["rate_hz"] = float(1e9 / per.mean()) if per.mean() > 0 else 0.0
        return out
