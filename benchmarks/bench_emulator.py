"""Real-time margin of the bench emulator at the 1 kHz rate, per part of its cycle.

    .venv/bin/python benchmarks/bench_emulator.py [--steps 3000] [--out benchmarks/results/emulator.json]

Re-runs itself inside a private network namespace (exo_rt.can.netns) and times, with
configs/plant-bench.toml on each transport (python-can's udp_multicast, one datagram a frame; the
project's exo_mcast, a SYNC answer's or a step's frames in one datagram per bus):

- ``physics``: ``Plant.step`` + ``sense`` of a second emulator's plant (the in-run baseline);
- free mode (the default clock): ``step`` = one own-clock step with a controller on the bus
  (watchdog ticks, physics, sampling; its frames go out on SYNC), ``answer`` = the SYNC answers of
  one cycle on both buses (encode + E2E + queue + flush of the 11 feedback, cuff and motion
  frames), ``rx`` = one cycle of 7 DriveCmd received, checked and latched;
- lockstep: ``step`` = the SYNC step with its frames (the old cycle).

Reports p50/p99/max in microseconds, the ratio of the free cycle (step + answer + rx) to the
physics, and the margin against the 1 ms period. Timings taken while the machine is loaded are
not final: the result carries the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PLANT = ROOT / "exo_rt" / "data" / "configs" / "plant-bench.toml"


def _stats(x: list[float]) -> dict[str, float]:
    a = np.array(x) * 1e6
    return {"p50_us": round(float(np.percentile(a, 50)), 1), "p99_us": round(float(np.percentile(a, 99)), 1),
            "max_us": round(float(a.max()), 1)}


def _emulator(interface: str, clock: str):
    import dataclasses

    from plant_emulator.config import load_config
    from plant_emulator.runner import build_emulator

    cfg = load_config(PLANT)
    cfg = dataclasses.replace(cfg, clock=clock, free_run_after_periods=1e9,
                              buses=tuple(dataclasses.replace(b, interface=interface) for b in cfg.buses))
    return build_emulator(cfg)


def _frames(emu):
    """One cycle's SYNC (per bus, as the controller sends it) and 7 DriveCmd frames."""
    import can

    from exo_rt.can.e2e import E2EProfile, E2EProtector

    sync = emu.layout.sync
    sp = [E2EProtector(E2EProfile.from_codec(sync)) for _ in emu.ports]
    cmds = [(c.codec, E2EProtector(c.e2e)) for ds in emu.layout.drives for c in ds.commands]

    def cycle() -> tuple[list, list]:
        syncs = [(i, can.Message(arbitration_id=sync.frame_id, is_extended_id=False, is_fd=True,
                                 data=p.protect(sync.encode({"E2E_CRC": 0, "Cycle": 0})))) for i, p in enumerate(sp)]
        rx = [can.Message(arbitration_id=c.frame_id, is_extended_id=False, is_fd=True,
                          data=p.protect(c.encode({"E2E_CRC": 0, "E2E_Counter": 0, "Mode": 1, "Enable": 1,
                                                   "Setpoint": 0.0}))) for c, p in cmds]
        return syncs, rx
    return cycle


def inner(steps: int, interface: str) -> dict[str, object]:
    free, lock, base = _emulator(interface, "free"), _emulator(interface, "lockstep"), _emulator(interface, "free")
    u = np.zeros(base.n)
    t = {k: [] for k in ("physics", "free_step", "answer", "rx", "lockstep_step")}
    fcycle, lcycle = _frames(free), _frames(lock)
    for k in range(steps + 200):
        a = time.perf_counter()
        base.plant.step(u, base.dt)
        base.plant.sense()
        b = time.perf_counter()
        syncs, rx = fcycle()
        free._last_sync_t = time.monotonic()  # a controller on the bus
        c = time.perf_counter()
        for i, m in syncs:
            free.on_frame(m, i)
        d = time.perf_counter()
        for m in rx:
            free.on_frame(m)
        e = time.perf_counter()
        free.clock_step(time.monotonic(), 0.0)
        f = time.perf_counter()
        lsync, lrx = lcycle()
        for m in lrx:
            lock.on_frame(m)
        g = time.perf_counter()
        for i, m in lsync:
            lock.on_frame(m, i)
        h = time.perf_counter()
        if k >= 200:  # warm-up
            for key, v in (("physics", b - a), ("answer", d - c), ("rx", e - d), ("free_step", f - e),
                           ("lockstep_step", h - g)):
                t[key].append(v)
        time.sleep(max(0.0, 0.001 - (time.perf_counter() - a)))  # paced like the real loop
    for emu in (free, lock, base):
        for p in emu.ports:
            p.shutdown()
    cycle = np.array(t["free_step"]) + np.array(t["answer"]) + np.array(t["rx"])
    return {"interface": interface, "steps": steps,
            "frames_per_cycle": free.stats.frames_sent / max(1, free.stats.syncs_answered / len(free.ports)),
            "datagrams_per_cycle": sum(p.stats.datagrams_sent for p in free.ports) / max(1, free.k),
            **{k: _stats(v) for k, v in t.items()},
            "free_cycle": _stats(list(cycle)),
            "ratio_free_cycle_over_physics_p50": round(float(np.median(cycle) / np.median(t["physics"])), 2),
            "margin_at_1khz_p99": round(1.0 - float(np.percentile(cycle, 99)) / 1e-3, 3),
            "commands_ok": free.stats.cmds_ok}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--out", type=Path, help="write the result JSON here too")
    ap.add_argument("--inner", choices=("udp_multicast", "exo_mcast"))
    a = ap.parse_args()
    if a.inner:
        print(json.dumps(inner(a.steps, a.inner)))
        return 0
    from exo_rt.can.netns import run_in_netns

    out: dict[str, object] = {"command": " ".join(["python benchmarks/bench_emulator.py", *sys.argv[1:]]),
                              "load_average_before": list(os.getloadavg())}
    for interface in ("udp_multicast", "exo_mcast"):
        res = run_in_netns([sys.executable, __file__, "--inner", interface, "--steps", str(a.steps)],
                           timeout=600, cwd=str(ROOT))
        if res.returncode != 0:
            print(res.stderr, file=sys.stderr)
            return res.returncode
        out[interface] = json.loads(res.stdout.splitlines()[-1])
    out["load_average_after"] = list(os.getloadavg())
    text = json.dumps(out, indent=2)
    print(text)
    if a.out:
        a.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
