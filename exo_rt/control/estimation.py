"""State estimation: robot joint velocity and acceleration from encoder samples, and the
measured user motion (q0, q̇0, q̈0) from the segment IMUs.

The adaptive laws need q̈ (eq. 18's ë = q̈ − q̈_d and the regressor W(q, q̇, q̈) of section 3),
which no sensor measures. The estimator passes the drive's velocity (or a backward difference of
the encoder angle when a drive reports none) through a second-order low-pass state-variable
filter

    ÿ + 2ζω ẏ + ω² y = ω² u,      u = measured q̇,

whose states are the filtered velocity y and the filtered acceleration ẏ (a differentiator that
never differentiates noise numerically). Discretised exactly (zero-order hold) at the loop rate
with `exo_rt.control.filters.SecondOrderBank`; the sample is fed first and the state read after,
so the output uses the newest sample.

Why it matters (derived for the project, NOTES.md "Adaptive impedance control"): with an
estimated q̈ the adaptation error obeys ε − W(q̈_est) p̃ = M (q̈_est − q̈_true) − B Δf, so estimator
lag and noise enter the least squares directly. A pure lag at one frequency is orthogonal to the
regressor columns (q̈ and sin θ) and does not bias p̂; broadband noise attenuates the j_l + h_g² m_l
estimate (errors in variables). The default cut-off (40 Hz, ζ = 0.7, group delay ≈ 5.6 ms) is
the compromise measured in `exo-rt paper` (docs in summary.md).

Mode "difference" (the project's default, measured in docs/tuning.md): the drive's q̇ unfiltered
and q̈ as its backward difference. The only consumer of q̈ is the adaptation, whose own filter
a/Λ(D) of eqs. 34-35 (poles at −3 and −4 rad/s) is there precisely to smooth the derivative
noise; a second low-pass in front of it only adds lag, and lag in q̈ relative to τ, f and q biases
the inertia combination j_l + h_g² m_l (measured on exo7: +15 % with the 100 Hz filter, +2 %
with the difference, ideal sensors).

`UserMotionFilter`: the IMUs report the user's segment angle, rate and acceleration, each noisy,
and later than the encoders. A per-joint steady-state Kalman filter on a constant-acceleration
model fuses the three (no lag for the motion it models), and predicts `predict_samples` periods
ahead so q0 lines up in time with the encoders' q (measured on exo7: a 1 ms misalignment
between user and robot signals alone triples the foot's interface moment).

Used identically by the offline simulator and the daemon (through `ControlPipeline`).
"""

from __future__ import annotations

from dataclasses import dataclass
import functools
import math

import numpy as np

from exo_rt.control.filters import SecondOrderBank
from exo_rt.control.types import FloatArray, fast_dot as _dot


ESTIMATOR_MODES = ("filter", "difference")


@dataclass(frozen=True)
class EstimatorSettings:
    """cutoff_hz, zeta: the state-variable filter; use_drive_velocity: False differentiates q
    (backward difference) instead of trusting the drive's reported q̇."""

    cutoff_hz: float = 40.0
    zeta: float = 0.7
    use_drive_velocity: bool = True
    mode: str = "difference"

    def __post_init__(self) -> None:
        if self.mode not in ESTIMATOR_MODES:
            raise ValueError(f"EstimatorSettings.mode: must be one of {list(ESTIMATOR_MODES)}, "
                             f"got {self.mode!r}")
        for name in ("cutoff_hz", "zeta"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"EstimatorSettings.{name}: must be a finite number > 0, got {val!r}")


