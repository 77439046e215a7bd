"""Compute time of one control step, split into model terms, law and adaptation, as ratios
against the bare Pinocchio calls measured in the same run. Writes
benchmarks/results/control_step.json. Not a test.

Each figure is the best of `rounds` rounds of `reps` calls, timed with the process CPU clock: the
machine is shared, and the best round of CPU time is what the code costs when it is not
preempted. Stateful items restart each round (pipeline / law / adaptation reset), so every round
times the same sequence of steps (the first `reps` after a reset, as a single round did before).

    .venv/bin/python benchmarks/bench_control_step.py [--reps N] [--rounds R]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import time

import numpy as np
import pinocchio as pin

from exo_rt.control import make_law
from exo_rt.control.pipeline import ControlPipeline
from exo_rt.model import load_exo7
from plant_emulator.physics.plant import Plant, PlantConfig
from plant_emulator.physics.sensors import SensorConfig


def _per_call(fn, reps: int, rounds: int = 1, reset=None) -> float:
    """us per call of fn, best of `rounds` rounds (reset() before each round, if given)."""
    best = float("inf")
    for _ in range(rounds):
        if reset is not None:
            reset()
        fn()
        a = time.process_time()
        for _ in range(reps):
            fn()
        best = min(best, time.process_time() - a)
    return 1e6 * best / reps


def main(reps: int = 3000, rounds: int = 5) -> dict:
    robot = load_exo7()
    data = robot.create_data()
    q = np.linspace(-0.3, 0.4, 7)
    v = np.linspace(0.5, -0.5, 7)
    a = np.linspace(-2, 2, 7)
    p = np.asarray(robot.p_true)
    model, pdata = robot.model, robot.model.createData()
    bare = {
        "pin.crba": _per_call(lambda: pin.crba(model, pdata, q), reps, rounds),
        "pin.nonLinearEffects": _per_call(lambda: pin.nonLinearEffects(model, pdata, q, v), reps,
                                          rounds),
        "pin.computeJointTorqueRegressor": _per_call(
            lambda: pin.computeJointTorqueRegressor(model, pdata, q, v, a), reps, rounds),
        "pin.computeJointJacobians": _per_call(lambda: pin.computeJointJacobians(model, pdata, q),
                                               reps, rounds),
    }
    bare_sum = sum(bare.values())
    # The Pinocchio calls one ls_safeguarded step needs: crba + nonLinearEffects at p̂, the
    # regressor of the known robot, and the load inertia set from p̂ (it changes every step).
    mp = model.copy()
    mpd = mp.createData()
    jid = robot.load_joint_id
    pi = robot.load.P @ p + np.asarray(robot._pi_known)

    def set_inertia() -> None:
        mp.inertias[jid] = pin.Inertia.FromDynamicParameters(pi)

    bare["pin.Inertia.FromDynamicParameters+set"] = _per_call(set_inertia, reps, rounds)
    needed = (bare["pin.crba"] + bare["pin.nonLinearEffects"]
              + bare["pin.computeJointTorqueRegressor"] + bare["pin.Inertia.FromDynamicParameters+set"])
    bare_sum = sum(v for k, v in bare.items() if k != "pin.Inertia.FromDynamicParameters+set")
    terms = {
        "mass_matrix": _per_call(lambda: robot.mass_matrix(data, q, p), reps, rounds),
        "nonlinear": _per_call(lambda: robot.nonlinear(data, q, v, p), reps, rounds),
        "cuff_map": _per_call(lambda: robot.cuff_map(data, q), reps, rounds),
        "load_regressor": _per_call(lambda: robot.load_regressor(data, q, v, a), reps, rounds),
    }
    plant = Plant(robot, PlantConfig(sensors=SensorConfig.ideal()), seed=0)
    plant.reset(0.0)
    meas = plant.sense()
    laws = {}
    for name in ("proposed", "ls_safeguarded", "lu_meng"):
        law = make_law(name, robot, 1e-3)
        pipe = ControlPipeline(robot, law, compiled=False)
        laws[f"pipeline[{name}]"] = _per_call(lambda: pipe.step(meas), reps, rounds, pipe.reset)
        inp = pipe.out.inp
        laws[f"law.step[{name}]"] = _per_call(lambda: law.step(inp), reps, rounds, law.reset)
        cpipe = ControlPipeline(robot, make_law(name, robot, 1e-3), compiled=True)
        laws[f"compiled_pipeline[{name}]"] = _per_call(lambda: cpipe.step(meas), reps, rounds,
                                                       cpipe.reset)
    ad = make_law("ls_safeguarded", robot, 1e-3).adaptation
    W, _ = robot.load_regressor(data, q, v, a)
    W = W.copy()
    eps = np.ones(7) * 0.1
    laws["adaptation.step[ls_safeguarded]"] = _per_call(lambda: ad.step(eps, W), reps, rounds,
                                                        ad.reset)
    c = laws["compiled_pipeline[ls_safeguarded]"]
    res = {"method": f"process CPU time, best of {rounds} rounds of {reps} calls per item",
           "load_average_1min": os.getloadavg()[0],
           "us_per_call": {**bare, **terms, **laws},
           "ratio_to_bare_pinocchio_sum": {k: v / bare_sum for k, v in {**terms, **laws}.items()},
           "bare_pinocchio_sum_us": bare_sum,
           "ls_safeguarded_needed_pinocchio_us": needed,
           "target": {"compiled_pipeline[ls_safeguarded]_us": c,
                      "ratio_to_its_pinocchio_calls": c / needed,
                      "speedup_over_generic": laws["pipeline[ls_safeguarded]"] / c,
                      "goal": "<= 20 us and <= 4x its Pinocchio calls"}}
    out = Path(__file__).parent / "results" / "control_step.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    main(args.reps, args.rounds)
