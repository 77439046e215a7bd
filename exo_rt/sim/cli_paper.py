"""`exo-rt paper --out DIR`: every paper scenario (paper-1dof, exo7-*; ``--scenario`` may name any
other, e.g. hk4-adaptive), then summary.md comparing the laws side by side."""

from __future__ import annotations

import argparse
import sys

from exo_rt.sim.cli_sim import _positive
from exo_rt.sim.scenarios import names


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--seconds", type=_positive, default=None, help="override every duration")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", action="append", default=None,
                        help="only these (repeatable; default: the paper's scenarios)")
    parser.add_argument("--quiet", action="store_true")


def run(args: argparse.Namespace) -> int:
    from exo_rt.sim.paper import run_all
    from exo_rt.scenario_data import paper_names
    chosen = args.scenario or paper_names()
    bad = [s for s in chosen if s not in names()]
    if bad:
        print(f"exo-rt paper: unknown scenario(s) {bad}; choose from {names()}", file=sys.stderr)
        return 2
    cmd = "exo-rt paper " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "exo-rt paper"
    run_all(args.out, args.seconds, args.seed, None if args.quiet else sys.stderr, chosen, cmd)
    print(f"wrote {args.out}/summary.md")
    return 0
