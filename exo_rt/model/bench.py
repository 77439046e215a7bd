"""Developer tool, not imported by the package: per-call cost of the per-cycle model terms.

    .venv/bin/python -m exo_rt.model.bench [--number N] [--robot NAME_OR_PATH]

Prints microseconds per call (best of 5 repeats) for a robot (default exo7), beside a bare Pinocchio crba call as an
in-run baseline, so numbers from a loaded 2-core machine can still be compared as ratios.
"""

from __future__ import annotations

import argparse
import timeit

import numpy as np
import pinocchio as pin

from .description import load_robot


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m exo_rt.model.bench")
    parser.add_argument("--number", type=int, default=5000, help="calls per repeat")
    parser.add_argument("--robot", default="exo7", help="shipped robot name or description path")
    args = parser.parse_args(argv)
    robot = load_robot(args.robot)
    data = robot.create_data()
    rng = np.random.default_rng(0)
    q = rng.uniform(robot.joint_limits[:, 0], robot.joint_limits[:, 1])
    v, a = rng.normal(size=robot.nv), rng.normal(size=robot.nv)
    p = robot.p_true.copy()
    p_moving = [p, p + 1e-3]  # alternating p forces the load-inertia update every call
    k = [0]

    def mass_matrix_new_p() -> None:
        k[0] ^= 1
        robot.mass_matrix(data, q, p_moving[k[0]])

    bare = robot.model.createData()
    cases = {
        "baseline pin.crba": lambda: pin.crba(robot.model, bare, q),
        "mass_matrix (same p)": lambda: robot.mass_matrix(data, q, p),
        "mass_matrix (p changes)": mass_matrix_new_p,
        "nonlinear (same p)": lambda: robot.nonlinear(data, q, v, p),
        "load_regressor": lambda: robot.load_regressor(data, q, v, a),
        "cuff_map": lambda: robot.cuff_map(data, q),
    }
    for name, fn in cases.items():
        best = min(timeit.repeat(fn, number=args.number, repeat=5)) / args.number
        print(f"{name:26s} {best * 1e6:7.2f} us")


if __name__ == "__main__":
    main()
