"""Desired impedance generator (eq. 5): M_d δ̈ + C_d δ̇ + K_d δ = f,  q_d = q0 + δ."""

from __future__ import annotations

import math

import numpy as np

from exo_rt.control.filters import SecondOrderBank
from exo_rt.control.types import FloatArray, ImpedanceParams


class DesiredImpedance:
    """Integrates eq. 5 per joint with the exact ZOH transition of the linear ODE.

    At each sample: δ_k, δ̇_k are the states at t_k (from f up to t_{k-1}); δ̈_k follows from eq. 5
    with the current f_k; q_d = q0 + δ, v_d = q̇0 + δ̇, a_d = q̈0 + δ̈; then the state advances with
    f_k held over the period. δ(0) = δ̇(0) = 0 after `reset()`.
    """

    def __init__(self, params: ImpedanceParams, n: int, dt: float):
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"DesiredImpedance: dt must be finite and > 0, got {dt!r}")
        self.params = params
        self.n = n
        self.dt = dt
        md, cd, kd = params.vectors(n)
        self._inv_md = 1.0 / md
        self._cd, self._kd = cd, kd
        # ẍ + (c/m) ẋ + (k/m) x = (1/m) f
        self._bank = SecondOrderBank(cd / md, kd / md, 1.0 / md, dt, (n,))
        self.delta_dd = np.zeros(n)
        self._tmp = np.zeros(n)

    @property
    def delta(self) -> FloatArray:
        return self._bank.x

    @property
    def delta_d(self) -> FloatArray:
        return self._bank.xd

    def reset(self, delta0: FloatArray | None = None, delta_d0: FloatArray | None = None) -> None:
        """Re-arm from the deviation δ0, δ̇0 (default 0). Arming a worn robot from its measured
        state uses δ0 = q − q0, δ̇0 = q̇ − q̇0, so q_d = q and the command does not jump; δ then
        decays to the user with the desired impedance itself (eq. 5)."""
        self._bank.reset()
        self.delta_dd.fill(0.0)
        if delta0 is not None:
            self._bank.x[:] = delta0
        if delta_d0 is not None:
            self._bank.xd[:] = delta_d0

    def step(self, q0: FloatArray, v0: FloatArray, a0: FloatArray, f: FloatArray,
             q_d: FloatArray, v_d: FloatArray, a_d: FloatArray) -> None:
        """Write q_d, v_d, a_d for this sample (eq. 5) and advance δ by one period."""
        b = self._bank
        # δ̈ = M_d⁻¹ (f − C_d δ̇ − K_d δ)
        np.multiply(self._cd, b.xd, out=self._tmp)
        np.subtract(f, self._tmp, out=self.delta_dd)
        np.multiply(self._kd, b.x, out=self._tmp)
        self.delta_dd -= self._tmp
        self.delta_dd *= self._inv_md
        np.add(q0, b.x, out=q_d)
        np.add(v0, b.xd, out=v_d)
        np.add(a0, self.delta_dd, out=a_d)
        b.advance(f)
