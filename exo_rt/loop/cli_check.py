"""``exo-rt check --config FILE``: validate a daemon config without touching any bus.

Prints the bus-load budget per bus on success (exit 0); on error one line naming file and key
on stderr (exit 2). Nothing is opened: no bus, no Zenoh session.
"""

from __future__ import annotations

import argparse
import json
import sys

from exo_rt.loop.config import ConfigError, load_config


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="daemon config (TOML)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = {
        "config": str(args.config), "device_id": cfg.device_id, "rate_hz": cfg.loop.rate_hz,
        "law": cfg.controller.law, "safe_state": cfg.safe_state.mode,
        "buses": [{"name": bl.name, "load": round(bl.load, 4), "limit": bl.limit} for bl in cfg.bus_loads],
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{args.config}: ok ({cfg.loop.rate_hz:g} Hz, law {cfg.controller.law}, "
              f"safe state {cfg.safe_state.mode})")
        for b in summary["buses"]:
            print(f"  bus {b['name']}: load {b['load']:.1%} (limit {b['limit']:.0%})")
    return 0
