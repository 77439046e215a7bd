"""The bench's CAN tap: a separate process that records every frame on the bench buses.

    python -m exo_rt.bench.canlog --config DAEMON.toml --out-dir DIR   # DIR/bus-<name>.blf

A third receiver rather than the daemon's own ``[recording]``: the recorder thread inside the
daemon shares its GIL, and on the 2-core bench it pushed the loop's compute p50 from about 160 us
to 410 us and made it overrun most cycles (measured with this command's first version). Frames
the tap did not receive show as E2E counter gaps in its log, so the report counts them. Prints
READY once both buses are open (start it before the daemon: frames sent before a multicast
receiver joined are lost) and DONE {json} at SIGTERM/SIGINT.

On ``exo_mcast`` buses the walk costs the tap one ``recvmsg`` and one buffered file write per
datagram: the datagrams go to a spool file as they come (kernel timestamp, length, bytes), nothing
is decoded, and after the stop the spool is turned into the same python-can BLF log
(``exo_rt.can.mcast.decode_datagram`` into ``can.Logger``), then removed. DONE also says how many
datagrams the tap itself missed (sequence gaps, per bus). On any other interface the frames go
through ``CanRecorder`` (a writer thread) as they come.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import struct
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, BinaryIO

TAP_RCVBUF = 64 * 1024 * 1024
SPOOL_RECORD = struct.Struct("<dI")  # kernel receive time (s), datagram length; then the bytes
SPOOL_BUFFER = 1 << 20
STOP_DRAIN_S = 2.0  # after SIGTERM: read what is queued, at most this long
# The tap needs no low latency: it wakes every BATCH_S and takes everything queued in one go (the
# 64 MiB buffer holds seconds of traffic), so each datagram costs a hot recvmsg and write instead
# of a wake-up: 5,000 wake-ups a second cost it about 10 % of a core (bench report, cpu share).
BATCH_S = 0.02


def spool_to_log(spool: Path, log: Path, channel: Any = None) -> dict[str, int]:
    """Write the frames of a datagram spool into a python-can log (.blf/.asc); counts."""
    import can

    from exo_rt.can.mcast import McastStats, decode_datagram

    stats = McastStats()
    frames = datagrams = 0
    with spool.open("rb") as fh, can.Logger(str(log)) as writer:
        while True:
            head = fh.read(SPOOL_RECORD.size)
            if len(head) < SPOOL_RECORD.size:
                break
            ts, n = SPOOL_RECORD.unpack(head)
            data = fh.read(n)
            if len(data) < n:
                break  # a spool cut short by a kill: keep what is whole
            datagrams += 1
            for msg in decode_datagram(data, ts, stats=stats):
                msg.channel = channel
                writer.on_message_received(msg)
                frames += 1
    return {"datagrams": datagrams, "frames": frames, "datagrams_bad": stats.datagrams_bad,
            "frames_bad": stats.frames_bad}


def _spool_loop(ports: list[Any], spools: list[BinaryIO], stop: dict[str, bool]) -> list[int]:
    fds = {p.bus.fileno(): i for i, p in enumerate(ports)}
    counts = [0] * len(ports)
    pack = SPOOL_RECORD.pack
    stop_by = None
    while True:
        ready, _, _ = select.select(list(fds), [], [], 0.1)
        if ready and not stop["now"]:
            time.sleep(BATCH_S)  # let a batch queue up (module docstring)
            ready, _, _ = select.select(list(fds), [], [], 0.0)
        if stop["now"] and stop_by is None:
            stop_by = time.monotonic() + STOP_DRAIN_S
        for fd in ready:
            i = fds[fd]
            fh = spools[i]
            for data, ts in ports[i].bus.recv_datagrams(0.0, 1 << 16):
                fh.write(pack(ts, len(data)))
                fh.write(data)
                counts[i] += 1
        if stop_by is not None and (not ready or time.monotonic() > stop_by):
            return counts  # nothing more queued (the senders stopped first), or still sending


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
    names = [e.bus.name for e in cfg.buses]
    spooling = all(e.bus.interface == "exo_mcast" for e in cfg.buses)
    # Below the loop's priority the tap is starved while the daemon and the emulator run; a
    # buffer of seconds of traffic lets it catch up instead of losing frames (4 MiB lost 4,000 of
    # 233,000 on one bus in a 20 s run; exo_rt.bench.orchestrate priorities).
    buses = [replace(e.bus, options={**e.bus.options, "receive_buffer_bytes": TAP_RCVBUF})
             if e.bus.interface in ("udp_multicast", "exo_mcast") else e.bus for e in cfg.buses]
    logs = [out_dir / f"bus-{n}.blf" for n in names]
    if spooling:
        ports = [open_bus(b) for b in buses]
        spool_paths = [out_dir / f"bus-{n}.spool" for n in names]
        spools = [p.open("wb", buffering=SPOOL_BUFFER) for p in spool_paths]
        try:
            print("READY " + json.dumps({"buses": names, "mode": "spool"}), flush=True)
            counts = _spool_loop(ports, spools, stop)
        finally:
            for fh in spools:
                fh.close()
            tap_stats = [p.bus.stats.as_dict() for p in ports]
            for p in ports:
                p.shutdown()
        t0 = time.monotonic()
        conv = [spool_to_log(sp, lg) for sp, lg in zip(spool_paths, logs)]
        for sp in spool_paths:
            os.unlink(sp)
        print("DONE " + json.dumps({
            "mode": "spool", "datagrams": dict(zip(names, counts)),
            "frames": {n: c["frames"] for n, c in zip(names, conv)},
            "datagrams_lost": {n: s["datagrams_lost"] for n, s in zip(names, tap_stats)},
            "malformed": {n: c["datagrams_bad"] + c["frames_bad"] for n, c in zip(names, conv)},
            "dropped": [0] * len(names), "convert_seconds": round(time.monotonic() - t0, 2),
            "logs": [str(p) for p in logs]}), flush=True)
        return 0
    recorders = [CanRecorder(lg, queue_size=1 << 20) for lg in logs]
    ports = [open_bus(b, recorder=r) for b, r in zip(buses, recorders)]
    counts = [0] * len(ports)
    try:
        fds = {p.bus.fileno(): i for i, p in enumerate(ports)}  # type: ignore[attr-defined]
        print("READY " + json.dumps({"buses": names, "mode": "recorder"}), flush=True)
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
    print("DONE " + json.dumps({"mode": "recorder", "frames": dict(zip(names, counts)),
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
