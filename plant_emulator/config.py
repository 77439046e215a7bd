"""Emulator configuration (TOML), validated with errors naming the file, table and key.

Format (see configs/plant-*.toml)::

    [model]
    robot = "exo7"              # a shipped robot's name (exo-rt robots) or a robot folder / robot.toml

    [emulator]
    signal_map = "exo7_fd"      # the bus description: a shipped map's name (exo_rt/data/dbc/<name>.map.toml)
                                # or a path (relative to this file); the map's dbc key names the DBC files
    dbc = "fd"                  # instead of signal_map: "fd" | "classic" (the shipped exo7 maps) or a
                                # DBC path whose map lies beside it (<stem>.map.toml)
    dt_ms = 1.0                 # physics period; default: the DBC's SYNC cycle time
    seed = 0
    clock = "free"              # "free": the physics steps on the wall clock (one step per period of
                                # the emulator's own absolute-deadline clock), drives latch commands
                                # for the next step and answer SYNC with their newest sample;
                                # "lockstep": one step per SYNC cycle (the physics waits for the
                                # controller: a co-simulation, deterministic, for debugging)
    free_run_after_periods = 3  # no SYNC for this many periods: the controller is gone; lockstep:
                                # step on our own clock; both: nodes send after each step
    sync_phase = "lock"         # free mode: "lock" disciplines the own clock's phase to the SYNCs
                                # it sees (plant_emulator.phase: bounded slew, never waits for a
                                # SYNC); "free": the phase start-up gave it, kept
    sync_lead = 0.1             # "lock": the step's deadline this share of the period before the
                                # expected SYNC arrival (0 <= x < 0.5)
    sync_slew = 0.01            # "lock": the most the clock moves per period, share of the period
    max_catchup_periods = 25    # free mode: deadlines the clock missed (a stall of the emulator, a
                                # step past the next deadline) are caught up, a physics-only step
                                # each, at most this many per catch-up; the rest are skipped (the
                                # physics loses that wall time); 0: skip them all; default: the
                                # periods of 100 ms
    sensor_mode = "sync"        # "sync": sensor frames on each step; "stream": on their own timer
    stream_hz = 1000.0          # sensor frame rate in stream mode
    control = "/tmp/plant.sock" # optional run-time control socket (also --control)
    max_steps = 0               # stop after this many physics steps (0: run until signalled)

    [drives]
    watchdog_ms = 20.0
    limits = { knee_l = 2000.0 }   # drive's own limit (N or Nm) per joint; default the actuator's

    [scenario]
    name = "walking"            # one of the robot's scenarios (exo_rt.scenario_data: full name such as
                                # exo7-adaptive, short name, or alias walking | load_change |
                                # singular_inertia), or standing (a constant posture)
    gait_speed = 1.0            # stride frequency scale
    cuff_k = [..one per link..] # Nm/rad per link (default: the robot description's cuffs)
    cuff_c = [..one per link..]
    load = [50, 1, 16, 5.12]    # true p
    load_change_s = 5.0         # load_change: when the load changes to load_after
    load_after = [0, 0, 0, 0]
    sensors = "realistic"       # or "ideal"
    start = "power_on"          # "power_on": physics and the user's gait run from power-on, drives
                                # enabled or not (the robot hangs limp until the controller arms);
                                # "on_enable": held at the user's initial posture (physics time and
                                # gait clock stopped, sensors report that still state, watchdogs
                                # and heartbeats run) until every drive is enabled; the gait starts
                                # at t = 0 in the first step with all drives enabled

    [truth]
    path = "truth.npz"          # relative to the working directory
    decimation = 1
    max_rows = 600000

    [[bus]]                     # exo_rt.can.bus.BusConfig keys, plus dbc_bus
    name = "left"
    interface = "udp_multicast"
    fd = true
    dbc_bus = "left"            # frames whose DBC Bus attribute is this (or "both"); omit: all frames

    [[fault]]                   # faults at start, plant_emulator.faults.model
    kind = "silent"
    node = "drive_knee_l"
    start_ms = 500
    duration_ms = 50
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from exo_rt.can.bus import BusConfig, BusConfigError, parse_buses
from exo_rt.can.dbcload import REFERENCE_DBC

from .faults.model import Fault, FaultError, parse_fault

__all__ = ["ConfigError", "EmulatorConfig", "ScenarioConfig", "TruthConfig", "load_config", "parse_config",
           "START_MODES", "CLOCK_MODES", "SYNC_PHASES"]

_TOP = ("model", "emulator", "drives", "scenario", "truth", "bus", "fault")
_EMU = ("signal_map", "dbc", "dt_ms", "seed", "clock", "free_run_after_periods", "sync_phase", "sync_lead",
        "sync_slew", "max_catchup_periods", "sensor_mode", "stream_hz", "control", "max_steps")
_SCN = ("name", "gait_speed", "cuff_k", "cuff_c", "load", "load_change_s", "load_after", "sensors", "start")
START_MODES = ("power_on", "on_enable")
CLOCK_MODES = ("free", "lockstep")
SYNC_PHASES = ("lock", "free")


class ConfigError(ValueError):
    """Bad emulator configuration; the message names the file, table and key."""


@dataclass(frozen=True)
class ScenarioConfig:
    name: str = "walking"
    gait_speed: float = 1.0
    cuff_k: tuple[float, ...] | None = None
    cuff_c: tuple[float, ...] | None = None
    load: tuple[float, ...] | None = None
    load_change_s: float = 5.0
    load_after: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    sensors: str = "realistic"
    start: str = "power_on"  # START_MODES (module docstring)


@dataclass(frozen=True)
class TruthConfig:
    path: Path | None = None
    decimation: int = 1
    max_rows: int = 600_000


@dataclass(frozen=True)
class EmulatorConfig:
    buses: tuple[BusConfig, ...]
    dbc_bus: tuple[str | None, ...]  # per bus: DBC Bus attribute it carries (None: everything)
    signal_map: Path  # the bus description (its dbc key names the DBC files)
    robot: str = "exo7"  # exo_rt.model.load_robot: a shipped name or a path
    dt_ms: float | None = None
    seed: int = 0
    clock: str = "free"  # CLOCK_MODES (module docstring)
    free_run_after_periods: float = 3.0
    sync_phase: str = "lock"  # SYNC_PHASES (module docstring)
    sync_lead: float = 0.1
    sync_slew: float = 0.01
    max_catchup_periods: int | None = None  # None: the periods of 100 ms (plant_emulator.runner)
    sensor_mode: str = "sync"
    stream_hz: float = 1000.0
    control: Path | None = None
    max_steps: int = 0
    watchdog_ms: float = 20.0
    drive_limits: Mapping[str, float] = field(default_factory=dict)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    truth: TruthConfig = field(default_factory=TruthConfig)
    faults: tuple[Fault, ...] = ()
    source: str = "<dict>"


def _table(d: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    t = d.get(key, {})
    if not isinstance(t, Mapping):
        raise ConfigError(f"{where}: [{key}] must be a table, got {type(t).__name__}")
    return t


def _unknown(t: Mapping[str, Any], known: tuple[str, ...], where: str) -> None:
    bad = sorted(set(t) - set(known))
    if bad:
        raise ConfigError(f"{where}: unknown key(s) {bad}; known: {list(known)}")


def _num(t: Mapping[str, Any], key: str, where: str, default: float, lo: float = -math.inf,
         lo_open: bool = False) -> float:
    if key not in t:
        return default
    v = t[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{where}: key {key!r} must be a finite number, got {v!r}")
    if v < lo or (lo_open and v == lo):
        raise ConfigError(f"{where}: key {key!r} must be {'>' if lo_open else '>='} {lo}, got {v!r}")
    return float(v)


def _int(t: Mapping[str, Any], key: str, where: str, default: int, lo: int) -> int:
    v = t.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ConfigError(f"{where}: key {key!r} must be an integer >= {lo}, got {v!r}")
    return v


def _vec(t: Mapping[str, Any], key: str, where: str, n: int | None, default: Any) -> Any:
    """A list of finite numbers (``n`` of them; None: any non-empty length, checked later
    against the robot)."""
    if key not in t:
        return default
    v = t[key]
    ok = isinstance(v, list) and (len(v) == n if n is not None else len(v) > 0) and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
    if not ok:
        count = n if n is not None else "one per link,"
        raise ConfigError(f"{where}: key {key!r} must be a list of {count} finite numbers, got {v!r}")
    return tuple(float(x) for x in v)


def _path(v: Any, key: str, where: str, base: Path) -> Path:
    if not isinstance(v, str) or not v:
        raise ConfigError(f"{where}: key {key!r} must be a non-empty path string, got {v!r}")
    p = Path(v)
    return p if p.is_absolute() else base / p


def _scenario(t: Mapping[str, Any], where: str) -> ScenarioConfig:
    _unknown(t, _SCN, where)
    name = t.get("name", "walking")
    if not isinstance(name, str) or not name:  # the robot's scenarios are checked when it is built
        raise ConfigError(f"{where}: key 'name' must be a scenario name, got {name!r}")
    sensors = t.get("sensors", "realistic")
    if sensors not in ("realistic", "ideal"):
        raise ConfigError(f"{where}: key 'sensors' must be 'realistic' or 'ideal', got {sensors!r}")
    start = t.get("start", "power_on")
    if start not in START_MODES:
        raise ConfigError(f"{where}: key 'start' must be one of {list(START_MODES)}, got {start!r}")
    return ScenarioConfig(
        name=name, gait_speed=_num(t, "gait_speed", where, 1.0, 0.0, lo_open=True),
        cuff_k=_vec(t, "cuff_k", where, None, None), cuff_c=_vec(t, "cuff_c", where, None, None),
        load=_vec(t, "load", where, 4, None), load_change_s=_num(t, "load_change_s", where, 5.0, 0.0),
        load_after=_vec(t, "load_after", where, 4, (0.0, 0.0, 0.0, 0.0)), sensors=sensors,
        start=start)


def _signal_map(emu: Mapping[str, Any], where: str, base: Path) -> Path:
    """The bus description's map file: ``signal_map`` (a shipped name or a path), or ``dbc`` (the
    shipped exo7 layouts "fd"/"classic", or a DBC whose map lies beside it)."""
    from exo_rt.resources import dbc_dir

    if "signal_map" in emu and "dbc" in emu:
        raise ConfigError(f"{where}: give 'signal_map' or 'dbc', not both")
    if "signal_map" in emu:
        v = emu["signal_map"]
        shipped = dbc_dir() / f"{v}.map.toml" if isinstance(v, str) and "/" not in v else None
        path = shipped if shipped is not None and shipped.is_file() else _path(v, "signal_map", where, base)
        key = "signal_map"
    else:
        v = emu.get("dbc", "fd")
        dbc = REFERENCE_DBC[v] if v in REFERENCE_DBC else _path(v, "dbc", where, base)
        if not dbc.is_file():
            raise ConfigError(f"{where}: key 'dbc': file {dbc} not found")
        path, key = dbc.with_name(dbc.stem + ".map.toml"), "dbc"
    if not path.is_file():
        raise ConfigError(f"{where}: key {key!r}: signal map {path} not found")
    return path


def parse_config(d: Mapping[str, Any], source: str = "<dict>", base: Path | None = None) -> EmulatorConfig:
    """Validate a parsed TOML document; relative paths (dbc) resolve against ``base``."""
    base = base or Path.cwd()
    _unknown(d, _TOP, source)
    emu = _table(d, "emulator", source)
    w = f"{source} [emulator]"
    _unknown(emu, _EMU, w)
    smap = _signal_map(emu, w, base)
    model = _table(d, "model", source)
    wm = f"{source} [model]"
    _unknown(model, ("robot",), wm)
    robot = model.get("robot", "exo7")
    if not isinstance(robot, str) or not robot:
        raise ConfigError(f"{wm}: key 'robot' must be a robot's name or path, got {robot!r}")
    if "/" in robot or robot.endswith(".toml"):
        robot = str(_path(robot, "robot", wm, base))
    clock = emu.get("clock", "free")
    if clock not in CLOCK_MODES:
        raise ConfigError(f"{w}: key 'clock' must be one of {list(CLOCK_MODES)}, got {clock!r}")
    sync_phase = emu.get("sync_phase", "lock")
    if sync_phase not in SYNC_PHASES:
        raise ConfigError(f"{w}: key 'sync_phase' must be one of {list(SYNC_PHASES)}, got {sync_phase!r}")
    sync_lead = _num(emu, "sync_lead", w, 0.1, 0.0)
    if not sync_lead < 0.5:
        raise ConfigError(f"{w}: key 'sync_lead' must be a share of the period in [0, 0.5), got {sync_lead!r}")
    sync_slew = _num(emu, "sync_slew", w, 0.01, 0.0, lo_open=True)
    if not sync_slew <= 0.1:
        raise ConfigError(f"{w}: key 'sync_slew' must be a share of the period in (0, 0.1], got {sync_slew!r}")
    mode = emu.get("sensor_mode", "sync")
    if mode not in ("sync", "stream"):
        raise ConfigError(f"{w}: key 'sensor_mode' must be 'sync' or 'stream', got {mode!r}")
    control = emu.get("control")
    try:
        tables = d.get("bus")
        buses = parse_buses(tables, extra_keys=frozenset({"dbc_bus"}))
    except BusConfigError as e:
        raise ConfigError(f"{source}: {e}") from None
    dbc_bus = []
    for i, t in enumerate(tables):
        b = t.get("dbc_bus")
        if b is not None and not isinstance(b, str):
            raise ConfigError(f"{source} [[bus]] #{i + 1}: key 'dbc_bus' must be a string, got {b!r}")
        dbc_bus.append(b)
    drv = _table(d, "drives", source)
    wd = f"{source} [drives]"
    _unknown(drv, ("watchdog_ms", "limits"), wd)
    limits = drv.get("limits", {})
    if not isinstance(limits, Mapping):
        raise ConfigError(f"{wd}: key 'limits' must be a table joint = limit")
    for j, v in limits.items():
        _num({j: v}, j, f"{wd} limits", 0.0, 0.0, lo_open=True)
    tr = _table(d, "truth", source)
    wt = f"{source} [truth]"
    _unknown(tr, ("path", "decimation", "max_rows"), wt)
    truth = TruthConfig(path=Path(tr["path"]) if "path" in tr and _path(tr["path"], "path", wt, base) else None,
                        decimation=_int(tr, "decimation", wt, 1, 1), max_rows=_int(tr, "max_rows", wt, 600_000, 1))
    fault_tables = d.get("fault", [])
    if not isinstance(fault_tables, list):
        raise ConfigError(f"{source}: 'fault' must be [[fault]] tables")
    faults = []
    for i, ft in enumerate(fault_tables):
        try:
            faults.append(parse_fault(ft, f"{source} [[fault]] #{i + 1}"))
        except FaultError as e:
            raise ConfigError(str(e)) from None
    dt = emu.get("dt_ms")
    return EmulatorConfig(
        buses=tuple(buses), dbc_bus=tuple(dbc_bus), signal_map=smap, robot=robot,
        dt_ms=None if dt is None else _num(emu, "dt_ms", w, 1.0, 0.0, lo_open=True),
        seed=_int(emu, "seed", w, 0, 0), clock=clock,
        free_run_after_periods=_num(emu, "free_run_after_periods", w, 3.0, 1.0),
        sync_phase=sync_phase, sync_lead=sync_lead, sync_slew=sync_slew,
        max_catchup_periods=None if "max_catchup_periods" not in emu else _int(emu, "max_catchup_periods", w, 0, 0),
        sensor_mode=mode, stream_hz=_num(emu, "stream_hz", w, 1000.0, 0.0, lo_open=True),
        control=None if control is None else _path(control, "control", w, Path.cwd()),
        max_steps=_int(emu, "max_steps", w, 0, 0),
        watchdog_ms=_num(drv, "watchdog_ms", wd, 20.0, 0.0, lo_open=True), drive_limits=dict(limits),
        scenario=_scenario(_table(d, "scenario", source), f"{source} [scenario]"),
        truth=truth, faults=tuple(faults), source=source)


def load_config(path: str | Path) -> EmulatorConfig:
    """A config file, or the name of a shipped one (``plant-bench``)."""
    from exo_rt.resources import ResourceError, resolve_config

    try:
        p = resolve_config(path)
    except ResourceError as e:
        raise ConfigError(str(e)) from None
    try:
        text = p.read_text()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read config: {e.strerror}") from None
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    return parse_config(d, str(p), p.resolve().parent)
