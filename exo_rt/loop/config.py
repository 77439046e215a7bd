"""The daemon's one TOML config: parsed and validated before anything touches a bus.

Every error is a ``ConfigError`` whose message starts with the file and the dotted key
(``configs/x.toml: loop.rate_hz: must be > 0, got -5``). ``load_config(path)`` does all checks that
need no bus: types and ranges of every key, the model, the DBC files and the signals the daemon
needs in them, loop rate against the DBC cycle times, and the bus-load budget
(``exo_rt.can.busload.check_budget``). Format: docs/daemon.md.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

from exo_rt.can.bus import BUS_KEYS, BusConfig, BusConfigError
from exo_rt.can.busload import BusBudget, BusLoad, BusLoadError, check_budget, compute_load
from exo_rt.loop.feedback import FeedbackSettings, FeedbackSettingsError

if TYPE_CHECKING:  # the control package loads Pinocchio: not for `exo-rt ctl`, which reads this module
    from exo_rt.control.estimation import EstimatorSettings, UserMotionSettings
    from exo_rt.control.limits import LimiterSettings

__all__ = [
    "ConfigError", "DaemonConfig", "LoopSettings", "LifecycleSettings", "ControllerSettings",
    "SafeStateSettings", "BusEntry", "ESTIMATION_KEYS", "LIMIT_KEYS", "load_config", "parse_config",
    "parse_control_sections", "bus_budgets", "load_model",
]

TOP_KEYS = ("device_id", "loop", "model", "can", "bus", "lifecycle", "controller", "estimation",
            "limits", "safe_state", "telemetry", "rt", "recording")
LAWS = ("proposed", "common", "ls_paper", "ls_safeguarded", "lu_meng", "fixed_load", "no_control")
Q0_SOURCES = ("imu", "encoders")
SAFE_MODES = ("ramp", "damping")
DAEMON_BUS_KEYS = frozenset({"dbc_bus", "limit"})


class ConfigError(ValueError):
    """A config entry is missing, of the wrong type, out of range or inconsistent (names the key).
    ``problems``: every problem found when there are several (the message names the first)."""

    def __init__(self, message: str, problems: list[str] | None = None) -> None:
        super().__init__(message)
        self.problems = list(problems) if problems else [message]


class _T:
    """A TOML table with its dotted location, for typed reads that name the key on error."""

    def __init__(self, data: Any, where: str, known: tuple[str, ...] | frozenset[str]) -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {unknown}; known: {sorted(known)}")
        self.d = data
        self.where = where

    def key(self, k: str) -> str:
        return f"{self.where}.{k}" if self.where else k

    def num(self, k: str, default: float, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False) -> float:
        v = self.d.get(k, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"{self.key(k)}: must be a finite number, got {v!r}")
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise ConfigError(f"{self.key(k)}: must be {'>' if lo_open else '>='} {lo}, got {v!r}")
        if hi is not None and v > hi:
            raise ConfigError(f"{self.key(k)}: must be <= {hi}, got {v!r}")
        return float(v)

    def int(self, k: str, default: int, lo: int = 0, hi: int | None = None) -> int:
        v = self.d.get(k, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"{self.key(k)}: must be an integer, got {v!r}")
        if v < lo or (hi is not None and v > hi):
            rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
            raise ConfigError(f"{self.key(k)}: must be {rng}, got {v!r}")
        return v

    def bool(self, k: str, default: bool) -> bool:
        v = self.d.get(k, default)
        if not isinstance(v, bool):
            raise ConfigError(f"{self.key(k)}: must be true or false, got {v!r}")
        return v

    def str(self, k: str, default: str | None, choices: tuple[str, ...] | None = None) -> str:
        if k not in self.d and default is None:
            raise ConfigError(f"{self.key(k)}: missing (required)")
        v = self.d.get(k, default)
        if not isinstance(v, str) or not v:
            raise ConfigError(f"{self.key(k)}: must be a non-empty string, got {v!r}")
        if choices is not None and v not in choices:
            raise ConfigError(f"{self.key(k)}: must be one of {list(choices)}, got {v!r}")
        return v

    def sub(self, k: str, known: tuple[str, ...] | frozenset[str]) -> "_T":
        return _T(self.d.get(k, {}), self.key(k), known)


@dataclass(frozen=True)
class LoopSettings:
    rate_hz: float = 1000.0
    collect_fraction: float = 0.6  # of the period after SYNC spent waiting for feedback
    gc_freeze: bool = True
    watchdog_every: int = 100  # cycles between systemd watchdog pings from the loop itself
    stats_window: int = 60000  # cycles of timing samples kept for percentiles
    # late/incomplete feedback: hold or predict, bound (exo_rt.loop.feedback, [loop.feedback])
    feedback: FeedbackSettings = field(default_factory=FeedbackSettings)

    @property
    def period_ns(self) -> int:
        return int(round(1e9 / self.rate_hz))


@dataclass(frozen=True)
class LifecycleSettings:
    heartbeat_timeout_cycles: int = 20
    wait_timeout_s: float = 0.0  # 0: wait for the nodes forever
    e2e_window_cycles: int = 100
    e2e_max_errors: int = 10
    panel_required: bool = True
    joint_limit_margin_rad: float = 0.05  # beyond the URDF limit by this much: fault
    # a frame without E2E older than this × its own period is stale: fault (0: the heartbeat's)
    feedback_timeout_cycles: int = 0
    # stuck sensors (exo_rt.loop.stuck): frozen for this many samples (0: off) while the
    # reference moved by the threshold within them, confirm cycles in a row
    stuck_window_cycles: int = 50
    stuck_confirm_cycles: int = 5
    stuck_angle_rad: float = 0.05
    stuck_rate_rad_s: float = 0.5
    stuck_moment_nm: float = 10.0

    def stuck(self) -> Any:
        from exo_rt.loop.stuck import StuckSettings

        return StuckSettings(self.stuck_window_cycles, self.stuck_confirm_cycles, self.stuck_angle_rad,
                             self.stuck_rate_rad_s, self.stuck_moment_nm)

    @property
    def stale_after(self) -> int:
        return self.feedback_timeout_cycles or self.heartbeat_timeout_cycles


@dataclass(frozen=True)
class ControllerSettings:
    law: str = "ls_safeguarded"
    q0_source: str = "imu"
    impedance: Mapping[str, Any] = field(default_factory=dict)
    adaptation: Mapping[str, Any] = field(default_factory=dict)
    p: tuple[float, ...] | None = None


@dataclass(frozen=True)
class SafeStateSettings:
    mode: str = "ramp"
    ramp_cycles: int = 20
    damping: float = 5.0  # Nm s/rad, damping-only mode
    damping_cycles: int = 200


@dataclass(frozen=True)
class BusEntry:
    bus: BusConfig
    dbc_bus: str | None  # which DBC ``Bus`` attribute values this bus carries (None: all)
    budget: BusBudget


@dataclass(frozen=True)
class DaemonConfig:
    path: Path
    device_id: str
    loop: LoopSettings
    model: str
    dbc_paths: tuple[Path, ...]
    buses: tuple[BusEntry, ...]
    lifecycle: LifecycleSettings
    controller: ControllerSettings
    estimation: EstimatorSettings
    user_motion: UserMotionSettings
    limits: LimiterSettings
    safe_state: SafeStateSettings
    telemetry: Any  # exo_rt.telemetry.config.TelemetryConfig
    rt: Mapping[str, Any]
    recording: Path | None
    bus_loads: tuple[BusLoad, ...] = ()
    text: str = ""
    bus: Any = None  # exo_rt.loop.busdesc.BusDescription: the DBC files + signal map, read
    robot: Any = None  # the robot model the config names (exo_rt.model)
    map_path: Path | None = None


def load_config(path: str | Path, budget_check: bool = True) -> DaemonConfig:
    """Read and validate a config file or a shipped config's name (``exo7-bench-fd``); raises
    ConfigError naming file and key. Opens no bus. ``budget_check`` False: a bus over its load
    budget is not an error (``exo-rt busload`` shows it)."""
    from exo_rt.resources import ResourceError, resolve_config

    try:
        p = resolve_config(path)
    except ResourceError as exc:
        raise ConfigError(str(exc)) from None
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read config: {exc.strerror or exc}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: {exc}") from None
    try:
        cfg = parse_config(doc, p.resolve().parent, p, budget_check)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}", [f"{p}: {x}" for x in exc.problems]) from None
    object.__setattr__(cfg, "text", text)
    return cfg


def parse_config(doc: Mapping[str, Any], base: Path, path: Path = Path("<config>"),
                 budget_check: bool = True) -> DaemonConfig:
    top = _T(doc, "", TOP_KEYS)
    device_id = top.str("device_id", "exo7")
    loop = _loop(top.sub("loop", ("rate_hz", "collect_fraction", "gc_freeze", "watchdog_every",
                                  "stats_window", "feedback")))
    model = _model(top.sub("model", ("robot",)), base)
    robot = load_model(model)
    lifecycle = _lifecycle(top.sub("lifecycle", tuple(LifecycleSettings.__dataclass_fields__)))
    if "max_missing_cycles" not in (doc.get("loop") or {}).get("feedback", {}):
        # unset: the feedback policy faults where the heartbeat does (a silent node trips both at
        # once, and a reset is refused as long as either would fault again)
        loop = replace(loop, feedback=replace(loop.feedback, max_missing_cycles=lifecycle.heartbeat_timeout_cycles))
    controller = _controller(top.sub("controller", tuple(ControllerSettings.__dataclass_fields__)),
                             robot, loop.rate_hz)
    estimation, user_motion = _estimation(top.sub("estimation", ESTIMATION_KEYS), loop.rate_hz)
    limits = _limits(top.sub("limits", tuple(LIMIT_KEYS)), robot, loop.rate_hz)
    smap = _signal_map(top.sub("can", ("map", "dbc")), base)
    from exo_rt.loop.busdesc import BusDescription

    desc = BusDescription(smap, robot, loop.rate_hz, controller.q0_source, lifecycle.panel_required)
    buses = _buses(doc.get("bus"), desc, loop.rate_hz)
    problems = desc.problems([b.dbc_bus for b in buses], limits.limit_scale)
    problems += _rate_problems(desc, loop.rate_hz)
    if problems:
        more = f" (and {len(problems) - 1} more: exo-rt check lists them all)" if len(problems) > 1 else ""
        raise ConfigError(problems[0] + more, problems)
    safe = _safe(top.sub("safe_state", tuple(SafeStateSettings.__dataclass_fields__)))
    telemetry = _telemetry(doc.get("telemetry"), loop.rate_hz)
    rt = top.sub("rt", ("sched_fifo", "priority", "mlockall", "cpu_affinity", "gc_freeze")).d
    recording = None
    if "recording" in doc:
        rec = top.sub("recording", ("can_log",))
        recording = (base / rec.str("can_log", None)).resolve()
        if not recording.parent.is_dir():
            raise ConfigError(f"recording.can_log: directory {recording.parent} does not exist")
    try:
        loads = tuple(check_budget([b.budget for b in buses]) if budget_check else
                      [compute_load(b.budget) for b in buses])
    except BusLoadError as exc:
        raise ConfigError(f"bus: {exc}") from None
    return DaemonConfig(path, device_id, loop, model, smap.dbc_paths, tuple(buses), lifecycle, controller,
                        estimation, user_motion, limits, safe, telemetry, dict(rt), recording, loads,
                        bus=desc, robot=robot, map_path=smap.path)


def parse_control_sections(doc: Mapping[str, Any], robot: Any, rate_hz: float
                           ) -> tuple[ControllerSettings, EstimatorSettings, UserMotionSettings, LimiterSettings]:
    """[controller], [estimation] (with its user_motion) and [limits] of a config document with the
    same checks and messages as parse_config (the tuning sweep varies only these over one
    validated config)."""
    top = _T(doc, "", TOP_KEYS)
    est, um = _estimation(top.sub("estimation", ESTIMATION_KEYS), rate_hz)
    return (_controller(top.sub("controller", tuple(ControllerSettings.__dataclass_fields__)), robot, rate_hz),
            est, um, _limits(top.sub("limits", tuple(LIMIT_KEYS)), robot, rate_hz))


def bus_budgets(path: str | Path) -> list[BusBudget]:
    """Every bus of a daemon config with the frames its bus description puts on it, at the
    config's loop rate (over-budget buses included)."""
    return [b.budget for b in load_config(path, budget_check=False).buses]