class StateEstimator:
    """Per joint: (q, measured q̇) samples → filtered q̇ and q̈ (module docstring).

    `step(q, v)` returns (v_est, a_est), views of preallocated arrays valid until the next step.
    """

    def __init__(self, n: int, dt: float, settings: EstimatorSettings | None = None):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"StateEstimator: dt must be finite and > 0, got {dt!r}")
        if n < 1:
            raise ValueError(f"StateEstimator: n must be >= 1, got {n}")
        self.settings = s = settings if settings is not None else EstimatorSettings()
        nyquist = 0.5 / dt
        if s.cutoff_hz >= nyquist:
            raise ValueError(f"EstimatorSettings.cutoff_hz: {s.cutoff_hz} Hz must be below the "
                             f"Nyquist frequency {nyquist} Hz of dt = {dt}")
        self.n, self.dt = n, float(dt)
        w = 2.0 * math.pi * s.cutoff_hz
        self._bank = SecondOrderBank(2.0 * s.zeta * w, w * w, w * w, self.dt, (n,))
        self._u = np.zeros(n)
        self._q_prev = np.zeros(n)
        self.v = np.zeros(n)
        self.a = np.zeros(n)
        self._inv_dt = 1.0 / self.dt
        self._started = False

    def reset(self) -> None:
        """Forget the past; the next sample initialises the filter at rest on that velocity."""
        self._bank.reset()
        self.v.fill(0.0)
        self.a.fill(0.0)
        self._started = False

    def step(self, q: FloatArray, v: FloatArray | None,
             elapsed_periods: int = 1) -> tuple[FloatArray, FloatArray]:
        """One encoder sample (q, drive q̇ or None) → (filtered q̇, filtered q̈).
        elapsed_periods: periods since the previous sample (differences divide by that time, the
        filter advances over it with the sample held)."""
        if self.settings.mode == "difference":
            return self._difference(q, v, elapsed_periods)
        b = self._bank
        if self.settings.use_drive_velocity:
            if v is None:
                raise ValueError("StateEstimator.step: use_drive_velocity is set but v is None")
            self._u[:] = v
        elif self._started:
            np.subtract(q, self._q_prev, out=self._u)
            self._u *= 1.0 / (self.dt * elapsed_periods)
        else:
            self._u.fill(0.0)
        self._q_prev[:] = q
        if not self._started:
            # Start at rest on the first velocity: no step transient into the adaptation.
            b.x[:] = self._u
            b.xd.fill(0.0)
            self._started = True
            b.advance(self._u)
        else:
            b.advance_periods(self._u, elapsed_periods)
        self.v[:] = b.x
        self.a[:] = b.xd
        return self.v, self.a

    def _difference(self, q: FloatArray, v: FloatArray | None,
                    k: int = 1) -> tuple[FloatArray, FloatArray]:
        """Mode "difference": q̇ as measured (or differenced from q), q̈ its backward difference
        over the k periods since the previous sample."""
        u = self._u
        if self.settings.use_drive_velocity:
            if v is None:
                raise ValueError("StateEstimator.step: use_drive_velocity is set but v is None")
            # q̈ straight from the measured q̇ (q_prev is only read when differencing q).
            if self._started:
                np.subtract(v, self.v, out=self.a)
                self.a *= self._inv_dt if k == 1 else self._inv_dt / k
            else:
                self.a.fill(0.0)
                self._started = True
            self.v[:] = v
            return self.v, self.a
        inv = 1.0 / (self.dt * k)
        if self._started:
            np.subtract(q, self._q_prev, out=u)
            u *= inv
        else:
            u.fill(0.0)
        self._q_prev[:] = q
        if self._started:
            np.subtract(u, self.v, out=self.a)
            self.a *= inv
        else:
            self.a.fill(0.0)
            self._started = True
        self.v[:] = u
        return self.v, self.a


