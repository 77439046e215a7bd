"""`exo-rt robots`: the shipped robot descriptions, one name a line.

`exo-rt robots NAME_OR_PATH` checks one description (a shipped name, a folder or its robot.toml)
against its URDF and prints its joints, actuators, cuffs and load; exit 2 with the error (file and
key) when it cannot work.
"""

from __future__ import annotations

import argparse
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("robot", nargs="?", default=None,
                        help="check and describe this robot (shipped name, folder or robot.toml)")


def run(args: argparse.Namespace) -> int:
    from exo_rt.model.description import RobotDescriptionError, load_robot, robot_names

    if args.robot is None:
        for name in robot_names():
            print(name)
        return 0
    try:
        robot = load_robot(args.robot)
    except RobotDescriptionError as exc:
        print(f"exo-rt robots: {exc}", file=sys.stderr)
        return 2
    print(describe(robot))
    return 0


def describe(robot: object) -> str:
    """A plain-text table of a loaded robot: joints, actuators, cuffs, load."""
    desc = robot.description  # type: ignore[attr-defined]
    lines = [f"{desc.name}: {desc.summary}" if desc.summary else desc.name,
             f"  description {desc.where}", f"  urdf {desc.urdf}", ""]
    lim = robot.joint_limits  # type: ignore[attr-defined]
    lines.append(f"  {'joint':10s} {'gait':6s} {'side':4s} {'sign':>4s} {'range (deg)':>17s}  "
                 f"{'actuator':16s} {'kind':8s} {'limit':>8s} {'rate/s':>9s} {'bw Hz':>6s} {'gear':>5s}")
    for j, a, (lo, hi) in zip(desc.joints, robot.actuators, lim):  # type: ignore[attr-defined]
        import math
        lines.append(f"  {j.name:10s} {j.gait:6s} {j.side or '-':4s} {int(j.sign):>4d} "
                     f"{math.degrees(lo):8.1f}..{math.degrees(hi):<7.1f}  {a.name:16s} {a.kind:8s} "
                     f"{a.limit:>6g} {a.unit:2s}{a.rate_limit:>8g} {a.bandwidth_hz:>6g} "
                     f"{a.gear_ratio:>5g}")
    lines.append("")
    lines.append("  cuffs: " + ", ".join(f"{c.link} ({c.component}, k {c.k:g}, c {c.c:g})"
                                         for c in desc.cuffs))
    if desc.load is not None:
        ld = desc.load
        lines.append(f"  load on {ld.body}: p_true {list(ld.p_true)} "
                     f"([m_l, j_l, h_g m_l, h_g^2 m_l]); identified: {', '.join(ld.identified)}")
    else:
        lines.append("  load: none")
    if desc.user is not None:
        u = desc.user
        src = f"urdf {u.urdf.name}" if u.urdf else f"{len(u.segments)} Winter segments"
        lines.append(f"  user: {u.mass_kg:g} kg, {u.height_m:g} m ({src})")
    return "\n".join(lines)
