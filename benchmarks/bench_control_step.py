"""Compute time of one control step, split into model terms, law and adaptation, as ratios
against the bare Pinocchio calls measured in the same run. Writes
benchmarks/results/control_step.json. Not a test."""

from __future__ import annotations

import json
from pathlib import Path
import time

import numpy as np
import pinocchio as pin

from exo_rt.control import make_law
from exo_rt.control.pipeline import ControlPipeline
from exo_rt.model import load_exo7
from plant_emulator.physics.plant import Plant, PlantConfig
from plant_emulator.physics.sensors import SensorConfig


def _per_call(fn, reps: int) -> float:
    fn()
    a = time.perf_counter()
    for _ in range(reps):
        fn()
    return 1e6 * (time.perf_counter() - a) / reps


def main(reps: int = 3000) -> dict:
    robot = load_exo7()
    data = robot.create_data()
    q = np.linspace(-0.3, 0.4, 7)
    v = np.linspace(0.5, -0.5, 7)
    a = np.linspace(-2, 2, 7)
    p = np.asarray(robot.p_true)
    model, pdata = robot.model, robot.model.createData()
    bare = {
        "pin.crba": _per_call(lambda: pin.crba(model, pdata, q), reps),
        "pin.nonLinearEffects": _per_call(lambda: pin.nonLinearEffects(model, pdata, q, v), reps),
        "pin.computeJointTorqueRegressor": _per_call(lambda: pin.computeJointTorqueRegressor(model, pdata, q, v, a), reps),
        "pin.computeJointJacobians": _per_call(lambda: pin.computeJointJacobians(model, pdata, q), reps),
    }
    bare_sum = sum(bare.values())
    terms = {
        "mass_matrix": _per_call(lambda: robot.mass_matrix(data, q, p), reps),
        "nonlinear": _per_call(lambda: robot.nonlinear(data, q, v, p), reps),
        "cuff_map": _per_call(lambda: robot.cuff_map(data, q), reps),
        "load_regressor": _per_call(lambda: robot.load_regressor(data, q, v, a), reps),
    }
    plant = Plant(robot, PlantConfig(sensors=SensorConfig.ideal()), seed=0)
    plant.reset(0.0)
    meas = plant.sense()
    laws = {}
    for name in ("proposed", "ls_safeguarded", "lu_meng"):
        law = make_law(name, robot, 1e-3)
        pipe = ControlPipeline(robot, law)
        pipe.reset()
        laws[f"pipeline[{name}]"] = _per_call(lambda: pipe.step(meas), reps)
        law.reset()
        inp = pipe.out.inp
        laws[f"law.step[{name}]"] = _per_call(lambda: law.step(inp), reps)
    ad = make_law("ls_safeguarded", robot, 1e-3).adaptation
    W, _ = robot.load_regressor(data, q, v, a)
    eps = np.ones(7) * 0.1
    laws["adaptation.step[ls_safeguarded]"] = _per_call(lambda: ad.step(eps, W), reps)
    res = {"us_per_call": {**bare, **terms, **laws},
           "ratio_to_bare_pinocchio_sum": {k: v / bare_sum for k, v in {**terms, **laws}.items()},
           "bare_pinocchio_sum_us": bare_sum}
    out = Path(__file__).parent / "results" / "control_step.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
