"""ControlPipeline: one control period, Measurement → applied actuator setpoints.

    measurement (q, q̇ encoders; f cuffs; q0, q̇0, q̈0 user motion)
      → StateEstimator (filtered q̇, estimated q̈)
      → τ_applied: the torque that produced the measured q̈ (AppliedTorqueSettings; the
        safeguarded adaptive law's ε uses it, AdaptiveLaw docstring)
      → law.step(ControlInput) (eq. 3, 7 or 12 with its adaptation; desired τ)
      → setpoints_from_torques (τ_i / r_i(q_i), exo_rt.model.actuators)
      → CommandLimiter (finite, walls, limits, rate)
      → applied setpoints (and the desired ones beside them)

THE object the offline simulator (`exo_rt.sim.simulator`) and the real-time daemon both call every
cycle, so both run the same code. Pure (no I/O, no clock) and writes into preallocated buffers;
the `PipelineOutput` returned is owned by the pipeline and overwritten by the next step.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Protocol

import numpy as np

from exo_rt.control.estimation import (EstimatorSettings, StateEstimator, UserMotionFilter,
                                      UserMotionSettings)
from exo_rt.control.limits import CommandLimiter, LimitFlags, LimiterSettings
from exo_rt.control.types import ControlInput, ControlOutput, FloatArray
from exo_rt.model.actuators import MomentArms


class MeasurementLike(Protocol):
    """What a sensor sample must offer (plant_emulator's Measurement, or the daemon's decode)."""

    t: float
    q: FloatArray
    v: FloatArray
    f: FloatArray
    q0: FloatArray
    v0: FloatArray
    a0: FloatArray


@dataclass(frozen=True)
class AppliedTorqueSettings:
    """How the pipeline reconstructs ControlInput.tau_applied, the generalized torque behind the
    measured q̈ of this sample, from the setpoints it applied itself (no torque sensing).

    delay_samples: the q̈ of sample k is the backward difference of encoder rates that are
      `encoder_latency` samples old (1 on the project's drives, plant_emulator SensorConfig), so it
      was produced by the setpoints applied that many periods before the last one.
    drive_lag: pass the setpoints through each drive's nominal first-order lag
      (Actuator.bandwidth_hz; 30 Hz for the hip/knee cylinders = 5 periods) and take its mean
      over the period, y_mean = u + (y0 − u)(1 − e^{−ω dt})/(ω dt), instead of the setpoint.
    Measured on exo7-load-change (seed 0, 20 kg after 6 s, docs/tuning.md): the bias of
    j_l + h_g² m_l is +0.07 kg m² with the raw last setpoint (delay 0, no lag), −0.005..+0.07
    (−0.2..+2.8 %) with delay 1 and the lag.
    """

    delay_samples: int = 1
    drive_lag: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.delay_samples, int) and 0 <= self.delay_samples <= 16):
            raise ValueError("AppliedTorqueSettings.delay_samples: must be an int in [0, 16], "
                             f"got {self.delay_samples!r}")


@dataclass
class PipelineOutput:
    """One period's result. u_desired: the law's setpoints (N / Nm); u_applied: after the
    limiter; tau: the law's generalized torque; control: the law's ControlOutput; inp: the
    ControlInput the law saw (estimated q̇, q̈ included); flags: what the limiter changed."""

    t: float
    u_desired: FloatArray
    u_applied: FloatArray
    tau: FloatArray
    control: ControlOutput
    inp: ControlInput
    flags: LimitFlags


class ControlPipeline:
    """estimator → law → torque-to-setpoint → limiter (module docstring).

    law: any object with `dt`, `reset()` and `step(ControlInput) -> ControlOutput` (see
    `exo_rt.control.make_law`). The estimator and limiter run at the law's dt.
    """

    def __init__(self, robot: Any, law: Any, estimator: EstimatorSettings | None = None,
                 limiter: LimiterSettings | None = None,
                 user_motion: UserMotionSettings | None = None,
                 applied_torque: AppliedTorqueSettings | None = None,
                 compiled: bool | None = None):
        dt = getattr(law, "dt", None)
        if not (isinstance(dt, float) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"ControlPipeline: the law must have a finite dt > 0, got {dt!r}")
        self.robot = robot
        self.law = law
        self.dt = dt
        n, m = robot.nv, len(robot.link_names)
        self.n, self.m = n, m
        self.estimator = StateEstimator(n, dt, estimator)
        # None (or enabled=False): the IMU samples go to the law as measured.
        self.user_filter = (UserMotionFilter(n, dt, user_motion)
                            if user_motion is not None and user_motion.enabled else None)
        self.limiter = CommandLimiter(robot, dt, limiter)
        self._acts = tuple(robot.actuators)
        # r(q) is needed three times per cycle at the same q (τ_applied, τ → setpoints, walls):
        # computed once (exo_rt.model.actuators: τ = r u, u = τ / r).
        self._arms = MomentArms(self._acts)
        self._r = np.zeros(n)
        # The law's own staging rows when it offers them (no copies inside law.step); q0, q̇0,
        # q̈0 are rows 3..5 of that block, so the user-motion filter writes all three at once.
        if hasattr(law, "staging_input"):
            self._inp = law.staging_input()
            self._user = law.staging_block[3:6]
        else:
            self._user = np.zeros((3, n))
            self._inp = ControlInput(0.0, np.zeros(n), np.zeros(n), np.zeros(n), self._user[0],
                                     self._user[1], self._user[2], np.zeros(m))
        self._inp.tau_applied = np.zeros(n)
        at = applied_torque if applied_torque is not None else AppliedTorqueSettings()
        self.applied_torque = at
        om = np.array([2.0 * math.pi * a.bandwidth_hz for a in self._acts], dtype=np.float64)
        self._lag_keep = np.exp(-om * dt)                    # y⁺ = u + (y − u) e^{−ω dt}
        self._lag_mean = (1.0 - self._lag_keep) / (om * dt)  # mean of y − u over the period
        self._drive_y = np.zeros(n)                          # the drive model's state
        self._u_hist = np.zeros((at.delay_samples + 1, n))   # ring of per-period mean outputs
        self._u_pos = 0
        self._ytmp = np.zeros(n)
        self._u_desired = np.zeros(n)
        self._nan = np.full(n, np.nan)
        self.out = PipelineOutput(0.0, self._u_desired, self.limiter.applied, np.zeros(n),
                                  ControlOutput.zeros(n), self._inp, self.limiter.flags)
        self._engine: Any = None
        self._use_compiled(compiled)

    def _use_compiled(self, compiled: bool | None) -> None:
        """compiled=None: the numba path (exo_rt.control.compiled) when it is enabled and
        supports this law, else the generic numpy path; True: the numba path or ValueError;
        False: the generic path (the reference). Compiles or loads the kernels here, never in
        `step`."""
        if compiled is False:
            return
        from exo_rt.control.compiled import enabled
        if compiled is None and not enabled():
            return
        from exo_rt.control.compiled.engine import CompiledEngine, supports
        if supports(self):
            self._engine = CompiledEngine(self)
            self.reset()
        elif compiled:
            raise ValueError(f"ControlPipeline(compiled=True): no compiled path for the law "
                             f"{type(self.law).__name__} on robot {getattr(self.robot, 'name', '?')!r}")

    @property
    def compiled(self) -> bool:
        """Whether `step` runs the compiled kernels (exo_rt.control.compiled)."""
        return self._engine is not None

    def reset(self, u0: FloatArray | None = None) -> None:
        """Re-arm the estimator, the law (δ = 0, p̂ = p̂(0)) and the limiter (u_prev = u0)."""
        if self._engine is not None:
            self._engine.reset(u0)
            return
        self.estimator.reset()
        if self.user_filter is not None:
            self.user_filter.reset()
        self.law.reset()
        self.limiter.reset(u0)
        # The drives are taken to be settled at u0 (how the simulator and the daemon arm them).
        self._drive_y[:] = self.limiter.applied
        self._u_hist[:] = self.limiter.applied
        self._u_pos = 0

    def arm(self, meas: MeasurementLike, u0: FloatArray | None = None) -> None:
        """Re-arm (as `reset`) with the desired motion starting at the measured state, so the
        robot is held where it is and brought to its user by the impedance (issue: "re-arming
        starts from the measured state, with no jump")."""
        if self._engine is not None:
            self._engine.arm(meas, u0)
            return
        self.reset(u0)
        self.law.arm_from(meas.q, meas.v, meas.q0, meas.v0)

    def _advance_applied(self, periods: int = 1) -> FloatArray:
        """Push the period(s) that just ended (setpoints = limiter.applied, held over all
        `periods` of them) and return the mean setpoint/drive output `delay_samples` periods
        before the last one (AppliedTorqueSettings)."""
        u = self.limiter.applied
        y = self._ytmp
        k = self._u_hist.shape[0]
        for _ in range(periods):
            if self.applied_torque.drive_lag:
                np.subtract(self._drive_y, u, out=y)           # y0 − u
                row = self._u_hist[self._u_pos]
                np.multiply(y, self._lag_mean, out=row)
                row += u                                      # mean over the period
                y *= self._lag_keep
                np.add(u, y, out=self._drive_y)               # state at the period's end
            else:
                self._u_hist[self._u_pos] = u
            self._u_pos = (self._u_pos + 1) % k
        return self._u_hist[self._u_pos]                  # the oldest: delay_samples before

    def step(self, meas: MeasurementLike, elapsed_periods: int = 1,
             fresh: bool = True) -> PipelineOutput:
        """One control period for the sample `meas` (module docstring).

        elapsed_periods (>= 1): control periods since the previous sample (late feedback: > 1).
        The impedance model (eq. 5, exact discretisation over elapsed_periods·dt with the last f
        held), the estimators and the applied-torque drive model integrate over that time; the
        limiter's rate limit stays per call (the conservative side: the drives held the last
        setpoint meanwhile).
        fresh: False for a stale or incomplete sample: τ is still computed (with the held p̂),
        but the adaptation is not stepped on it (p̂, covariance and its filters untouched).
        """
        k = elapsed_periods
        if k.__class__ is not int or k < 1:
            k = _periods(k)
        if self._engine is not None:
            return self._engine.step(meas, k, fresh is True or bool(fresh))
        inp, o = self._inp, self.out
        inp.elapsed_periods = k
        inp.fresh = bool(fresh)
        v_est, a_est = self.estimator.step(meas.q, meas.v, k)
        inp.t = float(meas.t)
        inp.q[...] = meas.q
        inp.v[...] = v_est
        inp.a[...] = a_est
        if self.user_filter is None:
            inp.q0[...] = meas.q0
            inp.v0[...] = meas.v0
            inp.a0[...] = meas.a0
        else:
            self.user_filter.step(meas.q0, meas.v0, meas.a0, self._user, k)
        inp.f[...] = meas.f
        r = self._arms.compute(inp.q, self._r)
        # The limiter still holds the setpoints applied over the period that just ended (after
        # reset: u0, what the actuators were started at).
        np.multiply(r, self._advance_applied(k), out=inp.tau_applied)  # τ = r(q) u
        # The previous command's flags (a few Python bools beat a numpy reduction).
        inp.adapt_hold = True in self.limiter.flags.saturated.tolist()
        ctrl = self.law.step(inp)
        tau = ctrl.tau
        # A finite sum means a finite τ (NaN/inf propagate); otherwise the per-entry test decides.
        if math.isfinite(sum(tau.tolist())) or np.all(np.isfinite(tau)):
            np.divide(tau, r, out=self._u_desired)                   # u = τ / r(q)
        else:
            # The limiter decides what a non-finite request becomes; keep it visible as NaN.
            self._u_desired[:] = self._nan
        self.limiter.step(inp.q, inp.v, self._u_desired, r)
        o.t = inp.t
        o.tau = tau
        o.control = ctrl
        return o


def _periods(k: Any) -> int:
    """elapsed_periods as an int >= 1 (ValueError otherwise; numpy integers accepted)."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"ControlPipeline.step: elapsed_periods must be an int >= 1, got {k!r}")
    return int(k)
