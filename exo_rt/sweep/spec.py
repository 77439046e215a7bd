"""The sweep file: what is searched, over which conditions, scored how (format: docs/sweep.md).

`load_sweep(path)` reads and checks everything before any simulation or Ray: every error is a
`SweepError` naming the file and the key (an unknown setting, an empty range, a value the
daemon's config parser refuses for the base config, an unknown metric, a bad user or load).

Two kinds of dimensions:
- settings (`[settings]`): the controller's daemon-config keys the search chooses; they make a
  trial. A list is a set of values (grid points, or choices for random/optuna), a table
  {low, high, log, num, int} a range (num: grid points between low and high).
- conditions (`[[users]]`, `[[loads]]`, `[gait]`): every trial runs every combination (a case);
  the robust choice is the best trial over its worst case.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from exo_rt.model.anthropometry import AnthropometryError, User
from exo_rt.sim.batch import Case, LoadCase, load_p

__all__ = ["SweepError", "Setting", "Objective", "Constraint", "SweepSpec", "load_sweep",
           "parse_sweep", "apply_settings", "TUNABLE", "PER_JOINT", "SEARCHES"]

SEARCHES = ("grid", "random", "optuna")

#: daemon-config keys a sweep may set: dotted key -> kind ("float", "int", "law")
TUNABLE: dict[str, str] = {
    "controller.law": "law",
    "controller.impedance.Md": "float", "controller.impedance.Cd": "float",
    "controller.impedance.Kd": "float",
    "controller.adaptation.H0": "float", "controller.adaptation.k_c": "float",
    "controller.adaptation.forgetting": "float",
    "controller.adaptation.filter.a": "float", "controller.adaptation.filter.lambda1": "float",
    "controller.adaptation.filter.lambda2": "float",
    "limits.fraction": "float", "limits.rate_fraction": "float",
    "limits.wall_margin_rad": "float", "limits.wall_stiffness": "float",
    "limits.wall_damping": "float",
    "estimation.cutoff_hz": "float", "estimation.zeta": "float",
    "estimation.user_motion.angle_noise": "float", "estimation.user_motion.rate_noise": "float",
    "estimation.user_motion.accel_noise": "float", "estimation.user_motion.jerk": "float",
    "estimation.user_motion.predict_samples": "int",
}
#: keys that hold one value per joint (a setting may name a joint or a group after them)
PER_JOINT = ("controller.impedance.Md", "controller.impedance.Cd", "controller.impedance.Kd")

SWEEP_KEYS = ("base", "scenario", "seconds", "settle_seconds", "search", "samples", "seed",
              "max_concurrent")
TOP_KEYS = ("sweep", "groups", "settings", "users", "loads", "gait", "objective", "constraints")


class SweepError(ValueError):
    """A sweep file entry is missing, unknown, empty or refused (names file and key)."""


@dataclass(frozen=True)
class Setting:
    """One swept controller setting: key (as written), config path, joint indices or None,
    values (a set) or a range [low, high] (log, num grid points, integer)."""

    key: str
    path: tuple[str, ...]
    joints: tuple[int, ...] | None
    kind: str
    values: tuple[Any, ...] | None = None
    low: float | None = None
    high: float | None = None
    log: bool = False
    num: int | None = None

    @property
    def is_range(self) -> bool:
        return self.values is None

    def grid(self) -> tuple[Any, ...]:
        """The grid points (values, or num points of the range; log spaced when log)."""
        if self.values is not None:
            return self.values
        assert self.low is not None and self.high is not None and self.num is not None
        if self.num == 1:
            pts = np.array([math.sqrt(self.low * self.high) if self.log else 0.5 * (self.low + self.high)])
        elif self.log:
            pts = np.geomspace(self.low, self.high, self.num)
        else:
            pts = np.linspace(self.low, self.high, self.num)
        if self.kind == "int":
            return tuple(dict.fromkeys(int(round(x)) for x in pts))
        return tuple(float(x) for x in pts)

    def probes(self) -> tuple[Any, ...]:
        """Values checked against the daemon's parser before the sweep: every listed value, or
        the range's ends."""
        if self.values is not None:
            return self.values
        lo, hi = (int(self.low), int(self.high)) if self.kind == "int" else (self.low, self.high)
        return (lo, hi)


