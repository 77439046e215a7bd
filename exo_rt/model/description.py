"""A robot is a description, not code: a folder with the URDF and one ``robot.toml``.

Shipped descriptions live in ``exo_rt/data/robots/<name>/`` (package data); a lab's can be
anywhere. ``load_robot("exo7")`` or ``load_robot("/path/to/myexo")`` (the folder or its
``robot.toml``) builds the `RobotModel`; ``load_user`` builds the wearer on the same tree.

Format (every key below is checked; an error names the file and the key, e.g.
``robots/x/robot.toml: actuators[2].limit: must be a number > 0, got -5``)::

    [robot]
    name = "exo7"                 # the robot's name (model name, reports)
    urdf = "exo7.urdf"            # the KNOWN robot (no load), relative to robot.toml
    summary = "one line"          # optional

    [[joints]]                    # the actuated joints, in q order = the URDF's moving joints
    name = "hip_l"                #   in Pinocchio's (depth-first) order
    gait = "hip"                  # what drives it in the walking user: "torso" (trunk lean),
                                  #   "hip" | "knee" | "ankle" (flexion / dorsiflexion) or "none"
    side = "l"                    # "l" | "r" for hip/knee/ankle (the right leg half a cycle behind)
    sign = -1                     # anatomical angle = sign x q
    limits_deg = [-110.0, 25.0]   # optional: overrides the URDF's position limits (q, degrees)

    [[actuators]]                 # one per joint, in joint order
    name = "hip_l_cyl"
    joint = "hip_l"
    kind = "cylinder"             # "cylinder" (setpoint N) | "motor" (setpoint Nm at the joint)
    limit = 3000.0                # N or Nm, symmetric
    rate_limit = 60000.0          # N/s or Nm/s
    bandwidth_hz = 30.0           # first-order drive bandwidth
    parent_point = [0.07, 0.03]   # cylinder only: attachment (x, z) in the parent joint frame, m
    child_point = [-0.08, -0.30]  #   and in the child joint frame; r(q) = dL/dq
    gear_ratio = 1.0              # motor only, optional: joint turns per motor turn (the drive's
                                  #   torque is limit / gear_ratio at the motor; exo_rt.model.Actuator)

    [[cuffs]]                     # one per cuff (order of f)
    link = "thigh_l"
    frame = [0.08, 0.0, -0.20]    # the cuff frame's origin in the link frame, m (required)
    component = "ry"              # Jacobian row the cuff acts along (default "ry", pitch moment)
    k = 800.0                     # strap stiffness, Nm/rad (N/m for "tx"..), the plant's default
    c = 20.0                      # strap damping

    [load]                        # optional: the carried load, NOT in the URDF
    body = "torso"                # the link carrying it (must move: not fixed to the world)
    axis = [0.0, 0.0, 1.0]        # unit direction from the link origin to the load's COM
    p_true = [50.0, 1.0, 16.0, 5.12]   # [m_l, j_l, h_g m_l, h_g^2 m_l] for simulation
    identified = ["j_l + h_g^2 m_l", "h_g m_l"]   # the combinations the dynamics can identify,
                                  #   checked against the model's regressor at load time

    [passive]                     # optional, per joint (q order): K q + C q_dot in h, and the
    stiffness = [0.0, ...]        #   drives' reflected rotor inertia on M's diagonal (armature)
    damping = [0.0, ...]
    armature = [0.0, ...]

    [user]                        # the wearer (load_user)
    mass_kg = 75.0
    height_m = 1.75
    urdf = "exo7_user.urdf"       # either the wearer's URDF on the same tree ...
    [[user.segments]]             # ... or one Winter segment per moving link
    link = "thigh_l"
    segment = "thigh"             # exo_rt.model.anthropometry segment name
    com_axis = [0.0, 0.0, -1.0]   # unit direction, in the link frame, from the joint to the COM

The joint limits are the URDF's unless ``limits_deg`` overrides them.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .actuators import Actuator

__all__ = ["RobotDescriptionError", "RobotDescription", "JointSpec", "CuffSpec", "LoadDescription",
           "UserSegment", "UserSpec", "GAIT_SOURCES", "load_description", "load_robot",
           "load_user", "resolve_robot", "robot_names", "robots_dir", "parse_combination",
           "combination_text", "structural_basis"]

GAIT_SOURCES = ("torso", "hip", "knee", "ankle", "none")
SIDES = ("l", "r")
CUFF_COMPONENTS = ("tx", "ty", "tz", "rx", "ry", "rz")
LOAD_PARAM_NAMES = ("m_l", "j_l", "h_g m_l", "h_g^2 m_l")


class RobotDescriptionError(ValueError):
    """A robot description that cannot work; the message names the file and the key."""


@dataclass(frozen=True)
class JointSpec:
    """One actuated joint: its URDF name and what drives it in the walking user.

    gait: "torso" | "hip" | "knee" | "ankle" | "none"; side: "l" | "r" (legs) or None;
    sign: anatomical angle = sign × q; limits: (lower, upper) in q (rad) overriding the URDF's,
    or None.
    """

    name: str
    gait: str = "none"
    side: str | None = None
    sign: float = 1.0
    limits: tuple[float, float] | None = None

    @property
    def leg(self) -> int:
        """0 for the left leg (and the torso), 1 for the right leg."""
        return 1 if self.side == "r" else 0


@dataclass(frozen=True)
class CuffSpec:
    link: str
    frame: tuple[float, float, float]
    component: str = "ry"
    k: float = 0.0
    c: float = 0.0


@dataclass(frozen=True)
class LoadDescription:
    body: str
    axis: tuple[float, float, float]
    p_true: tuple[float, float, float, float]
    identified: tuple[str, ...]
    #: rows c (4,) of the identified combinations c·p, as parsed from `identified`
    identified_rows: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True)
class UserSegment:
    link: str
    segment: str
    com_axis: tuple[float, float, float]


@dataclass(frozen=True)
class UserSpec:
    mass_kg: float
    height_m: float
    urdf: Path | None = None
    segments: tuple[UserSegment, ...] = ()


@dataclass(frozen=True)
class RobotDescription:
    """A parsed, checked ``robot.toml`` (module docstring). `where` is how errors name it."""

    name: str
    path: Path                      # the robot.toml
    where: str                      # "robots/exo7/robot.toml" for a shipped one, else the path
    urdf: Path
    joints: tuple[JointSpec, ...]
    actuators: tuple[Actuator, ...]
    cuffs: tuple[CuffSpec, ...]
    load: LoadDescription | None
    passive_stiffness: tuple[float, ...] | None
    passive_damping: tuple[float, ...] | None
    armature: tuple[float, ...] | None
    user: UserSpec | None
    summary: str = ""
    extra: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def link_names(self) -> tuple[str, ...]:
        return tuple(c.link for c in self.cuffs)

    @property
    def folder(self) -> Path:
        return self.path.parent

    @property
    def anatomical_sign(self) -> tuple[float, ...]:
        return tuple(j.sign for j in self.joints)

    @property
    def cuff_k(self) -> tuple[float, ...]:
        return tuple(c.k for c in self.cuffs)

    @property
    def cuff_c(self) -> tuple[float, ...]:
        return tuple(c.c for c in self.cuffs)

    @property
    def has_gait(self) -> bool:
        return any(j.gait != "none" for j in self.joints)


# -- finding descriptions -------------------------------------------------------------------------

def robots_dir() -> Path:
    """The shipped descriptions' folder (exo_rt/data/robots)."""
    from exo_rt.resources import data_dir
    return data_dir() / "robots"


