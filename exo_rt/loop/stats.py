"""The daemon's one stats record: what ``--stats-json`` writes, what the bench report reads, and
what the telemetry ``timing``, ``bus`` and ``adapt`` keys publish, all from the same values.

Per cycle the loop calls ``record_cycle`` (timing of the cycle just run) and ``record_bus``
(cumulative port counters, and the bus load measured from the frames the daemon sent and received:
their worst-case wire time, exponentially averaged over ``LOAD_TAU_S``); the adapt values are views
of the controller's own arrays. Nothing here allocates per cycle. ``to_json()`` (off the loop)
is the ``--stats-json`` document; its keys are listed in docs/daemon.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from exo_rt.loop.scheduler import TimingStats

__all__ = ["BusStats", "CycleTiming", "DaemonStats", "LOAD_TAU_S"]

LOAD_TAU_S = 0.1  # the bus load's averaging time constant


@dataclass
class CycleTiming:
    """The last executed cycle (seconds; overruns cumulative)."""

    period: float = 0.0  # start to start
    jitter: float = 0.0  # start - deadline
    compute: float = 0.0  # feedback collected to commands sent
    overruns: int = 0


@dataclass
class BusStats:
    """Per bus (config order): cumulative counts and the measured load (fraction 0..1)."""

    names: tuple[str, ...]
    load: np.ndarray = field(init=False)
    frames_rx: np.ndarray = field(init=False)
    frames_tx: np.ndarray = field(init=False)
    e2e_errors: np.ndarray = field(init=False)
    error_frames: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        b = len(self.names)
        self.load = np.zeros(b)
        self.frames_rx = np.zeros(b, dtype=np.uint64)
        self.frames_tx = np.zeros(b, dtype=np.uint64)
        self.e2e_errors = np.zeros(b, dtype=np.uint64)
        self.error_frames = np.zeros(b, dtype=np.uint64)


class DaemonStats:
    """See the module docstring."""

    def __init__(self, window: int, period_ns: int, bus_names: tuple[str, ...], n_params: int,
                 n_joints: int) -> None:
        self.timing = TimingStats(window, period_ns)
        self.last = CycleTiming(period=period_ns * 1e-9)
        self.bus = BusStats(bus_names)
        self.p_hat = np.full(n_params, np.nan)
        self.h_diag = np.full(n_params, np.nan)
        self.eps = np.full(n_joints, np.nan)
        self.transitions: list[tuple[int, str, str, str]] = []
        self.faults_seen = 0
        self.last_fault = "none"
        self.stop_signal_ns = 0
        self.last_disabled_ns = 0
        self.send_failed = 0
        self._wire_prev = np.zeros(len(bus_names))
        self._t_prev = 0

    # ---- per cycle (the loop) -----------------------------------------------------------------
    def record_cycle(self, start: int, deadline: int, compute_ns: int, latency_ns: int,
                     overruns: int) -> None:
        t = self.timing
        t.record(start, deadline, compute_ns, latency_ns)
        last = self.last
        last.period = t.last_period * 1e-9
        last.jitter = (start - deadline) * 1e-9
        last.compute = compute_ns * 1e-9
        last.overruns = overruns

    def record_bus(self, now_ns: int, wire_s: np.ndarray) -> None:
        """``wire_s``: per bus, cumulative seconds of wire time of the frames seen (sent and
        received); the load is its rate of change, averaged over LOAD_TAU_S."""
        if self._t_prev:
            dt = (now_ns - self._t_prev) * 1e-9
            if dt > 0:
                a = 1.0 - math.exp(-dt / LOAD_TAU_S)
                ld = self.bus.load
                for i in range(len(ld)):
                    ld[i] += a * ((wire_s[i] - self._wire_prev[i]) / dt - ld[i])
        self._t_prev = now_ns
        np.copyto(self._wire_prev, wire_s)

    # ---- off the loop -------------------------------------------------------------------------
    def to_json(self, gate: Any, hardware_report: dict[str, Any], e2e_per_node: list[int],
                overruns: int) -> dict[str, Any]:
        """The ``--stats-json`` document (keys: docs/daemon.md; read by exo_rt.bench.report)."""
        b = self.bus
        return {
            "timing": self.timing.summary(overruns),
            "transitions": self.transitions,
            "gate": vars(gate),
            "e2e_errors": e2e_per_node,
            "stop_signal_ns": self.stop_signal_ns,
            "last_fault": self.last_fault,
            "last_disabled_ns": self.last_disabled_ns,
            "faults_seen": self.faults_seen,
            "send_failed": self.send_failed,
            "bus": {**hardware_report,
                    "load": dict(zip(b.names, (round(float(x), 4) for x in b.load))),
                    "frames_rx": dict(zip(b.names, b.frames_rx.tolist())),
                    "frames_tx": dict(zip(b.names, b.frames_tx.tolist()))},
            "adapt": {"p_hat": self.p_hat.tolist(), "h_diag": self.h_diag.tolist()},
        }
