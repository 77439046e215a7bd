"""``exo-rt run --config FILE``: run the control daemon in the foreground.

Exit codes: 0 after a clean stop (SIGTERM/SIGINT), 2 for a bad config (nothing sent on any bus),
3 if a bus cannot be opened, 1 for an unexpected error (after the buses were closed).
"""

from __future__ import annotations

import argparse
import logging
import sys

from exo_rt.loop.config import ConfigError, load_config

log = logging.getLogger("exo_rt.daemon")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="daemon config (TOML)")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    parser.add_argument("--journal", action="store_true",
                        help="force '<N>' journald priority prefixes (auto under systemd)")
    parser.add_argument("--max-cycles", type=int, default=None,
                        help="stop (safely) after this many cycles (tests, benchmarks)")
    parser.add_argument("--stats-json", default=None,
                        help="write timing statistics and counters to this file on exit")


def run(args: argparse.Namespace) -> int:
    from exo_rt.loop.systemd import setup_logging

    setup_logging(args.log_level, journal=True if args.journal else None)
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        log.error("config: %s", exc)
        return 2
    from exo_rt.can.bus import BusConfigError
    from exo_rt.loop.daemon import Daemon

    daemon = Daemon(cfg, max_cycles=args.max_cycles)
    try:
        code = daemon.run()
    except BusConfigError as exc:
        log.error("bus: %s", exc)
        return 3
    except Exception as exc:  # logged with its type; the buses are closed by Daemon.run's finally
        log.critical("daemon failed: %s: %s", type(exc).__name__, exc)
        return 1
    if args.stats_json:
        write_stats(daemon, args.stats_json)
    return code


def write_stats(daemon: object, path: str) -> None:
    """The daemon's stats record as JSON (keys: docs/daemon.md)."""
    import json

    with open(path, "w") as fh:
        json.dump(daemon.stats_json(), fh)  # type: ignore[attr-defined]
