"""``exo-rt busload --config FILE [--json]``: each bus's worst-case utilisation and top frames.

FILE is a daemon config (``[can] map``: the frames come from its bus description, at its loop
rate) or a budget file of ``[[bus]]`` tables with their own frames (busload-example.toml).
Exit status: 0 all buses within their limits, 1 some bus over its limit, 2 bad config.
"""

from __future__ import annotations

import argparse
import json
import sys

from exo_rt.can.busload import BusLoad, BusLoadError, compute_load, load_budget_config


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="TOML file with [[bus]] tables")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument("--top", type=int, default=10, help="frames listed per bus (text output)")


def _text(loads: list[BusLoad], top: int) -> str:
    lines = []
    for bl in loads:
        rate = f"{bl.bitrate / 1e6:g}" + (f"/{bl.data_bitrate / 1e6:g}" if bl.data_bitrate else "")
        flag = "OVER LIMIT" if bl.over_limit else "ok"
        lines.append(f"bus {bl.name}: {'CAN FD' if bl.fd else 'classic'} {rate} Mbit/s, "
                     f"cycle {bl.rate_hz:g} Hz: load {bl.load:.1%} (limit {bl.limit:.0%}) {flag}")
        for f in bl.frames[:top]:
            lines.append(f"  {f.name:<32} 0x{f.id:08X} {f.bits:4d} bits {f.time_us:7.1f} us "
                         f"x {f.per_second:8g}/s = {f.share:6.2%}")
        if len(bl.frames) > top:
            rest = sum(f.share for f in bl.frames[top:])
            lines.append(f"  ... {len(bl.frames) - top} more frames = {rest:.2%}")
    return "\n".join(lines)


def _daemon_loads(path: str) -> list[BusLoad] | None:
    """The loads of a daemon config's buses (None: not a daemon config). Over-budget buses are
    reported, not refused, so the tool can show why."""
    import tomllib

    from exo_rt.resources import ResourceError, resolve_config

    try:
        p = resolve_config(path)
        doc = tomllib.loads(p.read_text())
    except (ResourceError, OSError, tomllib.TOMLDecodeError):
        return None  # the budget loader reports it
    if not isinstance(doc.get("can"), dict):
        return None
    from exo_rt.loop.config import ConfigError, bus_budgets

    try:
        return [compute_load(b) for b in bus_budgets(p)]
    except ConfigError as exc:
        raise BusLoadError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    try:
        loads = _daemon_loads(args.config)
        if loads is None:
            loads = [compute_load(b) for b in load_budget_config(args.config)]
    except BusLoadError as exc:
        print(f"exo-rt busload: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"buses": [bl.to_json() for bl in loads]}, indent=2))
    else:
        print(_text(loads, args.top))
    return 1 if any(bl.over_limit for bl in loads) else 0
