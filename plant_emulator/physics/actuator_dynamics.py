"""Actuator dynamics: from a commanded setpoint to the force/torque the actuator delivers.

Per actuator (units of its setpoint: N for a hydraulic cylinder, Nm for a torque motor):

1. the setpoint is clamped to ±limit (the drive refuses more);
2. a first-order lag at the drive bandwidth, y' = ω_bw (u − y), ω_bw = 2π f_bw, discretised
   exactly for a held u over a substep h: y⁺ = u + (y − u) e^{−ω_bw h};
3. the change per substep is limited to rate_limit · h (valve / current slew);
4. the joint torque is τ = r(q) y (r = 1 for motors), `exo_rt.model.actuators`.

The order lag → rate limit is the usual drive model: the rate limit only bites on large steps,
where the lag alone would demand more slew than the valve delivers.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from exo_rt.model.actuators import Actuator

FloatArray = NDArray[np.float64]

__all__ = ["ActuatorDynamics"]


class ActuatorDynamics:
    """State y (n,) of every actuator's output in its setpoint unit; preallocated, no I/O."""

    def __init__(self, actuators: Sequence[Actuator]) -> None:
        acts = tuple(actuators)
        if not acts:
            raise ValueError("ActuatorDynamics: needs at least one actuator")
        self.actuators = acts
        self.n = len(acts)
        self.limit = np.array([a.limit for a in acts], dtype=np.float64)
        self._neg_limit = -self.limit
        self.rate_limit = np.array([a.rate_limit for a in acts], dtype=np.float64)
        self.omega = np.array([2.0 * math.pi * a.bandwidth_hz for a in acts], dtype=np.float64)
        self.is_cylinder = np.array([a.kind == "cylinder" for a in acts], dtype=bool)
        self.y = np.zeros(self.n)  # delivered output (N or Nm)
        self.u = np.zeros(self.n)  # clamped, held setpoint
        self.r = np.ones(self.n)  # moment arms at the last `update_moment_arms`
        self._h = math.nan  # NaN never equals h: the first call validates and sets up
        self._gain = np.zeros(self.n)  # 1 − e^{−ω h}
        self._max_step = np.zeros(self.n)
        self._dy = np.zeros(self.n)
        self._abs = np.zeros(self.n)
        self._within = np.zeros(self.n, dtype=bool)
        self._hS = (math.nan, 0)
        self._E = np.zeros((0, self.n))
        self._cyl_idx = tuple(int(i) for i in np.flatnonzero(self.is_cylinder))

    def reset(self, y0: FloatArray | None = None) -> None:
        """Outputs to y0 (default 0) and the held setpoint to the same value (no transient)."""
        if y0 is None:
            self.y.fill(0.0)
        else:
            self._check(y0, "y0")
            np.clip(y0, -self.limit, self.limit, out=self.y)
        self.u[:] = self.y

    def set_setpoint(self, u: FloatArray) -> FloatArray:
        """Clamp and hold the commanded setpoints; returns the held (clamped) setpoints."""
        self._check(u, "setpoint")
        # = np.clip(u, -limit, limit) for the finite u _check lets through, minus clip's wrapper
        np.maximum(u, self._neg_limit, out=self.u)
        np.minimum(self.u, self.limit, out=self.u)
        return self.u

    def advance(self, h: float) -> None:
        """Advance the outputs by one substep h with the held setpoint."""
        self.advance_setup(h)
        dy = self._dy
        np.subtract(self.u, self.y, out=dy)
        dy *= self._gain
        np.minimum(dy, self._max_step, out=dy)
        np.maximum(dy, -self._max_step, out=dy)
        self.y += dy

    def advance_many(self, h: float, Y: FloatArray) -> FloatArray:
        """Advance S = len(Y) substeps of h with the held setpoint; Y[s] = output after substep s.

        Under the pure lag |u − y| only shrinks, so the largest per-substep change is the first
        one: if that respects the rate limit, every substep does, and the exact solution
        y_s = u − e^{−ω h (s+1)} (u − y) fills all rows in two array operations.
        """
        S = Y.shape[0]
        if (h, S) != self._hS:
            self.advance_setup(h)
            s = np.arange(1, S + 1, dtype=np.float64)[:, None]
            self._E = np.exp(-self.omega[None, :] * h * s)
            self._hS = (h, S)
        dy = self._dy
        np.subtract(self.u, self.y, out=dy)
        np.abs(dy, out=self._abs)
        self._abs *= self._gain
        np.less_equal(self._abs, self._max_step, out=self._within)
        if np.logical_and.reduce(self._within):  # = np.all(...), without its wrapper
            np.multiply(self._E, dy, out=Y)
            np.subtract(self.u, Y, out=Y)
            self.y[:] = Y[S - 1]
            return Y
        for k in range(S):  # rate-limited: substep by substep
            self.advance(h)
            Y[k] = self.y
        return Y

    def advance_setup(self, h: float) -> None:
        if h != self._h:
            if not (math.isfinite(h) and h > 0.0):
                raise ValueError(f"ActuatorDynamics.advance: substep must be finite and > 0, got {h}")
            np.multiply(self.omega, -h, out=self._gain)
            np.exp(self._gain, out=self._gain)
            np.subtract(1.0, self._gain, out=self._gain)
            np.multiply(self.rate_limit, h, out=self._max_step)
            self._h = h

    def update_moment_arms(self, q: FloatArray) -> FloatArray:
        """r(q) for every actuator (1 for motors) from the attachment geometry."""
        acts, r = self.actuators, self.r
        # Scalar geometry for the few cylinders beats the vectorised helper's temporaries here.
        for i in self._cyl_idx:
            r[i] = acts[i].moment_arm(float(q[i]))
        return r

    def joint_torque(self, out: FloatArray) -> FloatArray:
        """τ = r y with the moment arms of the last `update_moment_arms`."""
        np.multiply(self.r, self.y, out=out)
        return out

    def _check(self, x: FloatArray, what: str) -> None:
        if np.shape(x) != (self.n,):
            raise ValueError(f"ActuatorDynamics: {what} must have shape ({self.n},), got {np.shape(x)}")
        # A finite sum proves every entry finite (NaN/inf propagate); only then skip the
        # elementwise test, which stays the authority (e.g. when huge finite entries overflow).
        if type(x) is np.ndarray and math.isfinite(np.add.reduce(x)):
            return
        if not np.all(np.isfinite(x)):
            bad = [self.actuators[i].name for i in np.flatnonzero(~np.isfinite(x))]
            raise ValueError(f"ActuatorDynamics: {what} is not finite for actuator(s) {bad}")