@dataclass(frozen=True)
class Objective:
    metric: str
    goal: str  # "min" or "max"


@dataclass(frozen=True)
class Constraint:
    """metric <= max and/or >= min, or == equals (bools), in every case of a trial."""

    metric: str
    max: float | None = None
    min: float | None = None
    equals: Any = None

    def violation(self, value: Any) -> float:
        """0 when satisfied; otherwise a positive size (1 for a missing/NaN value or a mismatch)."""
        if self.equals is not None:
            return 0.0 if value == self.equals else 1.0
        try:
            v = float(value)
        except (TypeError, ValueError):
            return 1.0
        if math.isnan(v):
            return 1.0
        out = 0.0
        if self.max is not None and v > self.max:
            out += (v - self.max) / max(abs(self.max), 1e-12) if math.isfinite(v) else 1.0
        if self.min is not None and v < self.min:
            out += (self.min - v) / max(abs(self.min), 1e-12) if math.isfinite(v) else 1.0
        return out

    def text(self) -> str:
        if self.equals is not None:
            return f"{self.metric} == {self.equals}"
        parts = []
        if self.min is not None:
            parts.append(f">= {self.min:g}")
        if self.max is not None:
            parts.append(f"<= {self.max:g}")
        return f"{self.metric} {' and '.join(parts)}"


@dataclass(frozen=True)
class SweepSpec:
    path: Path
    text: str
    base_path: Path | None
    base_doc: Mapping[str, Any] | None
    scenario: str
    seconds: float
    settle_seconds: float
    search: str
    samples: int
    seed: int
    max_concurrent: int
    settings: tuple[Setting, ...]
    cases: tuple[Case, ...]
    objective: Objective
    constraints: tuple[Constraint, ...]
    joint_names: tuple[str, ...]
    groups: Mapping[str, tuple[str, ...]] = field(default_factory=dict)

    @property
    def digest(self) -> str:
        """Identifies the sweep's content (resume refuses a changed file)."""
        return hashlib.sha256(self.text.encode()).hexdigest()[:16]

    def grid_points(self) -> list[dict[str, Any]]:
        return [dict(zip([s.key for s in self.settings], combo))
                for combo in itertools.product(*(s.grid() for s in self.settings))]

    @property
    def n_trials(self) -> int:
        if self.search == "grid":
            return len(self.grid_points()) * self.samples
        return self.samples

    def config_for(self, point: Mapping[str, Any]) -> dict[str, Any] | None:
        """The complete daemon config document of a settings point (None without a base)."""
        if self.base_doc is None:
            return None
        return apply_settings(self.base_doc, self.settings, point, len(self.joint_names))


def apply_settings(base: Mapping[str, Any], settings: Sequence[Setting], point: Mapping[str, Any],
                   n_joints: int) -> dict[str, Any]:
    """A deep copy of `base` with every setting of `point` written at its key (per-joint keys:
    the base scalar or vector expanded to n_joints and the setting's joints set)."""
    doc = copy.deepcopy(dict(base))
    for s in settings:
        if s.key not in point:
            continue
        value = point[s.key]
        if s.kind == "int":
            value = int(value)
        elif s.kind == "float":
            value = float(value)
        t = doc
        for k in s.path[:-1]:
            t = t.setdefault(k, {})
            if not isinstance(t, dict):
                raise SweepError(f"settings.{s.key}: the base config's {'.'.join(s.path[:-1])} is not a table")
        last = s.path[-1]
        if s.joints is None:
            t[last] = value
        else:
            cur = t.get(last, _PER_JOINT_DEFAULTS.get(".".join(s.path)))
            vec = list(cur) if isinstance(cur, list) else [cur] * n_joints
            for j in s.joints:
                vec[j] = value
            t[last] = vec
    return doc


