"""`exo-rt sweep --config SWEEP.toml --out DIR`: tune the controller over users and loads on Ray.

Exit codes: 0 done, 2 bad input (the message names file and key, or the argument), 130
interrupted (the finished trials are in DIR; `--resume` continues).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _workers(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--workers must be an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"--workers must be >= 1, got {v}")
    return v


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None,
                        help="sweep file (TOML) or a shipped one's name, e.g. sweep-example "
                             "(with --resume: default DIR/sweep.toml)")
    parser.add_argument("--out", required=True, help="output directory (trials, best.toml, figures)")
    parser.add_argument("--address", default=None,
                        help="HOST:PORT of an existing `ray start --head` cluster (default: a local "
                             "Ray on 127.0.0.1, started and stopped here)")
    parser.add_argument("--workers", type=_workers, default=None,
                        help="local Ray worker processes (default: one per core)")
    parser.add_argument("--resume", action="store_true", help="continue an interrupted sweep in --out")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def run(args: argparse.Namespace) -> int:
    from exo_rt.sweep.spec import SweepError, load_sweep

    out = Path(args.out)
    config = args.config
    if config is None:
        if not args.resume:
            print("exo-rt sweep: --config is required (a sweep file or a shipped name such as "
                  "sweep-example)", file=sys.stderr)
            return 2
        config = str(out / "sweep.toml")
    stream = None if args.quiet else sys.stderr
    try:
        spec = load_sweep(config)
        from exo_rt.sweep import engine, report

        result = engine.run_sweep(spec, out, address=args.address, workers=args.workers,
                                  resume=args.resume, stream=stream)
    except SweepError as exc:
        print(f"exo-rt sweep: {exc}", file=sys.stderr)
        return 2
    best = report.choose(result.records, spec.objective.goal)
    if result.records:
        report.write_table(result.records, out)
        report.write_figures(spec, result.records, out, best)
    if best is not None:
        path = report.write_best(spec, best, out)
        print(f"{report.summary(spec, result.records, best)}\nwrote {out / 'trials.parquet'}, "
              f"{out / 'trials.csv'}, {path}, {out / 'figures'} ({result.wall_seconds:.0f} s, "
              f"{result.nodes} node(s))")
    if result.interrupted:
        print(f"exo-rt sweep: interrupted with {len(result.records)} of {spec.n_trials} trials "
              f"finished (kept in {out}); continue with --resume", file=sys.stderr)
        return 130
    return 0