def _loop(t: _T) -> LoopSettings:
    rate = t.num("rate_hz", 1000.0, lo=0.0, hi=4000.0, lo_open=True)
    # > 1 only for an emulated plant that steps once per SYNC (bench lockstep): the loop then
    # waits up to that many periods for the complete feedback and skips deadlines instead of
    # computing on one-cycle-old data; on a real robot the plant does not wait
    frac = t.num("collect_fraction", 0.6, lo=0.05, hi=100.0)
    fb = t.d.get("feedback", {})
    if not isinstance(fb, Mapping):
        raise ConfigError(f"{t.key('feedback')}: must be a table, got {fb!r}")
    try:
        feedback = FeedbackSettings.from_dict(fb, t.key("feedback"))
    except FeedbackSettingsError as exc:
        raise ConfigError(str(exc)) from None
    return LoopSettings(rate, frac, t.bool("gc_freeze", True), t.int("watchdog_every", 100, lo=1),
                        t.int("stats_window", 60000, lo=100), feedback)


def _model(t: _T, base: Path) -> str:
    """``[model] robot``: a shipped robot's name or a robot description's path (relative to the
    config)."""
    name = t.str("robot", "exo7")
    if "/" in name or name.endswith(".toml"):
        p = (base / name).resolve()
        if not p.exists():
            raise ConfigError(f"model.robot: {p} does not exist")
        return str(p)
    return name


