"""`exo-telemetry`: watch, record, plot, echo and info for exo-rt telemetry over Zenoh.

Every subcommand that talks to Zenoh connects to explicit endpoints (default the daemon's
tcp/127.0.0.1:7447), listens nowhere and never scouts, so nothing leaves the machine unless told.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from typing import Any

from .schema import ALL_KEYS
from .zenoh_config import DEFAULT_LISTEN, ZenohConfigError, ZenohSettings, tool_settings


class StopFlag:
    """SIGINT/SIGTERM set a flag instead of raising, so files and sessions close cleanly."""

    def __init__(self) -> None:
        self.event = threading.Event()
        signal.signal(signal.SIGINT, self._set)
        signal.signal(signal.SIGTERM, self._set)

    def _set(self, *_a: Any) -> None:
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()


def _add_zenoh_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"Zenoh endpoint to connect to (repeatable; default {DEFAULT_LISTEN[0]})")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="also listen on this endpoint (default: none)")
    p.add_argument("--mode", choices=("peer", "client"), default="peer")
    p.add_argument("--device", default="*", help="device id ('*' = every device)")


def settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    return tool_settings(args.connect, mode=args.mode, listen=args.listen)


def _positive(kind: type) -> Any:
    def parse(text: str) -> Any:
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a {kind.__name__}") from None
        if v <= 0:
            raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
        return v
    return parse


def _key(text: str) -> str:
    if text not in ALL_KEYS:
        raise argparse.ArgumentTypeError(f"unknown key {text!r}; choose from {list(ALL_KEYS)}")
    return text


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="exo-telemetry", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("echo", help="print decoded samples of one key as JSON lines")
    p.add_argument("key", type=_key, help=f"one of {list(ALL_KEYS)}")
    _add_zenoh_args(p)
    p.add_argument("--count", type=_positive(int), help="exit after this many samples")
    p.add_argument("--seconds", type=_positive(float), help="exit after this long")

    p = sub.add_parser("stats", help="delivery summary of one key as JSON (count, order, latency)")
    p.add_argument("key", type=_key, help=f"one of {list(ALL_KEYS)}")
    _add_zenoh_args(p)
    p.add_argument("--count", type=_positive(int), help="exit after this many samples")
    p.add_argument("--seconds", type=_positive(float), help="exit after this long")

    p = sub.add_parser("watch", help="live terminal dashboard")
    _add_zenoh_args(p)
    p.add_argument("--once", action="store_true",
                   help="print one frame once state has arrived (or at --seconds), then exit")
    p.add_argument("--seconds", type=_positive(float), help="exit after this long")
    p.add_argument("--refresh", type=_positive(float), default=0.5, help="seconds between frames")

    p = sub.add_parser("record", help="record every key to an MCAP file (Ctrl+C to stop)")
    _add_zenoh_args(p)
    p.add_argument("output", help="the .mcap file to write")
    p.add_argument("--seconds", type=_positive(float), help="stop after this long")

    p = sub.add_parser("plot", help="PNG figures from an MCAP recording")
    p.add_argument("recording", help="an .mcap file written by `exo-telemetry record`")
    p.add_argument("--out", default=None, help="output folder (default: next to the recording)")
    p.add_argument("--device", default=None, help="device id when the file holds several")

    p = sub.add_parser("info", help="query exo/<device>/info and the alive tokens")
    _add_zenoh_args(p)
    p.add_argument("--timeout", type=_positive(float), default=2.0)

    for plugin in plugins():  # serve (browser) and foxglove (bridge), from the dashboards package
        plugin.add_subcommands(sub, _add_zenoh_args, _positive)
    return parser


PLUGIN_GROUP = "exo_rt.telemetry_commands"


def plugins() -> list[Any]:
    """Modules that add subcommands, found through the ``exo_rt.telemetry_commands`` entry points
    (pyproject.toml), so the telemetry package never imports the dashboards that depend on it.
    Each has ``COMMANDS``, ``add_subcommands(sub, add_zenoh_args, positive)`` and
    ``run(args, settings, stop)``."""
    from importlib.metadata import entry_points

    return [ep.load() for ep in sorted(entry_points(group=PLUGIN_GROUP), key=lambda e: e.name)]


def run_echo(args: argparse.Namespace) -> int:
    from .subscriber import TelemetrySubscriber

    stop = StopFlag()
    deadline = time.monotonic() + args.seconds if args.seconds else None
    n = 0
    with TelemetrySubscriber(settings_from_args(args), args.device, (args.key,)) as sub:
        print("ready", file=sys.stderr, flush=True)
        while not stop and (args.count is None or n < args.count):
            if deadline is not None and time.monotonic() >= deadline:
                break
            msg = sub.get(timeout=0.1)
            if msg is None:
                continue
            for d in msg.dicts():
                sys.stdout.write(json.dumps({"device": msg.device, "key": msg.key, "sample": d},
                                            separators=(",", ":")) + "\n")
                n += 1
            sys.stdout.flush()
    return 0


def run_stats(args: argparse.Namespace) -> int:
    """Latency is receive time minus the sample's t, meaningful when t is time.monotonic() of
    a publisher on this machine (CLOCK_MONOTONIC is shared by processes)."""
    from .subscriber import TelemetrySubscriber

    stop = StopFlag()
    deadline = time.monotonic() + args.seconds if args.seconds else None
    seqs: list[int] = []
    lat: list[float] = []
    with TelemetrySubscriber(settings_from_args(args), args.device, (args.key,)) as sub:
        print("ready", file=sys.stderr, flush=True)
        while not stop and (args.count is None or len(seqs) < args.count):
            if deadline is not None and time.monotonic() >= deadline:
                break
            msg = sub.get(timeout=0.1)
            if msg is None:
                continue
            if msg.records is not None:
                seqs.extend(int(s) for s in msg.records["seq"])
                lat.extend(msg.recv_monotonic - float(t) for t in msg.records["t"])
            elif msg.event is not None:
                seqs.append(int(msg.event["seq"]))
                lat.append(msg.recv_monotonic - float(msg.event["t"]))
    lat.sort()

    def pct(p: float) -> float | None:
        return lat[min(len(lat) - 1, int(p * len(lat)))] * 1e3 if lat else None

    print(json.dumps({"received": len(seqs), "first": seqs[0] if seqs else None,
                      "last": seqs[-1] if seqs else None,
                      "in_order": all(a < b for a, b in zip(seqs, seqs[1:])),
                      "latency_ms": {"p50": pct(0.5), "p99": pct(0.99), "max": pct(1.0)}}))
    return 0


def run_info(args: argparse.Namespace) -> int:
    from .subscriber import alive_devices, query_info

    session = settings_from_args(args).open()
    try:
        out = {"alive": alive_devices(session, args.timeout),
               "info": query_info(session, args.device, args.timeout)}
    finally:
        session.close()
    print(json.dumps(out, indent=2))
    return 0 if out["info"] else 1


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "echo":
            return run_echo(args)
        if args.command == "stats":
            return run_stats(args)
        if args.command == "info":
            return run_info(args)
        if args.command == "watch":
            from .watch import run_watch

            return run_watch(args, settings_from_args(args), StopFlag())
        if args.command == "record":
            from .recorder import run_record

            return run_record(args, settings_from_args(args), StopFlag())
        if args.command == "plot":
            from .plot import run_plot

            return run_plot(args)
        for plugin in plugins():
            if args.command in plugin.COMMANDS:
                return int(plugin.run(args, settings_from_args(args), StopFlag()))
    except (ZenohConfigError, ValueError, FileNotFoundError, OSError) as exc:
        print(f"exo-telemetry {args.command}: error: {exc}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
