"""The daemon's own safety layer, after the ControlPipeline's CommandLimiter.

* ``SetpointGate.check(u)``: the last check right before encoding, on whatever is about to be
  sent (controller, safe output or zero): a non-finite value becomes 0, a value beyond the
  actuator's limit (× ``limits.limit_scale``, the config's ``limits.fraction``) or the DBC signal's range is clamped; both counted.
  It is the one place the "never send outside the limits" rule is enforced, independent of what
  computed the setpoint.
* ``joint_limit_violated(q)``: a joint past its URDF limit by more than the margin is a fault.
* ``SafeOutput``: the configured safe state, started from the last applied setpoints: a linear
  ramp to zero over ``ramp_cycles``, or damping only (τ = −D q̇) for ``damping_cycles``.

All per-cycle functions write into preallocated arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from exo_rt.control.limits import LimiterSettings
from exo_rt.loop.config import SafeStateSettings
from exo_rt.model.actuators import setpoints_from_torques


@dataclass
class GateCounters:
    nonfinite: int = 0
    clamped: int = 0


class SetpointGate:
    def __init__(self, robot: Any, limits: LimiterSettings, dbc_range: Sequence[float] | None = None,
                 joint_limit_margin: float = 0.05) -> None:
        acts = robot.actuators
        u_max = np.array([a.limit * limits.limit_scale for a in acts])
        if dbc_range is not None:
            u_max = np.minimum(u_max, np.asarray(dbc_range, dtype=np.float64))
        self.u_max = u_max
        self.counters = GateCounters()
        lim = np.asarray(robot.joint_limits, dtype=np.float64)
        self.fault_lo = lim[:, 0] - joint_limit_margin
        self.fault_hi = lim[:, 1] + joint_limit_margin
        n = len(acts)
        self._ok = np.zeros(n, dtype=bool)
        self._abs = np.zeros(n)
        self._u_max = tuple(float(x) for x in u_max)
        self._lim = tuple(zip(self.fault_lo.tolist(), self.fault_hi.tolist()))

    def check(self, u: np.ndarray) -> bool:
        """Fix ``u`` in place; True if it already was finite and within ±u_max."""
        # the usual case in plain floats: a handful of numpy calls on 7 values cost more
        # (NaN fails every comparison, so it takes the numpy path below)
        if all(-m <= x <= m for x, m in zip(u.tolist(), self._u_max)):
            return True
        ok = True
        np.isfinite(u, out=self._ok)
        if not self._ok.all():
            np.copyto(u, 0.0, where=~self._ok)
            self.counters.nonfinite += 1
            ok = False
        np.abs(u, out=self._abs)
        if np.any(self._abs > self.u_max):
            np.clip(u, -self.u_max, self.u_max, out=u)
            self.counters.clamped += 1
            ok = False
        return ok

    def joint_limit_violated(self, q: np.ndarray) -> bool:
        """Past a limit by more than the margin (NaN is the sensor check's, not a limit)."""
        return any(x < lo or x > hi for x, (lo, hi) in zip(q.tolist(), self._lim))


class SafeOutput:
    def __init__(self, robot: Any, settings: SafeStateSettings) -> None:
        self.acts = tuple(robot.actuators)
        self.mode = settings.mode
        self.cycles = settings.ramp_cycles if settings.mode == "ramp" else settings.damping_cycles
        self.damping = settings.damping
        n = len(self.acts)
        self._u0 = np.zeros(n)
        self._tau = np.zeros(n)
        self._q = np.zeros(n)

    def start(self, u_applied: np.ndarray) -> None:
        np.copyto(self._u0, u_applied)
        np.nan_to_num(self._u0, copy=False, nan=0.0, posinf=0.0, neginf=0.0)

    def step(self, k: int, q: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:
        """Setpoints of safe cycle ``k`` (0-based); the ramp reaches 0 at k = cycles − 1."""
        if self.mode == "ramp":
            np.multiply(self._u0, max(0.0, 1.0 - (k + 1) / self.cycles), out=out)
            return
        np.multiply(v, -self.damping, out=self._tau)
        np.nan_to_num(self._tau, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
        np.copyto(self._q, q)
        np.nan_to_num(self._q, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
        setpoints_from_torques(self.acts, self._q, self._tau, out)
