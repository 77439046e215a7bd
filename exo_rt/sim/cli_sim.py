"""`exo-rt sim [--robot NAME] --scenario S --out DIR`: one offline scenario → metrics.json and
figures. Scenarios belong to a robot (exo_rt.scenario_data): ``--robot hk4 --scenario adaptive``
and ``--scenario hk4-adaptive`` name the same one; the robot defaults to exo7 (a full scenario
name selects its own robot)."""

from __future__ import annotations

import argparse
import math
import sys

from exo_rt.sim.scenarios import names


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seconds must be a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"--seconds must be finite and > 0, got {text!r}")
    return v


def configure(parser: argparse.ArgumentParser) -> None:
    from exo_rt.model.description import robot_names
    parser.add_argument("--robot", default=None,
                        help=f"shipped robot ({', '.join(robot_names())}; default exo7, or the "
                             "robot of a full scenario name)")
    parser.add_argument("--scenario", required=True,
                        help=f"one of {', '.join(names())} (or the part after the robot's name)")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--seconds", type=_positive, default=None, help="override the duration")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--law", action="append", default=None, help="run only this law (repeatable)")
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def resolve(robot: str | None, scenario: str) -> str:
    """The full scenario name of (--robot, --scenario); ValueError naming the choices."""
    from exo_rt import scenario_data
    from exo_rt.model.description import robot_names
    if robot is not None and robot not in robot_names():
        raise ValueError(f"--robot: no shipped robot {robot!r}; shipped: {', '.join(robot_names())}")
    if robot is None and scenario in scenario_data.SCENARIOS:
        return scenario
    return scenario_data.find(scenario, robot or "exo7").name


def run(args: argparse.Namespace) -> int:
    from exo_rt.sim.paper import run_scenario
    try:
        name = resolve(args.robot, args.scenario)
    except ValueError as exc:
        print(f"exo-rt sim: {exc}", file=sys.stderr)
        return 2
    try:
        doc = run_scenario(name, args.out, args.seconds, args.seed,
                           None if args.quiet else sys.stderr, args.law, not args.no_figures)
    except ValueError as exc:
        print(f"exo-rt sim: {exc}", file=sys.stderr)
        return 2
    for law, r in doc["runs"].items():
        print(f"{doc['scenario']} {law}: stable={r['stable']} "
              f"interface_rms_max={max(r['interface_moment_rms'] or [float('nan')]):.3g} Nm "
              f"tracking_rms_max={max(r['tracking_rms_deg'] or [float('nan')]):.3g} deg")
    return 0
