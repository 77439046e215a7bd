"""``exo-rt ctl enable|disable|reset|estop|heartbeat|status``: operator commands.

Buttons go over the CAN operator panel frame (exo_rt.loop.operator), so the daemon sees exactly
what a hardware panel would send and any CAN tool can do the same. ``status`` reads telemetry
(``exo/<id>/health``, ``timing``, ``bus`` and ``events`` over Zenoh) and prints the lifecycle state
and counters. ``heartbeat`` keeps a released panel on the bus for benches without a hardware panel
(the daemon's ``lifecycle.panel_required`` treats a silent panel as an e-stop).

The bus and DBC come from the daemon config (``--config``: the bus carrying the panel frame) or
from ``--bus-interface/--channel/--dbc``. ``udp_multicast`` is refused outside a private network
namespace (exo_rt.can.bus.open_bus).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exo_rt.can.bus import BusConfig, BusConfigError, CanPort, open_bus
from exo_rt.can.dbcload import REFERENCE_DBC, DbcError, load_dbc, message_bus
from exo_rt.loop.operator import Button, PanelEncoder, PanelError, last_counter, send_press

BUTTONS = {"enable": Button.ENABLE, "disable": Button.DISABLE, "reset": Button.RESET, "estop": Button.ESTOP}
ACTIONS = (*BUTTONS, "heartbeat", "status")
DEFAULT_PERIOD_MS = 10.0  # the exo7 DBCs' GenMsgCycleTime of Panel


class CtlError(ValueError):
    """A bad argument or config for ctl (the message names it)."""


def _positive(kind: type, name: str) -> Any:
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: {text!r} is not a {kind.__name__}") from None
        if not (value > 0 and math.isfinite(value)):
            raise argparse.ArgumentTypeError(f"{name}: must be > 0, got {text!r}")
        return value
    return parse


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=ACTIONS, help="panel button to press, heartbeat, or status")
    p.add_argument("--config", type=Path, help="daemon config (file or shipped name): bus, DBC, device id, telemetry endpoint")
    src = p.add_argument_group("explicit bus (instead of or overriding --config)")
    src.add_argument("--bus", dest="bus_name", help="which [[bus]] of the config (default: the one carrying Panel)")
    src.add_argument("--bus-interface", help="python-can interface (socketcan, virtual, udp_multicast, ...)")
    src.add_argument("--channel", help="python-can channel (can0, a virtual channel name, a multicast group)")
    src.add_argument("--fd", action="store_true", help="CAN FD bus (with --bus-interface)")
    src.add_argument("--dbc", type=Path, help=f"DBC with the panel frame (default {REFERENCE_DBC['fd'].name})")
    btn = p.add_argument_group("panel frames")
    btn.add_argument("--repeat", type=_positive(int, "--repeat"), default=5,
                     help="frames per press, counter advancing (default 5)")
    btn.add_argument("--period-ms", type=_positive(float, "--period-ms"),
                     help="spacing of the frames (default: the DBC cycle time of Panel, else 10)")
    btn.add_argument("--listen-ms", type=float, default=None,
                     help="listen first for a panel on the bus to continue its counter (default 3 periods; 0 = off)")
    btn.add_argument("--seconds", type=_positive(float, "--seconds"), default=None,
                     help="heartbeat: how long (default: until Ctrl+C)")
    st = p.add_argument_group("status")
    st.add_argument("--timeout", type=_positive(float, "--timeout"), default=3.0,
                    help="seconds to collect telemetry (default 3)")
    st.add_argument("--device", help="device id (default: the config's device_id, else every device)")
    st.add_argument("--connect", action="append", metavar="ENDPOINT",
                    help="Zenoh endpoint (default: the config's telemetry listen endpoint, else tcp/127.0.0.1:7447)")
    st.add_argument("--json", action="store_true", help="status as one JSON object")


# ---- where the bus is -------------------------------------------------------------------------

@dataclass
class Target:
    bus: BusConfig
    dbc_path: Path
    device_id: str | None
    endpoints: list[str]


@dataclass
class _CtlConfig:
    """The parts of the daemon config ctl needs; read without loading the model (an operator tool
    started next to a running 1 kHz loop must not compete with it for seconds of CPU)."""

    device_id: str
    dbc_paths: tuple[Path, ...]
    buses: list[Any]  # (BusConfig, dbc_bus) pairs as .bus / .dbc_bus
    telemetry: Any


@dataclass
class _Entry:
    bus: BusConfig
    dbc_bus: str | None


def _load_daemon_config(path: Path) -> _CtlConfig:
    import tomllib

    from exo_rt.loop.config import DAEMON_BUS_KEYS
    from exo_rt.telemetry.config import TelemetryConfig, TelemetryConfigError
    from exo_rt.telemetry.zenoh_config import ZenohConfigError

    from exo_rt.resources import ResourceError, resolve_config

    try:
        path = resolve_config(path)  # a file, or a shipped config's name (exo7-bench-fd)
        doc = tomllib.loads(path.read_text())
    except ResourceError as exc:
        raise CtlError(str(exc)) from None
    except OSError as exc:
        raise CtlError(f"{path}: cannot read config: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CtlError(f"{path}: invalid TOML: {exc}") from None
    device_id = doc.get("device_id", "exo7")
    if not isinstance(device_id, str) or not device_id:
        raise CtlError(f"{path}: device_id: must be a non-empty string, got {device_id!r}")
    dbc_paths = _dbc_paths(doc, path)
    tables = doc.get("bus")
    if not isinstance(tables, list) or not tables:
        raise CtlError(f"{path}: bus: expected one or more [[bus]] tables")
    entries = []
    for i, t in enumerate(tables):
        try:
            bus = BusConfig.from_dict(t, f"bus[{i}]", extra_keys=DAEMON_BUS_KEYS)
        except BusConfigError as exc:
            raise CtlError(f"{path}: {exc}") from None
        entries.append(_Entry(bus, t.get("dbc_bus")))
    try:
        tel = TelemetryConfig.from_dict(doc.get("telemetry") or {})
    except (TelemetryConfigError, ZenohConfigError) as exc:
        raise CtlError(f"{path}: {exc}") from None
    return _CtlConfig(device_id, dbc_paths, entries, tel)


def _dbc_paths(doc: dict[str, Any], path: Path) -> tuple[Path, ...]:
    """The DBC files of a daemon config: ``[can] dbc``, else the ones its signal map names."""
    import tomllib

    can_t = doc.get("can") if isinstance(doc.get("can"), dict) else {}
    base = path.resolve().parent
    dbc = can_t.get("dbc")
    where = "can.dbc"
    if dbc is None and isinstance(can_t.get("map"), str):
        mp = (base / can_t["map"]).resolve()
        try:
            dbc = tomllib.loads(mp.read_text()).get("dbc")
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise CtlError(f"{path}: can.map: cannot read {mp}: {exc}") from None
        base, where = mp.parent, f"can.map ({mp}): dbc"
    dbc = [dbc] if isinstance(dbc, str) else dbc
    if not isinstance(dbc, list) or not dbc or not all(isinstance(x, str) for x in dbc):
        raise CtlError(f"{path}: {where}: must be a non-empty list of paths, got {dbc!r}")
    return tuple((base / x).resolve() for x in dbc)


def _panel_dbc(paths: tuple[Path, ...]) -> tuple[Path, Any]:
    for p in paths:
        try:
            db = load_dbc(p)
        except DbcError as exc:
            raise CtlError(f"--config: can.dbc: {exc}") from None
        try:
            return p, db.get_message_by_name("Panel")
        except KeyError:
            continue
    raise CtlError(f"--config: no DBC of {[str(p) for p in paths]} has a Panel message")


def resolve_target(args: argparse.Namespace) -> Target:
    """Bus + DBC + telemetry target from ``--config`` and/or the explicit flags."""
    device_id: str | None = None
    endpoints: list[str] = []
    bus: BusConfig | None = None
    dbc_path: Path | None = args.dbc
    if args.config is not None:
        cfg = _load_daemon_config(args.config)
        device_id = cfg.device_id
        endpoints = [ep for ep in cfg.telemetry.zenoh.listen]
        if dbc_path is None:
            dbc_path, panel = _panel_dbc(cfg.dbc_paths)
        else:
            panel = None
        bus = _config_bus(cfg, args.bus_name, panel)
    elif args.bus_name is not None:
        raise CtlError("--bus names a bus of --config; give --config too (or --bus-interface)")
    if args.bus_interface is not None:
        table: dict[str, Any] = {"name": "ctl", "interface": args.bus_interface, "fd": bool(args.fd)}
        if args.channel is not None:
            table["channel"] = args.channel
        try:
            bus = BusConfig.from_dict(table, "command line")
        except BusConfigError as exc:
            raise CtlError(str(exc)) from None
    elif args.channel is not None or args.fd:
        raise CtlError("--channel/--fd need --bus-interface")
    if bus is None and args.action != "status":
        raise CtlError("no bus: give --config FILE or --bus-interface/--channel")
    if dbc_path is None:
        dbc_path = REFERENCE_DBC["fd"]
    return Target(bus, dbc_path, device_id, endpoints)  # type: ignore[arg-type]


def _config_bus(cfg: Any, name: str | None, panel: Any) -> BusConfig:
    entries = list(cfg.buses)
    if name is not None:
        for e in entries:
            if e.bus.name == name:
                return e.bus
        raise CtlError(f"--bus {name!r}: the config has buses {[e.bus.name for e in entries]}")
    carried = message_bus(panel) if panel is not None else None
    for e in entries:
        if e.dbc_bus is None or carried in (None, "both") or e.dbc_bus == carried:
            return e.bus
    raise CtlError(f"--config: no [[bus]] carries the Panel frame (DBC Bus = {carried!r}); use --bus")


def config_dbc_paths(config: Path) -> tuple[Path, ...]:
    """The DBC files a daemon config uses (``[can] dbc``, else those its signal map names),
    read without loading the model; raises CtlError naming the problem."""
    import tomllib

    try:
        doc = tomllib.loads(Path(config).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise CtlError(f"{config}: cannot read config: {exc}") from None
    return _dbc_paths(doc, Path(config))


def panel_target(config: Path) -> tuple[BusConfig, Path]:
    """The bus that carries the operator panel frame and the DBC that describes it, from a daemon
    config (read without loading the model); raises CtlError naming the problem."""
    cfg = _load_daemon_config(config)
    dbc_path, panel = _panel_dbc(cfg.dbc_paths)
    return _config_bus(cfg, None, panel), dbc_path


# ---- buttons ------------------------------------------------------------------------------------

def _encoder(dbc_path: Path) -> PanelEncoder:
    try:
        return PanelEncoder.from_db(load_dbc(dbc_path))
    except (DbcError, PanelError) as exc:
        raise CtlError(f"--dbc {dbc_path}: {exc}") from None


def _open(bus: BusConfig) -> CanPort:
    try:
        return open_bus(bus)
    except BusConfigError as exc:
        raise CtlError(str(exc)) from None


def _period_s(args: argparse.Namespace, enc: PanelEncoder) -> float:
    if args.period_ms is not None:
        return args.period_ms / 1000.0
    return (enc.message.cycle_time or DEFAULT_PERIOD_MS) / 1000.0


def _follow_panel(port: CanPort, enc: PanelEncoder, args: argparse.Namespace, period: float) -> int | None:
    listen = 3 * period if args.listen_ms is None else args.listen_ms / 1000.0
    if listen < 0:
        raise CtlError(f"--listen-ms: must be >= 0, got {args.listen_ms}")
    heard = last_counter(port, enc, listen) if listen > 0 else None
    if heard is not None:
        enc.continue_after(heard)
    return heard


def run_button(args: argparse.Namespace, target: Target) -> int:
    enc = _encoder(target.dbc_path)
    period = _period_s(args, enc)
    with _open(target.bus) as port:
        heard = _follow_panel(port, enc, args, period)
        rep = send_press(port, enc, BUTTONS[args.action], args.repeat, period)
    follow = f", continuing a panel's counter {heard}" if heard is not None else ""
    print(f"{args.action}: {rep.sent} panel frames (id 0x{enc.frame_id:x}) on bus {target.bus.name!r}, "
          f"counters {rep.counters}{follow}" + (f", {rep.failed} failed" if rep.failed else ""))
    if rep.failed:
        print(f"exo-rt ctl: {rep.failed} of {rep.sent + rep.failed} frames failed to send", file=sys.stderr)
    return 0 if rep.sent >= 1 and rep.failed == 0 else 1


def run_heartbeat(args: argparse.Namespace, target: Target) -> int:
    enc = _encoder(target.dbc_path)
    period = _period_s(args, enc)
    stop = {"now": False}

    def on_signal(*_a: Any) -> None:
        stop["now"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    sent = failed = 0
    try:
        with _open(target.bus) as port:
            _follow_panel(port, enc, args, period)
            end = time.monotonic() + args.seconds if args.seconds else math.inf
            due = time.monotonic()
            while not stop["now"] and time.monotonic() < end:
                ok = port.send(enc.message_for(enc.payload()))
                sent += ok
                failed += not ok
                due += period
                time.sleep(max(0.0, due - time.monotonic()))
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    print(f"heartbeat: {sent} panel frames on bus {target.bus.name!r}" + (f", {failed} failed" if failed else ""))
    return 0 if failed == 0 else 1


# ---- status ---------------------------------------------------------------------------------------

def collect_status(settings: Any, device: str, timeout: float) -> dict[str, Any]:
    """Latest health/timing/bus record and every event seen within ``timeout`` seconds."""
    from exo_rt.telemetry.subscriber import TelemetrySubscriber

    latest: dict[str, dict[str, Any]] = {}
    events: list[dict[str, Any]] = []
    devices: set[str] = set()
    with TelemetrySubscriber(settings, device, keys=("health", "timing", "bus", "events")) as sub:
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            msg = sub.get(timeout=min(left, 0.1))
            if msg is None:
                continue
            devices.add(msg.device)
            for d in msg.dicts():
                if msg.key == "events":
                    events.append(d)
                else:
                    latest[msg.key] = d
            if {"health", "timing"} <= set(latest) and events:
                break  # everything there is to show; no need to wait out the timeout
    return {"devices": sorted(devices), "latest": latest, "events": events}


def _state_of(status: dict[str, Any]) -> str | None:
    health = status["latest"].get("health")
    if health is not None:
        state = health.get("state")
        return state.decode(errors="replace").rstrip("\0") if isinstance(state, bytes) else str(state)
    for ev in reversed(status["events"]):
        if ev.get("kind") == "lifecycle" and "to" in ev:
            return str(ev["to"])
    return None


def render_status(status: dict[str, Any]) -> str:
    lines = [f"device {', '.join(status['devices'])}: lifecycle {_state_of(status) or '?'}"]
    health = status["latest"].get("health")
    if health is not None:
        lines.append(f"  faults {health.get('faults')}  telemetry dropped {health.get('dropped')}  "
                     f"events overflow {health.get('events_overflow')}")
    timing = status["latest"].get("timing")
    if timing is not None:
        lines.append(f"  cycle {timing.get('seq')}  period {1e3 * float(timing.get('period') or 0):.3f} ms  "
                     f"jitter {1e6 * float(timing.get('jitter') or 0):.0f} us  "
                     f"compute {1e6 * float(timing.get('compute') or 0):.0f} us  overruns {timing.get('overruns')}")
    bus = status["latest"].get("bus")
    if bus is not None:
        lines.append(f"  bus rx {bus.get('frames_rx')} tx {bus.get('frames_tx')} e2e errors {bus.get('e2e_errors')} "
                     f"error frames {bus.get('error_frames')}")
    for ev in status["events"][-10:]:
        rest = " ".join(f"{k}={v}" for k, v in ev.items() if k not in ("v", "seq", "kind", "t"))
        lines.append(f"  event #{ev.get('seq')} {ev.get('kind')} {rest}".rstrip())
    return "\n".join(lines)


def run_status(args: argparse.Namespace, target: Target) -> int:
    from exo_rt.telemetry.zenoh_config import ZenohConfigError, tool_settings

    device = args.device or target.device_id or "*"
    endpoints = args.connect or [_client_endpoint(ep) for ep in target.endpoints] or None
    try:
        settings = tool_settings(endpoints)
    except ZenohConfigError as exc:
        raise CtlError(f"--connect: {exc}") from None
    status = collect_status(settings, device, args.timeout)
    if not status["devices"]:
        print(f"exo-rt ctl status: no telemetry from device {device!r} at {list(settings.connect)} within "
              f"{args.timeout:g} s (daemon not running, telemetry disabled, or another endpoint?)", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"state": _state_of(status), **status}, default=_jsonable))
    else:
        print(render_status(status))
    return 0


def _client_endpoint(ep: str) -> str:
    # the daemon listens on e.g. tcp/0.0.0.0:7447; a client connects to loopback instead
    return ep.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:")


def _jsonable(o: Any) -> Any:
    if isinstance(o, bytes):
        return o.decode(errors="replace").rstrip("\0")
    if hasattr(o, "tolist"):
        return o.tolist()
    return str(o)


def run(args: argparse.Namespace) -> int:
    try:
        target = resolve_target(args)
        if args.action == "status":
            return run_status(args, target)
        if args.action == "heartbeat":
            return run_heartbeat(args, target)
        return run_button(args, target)
    except CtlError as exc:
        print(f"exo-rt ctl: {exc}", file=sys.stderr)
        return 2
