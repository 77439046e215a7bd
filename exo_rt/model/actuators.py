"""Actuators: hydraulic cylinders (setpoint in N) and torque motors (setpoint in Nm).

A cylinder joins a point ``a`` on the parent link to a point ``b`` on the child link, both in the
sagittal (x, z) plane of the joint frame, the joint turning about +y. At joint angle q the child
point sits at ``R_y(q) b`` in the parent's joint frame, so

    L(q) = |R_y(q) b - a|,      r(q) = dL/dq = (x' a_z - z' a_x) / L,   (x', z') = R_y(q) b

and by virtual work the generalized torque of a cylinder force F (positive = extending) is
tau = r(q) F. A motor acts directly: r = 1, tau = u. The paper (section 4) drives hips and knees
with double-acting hydraulic cylinders and the ankles with torque actuators; the exo7 torso motor
is the project's addition (the paper's 7th coordinate needs an actuator).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Literal, Sequence

import numpy as np

ActuatorKind = Literal["cylinder", "motor"]


@dataclass(frozen=True)
class Actuator:
    """One joint actuator. Units: ``limit`` in N (cylinder) or Nm (motor), ``rate_limit`` in that
    unit per second, ``bandwidth_hz`` the first-order bandwidth of the drive.

    ``parent_point``/``child_point`` are the cylinder's attachment points (x, z) in metres in the
    joint frame of the parent link and of the child link; ignored for motors.

    ``gear_ratio`` (motors): joint turns per motor turn, N. The setpoint, limits and rate limit
    are at the JOINT (Nm, r = 1, as for every motor); a drive that takes and reports motor-side
    quantities (ODrive CAN Simple: Set_Input_Torque in Nm, encoder estimates in turns) is sent
    u / N and its turns are q N / 2π (the bus side, `motor_torque`, `motor_turns`).
    """

    name: str
    joint: str
    kind: ActuatorKind
    limit: float
    rate_limit: float
    bandwidth_hz: float
    parent_point: tuple[float, float] = (0.0, 0.0)
    child_point: tuple[float, float] = (0.0, 0.0)
    gear_ratio: float = 1.0
    _geom: tuple[float, float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        where = f"actuator {self.name!r} (joint {self.joint!r})"
        if self.kind not in ("cylinder", "motor"):
            raise ValueError(f"{where}: kind must be 'cylinder' or 'motor', got {self.kind!r}")
        for attr in ("limit", "rate_limit", "bandwidth_hz"):
            value = getattr(self, attr)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{where}: {attr} must be a finite number > 0, got {value!r}")
        g = self.gear_ratio
        if not (isinstance(g, (int, float)) and not isinstance(g, bool) and math.isfinite(g)
                and g > 0):
            raise ValueError(f"{where}: gear_ratio must be a finite number > 0, got {g!r}")
        if self.kind == "cylinder" and g != 1.0:
            raise ValueError(f"{where}: only motors have a gear ratio, got {g!r}")
        object.__setattr__(self, "gear_ratio", float(g))
        a = tuple(float(x) for x in self.parent_point)
        b = tuple(float(x) for x in self.child_point)
        if len(a) != 2 or len(b) != 2:
            raise ValueError(f"{where}: attachment points must be (x, z) pairs")
        if self.kind == "cylinder":
            if math.hypot(*a) == 0.0 or math.hypot(*b) == 0.0:
                raise ValueError(f"{where}: a cylinder attachment point lies on the joint axis "
                                 "(no moment arm)")
        object.__setattr__(self, "parent_point", a)
        object.__setattr__(self, "child_point", b)
        object.__setattr__(self, "_geom", (a[0], a[1], b[0], b[1]))

    @property
    def unit(self) -> str:
        return "N" if self.kind == "cylinder" else "Nm"

    def motor_torque(self, u: float) -> float:
        """Motor-side torque (Nm) of a joint torque setpoint u: u / gear_ratio (motors)."""
        return u / self.gear_ratio

    def motor_turns(self, q_joint: float) -> float:
        """Motor turns of a joint angle (rad): q N / 2π (motors)."""
        return q_joint * self.gear_ratio / (2.0 * math.pi)

    def length(self, q_joint: float) -> float:
        """Cylinder length L(q) in m (motors: 0)."""
        if self.kind == "motor":
            return 0.0
        ax, az, bx, bz = self._geom
        c, s = math.cos(q_joint), math.sin(q_joint)
        return math.hypot(c * bx + s * bz - ax, -s * bx + c * bz - az)

    def moment_arm(self, q_joint: float) -> float:
        """r(q) = dL/dq in m for a cylinder; 1.0 for a motor."""
        if self.kind == "motor":
            return 1.0
        ax, az, bx, bz = self._geom
        c, s = math.cos(q_joint), math.sin(q_joint)
        x, z = c * bx + s * bz, -s * bx + c * bz
        return (x * az - z * ax) / math.hypot(x - ax, z - az)

    def torque_from_setpoint(self, q_joint: float, u: float) -> float:
        return self.moment_arm(q_joint) * u

    def setpoint_from_torque(self, q_joint: float, tau: float) -> float:
        # r never vanishes inside the joint range for the shipped geometry (tests check it).
        return tau / self.moment_arm(q_joint)


@lru_cache(maxsize=32)
def _arrays(acts: tuple[Actuator, ...]) -> tuple[np.ndarray, ...]:
    """Geometry of an actuator tuple as arrays, cached so vectorised calls do not rebuild them."""
    g = np.array([a._geom for a in acts], dtype=np.float64).reshape(len(acts), 4)
    is_motor = np.array([a.kind == "motor" for a in acts], dtype=bool)
    g[is_motor] = (0.0, 0.0, 1.0, 0.0)  # placeholder so the arithmetic stays finite
    for arr in (g, is_motor):
        arr.setflags(write=False)
    return g[:, 0].copy(), g[:, 1].copy(), g[:, 2].copy(), g[:, 3].copy(), is_motor


def moment_arms(acts: Sequence[Actuator], q: np.ndarray, out: np.ndarray) -> np.ndarray:
    """r_i(q_i) for every actuator into ``out`` (n,). Motors give 1."""
    acts_t = acts if isinstance(acts, tuple) else tuple(acts)
    ax, az, bx, bz, is_motor = _arrays(acts_t)
    _check(acts_t, q, out, "q")
    c, s = np.cos(q), np.sin(q)
    x = c * bx + s * bz
    z = c * bz - s * bx
    np.divide(x * az - z * ax, np.hypot(x - ax, z - az), out=out)
    out[is_motor] = 1.0
    return out


class MomentArms:
    """r_i(q_i) of one actuator tuple, the per-cycle form of `moment_arms`: the geometry is laid
    out once and every intermediate has its buffer, so a call is ~11 ufuncs and no allocation.

    Same arithmetic as `moment_arms`, bit for bit (tests/test_hot_paths.py): x and z, and the two
    products of the numerator, are computed as the two rows of one (2, n) operation, using
    a − b = a + (−b) exactly. Owns its buffers: one instance per user (not thread-safe).
    """

    def __init__(self, acts: Sequence[Actuator]) -> None:
        acts_t = tuple(acts)
        ax, az, bx, bz, is_motor = _arrays(acts_t)
        n = len(acts_t)
        self.n = n
        self._shape = (n,)
        self._b = np.array([bx, bz])           # rows: c·b → [c bx; c bz]
        self._b_rot = np.array([bz, -bx])      # rows: s·b_rot → [s bz; −s bx]
        self._lever = np.array([az, -ax])      # rows: [x az; −z ax]
        self._a = np.array([ax, az])
        self._motors = np.flatnonzero(is_motor)  # an index array: the cheapest masked write
        self._c, self._s = np.zeros(n), np.zeros(n)
        self._xz, self._t = np.zeros((2, n)), np.zeros((2, n))
        self._num, self._len = np.zeros(n), np.zeros(n)

    def compute(self, q: np.ndarray, out: np.ndarray) -> np.ndarray:
        """r(q) into ``out`` (n,) and return it; motors give 1."""
        if not (type(q) is np.ndarray and q.shape == self._shape and out.shape == self._shape):
            raise ValueError(f"MomentArms: q and out must have shape ({self.n},), got "
                             f"{np.shape(q)} and {np.shape(out)}")
        c, s, xz, t = self._c, self._s, self._xz, self._t
        np.cos(q, out=c)
        np.sin(q, out=s)
        np.multiply(c, self._b, out=xz)
        np.multiply(s, self._b_rot, out=t)
        xz += t                                  # [x; z] = [c bx + s bz; c bz − s bx]
        np.multiply(xz, self._lever, out=t)
        np.add(t[0], t[1], out=self._num)        # x az − z ax
        np.subtract(xz, self._a, out=t)          # [x − ax; z − az]
        np.hypot(t[0], t[1], out=self._len)
        np.divide(self._num, self._len, out=out)
        if self._motors.size:
            out[self._motors] = 1.0
        return out


def torques_from_setpoints(acts: Sequence[Actuator], q: np.ndarray, u: np.ndarray,
                           out: np.ndarray) -> np.ndarray:
    """tau_i = r_i(q_i) u_i into ``out`` (n,)."""
    moment_arms(acts, q, out)
    _check(acts, u, out, "u")
    out *= u
    return out


def setpoints_from_torques(acts: Sequence[Actuator], q: np.ndarray, tau: np.ndarray,
                           out: np.ndarray) -> np.ndarray:
    """u_i = tau_i / r_i(q_i) into ``out`` (n,) (N for cylinders, Nm for motors)."""
    moment_arms(acts, q, out)
    _check(acts, tau, out, "tau")
    np.divide(tau, out, out=out)
    return out


def _check(acts: Sequence[Actuator], x: np.ndarray, out: np.ndarray, name: str) -> None:
    n = len(acts)
    if np.shape(x) != (n,):
        raise ValueError(f"{name} must have shape ({n},) for {n} actuators, got {np.shape(x)}")
    if np.shape(out) != (n,):
        raise ValueError(f"out must have shape ({n},) for {n} actuators, got {np.shape(out)}")