def load_model(name_or_path: str) -> Any:
    """The robot a config names: ``exo_rt.model.load_robot`` where the robot descriptions exist,
    else the shipped exo7 (the one place that knows)."""
    try:
        from exo_rt.model import load_robot  # type: ignore[attr-defined]
    except ImportError:
        if name_or_path != "exo7":
            raise ConfigError(f"model.robot: unknown robot {name_or_path!r}; shipped: ['exo7']") from None
        from exo_rt.model import load_exo7

        return load_exo7()
    try:
        return load_robot(name_or_path)
    except (ValueError, OSError, KeyError) as exc:
        raise ConfigError(f"model.robot: {exc}") from None


def _signal_map(t: _T, base: Path) -> Any:
    """``[can] map`` (the signal map, which names its DBC files) and optionally ``dbc`` (files
    that replace the map's own, e.g. the vendor's DBC). ``dbc`` alone: the map beside the first
    DBC (``<stem>.map.toml``)."""
    from exo_rt.can.signalmap import SignalMap, SignalMapError

    dbc = t.d.get("dbc")
    paths = None
    if dbc is not None:
        if isinstance(dbc, str):
            dbc = [dbc]
        if not isinstance(dbc, list) or not dbc or not all(isinstance(x, str) for x in dbc):
            raise ConfigError(f"can.dbc: must be a non-empty list of paths, got {dbc!r}")
        paths = []
        for x in dbc:
            p = (base / x).resolve()
            if not p.is_file():
                raise ConfigError(f"can.dbc: file not found: {p}")
            paths.append(p)
    if "map" in t.d:
        mp = (base / t.str("map", None)).resolve()
        if not mp.is_file():
            raise ConfigError(f"can.map: file not found: {mp}")
    elif paths is not None:
        mp = paths[0].with_suffix(".map.toml")
        if not mp.is_file():
            raise ConfigError(f"can.map: missing, and no signal map beside {paths[0]} ({mp.name})")
    else:
        raise ConfigError("can.map: missing (required): the signal map of the bus, relative to the config")
    try:
        return SignalMap.from_toml(mp, dbc_paths=paths)
    except SignalMapError as exc:
        raise ConfigError(f"can.map: {exc}") from None


