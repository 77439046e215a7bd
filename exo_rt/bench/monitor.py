"""The bench's telemetry subscriber process: records every key to MCAP (the recorder of
``exo-telemetry record``) and prints one progress line a second as JSON on stdout.

    python -m exo_rt.bench.monitor --connect tcp/127.0.0.1:7447 --device ID --out run.mcap

One process does both because the 2 cores already carry a 1 kHz daemon and a 1 kHz emulator: a
second subscriber would decode every sample twice. SIGTERM/SIGINT: drain what is on the wire,
finish the MCAP (it appears under its name only when complete), print ``DONE {json}``.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

PROGRESS_PERIOD_S = 1.0
RUNNING = "running"


class Progress:
    """What the progress line shows: lifecycle, cycles, overruns, E2E errors, cuff-moment RMS."""

    def __init__(self) -> None:
        self.state = "?"
        self.cycle = 0
        self.overruns = 0
        self.e2e_errors = 0
        self.error_frames = 0
        self.frames_rx_cycle = 0
        self.faults = 0
        self.transitions: list[dict[str, Any]] = []
        self._f_sq: np.ndarray | None = None
        self._f_n = 0

    def add(self, key: str, records: np.ndarray | None, event: dict[str, Any] | None) -> None:
        if event is not None:
            if event.get("kind") == "transition":
                self.transitions.append({k: event.get(k) for k in ("cycle", "old", "new", "reason")})
            return
        if records is None or len(records) == 0:
            return
        last = records[-1]
        self.cycle = max(self.cycle, int(last["seq"]))
        if key == "health":
            self.state = bytes(last["state"]).rstrip(b"\0").decode(errors="replace")
            self.faults = int(last["faults"])
        elif key == "timing":
            self.overruns = int(last["overruns"])
        elif key == "bus":
            self.e2e_errors = int(np.sum(last["e2e_errors"]))
            self.error_frames = int(np.sum(last["error_frames"]))
            self.frames_rx_cycle = int(np.sum(last["frames_rx"]))
        elif key == "state" and self.state == RUNNING:
            f = np.asarray(records["f"], dtype=np.float64)
            f = f[np.all(np.isfinite(f), axis=1)]
            sq = np.sum(f * f, axis=0)
            self._f_sq = sq if self._f_sq is None else self._f_sq + sq
            self._f_n += len(f)

    def f_rms(self) -> list[float] | None:
        if self._f_sq is None or self._f_n == 0:
            return None
        return [round(float(math.sqrt(v / self._f_n)), 3) for v in self._f_sq]

    def line(self) -> dict[str, Any]:
        return {"state": self.state, "cycle": self.cycle, "overruns": self.overruns,
                "e2e_errors": self.e2e_errors, "error_frames": self.error_frames,
                "frames_rx_cycle": self.frames_rx_cycle, "faults": self.faults,
                "f_rms_measured": self.f_rms(), "transitions": len(self.transitions)}


def _emit(kind: str, doc: dict[str, Any]) -> None:
    sys.stdout.write(f"{kind} {json.dumps(doc)}\n")
    sys.stdout.flush()


def run(connect: str, device: str, out: Path) -> int:
    from exo_rt.telemetry.recorder import DRAIN_MAX_S, QUIET_S, McapRecorder
    from exo_rt.telemetry.schema import ALL_KEYS
    from exo_rt.telemetry.subscriber import TelemetrySubscriber
    from exo_rt.telemetry.zenoh_config import tool_settings

    stop = {"now": False}

    def on_signal(*_: Any) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    prog = Progress()
    tmp = out.with_suffix(out.suffix + ".part")
    with open(tmp, "wb") as fh:
        rec = McapRecorder(fh)
        with TelemetrySubscriber(tool_settings([connect]), device, ALL_KEYS) as sub:

            def take(msg: Any) -> None:
                if rec.new_device(msg.device):
                    for info in sub.query_info(msg.device, timeout=1.0):
                        rec.add_info(info)
                rec.write(msg)
                prog.add(msg.key, msg.records, msg.event)

            _emit("READY", {"connect": connect, "device": device})
            next_line = time.monotonic() + PROGRESS_PERIOD_S
            while not stop["now"]:
                msg = sub.get(timeout=0.1)
                if msg is not None:
                    take(msg)
                if time.monotonic() >= next_line:
                    _emit("PROGRESS", prog.line())
                    next_line += PROGRESS_PERIOD_S
            end = time.monotonic() + DRAIN_MAX_S  # samples on the wire at the stop belong in the file
            while time.monotonic() < end and (msg := sub.get(timeout=QUIET_S)) is not None:
                take(msg)
            dropped = sub.queue_dropped
        rec.finish()
    tmp.replace(out)
    _emit("DONE", {**prog.line(), "samples": rec.samples, "queue_dropped": dropped,
                   "transitions_seen": prog.transitions, "mcap": str(out)})
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m exo_rt.bench.monitor")
    ap.add_argument("--connect", required=True, help="Zenoh endpoint of the daemon (tcp/127.0.0.1:PORT)")
    ap.add_argument("--device", required=True)
    ap.add_argument("--out", required=True, type=Path, help="MCAP file to write")
    a = ap.parse_args(argv)
    if not a.out.parent.is_dir():
        print(f"monitor: --out: folder {a.out.parent} does not exist", file=sys.stderr)
        return 2
    return run(a.connect, a.device, a.out)


if __name__ == "__main__":
    sys.exit(main())
