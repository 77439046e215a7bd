"""Real-time margin of the bench emulator: physics + bus I/O per step at the 1 kHz rate.

    .venv/bin/python benchmarks/bench_emulator.py [--steps 3000]

Re-runs itself inside a private network namespace (udp_multicast, exo_rt.can.netns) and times,
per step: the plant alone (``Plant.step`` + ``sense``, the in-run baseline), the emulator's full
step (watchdog ticks, physics, sampling, encode + E2E + send of every feedback/sensor frame), and
the receive path for one cycle of commands (7 DriveCmd decoded and latched). Reports p50/p99/max
in microseconds, the ratio full/physics, and the margin against the 1 ms period.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _stats(x: list[float]) -> dict[str, float]:
    a = np.array(x) * 1e6
    return {"p50_us": round(float(np.percentile(a, 50)), 1), "p99_us": round(float(np.percentile(a, 99)), 1),
            "max_us": round(float(a.max()), 1)}


def inner(steps: int) -> dict[str, object]:
    import can

    from exo_rt.can.codec import Codec
    from exo_rt.can.e2e import E2EProfile, E2EProtector
    from plant_emulator.config import load_config
    from plant_emulator.runner import build_emulator

    cfg = load_config(ROOT / "exo_rt" / "data" / "configs" / "plant-bench.toml")
    emu = build_emulator(cfg)
    plant_only = build_emulator(cfg)  # second plant for the baseline, same config
    cmds = []
    for ds in emu.layout.drives:
        p = E2EProtector(E2EProfile.from_codec(ds.cmd))
        cmds.append((ds.cmd, p))
    u = np.zeros(7)
    t_phys, t_full, t_rx = [], [], []
    for k in range(steps + 200):
        a = time.perf_counter()
        plant_only.plant.step(u, emu.dt)
        plant_only.plant.sense()
        b = time.perf_counter()
        emu.step(k & 0xFFFF)
        c = time.perf_counter()
        msgs = [can.Message(arbitration_id=codec.frame_id, is_extended_id=False, is_fd=True,
                            data=p.protect(codec.encode({"E2E_CRC": 0, "E2E_Counter": 0, "Mode": 1,
                                                         "Enable": 1, "Setpoint": 0.0})))
                for codec, p in cmds]
        d = time.perf_counter()
        for m in msgs:
            emu.on_frame(m)
        e = time.perf_counter()
        if k >= 200:  # warm-up
            t_phys.append(b - a)
            t_full.append(c - b)
            t_rx.append(e - d)
        time.sleep(max(0.0, 0.001 - (time.perf_counter() - a)))  # paced like the real loop
    for p in emu.ports + plant_only.ports:
        p.shutdown()
    full = np.array(t_full) + np.array(t_rx)
    return {"steps": steps, "frames_per_step": emu.stats.frames_sent / emu.k,
            "physics": _stats(t_phys), "emulator_step": _stats(t_full), "rx_7_commands": _stats(t_rx),
            "step_plus_rx": _stats(list(full)),
            "ratio_full_over_physics_p50": round(float(np.median(full) / np.median(t_phys)), 2),
            "margin_at_1khz_p99": round(1.0 - float(np.percentile(full, 99)) / 1e-3, 3),
            "commands_ok": emu.stats.cmds_ok}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--inner", action="store_true")
    a = ap.parse_args()
    if a.inner:
        print(json.dumps(inner(a.steps)))
        return 0
    from exo_rt.can.netns import run_in_netns

    res = run_in_netns([sys.executable, __file__, "--inner", "--steps", str(a.steps)], timeout=300, cwd=str(ROOT))
    if res.returncode != 0:
        print(res.stderr, file=sys.stderr)
        return res.returncode
    print(json.dumps(json.loads(res.stdout.splitlines()[-1]), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