def robot_names() -> list[str]:
    """Names of the shipped robots (folders with a robot.toml), sorted."""
    root = robots_dir()
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / "robot.toml").is_file())


def resolve_robot(name_or_path: str | Path) -> tuple[Path, str]:
    """(robot.toml path, how errors name it) for a shipped name, a folder or a robot.toml path.

    An existing path wins; a path-looking argument (with a separator) that does not exist is an
    error naming it, never silently replaced by a shipped robot of the same name."""
    p = Path(name_or_path)
    if p.is_dir():
        toml = p / "robot.toml"
        if not toml.is_file():
            raise RobotDescriptionError(f"{p}: not a robot description (no robot.toml in it)")
        return toml, str(toml)
    if p.is_file():
        return p, str(p)
    s = str(name_or_path)
    if "/" in s or s.startswith(".") or s.endswith(".toml"):
        raise RobotDescriptionError(f"{s}: robot description not found (shipped robots: "
                                    f"{', '.join(robot_names())})")
    toml = robots_dir() / s / "robot.toml"
    if not toml.is_file():
        raise RobotDescriptionError(f"{s!r}: neither a robot description folder nor a shipped "
                                    f"robot; shipped: {', '.join(robot_names())}")
    return toml, f"robots/{s}/robot.toml"


