"""State estimator: filtered joint velocity and acceleration from encoder samples.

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

Used identically by the offline simulator and the daemon (through `ControlPipeline`).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from exo_rt.control.filters import SecondOrderBank
from exo_rt.control.types import FloatArray


@dataclass(frozen=True)
class EstimatorSettings:
    """cutoff_hz, zeta: the state-variable filter; use_drive_velocity: False differentiates q
    (backward difference) instead of trusting the drive's reported q̇."""

    cutoff_hz: float = 40.0
    zeta: float = 0.7
    use_drive_velocity: bool = True

    def __post_init__(self) -> None:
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
        self._started = False

    def reset(self) -> None:
        """Forget the past; the next sample initialises the filter at rest on that velocity."""
        self._bank.reset()
        self.v.fill(0.0)
        self.a.fill(0.0)
        self._started = False

    def step(self, q: FloatArray, v: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        """One encoder sample (q, drive q̇ or None) → (filtered q̇, filtered q̈)."""
        b = self._bank
        if self.settings.use_drive_velocity:
            if v is None:
                raise ValueError("StateEstimator.step: use_drive_velocity is set but v is None")
            self._u[:] = v
        elif self._started:
            np.subtract(q, self._q_prev, out=self._u)
            self._u *= 1.0 / self.dt
        else:
            self._u.fill(0.0)
        self._q_prev[:] = q
        if not self._started:
            # Start at rest on the first velocity: no step transient into the adaptation.
            b.x[:] = self._u
            b.xd.fill(0.0)
            self._started = True
        b.advance(self._u)
        self.v[:] = b.x
        self.a[:] = b.xd
        return self.v, self.a
