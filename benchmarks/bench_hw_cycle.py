"""The daemon's per-cycle bus work in one process: receive + decode + E2E (``CanHardware.read``)
and encode + send (``CanHardware.write``), on python-can's in-process ``virtual`` bus.

    .venv/bin/python benchmarks/bench_hw_cycle.py [--cycles 3000] [--config exo7-virtual]
        [--profile OUT.txt]

A peer on the same virtual channels sends each cycle's feedback the way the emulator does
(every per-cycle frame of the bus description, E2E counters advancing, the panel every 10 ms),
then the daemon's ``CanHardware`` reads cycle k (SYNC k out, the cycle's frames in, decoded,
checked and stored) and writes its commands. Per path (``generic``: the per-frame Python path;
``fast``: the compiled cycle tables, exo_rt.can.cycletable) the median and p90 of the thread
CPU time per cycle and per received frame; the ratio generic / fast is measured in the same run
(this is a shared 2-core machine: compare paths within a run). ``--profile`` also writes a
cProfile summary of the generic path (the top functions by own time).

Results: benchmarks/results/hw_cycle.json (with the load average before and after).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import sys
import time
import tomllib
import uuid
from pathlib import Path
from typing import Any

import can
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "hw_cycle.json"


class Peer:
    """The nodes' side: per bus a virtual bus, per rx message its codec and E2E protector."""

    def __init__(self, hw: Any, cfg: Any) -> None:
        from exo_rt.can.codec import Codec
        from exo_rt.can.e2e import E2EProfile, E2EProtector

        self.buses = {e.bus.name: can.Bus(interface="virtual", channel=e.bus.channel, fd=True) for e in cfg.buses}
        names = {e.dbc_bus: e.bus.name for e in cfg.buses}
        rng = np.random.default_rng(0)
        self.frames = []
        for fid, m in cfg.bus.rx_messages().items():
            codec = Codec(m.layout)
            prot = E2EProtector(E2EProfile.from_codec(codec, frame_id=fid)) if m.e2e else None
            vals = [min(max(0.0, s.lo), s.hi) for s in codec.signals]
            for s in codec.signals:  # some motion: values inside each signal's range
                if s.length >= 8 and "crc" not in s.name.lower() and "counter" not in s.name.lower():
                    vals[s.index] = float(rng.uniform(max(s.lo, -1.0), min(s.hi, 1.0)))
            payload = codec.encode_seq(vals)
            every = m.cycle_ms is None or m.cycle_ms <= hw.period_ms + 1e-9
            period = 1 if every else max(1, round(m.cycle_ms / hw.period_ms))
            bus = self.buses[names.get(m.bus, next(iter(self.buses)))]
            self.frames.append((bus, fid, codec, prot, payload, period))

    def send(self, k: int) -> int:
        n = 0
        for bus, fid, codec, prot, payload, period in self.frames:
            if k % period:
                continue
            data = prot.protect(payload) if prot is not None else payload
            bus.send(can.Message(arbitration_id=fid, data=data, is_fd=codec.is_fd, is_extended_id=False,
                                 bitrate_switch=codec.is_fd))
            n += 1
        return n

    def drain(self) -> None:
        for b in self.buses.values():
            while b.recv(0.0) is not None:
                pass

    def close(self) -> None:
        for b in self.buses.values():
            b.shutdown()


def _open(config: str, fast: bool) -> tuple[Any, Any, Any]:
    from exo_rt.loop.config import parse_config
    from exo_rt.loop.hardware import CanHardware
    from exo_rt.model import load_exo7
    from exo_rt.resources import resolve_config

    path = resolve_config(config)
    doc = tomllib.loads(Path(path).read_text())
    tag = uuid.uuid4().hex[:8]
    for b in doc["bus"]:
        b["interface"] = "virtual"
        b["channel"] = f"{b.get('channel', b['name'])}-{tag}"
    cfg = parse_config(doc, Path(path).parent)
    hw = CanHardware(cfg, load_exo7(), fast=fast)
    hw.open()
    return cfg, hw, Peer(hw, cfg)


def run_path(config: str, fast: bool, cycles: int, prof: cProfile.Profile | None = None) -> dict[str, Any]:
    from exo_rt.loop.hardware import Command, DriveMode

    cfg, hw, peer = _open(config, fast)
    cmd = Command(hw.n)
    cmd.mode, cmd.enable = DriveMode.FORCE, True
    rx = np.zeros(cycles, dtype=np.int64)
    tx = np.zeros(cycles, dtype=np.int64)
    frames = np.zeros(cycles, dtype=np.int64)
    tt = time.thread_time_ns
    try:
        for k in range(-200, cycles):  # 200 warm-up cycles
            cmd.cycle = k
            cmd.u[:] = 0.01 * np.sin(0.01 * k + np.arange(hw.n))
            if prof is not None and k >= 0:
                prof.enable()
            t0 = tt()
            hw.start_cycle(k)  # SYNC k out, then what is queued (nothing: the peer answers SYNC)
            ta = tt()
            nf = peer.send(k)  # the nodes' answer to SYNC k
            tb = tt()
            hw.collect(k, time.monotonic_ns() + 50_000_000)
            t1 = tt() - (tb - ta)
            hw.write(cmd)
            t2 = tt()
            if prof is not None and k >= 0:
                prof.disable()
            if k >= 0:
                rx[k], tx[k], frames[k] = t1 - t0, t2 - t1, nf
            peer.drain()
        complete = bool(hw.meas.complete)
        errors = int(hw.health.e2e_total.sum())
    finally:
        hw.close()
        peer.close()
    per_frame = rx / np.maximum(frames, 1)
    return {"rx_us": {"p50": float(np.median(rx)) / 1e3, "p90": float(np.percentile(rx, 90)) / 1e3},
            "tx_us": {"p50": float(np.median(tx)) / 1e3, "p90": float(np.percentile(tx, 90)) / 1e3},
            "rx_us_per_frame": {"p50": float(np.median(per_frame)) / 1e3},
            "frames_per_cycle": float(np.median(frames)), "complete": complete, "e2e_errors": errors}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--config", default="exo7-virtual")
    ap.add_argument("--paths", nargs="+", default=["generic", "fast"], choices=["generic", "fast"])
    ap.add_argument("--profile", type=Path, help="cProfile summary of the generic path to this file")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    from exo_rt.control.compiled import warm_up

    warm_up()
    doc: dict[str, Any] = {"command": "python benchmarks/bench_hw_cycle.py " + " ".join(argv or sys.argv[1:]),
                           "loadavg_start": list(os.getloadavg()), "config": a.config, "cycles": a.cycles,
                           "paths": {}}
    for p in a.paths:
        doc["paths"][p] = run_path(a.config, p == "fast", a.cycles)
        print(p, json.dumps(doc["paths"][p]))
    if len(a.paths) == 2:
        g, f = doc["paths"]["generic"], doc["paths"]["fast"]
        doc["ratio_generic_over_fast"] = {k: round(g[k]["p50"] / max(f[k]["p50"], 1e-9), 2)
                                          for k in ("rx_us", "tx_us")}
        print("generic / fast:", doc["ratio_generic_over_fast"])
    if a.profile is not None:
        prof = cProfile.Profile()
        run_path(a.config, False, min(a.cycles, 1000), prof)
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(25)
        a.profile.parent.mkdir(parents=True, exist_ok=True)
        a.profile.write_text(s.getvalue())
    doc["loadavg_end"] = list(os.getloadavg())
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
