"""The daemon's and the emulator's configs for one bench run, derived from the shipped ones.

The shipped files (configs/exo7-bench-fd.toml, configs/plant-bench.toml) stay the single source of
the controller and plant settings; the bench only replaces what the run decides: the buses (the
chosen transport), telemetry (on, loopback endpoint, rates), CAN logs into the output folder, the
emulator's seed and truth recording. Relative paths are made absolute because the derived files
live in the output folder.
"""

from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w

from exo_rt.bench.transport import Transport
from exo_rt.resources import data_dir

CONFIGS = data_dir() / "configs"
MODES = ("free", "lockstep")
# free (--mode free, real time): the emulator's physics runs on its own wall clock ([emulator]
# clock = "free"); the daemon collects each cycle's feedback within the shipped collection window
# and runs its late/incomplete-feedback policy on what is missing (exo_rt.loop.feedback).
# lockstep (the default, a co-simulation for deterministic debugging): the physics waits for SYNC,
# as tests/test_daemon_bench.py runs the comparison: this VM deschedules processes for 15-100 ms
# several times a second (docs/daemon.md, bench), so the loop waits up to 100 periods (the most [loop] collect_fraction allows) for the
# cycle's complete feedback instead of computing on stale data (3 or 5 periods still left 5,050 /
# 1,212 feedback slots missed), and the emulator follows SYNC through any stall of the daemon:
# it steps on its own clock only after 2,000 periods (2 s) without one (a controller that is
# gone). With 200 periods, a SYNC gap of 200 ms (a daemon stall, or its 100-period wait for a
# cycle whose answers its start had taken in as late, plus a stall) made the plant step without
# the controller: 4 of 7 repeats walked 49-893 % off the offline run, a 250 ms SIGSTOP of the
# daemon ran 326 free steps and faulted the drives (docs/benchmarks.md, issue 11 item 6).
# Both: the drives' watchdog outlasts one such stall (a real drive's would be 20 ms). The
# emulator's start mode comes from configs/plant-bench.toml (start = "on_enable").
COLLECT_FRACTION = 100.0  # lockstep: wait up to 100 periods for the cycle's complete feedback
PLANT_FREE_RUN_AFTER_PERIODS = 2000.0  # lockstep: no SYNC for 2 s = no controller
DRIVE_WATCHDOG_MS = 250.0
DAEMON_BASE = CONFIGS / "exo7-bench-fd.toml"
PLANT_BASE = CONFIGS / "plant-bench.toml"
BENCH_ROBOTS = CONFIGS / "bench-robots.toml"  # --robot NAME -> the shipped configs it derives from
DEFAULT_ROBOT = "exo7"


def bench_robots() -> dict[str, tuple[Path, Path]]:
    """robot -> (daemon base, plant base): configs/bench-robots.toml, shipped config names."""
    from exo_rt.resources import ResourceError, resolve_config

    out = {}
    for robot, t in _load(BENCH_ROBOTS).items():
        try:
            out[robot] = (resolve_config(t["daemon"]), resolve_config(t["plant"]))
        except (KeyError, TypeError, ResourceError) as exc:
            raise ValueError(f"{BENCH_ROBOTS} [{robot}]: needs daemon = and plant = shipped config "
                             f"names: {exc}") from None
    return out


def bench_bases(robot: str = DEFAULT_ROBOT) -> tuple[Path, Path]:
    """The daemon and emulator configs a bench run of ``robot`` is derived from (ValueError
    naming the robots the bench knows otherwise)."""
    known = bench_robots()
    if robot not in known:
        raise ValueError(f"--robot {robot!r}: no bench configs for it in {BENCH_ROBOTS.name}; "
                         f"bench robots: {sorted(known)}")
    return known[robot]


def bus_tables(daemon_base: Path) -> list[dict[str, Any]]:
    """The daemon config's [[bus]] tables: the bench's buses (names, dbc_bus, fd, bit rates)."""
    buses = _load(daemon_base).get("bus")
    if not isinstance(buses, list) or not buses:
        raise ValueError(f"{daemon_base}: no [[bus]] tables")
    return buses


@dataclass(frozen=True)
class RunConfigs:
    daemon: Path
    plant: Path
    device_id: str
    law: str
    can_log_stem: Path
    rate_hz: float = 1000.0
    daemon_priority: int = 20
    mode: str = "free"


