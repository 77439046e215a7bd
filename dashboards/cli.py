"""`exo-telemetry serve` (browser dashboard) and `exo-telemetry foxglove` (Foxglove bridge).

Kept here so the telemetry CLI only registers these subcommands; the heavy imports (foxglove,
plotly file lookup) happen when a subcommand runs, not when `exo-telemetry --help` is built.
"""

from __future__ import annotations

import argparse
import ipaddress
from pathlib import Path
from typing import Any, Callable

COMMANDS = ("serve", "foxglove")


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"port {v} is outside 0..65535 (0 = any free port)")
    return v


def _host(text: str) -> str:
    """An IP literal only: a host name could resolve to a public address without anyone noticing."""
    try:
        ipaddress.ip_address(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not an IP address (default 127.0.0.1; 0.0.0.0 exposes the server "
            "to the network)") from None
    return text


def _rate(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 < v <= 200:
        raise argparse.ArgumentTypeError(f"rate {text} Hz must be in (0, 200]")
    return v


def add_subcommands(sub: Any, add_zenoh_args: Callable[[argparse.ArgumentParser], None],
                    positive: Callable[[type], Any]) -> None:
    p = sub.add_parser("serve", help="browser dashboard on http://127.0.0.1:PORT/ (live plots)")
    add_zenoh_args(p)
    p.add_argument("--host", type=_host, default="127.0.0.1", help="bind address (127.0.0.1)")
    p.add_argument("--port", type=_port, default=8080, help="HTTP port (8080; 0 = any free)")
    p.add_argument("--rate", type=_rate, default=30.0,
                   help="frames per second sent to each browser (30; samples between are skipped)")
    p.add_argument("--seconds", type=positive(float), help="exit after this long")

    p = sub.add_parser("foxglove", help="Foxglove WebSocket server (foxglove.sdk.v1) + MCAP")
    add_zenoh_args(p)
    p.add_argument("--host", type=_host, default="127.0.0.1", help="bind address (127.0.0.1)")
    p.add_argument("--port", type=_port, default=8765, help="WebSocket port (8765; 0 = any free)")
    p.add_argument("--mcap", type=Path, default=None, help="also write this MCAP file (new file)")
    p.add_argument("--seconds", type=positive(float), help="exit after this long")


def run(args: argparse.Namespace, settings: Any, stop: Any) -> int:
    if args.command == "serve":
        from .webserver import serve

        return serve(settings, args.device, args.host, args.port, args.rate, stop, args.seconds)
    from .foxglove_bridge import run_bridge

    return run_bridge(settings, args.device, args.host, args.port, args.mcap, stop, args.seconds)