def _rate_problems(desc: Any, rate_hz: float) -> list[str]:
    """SYNC and the commands go out every cycle: their DBC cycle times must be the loop's."""
    period_ms = 1000.0 / rate_hz
    refs = [desc.sync] + [desc.ref("command", j) for j in desc.joints]
    out = []
    for r in refs:
        if r is None:
            continue
        ms = desc.cycle_ms(r.message)
        if ms and abs(ms - period_ms) > 1e-6:
            out.append(f"loop.rate_hz: {rate_hz:g} Hz (period {period_ms:g} ms) does not match the cycle "
                       f"time of {r.message.name} ({ms:g} ms, {desc.where})")
            break
    return out


def _buses(tables: Any, desc: Any, rate_hz: float) -> list[BusEntry]:
    import can.interfaces

    from exo_rt.can.busload import DEFAULT_LIMIT, BusBudget

    if not isinstance(tables, list) or not tables:
        raise ConfigError("bus: expected one or more [[bus]] tables")
    out: list[BusEntry] = []
    for i, t in enumerate(tables):
        where = f"bus[{i}]"
        if not isinstance(t, Mapping):
            raise ConfigError(f"{where}: expected a table")
        try:
            bus = BusConfig.from_dict(t, where, extra_keys=DAEMON_BUS_KEYS)
        except BusConfigError as exc:
            raise ConfigError(str(exc)) from None
        if bus.interface not in can.interfaces.VALID_INTERFACES:
            raise ConfigError(f"{where}.interface: python-can does not know {bus.interface!r}; known: "
                              f"{sorted(can.interfaces.VALID_INTERFACES)}")
        dbc_bus = t.get("dbc_bus")
        if dbc_bus is not None and (not isinstance(dbc_bus, str) or not dbc_bus):
            raise ConfigError(f"{where}.dbc_bus: must be the name of a bus of the signal map, got {dbc_bus!r}")
        limit = t.get("limit", DEFAULT_LIMIT)
        if isinstance(limit, bool) or not isinstance(limit, (int, float)) or not 0 < limit <= 1.0:
            raise ConfigError(f"{where}.limit: the bus-load budget is a fraction in (0, 1] (0.70 = 70 %), "
                              f"got {limit!r}")
        frames = desc.frames_on(dbc_bus, only_bus=dbc_bus is not None)
        for f in frames:
            if f.fd and not bus.fd:
                raise ConfigError(f"{where}: frame {f.name} (0x{f.id:X}) is CAN FD, the bus is not fd = true")
        out.append(BusEntry(bus, dbc_bus, BusBudget(bus, rate_hz, float(limit), frames)))
    names = [b.bus.name for b in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"bus: name(s) {dup} used more than once")
    carried = [b.dbc_bus for b in out]
    if None in carried and len(out) > 1:
        raise ConfigError("bus: with several buses each needs dbc_bus (the map's bus it carries)")
    return out


