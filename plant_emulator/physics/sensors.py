"""Sensor models: what the controller sees of the plant's truth.

Channels (all sampled once per plant step, i.e. once per control period):

- encoders: joint q quantised to the encoder resolution; joint q̇ as the drive reports it
  (noise, then quantised to the drive's velocity resolution);
- IMUs on the user's segments: the measured user motion q0, q̇0, q̈0 in robot joint
  coordinates (NOTES.md), each with white noise;
- cuff force/torque sensors: f with white noise and a per-link bias drawn at reset (plus an
  optional fixed bias);
- latency: each channel group is delayed by a whole number of samples (preallocated ring
  buffers; before enough samples exist, the oldest sample, i.e. the initial one, is repeated).

Noise comes from one seeded `numpy.random.Generator`, drawn at sampling time, so the sequence
depends only on the seed and the number of plant steps, never on how often `read` is called.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = ["SensorConfig", "Measurement", "SensorModel", "ENCODER_17BIT"]

ENCODER_17BIT = 2.0 * math.pi / 2**17  # rad per count of a 17-bit absolute encoder


@dataclass(frozen=True)
class SensorConfig:
    """Sensor settings; σ are standard deviations of white noise, SI units.

    Defaults (`realistic`): a 17-bit absolute encoder (4.8e-5 rad per count); drive velocity
    with 2e-3 rad/s noise and 1e-3 rad/s resolution (a filtered encoder difference); segment
    IMUs with orientation-filter noise 5e-3 rad (0.3 deg), rate 1e-2 rad/s, and a noisy
    differentiated-gyro acceleration 0.5 rad/s²; strain-gauge cuff sensors with 0.2 Nm noise
    and a 0.5 Nm σ per-link bias (preload and drift); latency one sample for encoders and cuffs
    (one bus period), two for the IMUs (fusion filter delay).
    For a prismatic joint (the 1-DOF model) the encoder resolution reads as m per count.
    """

    encoder_resolution: float = ENCODER_17BIT
    velocity_noise: float = 2e-3
    velocity_resolution: float = 1e-3
    imu_angle_noise: float = 5e-3
    imu_rate_noise: float = 1e-2
    imu_accel_noise: float = 0.5
    cuff_noise: float = 0.2
    cuff_bias_sigma: float = 0.5
    cuff_bias: tuple[float, ...] | None = None
    encoder_latency: int = 1
    imu_latency: int = 2
    cuff_latency: int = 1

    def __post_init__(self) -> None:
        for name in (
            "encoder_resolution",
            "velocity_noise",
            "velocity_resolution",
            "imu_angle_noise",
            "imu_rate_noise",
            "imu_accel_noise",
            "cuff_noise",
            "cuff_bias_sigma",
        ):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0.0):
                raise ValueError(f"SensorConfig.{name} must be a finite number >= 0 (0 = off), got {val!r}")
        for name in ("encoder_latency", "imu_latency", "cuff_latency"):
            val = getattr(self, name)
            if not (isinstance(val, int) and not isinstance(val, bool) and 0 <= val <= 1000):
                raise ValueError(f"SensorConfig.{name} must be an int number of samples in [0, 1000], got {val!r}")
        if self.cuff_bias is not None and not all(math.isfinite(float(b)) for b in self.cuff_bias):
            raise ValueError(f"SensorConfig.cuff_bias must be finite, got {self.cuff_bias!r}")

    @classmethod
    def ideal(cls) -> "SensorConfig":
        """No quantisation, noise, bias or latency: the measurement equals the truth."""
        return cls(
            encoder_resolution=0.0,
            velocity_noise=0.0,
            velocity_resolution=0.0,
            imu_angle_noise=0.0,
            imu_rate_noise=0.0,
            imu_accel_noise=0.0,
            cuff_noise=0.0,
            cuff_bias_sigma=0.0,
            cuff_bias=None,
            encoder_latency=0,
            imu_latency=0,
            cuff_latency=0,
        )

    @classmethod
    def realistic(cls) -> "SensorConfig":
        return cls()


@dataclass
class Measurement:
    """One sensor sample. Arrays are views into the sensor's buffers: copy to keep them."""

    t: float
    q: FloatArray
    v: FloatArray
    f: FloatArray
    q0: FloatArray
    v0: FloatArray
    a0: FloatArray

    def copy(self) -> "Measurement":
        return Measurement(self.t, self.q.copy(), self.v.copy(), self.f.copy(), self.q0.copy(), self.v0.copy(), self.a0.copy())


class _Delay:
    """Fixed delay of `k` samples for a (dim,) channel, preallocated ring of k + 1 slots."""

    def __init__(self, k: int, dim: int) -> None:
        self.k = k
        self.buf = np.zeros((k + 1, dim))
        self.head = 0  # slot of the newest sample

    def fill(self, x: FloatArray) -> None:
        self.buf[:] = x
        self.head = 0

    def push(self, x: FloatArray) -> None:
        self.head = (self.head + 1) % (self.k + 1)
        self.buf[self.head] = x

    def delayed(self) -> FloatArray:
        # With k + 1 slots the slot after the newest holds the sample k steps old.
        return self.buf[(self.head + 1) % (self.k + 1)]


def _quantise(x: FloatArray, step: float) -> None:
    if step > 0.0:
        np.divide(x, step, out=x)
        np.rint(x, out=x)
        np.multiply(x, step, out=x)


