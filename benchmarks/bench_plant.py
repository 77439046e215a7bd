"""Per-step cost of the exo7 plant (`Plant.step(u, 1e-3)`, 5 substeps) against bare pin.aba.

    .venv/bin/python benchmarks/bench_plant.py [--rounds R] [--steps N]

The plant is stepped N times with a fixed, mid-range setpoint (the actuators' rate-limited
path is exercised by the first steps, the batched lag afterwards), best of R rounds; the
baseline is the same number of bare pin.aba calls on the plant's true model in the same run
(`substeps` per step), so `ratio_to_aba` is the plant's overhead over its unavoidable dynamics.
The gait evaluation of one period (substeps + 1 times) is timed separately.
Prints JSON and writes benchmarks/results/plant.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pinocchio as pin

from exo_rt.model import load_exo7
from plant_emulator.physics import GaitReference, Plant, PlantConfig

ROOT = Path(__file__).resolve().parents[1]
DT = 1e-3


def _best(fn: Callable[[], None], calls: int, rounds: int, setup: Callable[[], None] | None = None) -> float:
    best = float("inf")
    for _ in range(rounds):
        if setup is not None:
            setup()
        t0 = time.process_time()
        for _ in range(calls):
            fn()
        best = min(best, time.process_time() - t0)
    return best / calls * 1e6


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    robot = load_exo7()
    plant = Plant(robot, PlantConfig(), seed=0, compiled=False)
    u = np.array([20.0, 150.0, -100.0, 5.0, 150.0, -100.0, 5.0])
    S = plant.config.substeps
    step_us = _best(lambda: plant.step(u, DT), args.steps, args.rounds, setup=lambda: plant.reset(0.0))
    cplant = Plant(robot, PlantConfig(), seed=0, compiled=True)
    cstep_us = _best(lambda: cplant.step(u, DT), args.steps, args.rounds,
                     setup=lambda: cplant.reset(0.0))

    model = plant.true_model
    data = model.createData()
    q, v, tau = plant.truth.q.copy(), plant.truth.v.copy(), np.full(robot.nv, 0.5)
    aba_us = _best(lambda: pin.aba(model, data, q, v, tau), args.steps * S, args.rounds)

    gait = GaitReference()
    times = np.linspace(0.3, 0.301, S + 1)
    Q, V, A = (np.zeros((S + 1, 7)) for _ in range(3))
    gait_us = _best(lambda: gait.evaluate_into(times, Q, V, A), args.steps, args.rounds)

    result = {
        "what": "us per exo7 Plant.step(u, 1 ms) with its substeps (generic and compiled), best of "
                "rounds of process CPU time; baseline = substeps bare pin.aba calls on the true "
                "model in the same run",
        "python": platform.python_version(),
        "pinocchio": pin.__version__,
        "command": "python benchmarks/bench_plant.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "substeps": S,
        "steps": args.steps,
        "rounds": args.rounds,
        "plant_step_us": round(step_us, 2),
        "aba_us": round(aba_us, 3),
        "gait_period_us": round(gait_us, 2),
        "ratio_to_aba": round(step_us / (S * aba_us), 2),
        "compiled_plant_step_us": round(cstep_us, 2),
        "compiled_ratio_to_aba": round(cstep_us / (S * aba_us), 2),
        "speedup": round(step_us / cstep_us, 2),
        "goal": "compiled <= 25 us and <= 2x its bare pin.aba calls",
        "load_average_1min": os.getloadavg()[0],
    }
    print(json.dumps(result, indent=2))
    if not args.no_write:
        out = ROOT / "benchmarks" / "results" / "plant.json"
        out.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