@dataclass(frozen=True)
class UserMotionSettings:
    """The user-motion Kalman filter (module docstring). Noise values are the IMU's standard
    deviations per sample (rad, rad/s, rad/s²); jerk is the process noise density of the
    constant-acceleration model (rad/s³ per √Hz); predict_samples aligns q0 with the encoders
    (IMU latency minus encoder latency, in control periods)."""

    enabled: bool = True
    angle_noise: float = 5e-3
    rate_noise: float = 1e-2
    accel_noise: float = 0.5
    jerk: float = 300.0
    predict_samples: int = 1

    def __post_init__(self) -> None:
        for name in ("angle_noise", "rate_noise", "accel_noise", "jerk"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and not isinstance(val, bool)
                    and math.isfinite(val) and val > 0):
                raise ValueError(f"UserMotionSettings.{name}: must be a finite number > 0, got {val!r}")
        k = self.predict_samples
        if not (isinstance(k, int) and not isinstance(k, bool) and 0 <= k <= 50):
            raise ValueError(f"UserMotionSettings.predict_samples: must be an int in [0, 50], got {k!r}")


def steady_state_gain(dt: float, s: UserMotionSettings) -> tuple[FloatArray, FloatArray]:
    """(F, K): the constant-acceleration transition and the steady-state Kalman gain for the
    measurement z = [angle, rate, acceleration] (Riccati recursion iterated to convergence).
    Fresh copies of one recursion per (dt, settings): the recursion is thousands of small
    numpy calls, and every pipeline of a run, a paper scenario or a sweep needs the same."""
    F, K = _steady_state_gain(float(dt), s)
    return F.copy(), K.copy()


@functools.lru_cache(maxsize=64)
def _steady_state_gain(dt: float, s: UserMotionSettings) -> tuple[FloatArray, FloatArray]:
    F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q = s.jerk ** 2 * np.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6],
                                [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                                [dt ** 3 / 6, dt ** 2 / 2, dt]])
    R = np.diag([s.angle_noise ** 2, s.rate_noise ** 2, s.accel_noise ** 2])
    P = np.eye(3)
    K = np.zeros((3, 3))
    for _ in range(20000):
        Pp = F @ P @ F.T + Q
        K_new = Pp @ np.linalg.inv(Pp + R)
        P = (np.eye(3) - K_new) @ Pp
        if np.max(np.abs(K_new - K)) < 1e-13:
            K = K_new
            break
        K = K_new
    return F, K


class UserMotionFilter:
    """Per joint: (IMU angle, rate, acceleration) → filtered and time-aligned (q0, q̇0, q̈0).

    `step(q0, v0, a0)` returns views of preallocated arrays valid until the next step.
    """

    def __init__(self, n: int, dt: float, settings: UserMotionSettings | None = None):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"UserMotionFilter: dt must be finite and > 0, got {dt!r}")
        self.settings = s = settings if settings is not None else UserMotionSettings()
        self.n = n
        F, K = steady_state_gain(float(dt), s)
        self._F, self._K = F, K
        self._G = np.linalg.matrix_power(F, s.predict_samples)  # prediction to the encoder time
        self._x = np.zeros((3, n))
        self._xp = np.zeros((3, n))
        self._z = np.zeros((3, n))
        self._y = np.zeros((3, n))
        self._started = False

    def reset(self) -> None:
        """Forget the past; the next sample initialises the state on the measurement."""
        self._started = False

    def step(self, q0: FloatArray, v0: FloatArray, a0: FloatArray,
             out: FloatArray | None = None,
             elapsed_periods: int = 1) -> tuple[FloatArray, FloatArray, FloatArray]:
        """out: an optional C-contiguous (3, n) array for [q0; q̇0; q̈0] (the returned rows are
        then its rows), so a caller keeping them as one block needs no copies.
        elapsed_periods: periods since the previous sample; the prediction runs over all of
        them (F applied that many times) before the correction."""
        z = self._z
        z[0] = q0
        z[1] = v0
        z[2] = a0
        if self._started:
            _dot(self._F, self._x, out=self._xp)
            for _ in range(elapsed_periods - 1):
                np.copyto(self._y, self._xp)
                _dot(self._F, self._y, out=self._xp)
            np.subtract(z, self._xp, out=z)          # innovation
            _dot(self._K, z, out=self._x)
            self._x += self._xp
        else:
            self._x[:] = z
            self._started = True
        y = self._y if out is None else out
        _dot(self._G, self._x, out=y)
        return y[0], y[1], y[2]