class SensorModel:
    """Turns truth samples into measurements (see the module docstring).

    n: joints, m: cuffs (links). `sample(...)` records one sample per plant step; `read(t)`
    returns the (delayed) measurement, writing into preallocated arrays.
    """

    def __init__(self, n: int, m: int, config: SensorConfig, rng: np.random.Generator) -> None:
        if n < 1 or m < 1:
            raise ValueError(f"SensorModel: n and m must be >= 1, got n={n}, m={m}")
        if config.cuff_bias is not None and len(config.cuff_bias) != m:
            raise ValueError(f"SensorConfig.cuff_bias has {len(config.cuff_bias)} entries, the robot has {m} cuffs")
        self.n = n
        self.m = m
        self.config = config
        self.rng = rng
        self.bias = np.zeros(m)
        self._noise_n = np.zeros(n)
        self._noise_m = np.zeros(m)
        self._x_n = np.zeros(n)
        self._x_m = np.zeros(m)
        c = config
        self._enc = (_Delay(c.encoder_latency, n), _Delay(c.encoder_latency, n))
        self._imu = (_Delay(c.imu_latency, n), _Delay(c.imu_latency, n), _Delay(c.imu_latency, n))
        self._cuff = _Delay(c.cuff_latency, m)
        # All of a sample's noise in one draw: Generator.standard_normal fills an array element
        # by element from the same stream, so one call of 4n + m values yields exactly the
        # values of the five per-channel calls (v, q0, q̇0, q̈0, f), in that order.
        self._batch = all(x > 0.0 for x in (c.velocity_noise, c.imu_angle_noise, c.imu_rate_noise,
                                            c.imu_accel_noise, c.cuff_noise))
        self._noise_all = np.zeros(4 * n + m)
        self._noise_rows = tuple(self._noise_all[k * n:(k + 1) * n] for k in range(4)) + (
            self._noise_all[4 * n:],)
        self._started = False
        self._out = Measurement(0.0, np.zeros(n), np.zeros(n), np.zeros(m), np.zeros(n), np.zeros(n), np.zeros(n))

    def reset(self) -> None:
        """Draw a new cuff bias; the next sample fills every delay line."""
        c = self.config
        self.bias.fill(0.0)
        if c.cuff_bias_sigma > 0.0:
            self.bias[:] = self.rng.standard_normal(self.m) * c.cuff_bias_sigma
        if c.cuff_bias is not None:
            self.bias += np.asarray(c.cuff_bias, dtype=np.float64)
        self._started = False

    def _noisy(self, src: FloatArray, sigma: float, out: FloatArray, noise: FloatArray) -> FloatArray:
        out[:] = src
        if sigma > 0.0:
            self.rng.standard_normal(out=noise)
            noise *= sigma
            out += noise
        return out

    def sample(
        self, q: FloatArray, v: FloatArray, f: FloatArray, q0: FloatArray, v0: FloatArray, a0: FloatArray
    ) -> None:
        """Record one sample of the truth (noise drawn now, in a fixed channel order)."""
        if self._batch:
            self._sample_batched(q, v, f, q0, v0, a0)
            return
        c = self.config
        x = self._x_n
        x[:] = q
        _quantise(x, c.encoder_resolution)
        self._put(self._enc[0], x)
        self._noisy(v, c.velocity_noise, x, self._noise_n)
        _quantise(x, c.velocity_resolution)
        self._put(self._enc[1], x)
        self._put(self._imu[0], self._noisy(q0, c.imu_angle_noise, x, self._noise_n))
        self._put(self._imu[1], self._noisy(v0, c.imu_rate_noise, x, self._noise_n))
        self._put(self._imu[2], self._noisy(a0, c.imu_accel_noise, x, self._noise_n))
        xm = self._noisy(f, c.cuff_noise, self._x_m, self._noise_m)
        xm += self.bias
        self._put(self._cuff, xm)
        self._started = True

    def _sample_batched(
        self, q: FloatArray, v: FloatArray, f: FloatArray, q0: FloatArray, v0: FloatArray, a0: FloatArray
    ) -> None:
        """`sample` when every channel is noisy: the same arithmetic on one batched draw."""
        c = self.config
        self.rng.standard_normal(out=self._noise_all)
        nv, nq0, nv0, na0, nf = self._noise_rows
        x = self._x_n
        x[:] = q
        _quantise(x, c.encoder_resolution)
        self._put(self._enc[0], x)
        self._put(self._enc[1], self._add_noise(v, nv, c.velocity_noise, x, c.velocity_resolution))
        self._put(self._imu[0], self._add_noise(q0, nq0, c.imu_angle_noise, x))
        self._put(self._imu[1], self._add_noise(v0, nv0, c.imu_rate_noise, x))
        self._put(self._imu[2], self._add_noise(a0, na0, c.imu_accel_noise, x))
        xm = self._add_noise(f, nf, c.cuff_noise, self._x_m)
        xm += self.bias
        self._put(self._cuff, xm)
        self._started = True

    @staticmethod
    def _add_noise(src: FloatArray, noise: FloatArray, sigma: float, out: FloatArray,
                   resolution: float = 0.0) -> FloatArray:
        """out = src + σ·noise (as `_noisy` computes it), then quantised to `resolution`."""
        noise *= sigma
        np.add(src, noise, out=out)
        _quantise(out, resolution)
        return out

    def _put(self, d: _Delay, x: FloatArray) -> None:
        if self._started:
            d.push(x)
        else:
            d.fill(x)

    def read(self, t: float) -> Measurement:
        """The measurement available at time t (views, overwritten by the next read)."""
        if not self._started:
            raise RuntimeError("SensorModel.read: no sample recorded yet (call Plant.reset first)")
        o = self._out
        o.t = t
        o.q[:] = self._enc[0].delayed()
        o.v[:] = self._enc[1].delayed()
        o.q0[:] = self._imu[0].delayed()
        o.v0[:] = self._imu[1].delayed()
        o.a0[:] = self._imu[2].delayed()
        o.f[:] = self._cuff.delayed()
        return o
