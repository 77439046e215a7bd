"""Offline simulation speed of exo7 at 1 kHz control: real-time factor, and the split between
plant and pipeline. Writes benchmarks/results/sim.json. Not a test (no asserts on time)."""

from __future__ import annotations

import json
from pathlib import Path
import time

import numpy as np

from exo_rt.control import make_law
from exo_rt.control.pipeline import ControlPipeline
from exo_rt.sim.scenarios import get


def main(seconds: float = 3.0, law: str = "ls_safeguarded") -> dict:
    sc = get("exo7-no-control")
    robot = sc.make_robot()
    plant = sc.make_plant(robot, 0)
    plant.reset(0.0)
    pipe = ControlPipeline(robot, make_law(law, robot, sc.dt))
    pipe.reset()
    n = int(seconds / sc.dt)
    u = np.zeros(robot.nv)
    t_plant = t_pipe = 0.0
    for _ in range(n):
        a = time.perf_counter()
        plant.step(u, sc.dt)
        m = plant.sense()
        b = time.perf_counter()
        pipe.step(m)  # its command is discarded: the paper's gains are unbounded on this plant
        c = time.perf_counter()
        t_plant += b - a
        t_pipe += c - b
    wall = t_plant + t_pipe
    res = {"law": law, "sim_seconds": seconds, "wall_seconds": wall,
           "real_time_factor": seconds / wall, "goal_real_time_factor": 20.0,
           "plant_us_per_step": 1e6 * t_plant / n, "pipeline_us_per_step": 1e6 * t_pipe / n}
    out = Path(__file__).parent / "results" / "sim.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
