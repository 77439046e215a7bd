"""``exo-rt check --config FILE``: validate a daemon config and its bus description without
touching any bus.

On success (exit 0) it prints the bus-load budget per bus and how every frame the daemon sends or
reads is protected (E2E CRC + counter, or none: judged by age and heartbeat). On error (exit 2)
one line per problem on stderr, each naming the file and the key. Nothing is opened: no bus, no
Zenoh session.
"""

from __future__ import annotations

import argparse
import json
import sys

from exo_rt.loop.config import ConfigError, load_config


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="daemon config (TOML), or a shipped config's name")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        for problem in exc.problems:
            print(f"error: {problem}", file=sys.stderr)
        return 2
    timeout = cfg.lifecycle.stale_after
    summary = {
        "config": str(args.config), "device_id": cfg.device_id, "rate_hz": cfg.loop.rate_hz,
        "robot": cfg.model, "map": str(cfg.map_path), "dbc": [str(p) for p in cfg.dbc_paths],
        "law": cfg.controller.law, "safe_state": cfg.safe_state.mode,
        "buses": [{"name": bl.name, "load": round(bl.load, 4), "limit": bl.limit} for bl in cfg.bus_loads],
        "protections": cfg.bus.protections(timeout),
    }
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"{args.config}: ok ({cfg.loop.rate_hz:g} Hz, robot {cfg.model}, law {cfg.controller.law}, "
          f"safe state {cfg.safe_state.mode})")
    print(f"  bus description: {cfg.map_path} + {', '.join(p.name for p in cfg.dbc_paths)}")
    for b in summary["buses"]:
        print(f"  bus {b['name']}: load {b['load']:.1%} (limit {b['limit']:.0%})")
    print("  protection of each frame:")
    for row in summary["protections"]:
        print(f"    {row['dir']} 0x{row['id']:03X} {row['name']:<24} bus {row['bus']:<6} {row['protection']}")
    return 0
