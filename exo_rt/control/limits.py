"""CommandLimiter: the last line between a law and the actuators.

Per actuator, every control period, in this order (desired setpoints u_d in N or Nm):

1. finiteness: a non-finite u_d (a diverged law, e.g. Lu-Meng at a singular M̂, paper fig. 14)
   is replaced by the previous applied setpoint decayed toward zero (`nonfinite_decay` per
   step), never passed on;
2. soft joint-limit walls: within `wall_margin` of a joint limit a one-sided spring-damper
   setpoint pushing back into the range is added, τ_w = −k_w (q − q_inner) − c_w q̇ (only the
   pushing part), mapped to the actuator's unit through its moment arm r(q);
3. setpoint limit: |u| ≤ limit · limit_scale;
4. rate limit: |u − u_prev| ≤ rate_limit · rate_scale · dt.

`step` returns the applied (clamped) setpoints beside the desired ones and per-actuator flags
of what was limited. Pure and allocation-free per step (preallocated buffers).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import numpy as np

from exo_rt.model.actuators import moment_arms
from exo_rt.control.types import FloatArray


@dataclass(frozen=True)
class LimiterSettings:
    """limit_scale, rate_scale: fractions of each actuator's limit and rate_limit.
    wall_margin: rad (m for prismatic joints) inside each joint limit where the wall starts;
    wall_stiffness (Nm/rad), wall_damping (Nm s/rad): the wall in joint torque.
    nonfinite_decay: factor per step applied to the held setpoint after a non-finite command."""

    limit_scale: float = 1.0
    rate_scale: float = 1.0
    wall_margin: float = math.radians(1.5)
    wall_stiffness: float = 2000.0
    wall_damping: float = 20.0
    nonfinite_decay: float = 0.9

    def __post_init__(self) -> None:
        w = "LimiterSettings"
        for name in ("limit_scale", "rate_scale"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"{w}.{name}: must be finite and > 0, got {val!r}")
        for name in ("wall_margin", "wall_stiffness", "wall_damping"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val >= 0):
                raise ValueError(f"{w}.{name}: must be finite and >= 0, got {val!r}")
        if not (0.0 <= self.nonfinite_decay <= 1.0):
            raise ValueError(f"{w}.nonfinite_decay: must be in [0, 1], got {self.nonfinite_decay!r}")


@dataclass
class LimitFlags:
    """Per-actuator booleans of the last step (arrays reused every step)."""

    nonfinite: np.ndarray
    wall: np.ndarray
    saturated: np.ndarray
    rate_limited: np.ndarray
    block: np.ndarray | None = None  # the four as rows of one (4, n) array (compiled path)

    def any(self) -> bool:
        if self.block is not None:
            return bool(np.logical_or.reduce(self.block, axis=None))
        return bool(self.nonfinite.any() or self.wall.any() or self.saturated.any()
                    or self.rate_limited.any())


class CommandLimiter:
    """Clamps desired setpoints to what the actuators and joints may get (module docstring)."""

    def __init__(self, robot: Any, dt: float, settings: LimiterSettings | None = None):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"CommandLimiter: dt must be finite and > 0, got {dt!r}")
        self.settings = s = settings if settings is not None else LimiterSettings()
        self.actuators = tuple(robot.actuators)
        n = len(self.actuators)
        if n != robot.nv:
            raise ValueError(f"CommandLimiter: {n} actuators for {robot.nv} joints")
        self.n = n
        self.dt = float(dt)
        self.limit = np.array([a.limit for a in self.actuators]) * s.limit_scale
        self.max_step = np.array([a.rate_limit for a in self.actuators]) * s.rate_scale * self.dt
        limits = np.asarray(robot.joint_limits, dtype=np.float64)
        span = limits[:, 1] - limits[:, 0]
        if np.any(2.0 * s.wall_margin >= span):
            raise ValueError(f"LimiterSettings.wall_margin: {s.wall_margin} leaves no free range "
                             f"for joint spans {span.tolist()}")
        self.inner_lo = limits[:, 0] + s.wall_margin
        self.inner_hi = limits[:, 1] - s.wall_margin
        self.applied = np.zeros(n)
        self.desired = np.zeros(n)
        self.wall_torque = np.zeros(n)
        self.flags = LimitFlags(*(np.zeros(n, dtype=bool) for _ in range(4)))
        self._r = np.zeros(n)
        self._pen = np.zeros(n)
        self._tmp = np.zeros(n)
        self._lo = np.zeros(n)
        self._hi = np.zeros(n)
        self._neg_limit = -self.limit
        self._over = np.zeros(n, dtype=bool)
        self._in_lo = np.zeros(n, dtype=bool)
        self._in_hi = np.zeros(n, dtype=bool)
        # Whether the nonfinite / wall outputs may hold anything but False / 0 (so the common
        # all-clear step skips refilling them).
        self._nonfinite_dirty = False
        self._wall_dirty = True
        self._shape = (n,)
        self._applied_finite = True  # lo, hi of the rate window are finite (the fast path's need)

    def reset(self, u0: FloatArray | None = None) -> None:
        """Previous applied setpoint := u0 (default 0), the rate limit's starting point."""
        if u0 is None:
            self.applied.fill(0.0)
        else:
            u = np.asarray(u0, dtype=np.float64)
            if u.shape != (self.n,) or not np.all(np.isfinite(u)):
                raise ValueError(f"CommandLimiter.reset: u0 must be {self.n} finite numbers")
            np.clip(u, -self.limit, self.limit, out=self.applied)
        self._applied_finite = True  # zeros, or u0 checked finite
        for arr in (self.flags.nonfinite, self.flags.wall, self.flags.saturated,
                    self.flags.rate_limited):
            arr.fill(False)
        self._nonfinite_dirty = False

    def step(self, q: FloatArray, v: FloatArray, u_desired: FloatArray,
             r: FloatArray | None = None) -> FloatArray:
        """Applied setpoints (view of `self.applied`) for desired u_desired at joint state q, v.

        r: the moment arms r(q) if the caller already has them (ControlPipeline computes them
        once per cycle); only needed, and otherwise computed, when a joint is inside a wall.
        """
        if (type(u_desired) is np.ndarray and u_desired.shape == self._shape
                and self._applied_finite and math.isfinite(sum(u_desired.tolist()))
                and self._inside(q)):
            return self._step_clear(u_desired)
        return self._step_general(q, v, u_desired, r)

    def _step_clear(self, u_desired: FloatArray) -> FloatArray:
        """`_step_general` when u_desired, the previous applied setpoint and q are finite and no
        joint is inside a wall: u = u_desired, and a clamp of a finite value changes it exactly
        when it lies outside the bounds, so each flag is "its clamp changed the value"."""
        fl, u, applied = self.flags, self.desired, self.applied
        if self._nonfinite_dirty:
            fl.nonfinite.fill(False)
            self._nonfinite_dirty = False
        if self._wall_dirty:
            fl.wall.fill(False)
            self.wall_torque.fill(0.0)
            self._wall_dirty = False
        # minimum(maximum(.)) is np.clip's own definition, without its Python-level wrapper.
        np.maximum(u_desired, self._neg_limit, out=u)
        np.minimum(u, self.limit, out=u)
        np.not_equal(u, u_desired, out=fl.saturated)      # |u| > limit
        lo, hi = self._lo, self._hi
        np.subtract(applied, self.max_step, out=lo)
        np.add(applied, self.max_step, out=hi)
        np.maximum(u, lo, out=applied)
        np.minimum(applied, hi, out=applied)
        np.not_equal(applied, u, out=fl.rate_limited)     # u < lo or u > hi
        return applied

    def _step_general(self, q: FloatArray, v: FloatArray, u_desired: FloatArray,
                      r: FloatArray | None) -> FloatArray:
        """The four stages of the module docstring for any input."""
        fl, u = self.flags, self.desired
        u[...] = u_desired
        # A finite sum means every entry is finite (NaN/inf propagate): a sum of the few Python
        # floats instead of the per-entry test in the common case; else the per-entry path.
        if math.isfinite(sum(u.tolist())):
            if self._nonfinite_dirty:
                fl.nonfinite.fill(False)
                self._nonfinite_dirty = False
        else:
            np.isfinite(u, out=fl.nonfinite)
            np.logical_not(fl.nonfinite, out=fl.nonfinite)
            np.multiply(self.applied, self.settings.nonfinite_decay, out=self._tmp)
            np.copyto(u, self._tmp, where=fl.nonfinite)
            self._nonfinite_dirty = True
        self._walls(q, v, u, r)
        np.greater(np.abs(u, out=self._tmp), self.limit, out=fl.saturated)
        np.maximum(u, self._neg_limit, out=u)
        np.minimum(u, self.limit, out=u)
        # Rate limit around the previous applied setpoint.
        lo, hi = self._lo, self._hi
        np.subtract(self.applied, self.max_step, out=lo)
        np.add(self.applied, self.max_step, out=hi)
        np.less(u, lo, out=fl.rate_limited)
        np.greater(u, hi, out=self._over)
        np.logical_or(fl.rate_limited, self._over, out=fl.rate_limited)
        np.maximum(u, lo, out=self.applied)
        np.minimum(self.applied, hi, out=self.applied)
        self._applied_finite = math.isfinite(sum(self.applied.tolist()))
        return self.applied

    def _inside(self, q: FloatArray) -> bool:
        """inner_lo <= q <= inner_hi for every joint (False for a NaN q)."""
        np.greater_equal(q, self.inner_lo, out=self._in_lo)
        np.less_equal(q, self.inner_hi, out=self._in_hi)
        np.logical_and(self._in_lo, self._in_hi, out=self._in_lo)
        return all(self._in_lo.tolist())

    def _walls(self, q: FloatArray, v: FloatArray, u: FloatArray, r: FloatArray | None) -> None:
        """Add the one-sided wall setpoint where a joint is inside its margin (flag `wall`)."""
        # pen (below) is 0 for every joint exactly when inner_lo <= q <= inner_hi (x − y = 0 only
        # for x = y); a NaN q fails the test and takes the full computation, as before.
        if self._inside(q):
            if self._wall_dirty:
                self.flags.wall.fill(False)
                self.wall_torque.fill(0.0)
                self._wall_dirty = False
            return
        self._wall_dirty = True
        pen, tw, s = self._pen, self.wall_torque, self.settings
        # pen > 0 below the lower inner bound, < 0 above the upper one, 0 between.
        np.subtract(self.inner_lo, q, out=pen)
        np.maximum(pen, 0.0, out=pen)
        np.subtract(self.inner_hi, q, out=self._tmp)
        np.minimum(self._tmp, 0.0, out=self._tmp)
        pen += self._tmp
        np.not_equal(pen, 0.0, out=self.flags.wall)
        if not self.flags.wall.any():
            tw.fill(0.0)
            return
        np.multiply(pen, s.wall_stiffness, out=tw)
        np.multiply(v, s.wall_damping, out=self._tmp)
        tw -= self._tmp
        # Only push back into the range: never pull the joint toward the limit.
        np.copyto(tw, np.where(pen > 0, np.maximum(tw, 0.0), np.minimum(tw, 0.0)))
        tw *= self.flags.wall
        if r is None:
            r = moment_arms(self.actuators, q, self._r)
        np.divide(tw, r, out=self._tmp)
        u += self._tmp

