"""The bench's CAN tap: a separate process that records every frame on the bench buses.

    python -m exo_rt.bench.canlog --config DAEMON.toml --out-dir DIR   # DIR/bus-<name>.blf

A third receiver rather than the daemon's own ``[recording]``: the recorder thread inside the
daemon shares its GIL, and on the 2-core bench it pushed the loop's compute p50 from about 160 us
to 410 us and made it overrun most cycles (measured with this command's first version). Frames
the tap did not receive show as E2E counter gaps in its log, so the report counts them. Prints
READY once both buses are open (start it before the daemon: frames sent before a udp_multicast
receiver joined are lost) and DONE {json} at SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import json
import select
import signal
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

TAP_RCVBUF = 64 * 1024 * 1024


def run(config: Path, out_dir: Path) -> int:
    from exo_rt.can.bus import open_bus
    from exo_rt.can.recording import CanRecorder
    from exo_rt.loop.config import ConfigError, load_config

    try:
        cfg = load_config(config)
    except ConfigError as exc:
        print(f"canlog: {exc}", file=sys.stderr)
        return 2
    stop = {"now": False}

    def on_signal(*_: Any) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    recorders = [CanRecorder(out_dir / f"bus-{e.bus.name}.blf", queue_size=1 << 20) for e in cfg.buses]
    # Below the loop's priority the tap is starved while the daemon and the emulator run; a
    # buffer of seconds of traffic lets it catch up instead of losing frames (4 MiB lost 4,000 of
    # 233,000 on one bus in a 20 s run; exo_rt.bench.orchestrate priorities).
    buses = [replace(e.bus, options={**e.bus.options, "receive_buffer_bytes": TAP_RCVBUF})
             if e.bus.interface == "udp_multicast" else e.bus for e in cfg.buses]
    ports = [open_bus(b, recorder=r) for b, r in zip(buses, recorders)]
    counts = [0] * len(ports)
    try:
        fds = {p.bus.fileno(): i for i, p in enumerate(ports)}  # type: ignore[attr-defined]
        print("READY " + json.dumps({"buses": [e.bus.name for e in cfg.buses]}), flush=True)
        while not stop["now"]:
            ready, _, _ = select.select(list(fds), [], [], 0.1)
            for fd in ready:
                i = fds[fd]
                counts[i] += len(ports[i].drain(1024))
    finally:
        for p in ports:
            p.shutdown()
        for r in recorders:
            r.close()
    print("DONE " + json.dumps({"frames": dict(zip([e.bus.name for e in cfg.buses], counts)),
                                "dropped": [r.dropped for r in recorders],
                                "logs": [str(r.path) for r in recorders]}), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m exo_rt.bench.canlog")
    ap.add_argument("--config", required=True, type=Path, help="daemon config: the buses to record")
    ap.add_argument("--out-dir", required=True, type=Path)
    a = ap.parse_args(argv)
    if not a.out_dir.is_dir():
        print(f"canlog: --out-dir {a.out_dir} is not a folder", file=sys.stderr)
        return 2
    return run(a.config, a.out_dir)


if __name__ == "__main__":
    sys.exit(main())
