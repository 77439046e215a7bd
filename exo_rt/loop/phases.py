"""Where a cycle's time goes: per-cycle durations of named phases, kept off the hot path.

The daemon's cycle is ``receive + decode + E2E``, ``pipeline``, ``encode + send``, ``telemetry
offer`` and ``wait`` (sleeping to the deadline and waiting in ``select`` for feedback); the
emulator's step likewise (its own phase names). The loop adds nanoseconds to the current cycle's
phases (``add``), then closes the cycle (``end``), which writes one row of a preallocated,
prefaulted ring (``window`` cycles, int64 ns); percentiles are computed off the loop
(``summary``). "busy" is the sum of every phase but the waits (``wait_phases``): the CPU a cycle
needs, which the real-time criteria bound (docs/benchmarks.md, exo_rt.bench.report).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["DAEMON_PHASES", "EMULATOR_PHASES", "CyclePhases"]

DAEMON_PHASES = ("rx", "pipeline", "tx", "telemetry", "other", "wait")
EMULATOR_PHASES = ("rx", "physics", "encode", "tx", "truth", "other", "wait")


class CyclePhases:
    def __init__(self, names: Sequence[str], window: int = 60_000,
                 wait_phases: Sequence[str] = ("wait",)) -> None:
        if window < 1:
            raise ValueError(f"CyclePhases: window must be >= 1, got {window}")
        self.names = tuple(names)
        self.index = {n: i for i, n in enumerate(self.names)}
        unknown = [w for w in wait_phases if w not in self.index]
        if unknown:
            raise ValueError(f"CyclePhases: wait phase(s) {unknown} not in {self.names}")
        self.window = window
        self._ns = np.empty((window, len(self.names)), dtype=np.int64)
        self._ns.fill(0)  # prefault: no page faults when the ring first reaches a page
        self._row = [0] * len(self.names)
        self._busy_cols = [i for i, n in enumerate(self.names) if n not in wait_phases]
        self.n = 0

    def add(self, phase: int, ns: int) -> None:
        """Add ``ns`` to phase number ``phase`` of the current cycle (``index[name]``)."""
        self._row[phase] += ns

    def put(self, row: tuple[int, ...]) -> None:
        """A whole cycle at once, in place of ``add`` per phase and ``end`` (nothing added since
        the last ``end``): ``row`` holds every phase's ns in ``names`` order; one row write."""
        self._ns[self.n % self.window] = row
        self.n += 1

    def end(self) -> None:
        """Close the current cycle: its row goes into the ring, the next starts at zero."""
        row = self._row
        self._ns[self.n % self.window] = row
        for i in range(len(row)):
            row[i] = 0
        self.n += 1

    def samples(self) -> np.ndarray:
        """The kept rows (ns), oldest first."""
        m = min(self.n, self.window)
        if self.n <= self.window:
            return self._ns[:m].copy()
        i = self.n % self.window
        return np.concatenate([self._ns[i:], self._ns[:i]])

    def summary(self) -> dict[str, dict[str, float]]:
        """p50/p99/max in microseconds per phase and for ``busy`` (all but the waits)."""
        s = self.samples()
        if s.shape[0] == 0:
            return {}
        out: dict[str, dict[str, float]] = {}
        cols = {n: s[:, i] for i, n in enumerate(self.names)}
        cols["busy"] = s[:, self._busy_cols].sum(axis=1)
        for n, a in cols.items():
            us = a / 1e3
            out[n] = {"p50_us": round(float(np.percentile(us, 50)), 2),
                      "p99_us": round(float(np.percentile(us, 99)), 2),
                      "max_us": round(float(us.max()), 2), "mean_us": round(float(us.mean()), 2)}
        out["cycles"] = {"n": float(self.n), "kept": float(s.shape[0])}
        return out
