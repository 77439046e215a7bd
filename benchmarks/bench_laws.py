"""Per-step cost of the control laws and of one daemon cycle, against bare Pinocchio calls.

    .venv/bin/python benchmarks/bench_laws.py [--rounds R] [--cycles N]

A closed-loop exo7 trajectory (Plant + ControlPipeline with ls_safeguarded, realistic sensors)
is recorded once; every law is then stepped over the same ControlInputs. Times are the best of
R rounds per step (the machine is shared: ratios against the in-run Pinocchio calls hold better
than absolute numbers). The daemon cycle is `ControlPipeline.step` (estimator → law →
setpoints → limiter), timed per call: p50 / p99 over all rounds.
Prints JSON and writes benchmarks/results/laws.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pinocchio as pin

from exo_rt.control import ControlInput, make_law
from exo_rt.control.pipeline import ControlPipeline
from exo_rt.model import load_exo7
from plant_emulator.physics import Plant, PlantConfig

ROOT = Path(__file__).resolve().parents[1]
DT = 1e-3
LAWS = ("proposed", "common", "ls_safeguarded", "ls_paper", "lu_meng", "no_control")


def _record(robot: Any, cycles: int) -> tuple[list[Any], list[ControlInput]]:
    """Measurements and the ControlInputs the pipeline built from them, closed loop."""
    plant = Plant(robot, PlantConfig(), seed=1)
    pipe = ControlPipeline(robot, make_law("ls_safeguarded", robot, DT))
    plant.reset(0.0)
    pipe.reset()
    meas, inps = [], []
    for _ in range(cycles):
        m = plant.sense().copy()
        out = pipe.step(m)
        i = out.inp
        meas.append(m)
        inps.append(ControlInput(i.t, i.q.copy(), i.v.copy(), i.a.copy(), i.q0.copy(),
                                 i.v0.copy(), i.a0.copy(), i.f.copy()))
        plant.step(out.u_applied, DT)
    return meas, inps


def _best_per_call(fn: Callable[[], None], calls: int, rounds: int) -> float:
    best = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, time.perf_counter() - t0)
    return best / calls * 1e6


def _law_us(robot: Any, name: str, inps: list[ControlInput], rounds: int) -> float:
    law = make_law(name, robot, DT)
    best = float("inf")
    for _ in range(rounds):
        law.reset()
        step = law.step
        t0 = time.perf_counter()
        for inp in inps:
            step(inp)
        best = min(best, time.perf_counter() - t0)
    return best / len(inps) * 1e6


def _pipeline_us(robot: Any, meas: list[Any], rounds: int) -> dict[str, float]:
    pipe = ControlPipeline(robot, make_law("ls_safeguarded", robot, DT))
    clock = time.perf_counter_ns
    samples = np.empty(rounds * len(meas))
    k = 0
    for _ in range(rounds):
        pipe.reset()
        step = pipe.step
        for m in meas:
            t0 = clock()
            step(m)
            samples[k] = clock() - t0
            k += 1
    samples *= 1e-3
    return {"p50_us": round(float(np.percentile(samples, 50)), 2),
            "p99_us": round(float(np.percentile(samples, 99)), 2),
            "min_us": round(float(samples.min()), 2)}


def _pinocchio_us(robot: Any, inps: list[ControlInput], rounds: int) -> dict[str, float]:
    model = robot.true_model(robot.p_true)
    data = model.createData()
    i = inps[len(inps) // 2]
    q, v, a = i.q, i.v, i.a
    calls = 2000
    return {
        "crba_us": _best_per_call(lambda: pin.crba(model, data, q), calls, rounds),
        "nle_us": _best_per_call(lambda: pin.nonLinearEffects(model, data, q, v), calls, rounds),
        "rnea_us": _best_per_call(lambda: pin.rnea(model, data, q, v, a), calls, rounds),
        "regressor_us": _best_per_call(
            lambda: pin.computeJointTorqueRegressor(model, data, q, v, a), calls, rounds),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--cycles", type=int, default=1000)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    robot = load_exo7()
    meas, inps = _record(robot, args.cycles)
    base = _pinocchio_us(robot, inps, args.rounds)
    laws = {name: _law_us(robot, name, inps, args.rounds) for name in LAWS}
    bare = base["crba_us"] + base["nle_us"] + base["regressor_us"]
    result = {
        "what": "us per law step (best of rounds) over a recorded closed-loop exo7 trajectory; "
                "pipeline = one daemon cycle; ratios against bare crba + nle + regressor",
        "python": platform.python_version(),
        "pinocchio": pin.__version__,
        "command": "python benchmarks/bench_laws.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "cycles": args.cycles,
        "rounds": args.rounds,
        "pinocchio_us": {k: round(v, 3) for k, v in base.items()},
        "laws_us": {k: round(v, 2) for k, v in laws.items()},
        "laws_over_bare_model_calls": {k: round(v / bare, 2) for k, v in laws.items()},
        "pipeline_ls_safeguarded": _pipeline_us(robot, meas, args.rounds),
    }
    print(json.dumps(result, indent=2))
    if not args.no_write:
        out = ROOT / "benchmarks" / "results" / "laws.json"
        out.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