def _lifecycle(t: _T) -> LifecycleSettings:
    return LifecycleSettings(
        t.int("heartbeat_timeout_cycles", 20, lo=2, hi=10000),
        t.num("wait_timeout_s", 0.0, lo=0.0),
        t.int("e2e_window_cycles", 100, lo=1, hi=100000),
        t.int("e2e_max_errors", 10, lo=1),
        t.bool("panel_required", True),
        t.num("joint_limit_margin_rad", 0.05, lo=0.0, hi=1.0),
        t.int("feedback_timeout_cycles", 0, lo=0, hi=10000),
        _stuck_window(t),
        t.int("stuck_confirm_cycles", 5, lo=1, hi=100000),
        t.num("stuck_angle_rad", 0.05, lo=0.0, lo_open=True),
        t.num("stuck_rate_rad_s", 0.5, lo=0.0, lo_open=True),
        t.num("stuck_moment_nm", 10.0, lo=0.0, lo_open=True),
    )


def _stuck_window(t: _T) -> int:
    w = t.int("stuck_window_cycles", 50, lo=0, hi=100000)
    if w == 1:
        raise ConfigError(f"{t.key('stuck_window_cycles')}: must be 0 (off) or >= 2 samples, got 1")
    return w


def _controller(t: _T, robot: Any, rate_hz: float) -> ControllerSettings:
    law = t.str("law", "ls_safeguarded", choices=LAWS)
    q0 = t.str("q0_source", "imu", choices=Q0_SOURCES)
    imp = t.sub("impedance", ("Md", "Cd", "Kd")).d
    adapt_t = t.sub("adaptation", ("H0", "p_hat0", "k_c", "forgetting", "project", "filter",
                                   "filter_form", "p_bound", "eps_bound"))
    adapt = dict(adapt_t.d)
    if "filter" in adapt:  # eqs. 34-35 a / (D² + λ1 D + λ2)
        from exo_rt.control.filters import FilterParams

        ft = adapt_t.sub("filter", ("a", "lambda1", "lambda2"))
        d = FilterParams()
        adapt["filter"] = FilterParams(*(ft.num(k, getattr(d, k), lo=0.0, lo_open=True)
                                         for k in ("a", "lambda1", "lambda2")))
    p = t.d.get("p")
    if p is not None:
        if (not isinstance(p, list) or len(p) != robot.n_load_params
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in p)):
            raise ConfigError(f"controller.p: must be a list of {robot.n_load_params} numbers, got {p!r}")
        p = tuple(float(x) for x in p)
    if "p_hat0" in adapt:
        adapt["p_hat0"] = tuple(adapt["p_hat0"]) if isinstance(adapt["p_hat0"], list) else adapt["p_hat0"]
    # Build the law once here: the control package's own validation names its field.
    from exo_rt.control import make_law

    try:
        make_law(law, robot, 1.0 / rate_hz, impedance=dict(imp) or None, adaptation=adapt or None,
                 p=p)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"controller: {exc}") from None
    return ControllerSettings(law, q0, dict(imp), adapt, p)