# ImpedanceParams' own defaults (paper eq. 36), used when the base config leaves a key out.
_PER_JOINT_DEFAULTS = {"controller.impedance.Md": 0.1, "controller.impedance.Cd": 10.0,
                       "controller.impedance.Kd": 100.0}


# ---- parsing ---------------------------------------------------------------------------------

def _where(path: Path, key: str) -> str:
    return f"{path}: {key}"


def _num(v: Any, path: Path, key: str, lo: float | None = None, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SweepError(f"{_where(path, key)}: must be a finite number, got {v!r}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise SweepError(f"{_where(path, key)}: must be {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    return float(v)


def _int(v: Any, path: Path, key: str, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise SweepError(f"{_where(path, key)}: must be an integer >= {lo}, got {v!r}")
    return v


def _table(v: Any, path: Path, key: str, known: Sequence[str]) -> Mapping[str, Any]:
    if v is None:
        return {}
    if not isinstance(v, Mapping):
        raise SweepError(f"{_where(path, key)}: expected a table, got {type(v).__name__}")
    unknown = sorted(set(v) - set(known))
    if unknown:
        raise SweepError(f"{_where(path, key or 'top level')}: unknown key(s) {unknown}; known: {sorted(known)}")
    return v


def load_sweep(arg: str | Path) -> SweepSpec:
    """Read and check a sweep file or a shipped sweep config's name (``sweep-example``)."""
    from exo_rt.resources import ResourceError, resolve_config

    try:
        p = resolve_config(arg)
    except ResourceError as exc:
        raise SweepError(str(exc)) from None
    try:
        text = p.read_text()
    except OSError as exc:
        raise SweepError(f"{p}: cannot read: {exc.strerror or exc}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{p}: invalid TOML: {exc}") from None
    return parse_sweep(doc, p, text)


def parse_sweep(doc: Mapping[str, Any], path: Path, text: str = "") -> SweepSpec:
    from exo_rt.sim.scenarios import get as get_scenario

    _table(doc, path, "", TOP_KEYS)
    sw = _table(doc.get("sweep"), path, "sweep", SWEEP_KEYS)
    if "scenario" not in sw:
        raise SweepError(f"{_where(path, 'sweep.scenario')}: missing (required): the offline scenario "
                         "whose robot, plant and walking the trials simulate")
    try:
        scenario = get_scenario(sw["scenario"])
    except ValueError as exc:
        raise SweepError(f"{_where(path, 'sweep.scenario')}: {exc}") from None
    robot = scenario.make_robot()
    joints = tuple(robot.joint_names)
    seconds = _num(sw.get("seconds", 4.0), path, "sweep.seconds", 0.0, lo_open=True)
    settle = _num(sw.get("settle_seconds", 1.0), path, "sweep.settle_seconds", 0.0)
    if settle >= seconds:
        raise SweepError(f"{_where(path, 'sweep.settle_seconds')}: {settle:g} s leaves nothing of the "
                         f"{seconds:g} s run to score")
    search = sw.get("search", "grid")
    if search not in SEARCHES:
        raise SweepError(f"{_where(path, 'sweep.search')}: must be one of {list(SEARCHES)}, got {search!r}")
    samples = _int(sw.get("samples", 1 if search == "grid" else 10), path, "sweep.samples", 1)
    seed = _int(sw.get("seed", 0), path, "sweep.seed", 0)
    max_conc = _int(sw.get("max_concurrent", 0), path, "sweep.max_concurrent", 0)

    base_path, base_doc = _base(sw.get("base"), path, robot)
    groups = _groups(doc.get("groups"), path, joints)
    settings = _settings(doc.get("settings"), path, joints, groups, search, base_doc is not None)
    cases = _cases(doc, path, scenario, robot)
    objective = _objective(doc.get("objective"), path, robot)
    constraints = _constraints(doc.get("constraints"), path, robot)
    spec = SweepSpec(path, text, base_path, base_doc, scenario.name, seconds, settle, search,
                     samples, seed, max_conc, settings, cases, objective, constraints, joints, groups)
    if base_doc is not None:
        _probe(spec, robot)
    return spec


#: checked base configs by (path, mtime): the DBC files make load_config take a second or more
_BASE_CONFIGS: dict[tuple[str, int], Any] = {}


def _base(name: Any, path: Path, robot: Any) -> tuple[Path | None, Mapping[str, Any] | None]:
    if name is None:
        return None, None
    if not isinstance(name, str) or not name:
        raise SweepError(f"{_where(path, 'sweep.base')}: must be a daemon config's path or shipped name, got {name!r}")
    from exo_rt.loop.config import ConfigError, load_config
    from exo_rt.resources import ResourceError, resolve_config

    rel = (path.parent / name)
    try:
        p = rel if rel.is_file() else resolve_config(name)
    except ResourceError as exc:
        raise SweepError(f"{_where(path, 'sweep.base')}: {exc}") from None
    key = (str(p.resolve()), p.stat().st_mtime_ns)
    cfg = _BASE_CONFIGS.get(key)
    if cfg is None:
        try:
            cfg = _BASE_CONFIGS[key] = load_config(p)
        except ConfigError as exc:
            raise SweepError(f"{_where(path, 'sweep.base')}: {exc}") from None
    if cfg.model != robot.name:
        raise SweepError(f"{_where(path, 'sweep.base')}: {p} controls {cfg.model!r}, the scenario "
                         f"simulates {robot.name!r}")
    return p.resolve(), tomllib.loads(p.read_text())


def _groups(t: Any, path: Path, joints: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
    out: dict[str, tuple[str, ...]] = {"all": joints}
    # joint_l / joint_r pairs make a group of the plural name (hips, knees, ankles)
    for j in joints:
        if j.endswith(("_l", "_r")):
            out.setdefault(j[:-2] + "s", tuple(x for x in joints if x[:-2] == j[:-2] and x.endswith(("_l", "_r"))))
    if t is None:
        return out
    if not isinstance(t, Mapping):
        raise SweepError(f"{_where(path, 'groups')}: expected a table of joint lists")
    for g, members in t.items():
        if g in joints:
            raise SweepError(f"{_where(path, f'groups.{g}')}: a group cannot take a joint's name")
        if not isinstance(members, list) or not members:
            raise SweepError(f"{_where(path, f'groups.{g}')}: must be a non-empty list of joints, got {members!r}")
        bad = [m for m in members if m not in joints]
        if bad:
            raise SweepError(f"{_where(path, f'groups.{g}')}: unknown joint(s) {bad}; joints: {list(joints)}")
        out[g] = tuple(members)
    return out


def _settings(t: Any, path: Path, joints: tuple[str, ...], groups: Mapping[str, tuple[str, ...]],
              search: str, have_base: bool) -> tuple[Setting, ...]:
    if t is None or not isinstance(t, Mapping) or not t:
        raise SweepError(f"{_where(path, 'settings')}: missing or empty: name at least one controller "
                         f"setting; tunable: {sorted(TUNABLE)}")
    out = []
    for key, spec in t.items():
        where = f"settings.{key}"
        if isinstance(spec, Mapping) and key in ("controller", "limits", "estimation"):
            raise SweepError(f"{_where(path, where)}: write the dotted key in quotes, "
                             f'e.g. "controller.impedance.Kd" = [50, 100]')
        base_key, joint_sel = key, None
        if key not in TUNABLE:
            head, _, tail = key.rpartition(".")
            if head in PER_JOINT:
                base_key, joint_sel = head, tail
            else:
                raise SweepError(f"{_where(path, where)}: unknown setting; tunable: {sorted(TUNABLE)} "
                                 f"(per joint or group: {', '.join(PER_JOINT)} followed by .<joint|group>)")
        kind = TUNABLE[base_key]
        idx = None
        if joint_sel is not None:
            if joint_sel in joints:
                idx = (joints.index(joint_sel),)
            elif joint_sel in groups:
                idx = tuple(joints.index(j) for j in groups[joint_sel])
            else:
                raise SweepError(f"{_where(path, where)}: {joint_sel!r} is neither a joint {list(joints)} "
                                 f"nor a group {sorted(groups)}")
        if not have_base and not base_key.startswith(("controller.impedance.", "controller.adaptation.",
                                                      "controller.law")):
            raise SweepError(f"{_where(path, where)}: without sweep.base only controller.impedance, "
                             "controller.adaptation and controller.law can be swept")
        out.append(_setting(key, base_key, idx, kind, spec, path, where, search))
    keys = [s.key for s in out]
    for s in out:  # a per-joint key and its joint/group overlap ambiguously
        if s.joints is not None and ".".join(s.path) in keys:
            raise SweepError(f"{_where(path, f'settings.{s.key}')}: also set as a whole by "
                             f"settings.{'.'.join(s.path)}; use one or the other")
    seen: dict[tuple[str, int], str] = {}
    for s in out:
        for j in s.joints or ():
            k = (".".join(s.path), j)
            if k in seen:
                raise SweepError(f"{_where(path, f'settings.{s.key}')}: joint {joints[j]!r} is also "
                                 f"set by settings.{seen[k]}")
            seen[k] = s.key
    return tuple(out)


def _setting(key: str, base_key: str, idx: tuple[int, ...] | None, kind: str, spec: Any, path: Path,
             where: str, search: str) -> Setting:
    p = tuple(base_key.split("."))
    if isinstance(spec, list):
        if not spec:
            raise SweepError(f"{_where(path, where)}: empty list of values")
        vals = []
        for i, v in enumerate(spec):
            if kind == "law":
                if not isinstance(v, str):
                    raise SweepError(f"{_where(path, f'{where}[{i}]')}: a law name, got {v!r}")
            elif kind == "int":
                if isinstance(v, bool) or not isinstance(v, int):
                    raise SweepError(f"{_where(path, f'{where}[{i}]')}: must be an integer, got {v!r}")
            else:
                v = _num(v, path, f"{where}[{i}]")
            vals.append(v)
        if len(set(vals)) != len(vals):
            raise SweepError(f"{_where(path, where)}: repeated values {vals}")
        return Setting(key, p, idx, kind, values=tuple(vals))
    if isinstance(spec, Mapping):
        if kind == "law":
            raise SweepError(f"{_where(path, where)}: laws are a list of names, not a range")
        _table(spec, path, where, ("low", "high", "log", "num"))
        for k in ("low", "high"):
            if k not in spec:
                raise SweepError(f"{_where(path, f'{where}.{k}')}: missing (a range needs low and high)")
        lo, hi = _num(spec["low"], path, f"{where}.low"), _num(spec["high"], path, f"{where}.high")
        if not lo < hi:
            raise SweepError(f"{_where(path, where)}: empty range: low {lo:g} must be < high {hi:g}")
        log = spec.get("log", False)
        if not isinstance(log, bool):
            raise SweepError(f"{_where(path, f'{where}.log')}: must be true or false, got {log!r}")
        if log and lo <= 0:
            raise SweepError(f"{_where(path, where)}: a log range needs low > 0, got {lo:g}")
        if kind == "int" and (lo != int(lo) or hi != int(hi)):
            raise SweepError(f"{_where(path, where)}: an integer setting needs integer low and high")
        num = spec.get("num")
        if num is not None:
            num = _int(num, path, f"{where}.num", 1)
        elif search == "grid":
            raise SweepError(f"{_where(path, where)}: a grid search needs num (grid points) in a range, "
                             "or a list of values")
        return Setting(key, p, idx, kind, low=lo, high=hi, log=log, num=num)
    raise SweepError(f"{_where(path, where)}: a list of values or a range {{low, high, log, num}}, got {spec!r}")


def _cases(doc: Mapping[str, Any], path: Path, scenario: Any, robot: Any) -> tuple[Case, ...]:
    users: list[User | None] = []
    raw_users = doc.get("users")
    if raw_users is not None:
        if not isinstance(raw_users, list) or not raw_users:
            raise SweepError(f"{_where(path, 'users')}: an array of tables [[users]] with height and mass")
        for i, u in enumerate(raw_users):
            try:
                users.append(User.from_dict(u, f"users[{i}]"))
            except AnthropometryError as exc:
                raise SweepError(f"{path}: {exc}") from None
        names = [u.name for u in users if u is not None]
        if len(set(names)) != len(names):
            raise SweepError(f"{_where(path, 'users')}: names must differ, got {names}")
    loads: list[LoadCase | None] = []
    raw_loads = doc.get("loads")
    if raw_loads is not None:
        if robot.n_load_params != 4:
            raise SweepError(f"{_where(path, 'loads')}: the {robot.name} model carries no load")
        if not isinstance(raw_loads, list) or not raw_loads:
            raise SweepError(f"{_where(path, 'loads')}: an array of tables [[loads]] with mass, inertia, cog_height")
        for i, t in enumerate(raw_loads):
            loads.append(_load(t, path, f"loads[{i}]", scenario.seconds))
        names = [x.name for x in loads if x is not None]
        if len(set(names)) != len(names):
            raise SweepError(f"{_where(path, 'loads')}: names must differ, got {names}")
    gait = _table(doc.get("gait"), path, "gait", ("speed_scale", "seeds"))
    speeds = gait.get("speed_scale", [1.0])
    speeds = speeds if isinstance(speeds, list) else [speeds]
    if not speeds:
        raise SweepError(f"{_where(path, 'gait.speed_scale')}: empty list")
    speeds = [_num(s, path, f"gait.speed_scale[{i}]", 0.3) for i, s in enumerate(speeds)]
    if any(s > 3.0 for s in speeds):
        raise SweepError(f"{_where(path, 'gait.speed_scale')}: must be in [0.3, 3], got {speeds}")
    seeds = gait.get("seeds", [0])
    seeds = seeds if isinstance(seeds, list) else [seeds]
    if not seeds:
        raise SweepError(f"{_where(path, 'gait.seeds')}: empty list")
    seeds = [_int(s, path, f"gait.seeds[{i}]", 0) for i, s in enumerate(seeds)]
    from plant_emulator.physics.gait import GaitReference

    prof = scenario.plant.get("profile")
    prof = prof() if callable(prof) else prof
    walking = isinstance(prof, GaitReference) or (prof is None and robot.nv == 7)
    if not walking and (users or speeds != [1.0]):
        raise SweepError(f"{_where(path, 'users' if users else 'gait.speed_scale')}: scenario "
                         f"{scenario.name!r} has no walking user; users and gait speed need a walking scenario")
    return tuple(Case(u, ld, s, sd) for u in (users or [None]) for ld in (loads or [None])
                 for s in speeds for sd in seeds)


def _load(t: Any, path: Path, where: str, seconds: float) -> LoadCase:
    t = _table(t, path, where, ("name", "mass", "inertia", "cog_height", "change"))
    vals = {}
    for k in ("mass", "inertia", "cog_height"):
        if k not in t:
            raise SweepError(f"{_where(path, f'{where}.{k}')}: missing (required)")
        vals[k] = _num(t[k], path, f"{where}.{k}", 0.0)
    name = t.get("name", f"{vals['mass']:g}kg")
    if not isinstance(name, str) or not name:
        raise SweepError(f"{_where(path, f'{where}.name')}: must be a non-empty string")
    ch = t.get("change")
    if ch is None:
        return LoadCase(name, load_p(**vals))
    ch = _table(ch, path, f"{where}.change", ("at", "mass", "inertia", "cog_height"))
    if "at" not in ch:
        raise SweepError(f"{_where(path, f'{where}.change.at')}: missing (seconds after the start)")
    at = _num(ch["at"], path, f"{where}.change.at", 0.0, lo_open=True)
    after = {k: _num(ch.get(k, vals[k]), path, f"{where}.change.{k}", 0.0) for k in vals}
    if after == vals:
        raise SweepError(f"{_where(path, f'{where}.change')}: the load after the change equals the one before")
    return LoadCase(name, load_p(**vals), at, load_p(**after))


#: flat metric names (exo_rt.sim.batch.flat_metrics); "<prefix>.<name>" per joint/link/actuator
SCALAR_METRICS = ("stable", "stopped_early", "blow_up_seconds", "interface_rms_max",
                  "interface_peak_max", "tracking_rms_max", "tracking_peak_max",
                  "user_deviation_rms_max", "actuator_peak_ratio_max", "actuator_desired_ratio_max",
                  "limited_fraction", "ident_error_max", "reconverge_seconds", "cond_M_hat_max",
                  "interface_ratio_max", "effort_ratio_max")
_PER_LINK = ("interface_rms", "interface_peak", "interface_ratio")
_PER_JOINT_M = ("tracking_rms", "tracking_peak", "user_deviation_rms", "effort_ratio",
                "interface_torque_rms")
_PER_ACT = ("actuator_peak_ratio", "actuator_desired_ratio")


def check_metric(name: Any, robot: Any, path: Path, where: str) -> str:
    if not isinstance(name, str):
        raise SweepError(f"{_where(path, where)}: a metric name, got {name!r}")
    if name in SCALAR_METRICS:
        return name
    head, _, tail = name.partition(".")
    names = (robot.link_names if head in _PER_LINK else robot.joint_names if head in _PER_JOINT_M
             else [a.name for a in robot.actuators] if head in _PER_ACT else None)
    if names is not None and tail in names:
        return name
    if head == "ident_error" and tail:
        return name
    raise SweepError(f"{_where(path, where)}: unknown metric {name!r}; metrics: {list(SCALAR_METRICS)} "
                     f"or per link {list(_PER_LINK)}, per joint {list(_PER_JOINT_M)}, per actuator "
                     f"{list(_PER_ACT)} followed by .<name> (docs/sweep.md)")


def _objective(t: Any, path: Path, robot: Any) -> Objective:
    t = _table(t, path, "objective", ("metric", "goal"))
    metric = check_metric(t.get("metric", "interface_ratio_max"), robot, path, "objective.metric")
    goal = t.get("goal", "min")
    if goal not in ("min", "max"):
        raise SweepError(f"{_where(path, 'objective.goal')}: must be 'min' or 'max', got {goal!r}")
    return Objective(metric, goal)


def _constraints(t: Any, path: Path, robot: Any) -> tuple[Constraint, ...]:
    if t is None:
        return (Constraint("stable", equals=True),)
    if not isinstance(t, Mapping):
        raise SweepError(f"{_where(path, 'constraints')}: expected a table metric = bound")
    out = []
    for metric, bound in t.items():
        where = f"constraints.{metric}"
        check_metric(metric, robot, path, where)
        if isinstance(bound, bool):
            out.append(Constraint(metric, equals=bound))
            continue
        b = _table(bound, path, where, ("max", "min"))
        if not b:
            raise SweepError(f"{_where(path, where)}: give max and/or min (or true/false)")
        mx = _num(b["max"], path, f"{where}.max") if "max" in b else None
        mn = _num(b["min"], path, f"{where}.min") if "min" in b else None
        if mx is not None and mn is not None and mn > mx:
            raise SweepError(f"{_where(path, where)}: empty range: min {mn:g} > max {mx:g}")
        out.append(Constraint(metric, mx, mn))
    if not any(c.metric == "stable" for c in out):
        out.insert(0, Constraint("stable", equals=True))
    return tuple(out)


def _probe(spec: SweepSpec, robot: Any) -> None:
    """Every listed value and every range end, one setting at a time on the base config, through
    the daemon's own parser: a value the controller refuses is named before anything runs."""
    from exo_rt.loop.config import ConfigError, parse_control_sections

    assert spec.base_doc is not None
    rate = float(spec.base_doc.get("loop", {}).get("rate_hz", 1000.0))
    for s in spec.settings:
        for v in s.probes():
            doc = apply_settings(spec.base_doc, [s], {s.key: v}, len(spec.joint_names))
            try:
                parse_control_sections(doc, robot, rate)
            except ConfigError as exc:
                raise SweepError(f"{_where(spec.path, f'settings.{s.key}')}: value {v!r} refused by "
                                 f"the daemon config: {exc}") from None