# -- TOML reading with errors that name the key -----------------------------------------------------

class _T:
    """One TOML table and its key path, for errors naming file and key."""

    def __init__(self, d: Any, key: str, where: str, known: Sequence[str]) -> None:
        self.where, self.prefix = where, key
        if not isinstance(d, dict):
            raise self.error("", f"must be a table, got {d!r}")
        self.d = d
        unknown = sorted(set(d) - set(known))
        if unknown:
            raise self.error("", f"unknown key(s) {unknown}; known: {sorted(known)}")

    def key(self, k: str) -> str:
        if not k:
            return self.prefix or "(top level)"
        return f"{self.prefix}.{k}" if self.prefix else k

    def error(self, k: str, msg: str) -> RobotDescriptionError:
        return RobotDescriptionError(f"{self.where}: {self.key(k)}: {msg}")

    def has(self, k: str) -> bool:
        return k in self.d

    def str(self, k: str, default: str | None = None, choices: Sequence[str] | None = None) -> str:
        if k not in self.d:
            if default is None:
                raise self.error(k, "missing (required)")
            return default
        v = self.d[k]
        if not isinstance(v, str) or not v:
            raise self.error(k, f"must be a non-empty string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.error(k, f"must be one of {list(choices)}, got {v!r}")
        return v

    def num(self, k: str, default: float | None = None, *, positive: bool = False,
            nonneg: bool = False) -> float:
        if k not in self.d:
            if default is None:
                raise self.error(k, "missing (required)")
            return default
        v = self.d[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(k, f"must be a finite number, got {v!r}")
        if positive and not v > 0:
            raise self.error(k, f"must be a number > 0, got {v!r}")
        if nonneg and not v >= 0:
            raise self.error(k, f"must be a number >= 0, got {v!r}")
        return float(v)

    def vec(self, k: str, n: int, default: Sequence[float] | None = None, *,
            nonneg: bool = False, unit: bool = False) -> tuple[float, ...]:
        if k not in self.d:
            if default is None:
                raise self.error(k, "missing (required)")
            return tuple(default)
        v = self.d[k]
        if (not isinstance(v, list) or len(v) != n
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
                or not all(math.isfinite(x) for x in v)):
            raise self.error(k, f"must be a list of {n} finite numbers, got {v!r}")
        out = tuple(float(x) for x in v)
        if nonneg and any(x < 0 for x in out):
            raise self.error(k, f"entries must be >= 0, got {v!r}")
        if unit and abs(math.sqrt(sum(x * x for x in out)) - 1.0) > 1e-9:
            raise self.error(k, f"must be a unit vector, got {v!r} "
                                f"(|axis| = {math.sqrt(sum(x * x for x in out)):.6g})")
        return out

    def tables(self, k: str, known: Sequence[str], required: bool = True) -> list["_T"]:
        if k not in self.d:
            if required:
                raise self.error(k, "missing (required): an array of tables [[" + self.key(k) + "]]")
            return []
        v = self.d[k]
        if not isinstance(v, list) or not v or not all(isinstance(x, dict) for x in v):
            raise self.error(k, f"must be a non-empty array of tables [[{self.key(k)}]], got {v!r}")
        return [_T(x, f"{self.key(k)}[{i}]", self.where, known) for i, x in enumerate(v)]

    def sub(self, k: str, known: Sequence[str]) -> "_T | None":
        if k not in self.d:
            return None
        return _T(self.d[k], self.key(k), self.where, known)


_TOP = ("robot", "joints", "actuators", "cuffs", "load", "passive", "user")
_ROBOT = ("name", "urdf", "summary")
_JOINT = ("name", "gait", "side", "sign", "limits_deg")
_ACT = ("name", "joint", "kind", "limit", "rate_limit", "bandwidth_hz", "parent_point",
        "child_point", "gear_ratio")
_CUFF = ("link", "frame", "component", "k", "c")
_LOAD = ("body", "axis", "p_true", "identified")
_PASSIVE = ("stiffness", "damping", "armature")
_USER = ("mass_kg", "height_m", "urdf", "segments")
_SEGMENT = ("link", "segment", "com_axis")


def load_description(name_or_path: str | Path) -> RobotDescription:
    """Parse and check a robot.toml (everything that needs no URDF; `load_robot` checks the
    rest against the URDF). Cached per file path and modification time."""
    toml, where = resolve_robot(name_or_path)
    return _load_description(str(toml.resolve()), toml.stat().st_mtime_ns, where)


@lru_cache(maxsize=32)
def _load_description(toml_path: str, _mtime: int, where: str) -> RobotDescription:
    path = Path(toml_path)
    try:
        doc = tomllib.loads(path.read_text())
    except OSError as exc:
        raise RobotDescriptionError(f"{where}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise RobotDescriptionError(f"{where}: not valid TOML: {exc}") from None
    top = _T(doc, "", where, _TOP)
    rt = top.sub("robot", _ROBOT)
    if rt is None:
        raise top.error("robot", "missing (required): [robot] with name and urdf")
    name = rt.str("name")
    urdf = path.parent / rt.str("urdf")
    if not urdf.is_file():
        raise rt.error("urdf", f"file not found: {urdf}")

    joints = tuple(_joint(t) for t in top.tables("joints", _JOINT))
    names = [j.name for j in joints]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise top.error("joints", f"joint(s) {dup} listed more than once")

    acts_t = top.tables("actuators", _ACT)
    actuators = tuple(_actuator(t) for t in acts_t)
    if len(actuators) != len(joints):
        raise top.error("actuators", f"one actuator per joint needed: {len(joints)} joints "
                                     f"{names}, {len(actuators)} actuators")
    for i, (t, a, j) in enumerate(zip(acts_t, actuators, joints)):
        if a.joint != j.name:
            raise t.error("joint", f"actuators must follow the joint order {names}: "
                                   f"actuators[{i}] is for {a.joint!r}, joints[{i}] is {j.name!r}")

    cuffs = tuple(_cuff(t) for t in top.tables("cuffs", _CUFF))
    links = [c.link for c in cuffs]
    dup = sorted({n for n in links if links.count(n) > 1})
    if dup:
        raise top.error("cuffs", f"link(s) {dup} carry more than one cuff")

    lt = top.sub("load", _LOAD)
    load = _load(lt) if lt is not None else None

    n = len(joints)
    pt = top.sub("passive", _PASSIVE)
    stiff = damp = arm = None
    if pt is not None:
        stiff = pt.vec("stiffness", n, (0.0,) * n) if pt.has("stiffness") else None
        damp = pt.vec("damping", n, nonneg=True) if pt.has("damping") else None
        arm = pt.vec("armature", n, nonneg=True) if pt.has("armature") else None

    ut = top.sub("user", _USER)
    user = _user(ut, path.parent) if ut is not None else None
    return RobotDescription(name, path, where, urdf, joints, actuators, cuffs, load, stiff, damp,
                            arm, user, rt.str("summary", "") if rt.has("summary") else "")


def _joint(t: _T) -> JointSpec:
    name = t.str("name")
    gait = t.str("gait", "none", GAIT_SOURCES)
    side = None
    if gait in ("hip", "knee", "ankle"):
        side = t.str("side", choices=SIDES)
    elif t.has("side"):
        raise t.error("side", f"only hip/knee/ankle joints have a side (gait = {gait!r})")
    sign = t.num("sign", 1.0)
    if sign not in (1.0, -1.0):
        raise t.error("sign", f"must be 1 or -1 (anatomical angle = sign x q), got {sign!r}")
    limits = None
    if t.has("limits_deg"):
        lo, hi = t.vec("limits_deg", 2)
        if not lo < hi:
            raise t.error("limits_deg", f"lower must be < upper, got {[lo, hi]}")
        limits = (math.radians(lo), math.radians(hi))
    return JointSpec(name, gait, side, sign, limits)


def _actuator(t: _T) -> Actuator:
    kind = t.str("kind", choices=("motor", "cylinder"))
    kw: dict[str, Any] = {}
    if kind == "cylinder":
        kw["parent_point"] = t.vec("parent_point", 2)
        kw["child_point"] = t.vec("child_point", 2)
        if t.has("gear_ratio"):
            raise t.error("gear_ratio", "only motors have a gear ratio")
        for k in ("parent_point", "child_point"):
            if math.hypot(*kw[k]) == 0.0:
                raise t.error(k, "lies on the joint axis (no moment arm)")
    else:
        for k in ("parent_point", "child_point"):
            if t.has(k):
                raise t.error(k, "only cylinders have attachment points")
        kw["gear_ratio"] = t.num("gear_ratio", 1.0, positive=True)
    try:
        return Actuator(t.str("name"), t.str("joint"), kind, t.num("limit", positive=True),
                        t.num("rate_limit", positive=True), t.num("bandwidth_hz", positive=True),
                        **kw)
    except ValueError as exc:  # the dataclass's own checks, should the above miss one
        raise t.error("", str(exc)) from None


def _cuff(t: _T) -> CuffSpec:
    if not t.has("frame"):
        raise t.error("frame", "missing (required): the cuff frame's origin [x, y, z] in the "
                               f"link frame of {t.d.get('link', '?')!r}, m")
    return CuffSpec(t.str("link"), t.vec("frame", 3), t.str("component", "ry", CUFF_COMPONENTS),
                    t.num("k", 0.0, nonneg=True), t.num("c", 0.0, nonneg=True))


def _load(t: _T) -> LoadDescription:
    body = t.str("body")
    axis = t.vec("axis", 3, unit=True)
    p = t.vec("p_true", 4)
    m, j, hm, h2m = p
    if m < 0 or j < 0 or h2m < 0 or m * h2m < hm * hm - 1e-12 * max(1.0, hm * hm):
        raise t.error("p_true", f"not a physical load {list(p)}: needs m_l >= 0, j_l >= 0, "
                                "h_g^2 m_l >= 0 and m_l (h_g^2 m_l) >= (h_g m_l)^2")
    if not t.has("identified"):
        raise t.error("identified", "missing (required): the identifiable combinations, e.g. "
                                    "[\"j_l + h_g^2 m_l\", \"h_g m_l\"]")
    ident = t.d["identified"]
    if not isinstance(ident, list) or not all(isinstance(x, str) for x in ident):
        raise t.error("identified", f"must be a list of strings, got {ident!r}")
    rows = []
    for i, text in enumerate(ident):
        try:
            rows.append(tuple(parse_combination(text)))
        except ValueError as exc:
            raise t.error(f"identified[{i}]", str(exc)) from None
    return LoadDescription(body, axis, p, tuple(ident), tuple(rows))


_TERM = re.compile(r"\s*([+-])?\s*(\d+(?:\.\d*)?(?:[eE][+-]?\d+)?)?\s*(h_g\^2 m_l|h_g m_l|m_l|j_l)")


def parse_combination(text: str, names: Sequence[str] = LOAD_PARAM_NAMES) -> np.ndarray:
    """"j_l + h_g^2 m_l" -> [0, 1, 0, 1] (coefficients of p = [m_l, j_l, h_g m_l, h_g^2 m_l])."""
    row = np.zeros(len(names))
    pos, first = 0, True
    s = text.strip()
    if not s:
        raise ValueError("empty combination")
    while pos < len(s):
        m = _TERM.match(s, pos)
        if m is None or (m.group(1) is None and not first):
            raise ValueError(f"cannot read {text!r} at {s[pos:]!r}: write sums of "
                             f"{list(names)} with optional coefficients, e.g. 'j_l + h_g^2 m_l'")
        sign = -1.0 if m.group(1) == "-" else 1.0
        coef = float(m.group(2)) if m.group(2) else 1.0
        row[names.index(m.group(3))] += sign * coef
        pos, first = m.end(), False
    if not np.any(row):
        raise ValueError(f"{text!r} is the zero combination")
    return row


def _user(t: _T, folder: Path) -> UserSpec:
    mass = t.num("mass_kg", positive=True)
    height = t.num("height_m", positive=True)
    urdf = None
    if t.has("urdf"):
        urdf = folder / t.str("urdf")
        if not urdf.is_file():
            raise t.error("urdf", f"file not found: {urdf}")
    segs: tuple[UserSegment, ...] = ()
    if t.has("segments"):
        if urdf is not None:
            raise t.error("segments", "give either user.urdf or user.segments, not both")
        segs = tuple(UserSegment(s.str("link"), s.str("segment"), s.vec("com_axis", 3, unit=True))
                     for s in t.tables("segments", _SEGMENT))
        links = [s.link for s in segs]
        dup = sorted({n for n in links if links.count(n) > 1})
        if dup:
            raise t.error("segments", f"link(s) {dup} have more than one segment")
    elif urdf is None:
        raise t.error("", "needs user.urdf or [[user.segments]]")
    return UserSpec(mass, height, urdf, segs)


# -- building the models ---------------------------------------------------------------------------

def load_robot(name_or_path: str | Path | RobotDescription) -> Any:
    """The `RobotModel` of a robot description: a shipped name ("exo7"), a description folder or
    its robot.toml. Checks the description against its URDF (joints present and in order, cuff
    and load links present, cylinder moment arms that keep one sign over the joint range, the
    stated identifiable load combinations against the regressor)."""
    desc = (name_or_path if isinstance(name_or_path, RobotDescription)
            else load_description(name_or_path))
    import pinocchio as pin

    from .robot import LoadSpec, from_model

    model = _urdf_model(desc, desc.urdf, "robot.urdf")
    _check_joints_in_urdf(desc, model)
    _check_links_in_urdf(desc, model)
    limits = _joint_limits(desc, model)
    _check_actuator_geometry(desc, limits)
    _check_user(desc, model)
    load = None
    if desc.load is not None:
        load = LoadSpec(body=desc.load.body, axis=desc.load.axis)
    placements = [pin.SE3(np.eye(3), np.array(c.frame)) for c in desc.cuffs]
    try:
        robot = from_model(model, desc.joint_names, desc.link_names, load, desc.actuators,
                           p_true=desc.load.p_true if desc.load is not None else None,
                           cuff_placements=placements,
                           cuff_components=[c.component for c in desc.cuffs],
                           passive_stiffness=desc.passive_stiffness,
                           passive_damping=desc.passive_damping,
                           armature=desc.armature,
                           joint_limits=limits if any(j.limits for j in desc.joints) else None,
                           name=desc.name, description=desc)
    except ValueError as exc:  # anything the checks above did not name more precisely
        raise RobotDescriptionError(f"{desc.where}: {exc}") from None
    if desc.load is not None:
        _check_identified(desc, robot)
    return robot


def load_user(name_or_path: str | Path | RobotDescription) -> Any:
    """The wearer as a `RobotModel` on the robot's tree (same joints, links and cuff frames, no
    load): from ``user.urdf``, or the robot's URDF with every moving link's inertia replaced by
    its Winter segment (``user.segments``, scaled to user.mass_kg and user.height_m)."""
    desc = (name_or_path if isinstance(name_or_path, RobotDescription)
            else load_description(name_or_path))
    import pinocchio as pin

    from .robot import from_urdf, from_model

    if desc.user is None:
        raise RobotDescriptionError(f"{desc.where}: user: missing: this robot has no user model")
    placements = [pin.SE3(np.eye(3), np.array(c.frame)) for c in desc.cuffs]
    comps = [c.component for c in desc.cuffs]
    kw = dict(cuff_placements=placements, cuff_components=comps, name=f"{desc.name}_user")
    if desc.user.urdf is not None:
        model = _urdf_model(desc, desc.user.urdf, "user.urdf")
        _check_joints_in_urdf(desc, model, key="user.urdf")
        return from_urdf(desc.user.urdf, desc.joint_names, desc.link_names, None, desc.actuators,
                         **kw)
    model = _urdf_model(desc, desc.urdf, "robot.urdf")
    _set_segment_inertias(desc, model)
    return from_model(model, desc.joint_names, desc.link_names, None, desc.actuators, **kw)


def _check_user(desc: RobotDescription, model: Any) -> None:
    """The user model must be buildable: so a robot that loads also has its wearer."""
    import pinocchio as pin
    if desc.user is None:
        return
    if desc.user.urdf is not None:
        _check_joints_in_urdf(desc, _urdf_model(desc, desc.user.urdf, "user.urdf"), key="user.urdf")
    else:
        _set_segment_inertias(desc, pin.Model(model))


def _urdf_model(desc: RobotDescription, urdf: Path, key: str) -> Any:
    import pinocchio as pin
    try:
        return pin.buildModelFromUrdf(str(urdf))
    except (RuntimeError, ValueError) as exc:
        raise RobotDescriptionError(f"{desc.where}: {key}: cannot parse {urdf.name}: {exc}") from None


def _moving_joints(model: Any) -> list[str]:
    return [model.names[j] for j in range(1, model.njoints)]


def _check_joints_in_urdf(desc: RobotDescription, model: Any, key: str = "robot.urdf") -> None:
    urdf = desc.urdf.name if key == "robot.urdf" else (desc.user.urdf.name if desc.user and desc.user.urdf else key)
    moving = _moving_joints(model)
    for i, j in enumerate(desc.joints):
        if j.name not in moving:
            raise RobotDescriptionError(
                f"{desc.where}: joints[{i}].name: {j.name!r} is not a moving joint of {urdf} "
                f"(its moving joints: {moving})")
    missing = [m for m in moving if m not in desc.joint_names]
    if missing:
        raise RobotDescriptionError(f"{desc.where}: joints: the moving joint(s) {missing} of {urdf} "
                                    "are not listed (every moving joint is actuated)")
    if list(desc.joint_names) != moving:
        raise RobotDescriptionError(f"{desc.where}: joints: must be in the URDF's (depth-first) "
                                    f"order {moving}, got {list(desc.joint_names)}")
    if model.nq != model.nv:
        raise RobotDescriptionError(f"{desc.where}: {key}: only 1-DOF revolute/prismatic joints "
                                    f"are supported (nq={model.nq}, nv={model.nv})")


def _body_links(model: Any) -> list[str]:
    import pinocchio as pin
    return [f.name for f in model.frames if f.type == pin.FrameType.BODY]


def _check_links_in_urdf(desc: RobotDescription, model: Any) -> None:
    import pinocchio as pin
    links = _body_links(model)
    urdf = desc.urdf.name
    for i, c in enumerate(desc.cuffs):
        if c.link not in links:
            raise RobotDescriptionError(f"{desc.where}: cuffs[{i}].link: no link {c.link!r} in "
                                        f"{urdf} (links: {links})")
    if desc.load is not None:
        if desc.load.body not in links:
            raise RobotDescriptionError(f"{desc.where}: load.body: no link {desc.load.body!r} in "
                                        f"{urdf} (links: {links})")
        fid = model.getFrameId(desc.load.body, pin.FrameType.BODY)
        if model.frames[fid].parentJoint == 0:
            raise RobotDescriptionError(f"{desc.where}: load.body: {desc.load.body!r} is fixed to "
                                        "the world: its load cannot enter the dynamics")
    if desc.user is not None and desc.user.segments:
        for i, s in enumerate(desc.user.segments):
            if s.link not in links:
                raise RobotDescriptionError(f"{desc.where}: user.segments[{i}].link: no link "
                                            f"{s.link!r} in {urdf} (links: {links})")


def _joint_limits(desc: RobotDescription, model: Any) -> np.ndarray:
    lim = np.column_stack([model.lowerPositionLimit, model.upperPositionLimit]).astype(np.float64)
    for i, j in enumerate(desc.joints):
        if j.limits is not None:
            lim[i] = j.limits
        elif not (np.all(np.isfinite(lim[i])) and lim[i, 0] < lim[i, 1]):
            raise RobotDescriptionError(
                f"{desc.where}: joints[{i}]: {desc.urdf.name} gives joint {j.name!r} no usable "
                f"position limits ({lim[i].tolist()}); add limits_deg = [lower, upper]")
    return lim


def _check_actuator_geometry(desc: RobotDescription, limits: np.ndarray) -> None:
    """A cylinder's moment arm must keep one sign (and not vanish) over its joint's range:
    u = τ / r(q) is what the drives are sent."""
    for i, (a, (lo, hi)) in enumerate(zip(desc.actuators, limits)):
        if a.kind != "cylinder":
            continue
        r = np.array([a.moment_arm(float(x)) for x in np.linspace(lo, hi, 201)])
        if not (np.all(r > 1e-4) or np.all(r < -1e-4)):
            raise RobotDescriptionError(
                f"{desc.where}: actuators[{i}]: the cylinder's moment arm r(q) = dL/dq ranges over "
                f"[{r.min():.4g}, {r.max():.4g}] m inside the joint range of {a.joint!r} "
                f"[{lo:.4g}, {hi:.4g}] rad: it must keep one sign and stay away from 0 "
                "(check parent_point/child_point)")


def _check_identified(desc: RobotDescription, robot: Any) -> None:
    """The stated combinations must span exactly what the regressor identifies (random states)."""
    assert desc.load is not None
    stated = np.array(desc.load.identified_rows, dtype=np.float64).reshape(-1, 4)
    basis = structural_basis(robot)
    k = basis.shape[0]
    ok = (stated.shape[0] == k and np.linalg.matrix_rank(stated, tol=1e-9) == k
          and np.linalg.matrix_rank(np.vstack([stated, basis]), tol=1e-6) == k)
    if not ok:
        found = [combination_text(r) for r in _rref(basis)]
        raise RobotDescriptionError(
            f"{desc.where}: load.identified: the dynamics identify {found} (rank {k} of the "
            f"load regressor over random states), the description says {list(desc.load.identified)}")


def combination_text(row: np.ndarray, names: Sequence[str] = LOAD_PARAM_NAMES) -> str:
    """[0, 1, 0, 1] -> "j_l + h_g^2 m_l" (the inverse of `parse_combination`)."""
    parts = []
    for c, nm in zip(row, names):
        if abs(c) < 1e-6:
            continue
        txt = nm if abs(abs(c) - 1) < 1e-6 else f"{abs(c):.4g} {nm}"
        parts.append(("- " if c < 0 else ("+ " if parts else "")) + txt)
    return " ".join(parts) or "0"


def _rref(rows: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Reduced row echelon form (readable basis of a row space), coefficients rounded to 1e-6."""
    a = np.array(rows, dtype=np.float64)
    r = 0
    for c in range(a.shape[1] if a.ndim == 2 else 0):
        if r >= a.shape[0]:
            break
        piv = r + int(np.argmax(np.abs(a[r:, c])))
        if abs(a[piv, c]) <= tol:
            continue
        a[[r, piv]] = a[[piv, r]]
        a[r] /= a[r, c]
        for i in range(a.shape[0]):
            if i != r:
                a[i] -= a[i, c] * a[r]
        r += 1
    return np.round(a[:r], 6)


def structural_basis(robot: Any, samples: int = 40, seed: int = 0, rtol: float = 1e-9) -> np.ndarray:
    """Rows spanning the load combinations the dynamics can identify at all: the range of
    Σ Wᵀ W over random states inside the joint limits (what no motion can exceed)."""
    rng = np.random.default_rng(seed)
    data = robot.create_data()
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    info = np.zeros((robot.n_load_params, robot.n_load_params))
    for _ in range(samples):
        q = rng.uniform(lo, hi)
        v, a = rng.normal(size=robot.nv), rng.normal(size=robot.nv)
        W = robot.load_regressor_w(data, q, v, a)
        info += W.T @ W
    _, sv, vt = np.linalg.svd(info)
    if sv.size == 0 or sv[0] <= 0:
        return np.zeros((0, robot.n_load_params))
    return vt[: int(np.sum(sv > rtol * sv[0]))]


def _set_segment_inertias(desc: RobotDescription, model: Any) -> None:
    """Every moving link's inertia := its Winter segment for the user's height and mass
    (`exo_rt.model.anthropometry.segments`), COM at com_axis × COM distance from the link's
    joint, I_yy = I_cg (the pitch axis), I_xx = I_yy and I_zz = I_yy / 4 (out of plane: the
    placeholders exo7_user.urdf used)."""
    import pinocchio as pin

    from . import anthropometry

    user = desc.user
    assert user is not None
    try:
        table = anthropometry.segments(user.height_m, user.mass_kg, where=f"{desc.where}: user")
    except anthropometry.AnthropometryError as exc:
        raise RobotDescriptionError(str(exc).replace(".height", ".height_m").replace(
            ".mass", ".mass_kg")) from None
    by_link = {s.link: (i, s) for i, s in enumerate(user.segments)}
    links: dict[int, str] = {}
    for fr in model.frames:  # a joint's first BODY frame is its child link (later: fixed children)
        if fr.type == pin.FrameType.BODY:
            links.setdefault(fr.parentJoint, fr.name)
    used = set()
    for jid in range(1, model.njoints):
        link = links.get(jid, model.names[jid])
        if link not in by_link:
            raise RobotDescriptionError(f"{desc.where}: user.segments: no segment for link "
                                        f"{link!r} (every moving link needs one)")
        i, s = by_link[link]
        used.add(link)
        if s.segment not in table:
            raise RobotDescriptionError(f"{desc.where}: user.segments[{i}].segment: unknown "
                                        f"segment {s.segment!r}; Winter's table has {sorted(table)}")
        seg = table[s.segment]
        com = np.array(s.com_axis) * seg.com
        iyy = seg.inertia_cg
        model.inertias[jid] = pin.Inertia(seg.mass, com, np.diag([iyy, iyy, iyy / 4.0]))
    extra = [s for s in by_link if s not in used]
    if extra:
        i = by_link[extra[0]][0]
        raise RobotDescriptionError(f"{desc.where}: user.segments[{i}].link: {extra[0]!r} is not "
                                    "moved by any joint (segments go on moving links)")