# TOML key -> field of the control package's settings (the keys users write name their unit)
LIMIT_KEYS = {"fraction": "limit_scale", "rate_fraction": "rate_scale", "wall_margin_rad": "wall_margin",
              "wall_stiffness": "wall_stiffness", "wall_damping": "wall_damping",
              "nonfinite_decay": "nonfinite_decay"}
ESTIMATION_KEYS = ("velocity", "cutoff_hz", "zeta", "mode", "user_motion")


def _estimation(t: _T, rate_hz: float) -> tuple[EstimatorSettings, UserMotionSettings]:
    """[estimation] -> EstimatorSettings (velocity "drive" = use_drive_velocity) and
    [estimation.user_motion] -> UserMotionSettings; defaults are the dataclasses' own."""
    from exo_rt.control.estimation import EstimatorSettings, UserMotionSettings

    d = EstimatorSettings()
    vel = t.str("velocity", "drive" if d.use_drive_velocity else "differentiate",
                choices=("drive", "differentiate"))
    mode = t.str("mode", d.mode, choices=("difference", "filter"))
    est = EstimatorSettings(t.num("cutoff_hz", d.cutoff_hz, lo=0.0, hi=rate_hz / 2.0, lo_open=True),
                            t.num("zeta", d.zeta, lo=0.0, hi=10.0, lo_open=True), vel == "drive", mode)
    u = t.sub("user_motion", tuple(UserMotionSettings.__dataclass_fields__))
    du = UserMotionSettings()
    um: dict[str, Any] = {"enabled": u.bool("enabled", du.enabled)}
    for k in ("angle_noise", "rate_noise", "accel_noise", "jerk"):
        um[k] = u.num(k, getattr(du, k), lo=0.0, lo_open=True)
    um["predict_samples"] = u.int("predict_samples", du.predict_samples, lo=0, hi=50)
    return est, UserMotionSettings(**um)


def _limits(t: _T, robot: Any, rate_hz: float) -> LimiterSettings:
    from exo_rt.control.limits import LimiterSettings

    d = LimiterSettings()
    hi = {"fraction": 1.0, "rate_fraction": 1.0, "wall_margin_rad": 1.0, "nonfinite_decay": 1.0}
    kw = {}
    for key, fname in LIMIT_KEYS.items():
        lo_open = key in ("fraction", "rate_fraction")
        kw[fname] = t.num(key, getattr(d, fname), lo=0.0, hi=hi.get(key), lo_open=lo_open)
    s = LimiterSettings(**kw)
    from exo_rt.control.limits import CommandLimiter

    try:
        CommandLimiter(robot, 1.0 / rate_hz, s)
    except ValueError as exc:
        raise ConfigError(f"limits: {exc}") from None
    return s


def _safe(t: _T) -> SafeStateSettings:
    return SafeStateSettings(t.str("mode", "ramp", choices=SAFE_MODES),
                             t.int("ramp_cycles", 20, lo=1, hi=10000),
                             t.num("damping", 5.0, lo=0.0), t.int("damping_cycles", 200, lo=1))


def _telemetry(table: Any, rate_hz: float) -> Any:
    from exo_rt.telemetry.config import TelemetryConfig, TelemetryConfigError
    from exo_rt.telemetry.zenoh_config import ZenohConfigError

    try:
        cfg = TelemetryConfig.from_dict(table if table is not None else {"enabled": False})
        if cfg.enabled:
            for key in cfg.rates:
                cfg.decimation(key, rate_hz)
    except (TelemetryConfigError, ZenohConfigError) as exc:
        raise ConfigError(str(exc)) from None
    return cfg
