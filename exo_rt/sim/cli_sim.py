"""`exo-rt sim --scenario NAME --out DIR`: one offline scenario → metrics.json and figures."""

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
    parser.add_argument("--scenario", required=True, help=f"one of {', '.join(names())}")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--seconds", type=_positive, default=None, help="override the duration")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--law", action="append", default=None, help="run only this law (repeatable)")
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def run(args: argparse.Namespace) -> int:
    from exo_rt.sim.paper import run_scenario
    if args.scenario not in names():
        print(f"exo-rt sim: unknown scenario {args.scenario!r}; choose one of {names()}", file=sys.stderr)
        return 2
    try:
        doc = run_scenario(args.scenario, args.out, args.seconds, args.seed,
                           None if args.quiet else sys.stderr, args.law, not args.no_figures)
    except ValueError as exc:
        print(f"exo-rt sim: {exc}", file=sys.stderr)
        return 2
    for law, r in doc["runs"].items():
        print(f"{doc['scenario']} {law}: stable={r['stable']} "
              f"interface_rms_max={max(r['interface_moment_rms'] or [float('nan')]):.3g} Nm "
              f"tracking_rms_max={max(r['tracking_rms_deg'] or [float('nan')]):.3g} deg")
    return 0
