"""The daemon's per-cycle bus work in one process: receive + decode + E2E (``CanHardware.read``)
and encode + send (``CanHardware.write``), generic path against the compiled cycle tables.

    .venv/bin/python benchmarks/bench_hw_cycle.py [--cycles 3000] [--config exo7-virtual]
        [--transport exo_mcast|virtual] [--profile OUT.txt] [--out OUT.json]

``exo_mcast`` (default; the benchmark re-runs itself inside a private network namespace,
``exo_rt.can.netns``): per bus a send-only peer answers each SYNC with one datagram of the
cycle's feedback, as the emulator does (every per-cycle frame of the bus description, E2E
counters advancing, the panel every 10 ms), and two listeners per bus read what the daemon sends
(the emulator and the CAN tap: the kernel copies each datagram to them inside the daemon's send).
``virtual``: python-can's in-process bus (its send deep-copies each message: dominated by that).
The daemon's ``CanHardware`` starts cycle k (SYNC k out, what is queued in), the peer answers,
the hardware collects (the cycle's frames in, checked, decoded, stored) and writes its commands.
Per path (``generic``: per frame in Python; ``fast``: the compiled cycle tables,
exo_rt.can.cycletable; both open at once, their cycles interleaved) the median and p90 of the thread CPU time per cycle (the peer's send
excluded; of it ``start_cycle``: SYNC out, late frames in) and per received frame; the ratio generic / fast is measured in the same run (this is a
shared 2-core machine: compare paths within a run). ``--profile`` also writes a cProfile summary
of each path (the top functions by own time).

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
import threading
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
    """The nodes' side: per bus a bus of the same transport (on exo_mcast send-only, plus
    ``listeners`` receive-only buses that read what the daemon sends, as the emulator and the CAN
    tap do: the kernel copies each datagram to them inside the daemon's send), per rx message its
    codec and E2E protector."""

    def __init__(self, hw: Any, cfg: Any, transport: str = "virtual", listeners: int = 2) -> None:
        from exo_rt.can.bus import BusConfig, open_bus
        from exo_rt.can.codec import Codec
        from exo_rt.can.e2e import E2EProfile, E2EProtector

        self.transport = transport
        self.listeners = []
        if transport == "virtual":
            self.buses = {e.bus.name: can.Bus(interface="virtual", channel=e.bus.channel, fd=True)
                          for e in cfg.buses}
        else:
            self.buses = {e.bus.name: open_bus(BusConfig("peer", "exo_mcast", e.bus.channel, fd=True, options={
                "port": e.bus.options["port"], "receive": False})) for e in cfg.buses}
            self.listeners = [open_bus(BusConfig("listen", "exo_mcast", e.bus.channel, fd=True,
                                                 options={"port": e.bus.options["port"]}))
                              for e in cfg.buses for _ in range(listeners)]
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

    def send(self, k: int, settle: bool = True) -> int:
        n = 0
        for bus, fid, codec, prot, payload, period in self.frames:
            if k % period:
                continue
            data = prot.protect(payload) if prot is not None else payload
            msg = can.Message(arbitration_id=fid, data=data, is_fd=codec.is_fd, is_extended_id=False,
                              bitrate_switch=codec.is_fd)
            if self.transport == "virtual":
                bus.send(msg)
            else:
                bus.queue(msg)
            n += 1
        if self.transport != "virtual":
            for b in self.buses.values():
                b.flush()  # one datagram a bus, as the emulator sends a cycle's answers
            if settle:
                time.sleep(0.0002)  # delivered (loopback) before the daemon looks
        return n

    def drain(self) -> None:
        if self.transport == "virtual":
            for b in self.buses.values():
                while b.recv(0.0) is not None:
                    pass
        for b in self.listeners:
            b.drain()

    def close(self) -> None:
        for b in (*self.buses.values(), *self.listeners):
            b.shutdown()


class Answerer(threading.Thread):
    """``--answer thread``: the peer answers from its own thread ``delay`` s after the daemon's
    ``start_cycle`` (the emulator's physics step), one datagram a bus, while the daemon waits in
    ``collect``'s select, as in the bench (the daemon's wake-ups per datagram are part of what
    its thread CPU time counts; the peer's work is on another thread, not counted)."""

    def __init__(self, peer: Peer, delay: float) -> None:
        super().__init__(daemon=True)
        self.peer, self.delay = peer, delay
        self.go, self.done = threading.Event(), threading.Event()
        self.k, self.nf, self.stop = 0, 0, False

    def answer(self, k: int) -> None:
        self.k = k
        self.done.clear()
        self.go.set()

    def run(self) -> None:
        while not self.stop:
            if not self.go.wait(0.2):
                continue
            self.go.clear()
            time.sleep(self.delay)
            self.nf = self.peer.send(self.k, settle=False)
            self.done.set()


def _open(config: str, fast: bool, transport: str = "virtual", dg: bool = True, slot: int = 0) -> tuple[Any, Any, Any]:
    from exo_rt.loop.config import parse_config
    from exo_rt.loop.hardware import CanHardware
    from exo_rt.model import load_exo7
    from exo_rt.resources import resolve_config

    path = resolve_config(config)
    doc = tomllib.loads(Path(path).read_text())
    tag = uuid.uuid4().hex[:8]
    for i, b in enumerate(doc["bus"]):
        if transport == "virtual":
            b["interface"] = "virtual"
            b["channel"] = f"{b.get('channel', b['name'])}-{tag}"
        else:
            b.update(interface="exo_mcast", channel=f"239.74.171.{i + 1 + 10 * slot}",
                     options={"port": 43310})
    cfg = parse_config(doc, Path(path).parent)
    hw = CanHardware(cfg, load_exo7(), fast=fast)
    hw.open()
    if not dg:  # the compiled tables without the datagram path (exo_rt.loop.hardware._build_datagrams)
        hw._dg_ok = hw._tx_dg_ok = False
    return cfg, hw, Peer(hw, cfg, transport)


def run_paths(config: str, paths: list[str], cycles: int, prof: cProfile.Profile | None = None,
              transport: str = "virtual", answer: str = "inline", answer_delay: float = 150e-6,
              period: float = 1e-3) -> dict[str, Any]:
    """Every path's hardware open at once, their cycles interleaved (cycle k of each path in turn),
    so that the machine's load is the same for all of them."""
    from exo_rt.loop.hardware import Command, DriveMode

    sides = {p: _open(config, p != "generic", transport, dg=p == "fast", slot=i) for i, p in enumerate(paths)}
    rec = {p: np.zeros((4, cycles), dtype=np.int64) for p in paths}  # rx, tx, frames, start
    tt = time.thread_time_ns
    threads = {p: Answerer(peer, answer_delay) for p, (_, _, peer) in sides.items()} if answer == "thread" else {}
    for th in threads.values():
        th.start()
    try:
        for k in range(-200, cycles):  # 200 warm-up cycles
            for p, (cfg, hw, peer) in sides.items():
                cmd = Command(hw.n)
                cmd.mode, cmd.enable, cmd.cycle = DriveMode.FORCE, True, k
                cmd.u[:] = 0.01 * np.sin(0.01 * k + np.arange(hw.n))
                th = threads.get(p)
                start = time.monotonic()
                if prof is not None and k >= 0:
                    prof.enable()
                t0 = tt()
                hw.start_cycle(k)  # SYNC k out, then what is queued (nothing: the peer answers SYNC)
                ta = tt()
                if th is not None:
                    th.answer(k)  # the nodes answer SYNC k from their own thread
                    nf = len(hw.per_cycle_ids())
                else:
                    nf = peer.send(k)  # the nodes' answer to SYNC k
                tb = tt()
                hw.collect(k, time.monotonic_ns() + 50_000_000)
                t1 = tt()
                hw.write(cmd)
                t2 = tt()
                if prof is not None and k >= 0:
                    prof.disable()
                if k >= 0:  # the peer's send (ta..tb) is no part of either phase
                    rec[p][:, k] = (t1 - t0 - (tb - ta), t2 - t1, nf, ta - t0)
                if th is not None:
                    th.done.wait(1.0)
                peer.drain()
                if th is not None:  # the rest of the period idle, as the loop sleeps to its deadline
                    time.sleep(max(0.0, period - (time.monotonic() - start)))
        out = {}
        for p, (cfg, hw, peer) in sides.items():
            rx, tx, frames, start = rec[p]
            per_frame = rx / np.maximum(frames, 1)
            out[p] = {"rx_us": {"p50": float(np.median(rx)) / 1e3, "p90": float(np.percentile(rx, 90)) / 1e3},
                      "tx_us": {"p50": float(np.median(tx)) / 1e3, "p90": float(np.percentile(tx, 90)) / 1e3},
                      "rx_us_per_frame": {"p50": float(np.median(per_frame)) / 1e3},
                      "of_rx_start_cycle_us": {"p50": float(np.median(start)) / 1e3},
                      "frames_per_cycle": float(np.median(frames)), "complete": bool(hw.meas.complete),
                      "e2e_errors": int(hw.health.e2e_total.sum()), "fast": hw.fast}
        return out
    finally:
        for th in threads.values():
            th.stop = True
            th.join(1.0)
        for cfg, hw, peer in sides.values():
            hw.close()
            peer.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--config", default="exo7-virtual")
    ap.add_argument("--paths", nargs="+", default=["generic", "fast"], choices=["generic", "tables", "fast"],
                    help="generic: per frame in Python; tables: the compiled cycle tables without the "
                         "datagram path; fast: the default (tables + datagram path on exo_mcast)")
    ap.add_argument("--answer", choices=["inline", "thread"], default="inline",
                    help="inline: the peer answers before collect (queued datagrams); thread: from its own "
                         "thread while collect waits, then the rest of --period-us idle")
    ap.add_argument("--period-us", type=float, default=1000.0)
    ap.add_argument("--answer-delay-us", type=float, default=150.0)
    ap.add_argument("--profile", type=Path, help="a cProfile summary of each path (run alone) to this file")
    ap.add_argument("--transport", choices=["virtual", "exo_mcast"], default="exo_mcast",
                    help="exo_mcast (the bench's transport; the benchmark runs itself inside a private "
                         "network namespace) or python-can's in-process virtual bus")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    from exo_rt.can.netns import in_private_netns, run_in_netns

    if a.transport == "exo_mcast" and not in_private_netns():
        res = run_in_netns([sys.executable, __file__, *(argv if argv is not None else sys.argv[1:])],
                           timeout=600)
        sys.stdout.write(res.stdout)
        sys.stderr.write(res.stderr)
        return res.returncode
    from exo_rt.control.compiled import warm_up

    warm_up()
    doc: dict[str, Any] = {"command": "python benchmarks/bench_hw_cycle.py " + " ".join(argv or sys.argv[1:]),
                           "loadavg_start": list(os.getloadavg()), "config": a.config, "cycles": a.cycles,
                           "transport": a.transport, "answer": a.answer, "period_us": a.period_us,
                           "paths": {}}
    kw = {"transport": a.transport, "answer": a.answer, "answer_delay": a.answer_delay_us * 1e-6,
          "period": a.period_us * 1e-6}
    doc["paths"] = run_paths(a.config, a.paths, a.cycles, **kw)
    for p in a.paths:
        print(p, json.dumps(doc["paths"][p]))
    for base in ("generic", "tables"):
        if base in a.paths and "fast" in a.paths:
            g, f = doc["paths"][base], doc["paths"]["fast"]
            doc[f"ratio_{base}_over_fast"] = {k: round(g[k]["p50"] / max(f[k]["p50"], 1e-9), 2)
                                              for k in ("rx_us", "tx_us")}
            print(f"{base} / fast:", doc[f"ratio_{base}_over_fast"])
    if a.profile is not None:
        s = io.StringIO()
        for p in a.paths:
            prof = cProfile.Profile()
            run_paths(a.config, [p], min(a.cycles, 1000), prof, **kw)
            s.write(f"==== {p} path, {a.transport}, {min(a.cycles, 1000)} cycles (cProfile; "
                    f"load average {os.getloadavg()})\n")
            pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(22)
        a.profile.parent.mkdir(parents=True, exist_ok=True)
        a.profile.write_text(s.getvalue())
    doc["loadavg_end"] = list(os.getloadavg())
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
