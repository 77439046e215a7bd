"""Fault injection: which faults act in a step, on which node, and the one-shot ones fired.

Faults come from the config (at start) and the control channel (``request``, any thread: checked
at once, queued, applied at the next step boundary, so a step never sees half a request). At each
step ``update`` clears every node's transmit flags and sets those of the faults active at that
physics time; one-shot faults (bursts, drive_fault) fire once when their start has come. The first
step each fault acted in goes to ``log`` (its SYNC cycle, -1 when free-running): tests measure the
controller's reaction in cycles from there.
"""

from __future__ import annotations

import queue
from typing import Any, Iterable, Mapping

import can
import numpy as np

from ..nodes.drive import Drive
from ..nodes.layout import Layout
from ..nodes.tx import NodeTx
from ..stats import EmulatorStats
from .model import ONE_SHOT, Fault, FaultError, FaultKind, parse_fault

__all__ = ["FaultInjector"]


class FaultInjector:
    def __init__(self, layout: Layout, nodes: Mapping[str, NodeTx], drives: Mapping[str, Drive],
                 stats: EmulatorStats, initial: Iterable[Fault] = (), where: str = "config") -> None:
        self._layout = layout
        self._nodes = nodes
        self._drives = drives
        self._stats = stats
        self.faults: list[Fault] = []
        self._q: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.log: list[dict[str, Any]] = []
        self._logged: dict[int, Fault] = {}  # holds the faults, so that their ids stay unique
        for f in initial:
            self.check(f, where)
            self.faults.append(f)

    # ---- validation -----------------------------------------------------------------------
    def check(self, f: Fault, where: str) -> None:
        self._layout.node(f.node, where)
        if f.kind is FaultKind.DRIVE_FAULT:
            d = self.drive_of(f.node, where)
            d.codes.fault_code(f.params["code"], f"{where}: drive_fault {f.node}")

    def drive_of(self, node: str, where: str) -> Drive:
        d = self._drives.get(node)
        if d is None:
            raise FaultError(f"{where}: node {node!r} is not a drive; drives: {sorted(self._drives)}")
        return d

    # ---- requests (any thread) ------------------------------------------------------------
    def request_fault(self, request: Mapping[str, Any], t_now: float, where: str = "control") -> Fault:
        f = parse_fault(request, where, t_now=t_now)
        self.check(f, where)
        self._q.put(("fault", f))
        return f

    def request_clear(self, node: str | None, where: str = "control") -> None:
        if node is not None:
            self._layout.node(node, where)
        self._q.put(("clear", node))

    def _apply_requests(self) -> None:
        while True:
            try:
                what, arg = self._q.get_nowait()
            except queue.Empty:
                return
            if what == "fault":
                self.faults.append(arg)
            elif what == "clear":
                self.faults = [f for f in self.faults if arg is not None and f.node != arg]

    # ---- per step -------------------------------------------------------------------------
    def update(self, t: float, step: int, cycle: int) -> None:
        """The faults acting in the step starting at physics time ``t``."""
        self._apply_requests()
        for nt in self._nodes.values():
            nt.clear()
        if not self.faults:
            return
        keep = []
        for f in self.faults:
            if f.kind in ONE_SHOT:
                if f.start <= t:
                    self._log(f, t, step, cycle)
                    self._fire(f)
                else:
                    keep.append(f)
                continue
            if f.duration is not None and t >= f.start + f.duration:
                continue  # expired
            keep.append(f)
            if f.start > t:
                continue
            self._log(f, t, step, cycle)
            nt = self._nodes[f.node]
            k = f.kind
            if k is FaultKind.SILENT:
                nt.silent = True
            elif k is FaultKind.DELAY:
                nt.delay = max(nt.delay, f.params["delay_ms"] * 1e-3)
            elif k is FaultKind.COUNTER_STUCK:
                nt.counter_stuck = True
            elif k is FaultKind.COUNTER_SKIP:
                nt.counter_skip = f.params["skip"]
            elif k is FaultKind.CRC_CORRUPT:
                nt.crc_xor = f.params["xor"] or 0xA5
            elif k is FaultKind.SENSOR_STUCK:
                nt.sensor_stuck = True
            elif k is FaultKind.SENSOR_NAN:
                nt.sensor_nan = True
        self.faults = keep

    def _log(self, f: Fault, t: float, step: int, cycle: int) -> None:
        if id(f) not in self._logged:
            self._logged[id(f)] = f
            self.log.append({"fault": f.kind.value, "node": f.node, "cycle": cycle, "step": step, "t": t})

    def _fire(self, f: Fault) -> None:
        nt = self._nodes[f.node]
        ports = {id(p): p for ps in nt.ports for p in ps}.values()
        st = self._stats
        if f.kind is FaultKind.DRIVE_FAULT:
            d = self.drive_of(f.node, "fault")
            d.latch_fault(d.codes.fault_code(f.params["code"], "fault"))
        elif f.kind is FaultKind.ERROR_FRAME_BURST:
            for _ in range(f.params["count"]):
                for p in ports:
                    err = can.Message(arbitration_id=f.params["error_class"], is_error_frame=True,
                                      is_extended_id=False, data=bytes(8))
                    if p.send(err):
                        st.error_frames_sent += 1
        elif f.kind is FaultKind.GARBAGE_BURST:
            rng = np.random.default_rng(f.params["seed"])
            for _ in range(f.params["count"]):
                fd = nt.msgs[0].is_fd
                size = int(rng.choice([0, 1, 3, 8, 12, 16, 64] if fd else [0, 1, 3, 5, 8]))
                msg = can.Message(arbitration_id=int(rng.integers(0, 0x800)), is_extended_id=False, is_fd=fd,
                                  bitrate_switch=fd, data=bytes(rng.integers(0, 256, size, dtype=np.uint8)))
                for p in ports:
                    if p.send(msg):
                        st.garbage_sent += 1
