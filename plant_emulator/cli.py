"""``exo-plant``: the bench emulator process and its control client.

    exo-plant --config FILE [--control PATH] [--truth PATH] [--max-steps N] [--seed N]
    exo-plant fault  --control PATH KIND NODE [--start-ms X] [--duration-ms X] [--param k=v ...]
    exo-plant status --control PATH
    exo-plant clear  --control PATH [--node NODE]
    exo-plant stop   --control PATH

The emulator prints ``READY {json}`` once its buses are open (frames sent before a udp_multicast
receiver joins are lost, so peers wait for it) and ``DONE {json}`` with its counters at exit.
Exit codes: 0 ok, 2 bad configuration or arguments, 3 a bus could not be opened.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Sequence

from exo_rt.can.bus import BusConfigError

from .config import ConfigError, load_config
from .faults.control import ControlError, ControlServer, send_control
from .faults.model import FaultError

CLIENT_CMDS = ("fault", "status", "clear", "stop")


def _run(argv: Sequence[str]) -> int:
    ap = argparse.ArgumentParser(prog="exo-plant", description="Plant emulator on the CAN bus")
    ap.add_argument("--config", required=True, help="emulator TOML (configs/plant-*.toml)")
    ap.add_argument("--control", type=Path, help="UNIX datagram socket for run-time faults")
    ap.add_argument("--truth", type=Path, help="write the true state here (.npz), overrides [truth] path")
    ap.add_argument("--max-steps", type=int, help="stop after N physics steps")
    ap.add_argument("--seed", type=int, help="override [emulator] seed")
    ap.add_argument("--lock-memory", action="store_true",
                    help="mlockall before READY: no page faults in the steps (a real-time bench)")
    a = ap.parse_args(argv)
    try:
        cfg = load_config(a.config)
        changes: dict[str, Any] = {}
        if a.max_steps is not None:
            if a.max_steps < 0:
                raise ConfigError(f"--max-steps must be >= 0, got {a.max_steps}")
            changes["max_steps"] = a.max_steps
        if a.seed is not None:
            changes["seed"] = a.seed
        if a.control is not None:
            changes["control"] = a.control
        cfg = dataclasses.replace(cfg, **changes)
    except (ConfigError, FaultError) as e:
        print(f"exo-plant: {e}", file=sys.stderr)
        return 2
    from .runner import build_emulator, install_stop_signals  # heavy imports after arg checks
    from exo_rt.control.compiled import warm_up

    warm_up()  # compile or load the numba kernels before READY (issue 12)

    try:
        emu = build_emulator(cfg, truth_path=a.truth)
    except BusConfigError as e:
        print(f"exo-plant: {e}", file=sys.stderr)
        return 3
    except (ValueError, OSError) as e:
        print(f"exo-plant: {cfg.source}: {e}", file=sys.stderr)
        return 2
    install_stop_signals(emu)
    if a.lock_memory:
        from exo_rt.loop.rt import lock_memory

        problem = lock_memory()
        if problem:
            print(f"exo-plant: --lock-memory: {problem}", file=sys.stderr)
    server = None
    try:
        if cfg.control is not None:
            server = ControlServer(cfg.control, emu.submit)
        print("READY " + json.dumps({"dt": emu.dt, "mode": emu.mode, "nodes": [n.spec.name for n in emu.nodes],
                                     "buses": [p.config.name for p in emu.ports],
                                     "watchdog_steps": emu.drives[0].watchdog_steps}), flush=True)
        emu.run()
    finally:
        if server is not None:
            server.close()
        path = emu.save_truth()
        for p in emu.ports:
            p.shutdown()
        done = {"steps": emu.k, "truth": None if path is None else str(path), "t": emu.plant.t,
                "gait_start": emu.gait_start, **dataclasses.asdict(emu.stats),
                "ports": {p.config.name: dataclasses.asdict(p.stats) for p in emu.ports}}
        print("DONE " + json.dumps(done), flush=True)
    return 0


def _parse_param(s: str) -> tuple[str, Any]:
    key, sep, val = s.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--param expects key=value, got {s!r}")
    try:
        return key, json.loads(val)
    except json.JSONDecodeError:
        return key, val


def _client(argv: Sequence[str]) -> int:
    ap = argparse.ArgumentParser(prog="exo-plant")
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fault", help="inject a fault")
    f.add_argument("kind")
    f.add_argument("node")
    f.add_argument("--start-ms", type=float, default=0.0)
    f.add_argument("--duration-ms", type=float)
    f.add_argument("--param", type=_parse_param, action="append", default=[], metavar="KEY=VALUE")
    for name in ("status", "clear", "stop"):
        p = sub.add_parser(name)
        if name == "clear":
            p.add_argument("--node")
    for p in sub.choices.values():
        p.add_argument("--control", type=Path, required=True)
        p.add_argument("--timeout", type=float, default=5.0)
    a = ap.parse_args(argv)
    if a.cmd == "fault":
        req: dict[str, Any] = {"fault": a.kind, "node": a.node, "start_ms": a.start_ms}
        if a.duration_ms is not None:
            req["duration_ms"] = a.duration_ms
        req.update(dict(a.param))
    else:
        req = {"cmd": a.cmd}
        if a.cmd == "clear" and a.node:
            req["node"] = a.node
    try:
        reply = send_control(a.control, req, a.timeout)
    except ControlError as e:
        print(f"exo-plant: {e}", file=sys.stderr)
        return 3
    print(json.dumps(reply))
    return 0 if reply.get("ok") else 2


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] in CLIENT_CMDS:
        return _client(args)
    return _run(args)


if __name__ == "__main__":
    sys.exit(main())
