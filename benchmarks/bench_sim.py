"""Offline simulator speed (issue 12): real-time factors of `run_law` on exo7-adaptive
(ls_safeguarded) and on paper-1dof (every law), the generic numpy path and the compiled path
side by side in one run. Writes benchmarks/results/sim.json. Not a test (no asserts on time).

Each figure is the process CPU time of the loop (`time.process_time`: the machine is shared, and
CPU time is what the code costs when it is not preempted), beside its wall time; the 1-minute
load average is recorded with them.

    .venv/bin/python benchmarks/bench_sim.py [--seconds S]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import time

from exo_rt.sim.scenarios import get
from exo_rt.sim.simulator import run_law

RUNS = (("exo7-adaptive", "ls_safeguarded"), ("paper-1dof", "proposed"), ("paper-1dof", "common"),
        ("paper-1dof", "no_control"))


def _one(scenario: str, law: str, seconds: float, compiled: bool) -> dict:
    os.environ["EXO_RT_COMPILED"] = "1" if compiled else "0"
    sc = get(scenario)
    if compiled:
        run_law(sc, law, seconds=0.01, progress=None)  # construction compiles/loads, not timed
    c0, w0 = time.process_time(), time.perf_counter()
    r = run_law(sc, law, seconds=seconds, progress=None)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    sim = r.trace.k * sc.dt
    return {"sim_seconds": sim, "cpu_seconds": cpu, "wall_seconds": wall,
            "real_time_factor_cpu": sim / cpu, "real_time_factor_wall": sim / wall,
            "loop_us_per_step_cpu": 1e6 * cpu / r.trace.k}


def main(seconds: float = 3.0) -> dict:
    res: dict = {"method": "run_law (construction included, compile/cache load excluded); CPU "
                           "and wall time of one run per mode, same process",
                 "load_average_1min_start": os.getloadavg()[0], "runs": {}}
    for scenario, law in RUNS:
        gen = _one(scenario, law, seconds, False)
        com = _one(scenario, law, seconds, True)
        res["runs"][f"{scenario}/{law}"] = {
            "generic": gen, "compiled": com,
            "speedup_cpu": gen["cpu_seconds"] / com["cpu_seconds"]}
    os.environ.pop("EXO_RT_COMPILED", None)
    res["load_average_1min_end"] = os.getloadavg()[0]
    res["goals"] = {"exo7-adaptive/ls_safeguarded": ">= 20x real time",
                    "paper-1dof": ">= 100x real time per law"}
    out = Path(__file__).parent / "results" / "sim.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    main(ap.parse_args().seconds)