def _load(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: invalid TOML: {exc}") from None


def daemon_doc(base: dict[str, Any], base_dir: Path, t: Transport, can_log: Path | None,
               state_hz: int, mode: str = "free", rate_hz: float | None = None) -> dict[str, Any]:
    doc = copy.deepcopy(base)
    can = doc.setdefault("can", {})
    if "dbc" in can:
        dbc = can["dbc"]
        can["dbc"] = [str((base_dir / p).resolve()) for p in ([dbc] if isinstance(dbc, str) else dbc)]
    if "map" in can:  # the signal map (it names its DBC files, relative to itself)
        can["map"] = str((base_dir / can["map"]).resolve())
    doc["bus"] = [copy.deepcopy(b) for b in t.buses]
    doc["telemetry"] = {
        "enabled": True,
        # state below the control rate: a full-rate JSON recording would take a core the loop needs
        "rates": {"state": state_hz, "adapt": 100, "timing": 100, "bus": 10, "health": 2},
        "zenoh": {"mode": "peer", "listen": [f"tcp/127.0.0.1:{t.zenoh_port}"], "connect": [],
                  "multicast_scouting": False},
    }
    doc.pop("recording", None)  # CAN logs come from the bench's tap process (exo_rt.bench.canlog)
    if mode == "lockstep":
        loop = doc.setdefault("loop", {})
        loop["collect_fraction"] = COLLECT_FRACTION
        # the plant steps once per SYNC: a skipped deadline is no physics time (exo_rt.loop.feedback)
        loop.setdefault("feedback", {})["elapsed"] = "steps"
    if rate_hz is not None:
        doc.setdefault("loop", {})["rate_hz"] = float(rate_hz)
    return doc


def rate_map(src: Path, base_rate_hz: float, rate_hz: float, dst: Path) -> Path:
    """``src`` (a signal map) written to ``dst`` with its DBC paths absolute and ``cycle_ms`` of
    every message whose cycle is the period at ``base_rate_hz`` set to the period at ``rate_hz``
    (a message with its own slower cycle keeps it)."""
    from exo_rt.can.dbcload import load_dbc

    doc = _load(src)
    dbc = doc.get("dbc", [])
    files = [(src.parent / f).resolve() for f in ([dbc] if isinstance(dbc, str) else dbc)]
    doc["dbc"] = [str(f) for f in files]
    base_ms, ms = 1000.0 / base_rate_hz, 1000.0 / rate_hz
    msgs = doc.setdefault("messages", {})
    for f in files:
        for m in load_dbc(f).messages:
            own = msgs.get(m.name, {}).get("cycle_ms", m.cycle_time)
            if own is not None and abs(float(own) - base_ms) < 1e-9:
                msgs.setdefault(m.name, {})["cycle_ms"] = ms
    dst.write_text(f"# written by exo-rt bench from {src} at {rate_hz:g} Hz\n" + tomli_w.dumps(doc))
    return dst


def plant_doc(base: dict[str, Any], t: Transport, seed: int, mode: str = "free",
              rate_hz: float | None = None) -> dict[str, Any]:
    doc = copy.deepcopy(base)
    emu = doc.setdefault("emulator", {})
    emu["seed"] = seed
    emu["clock"] = mode
    if rate_hz is not None:
        emu["dt_ms"] = 1000.0 / rate_hz  # the physics period is the loop's
    if mode == "lockstep":
        emu["free_run_after_periods"] = PLANT_FREE_RUN_AFTER_PERIODS
    doc.setdefault("drives", {})["watchdog_ms"] = DRIVE_WATCHDOG_MS
    doc["truth"] = {"decimation": 1}  # metrics need every cycle (RMS over the run)
    doc["bus"] = [copy.deepcopy(b) for b in t.buses]
    for b in doc["bus"]:
        b.pop("bitrate", None)
        b.pop("data_bitrate", None)
    return doc


def write_run_configs(out: Path, t: Transport, seed: int, state_hz: int, can_log_on: bool = True,
                      daemon_base: Path = DAEMON_BASE, plant_base: Path = PLANT_BASE,
                      mode: str = "free", rate_hz: float | None = None) -> RunConfigs:
    if mode not in MODES:
        raise ValueError(f"bench mode {mode!r}; known: {list(MODES)}")
    base = _load(daemon_base)
    can_log = out / "can" / "bus.blf"
    can_log.parent.mkdir(parents=True, exist_ok=True)
    ddoc = daemon_doc(base, daemon_base.parent, t, None, state_hz, mode, rate_hz)
    pdoc = plant_doc(_load(plant_base), t, seed, mode, rate_hz)
    base_rate = float(base.get("loop", {}).get("rate_hz", 1000.0))
    if rate_hz is not None and float(rate_hz) != base_rate and "map" in ddoc.get("can", {}):
        # the bus description carries the cycle: every message sent once a control period at the
        # shipped rate is sent once a period at the run's rate (a derived map beside the configs)
        derived = rate_map(Path(ddoc["can"]["map"]), base_rate, float(rate_hz), out / "bus.map.toml")
        ddoc["can"]["map"] = str(derived)
        pdoc.setdefault("emulator", {}).pop("dbc", None)
        pdoc["emulator"]["signal_map"] = str(derived)
    dpath, ppath = out / "daemon.toml", out / "plant.toml"
    dpath.write_text(f"# written by exo-rt bench from {daemon_base}\n" + tomli_w.dumps(ddoc))
    ppath.write_text(f"# written by exo-rt bench from {plant_base}\n" + tomli_w.dumps(pdoc))
    law = str(ddoc.get("controller", {}).get("law", "ls_safeguarded"))
    rate = float(ddoc.get("loop", {}).get("rate_hz", 1000.0))
    prio = int(ddoc.get("rt", {}).get("priority", 20))
    return RunConfigs(dpath, ppath, str(ddoc.get("device_id", "exo7")), law, can_log, rate, prio, mode)
