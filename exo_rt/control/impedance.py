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
        self._kc = np.array([kd, cd])  # rows against [δ; δ̇]: [K_d δ; C_d δ̇] in one multiply
        # ẍ + (c/m) ẋ + (k/m) x = (1/m) f; state blocks [δ; δ̇; δ̈] (δ̈ rides in the extra row)
        self._bank = SecondOrderBank(cd / md, kd / md, 1.0 / md, dt, (n,), extra_rows=1)
        self._dd = self._bank.rows[2]
        self._t = np.zeros((2, n))
        self._t_k, self._t_c = self._t
        self._user = np.zeros((3, n))
        self._qd = np.zeros((3, n))
        self._f_prev = np.zeros(n)  # f held over the last period (late samples: `catch_up`)

    @property
    def delta(self) -> FloatArray:
        return self._bank.x

    @property
    def delta_d(self) -> FloatArray:
        return self._bank.xd

    @property
    def delta_dd(self) -> FloatArray:
        """δ̈ of the last step (eq. 5)."""
        return self._dd

    def reset(self, delta0: FloatArray | None = None, delta_d0: FloatArray | None = None) -> None:
        """Re-arm from the deviation δ0, δ̇0 (default 0). Arming a worn robot from its measured
        state uses δ0 = q − q0, δ̇0 = q̇ − q̇0, so q_d = q and the command does not jump; δ then
        decays to the user with the desired impedance itself (eq. 5)."""
        self._bank.reset()
        self._dd = self._bank.rows[2]
        self._f_prev.fill(0.0)
        if delta0 is not None:
            self._bank.x[:] = delta0
        if delta_d0 is not None:
            self._bank.xd[:] = delta_d0

    def step(self, q0: FloatArray, v0: FloatArray, a0: FloatArray, f: FloatArray,
             q_d: FloatArray, v_d: FloatArray, a_d: FloatArray) -> None:
        """Write q_d, v_d, a_d for this sample (eq. 5) and advance δ by one period."""
        u, qd = self._user, self._qd
        u[0] = q0
        u[1] = v0
        u[2] = a0
        self.step_block(u, f, qd)
        q_d[:] = qd[0]
        v_d[:] = qd[1]
        a_d[:] = qd[2]

    def step_block(self, user: FloatArray, f: FloatArray, out: FloatArray) -> None:
        """`step` on stacked rows: user = [q0; q̇0; q̈0] (3, n) → out = [q_d; q̇_d; q̈_d] (3, n)."""
        b = self._bank
        dd = b.rows[2]
        # δ̈ = M_d⁻¹ (f − C_d δ̇ − K_d δ)
        np.multiply(self._kc, b.state, out=self._t)
        np.subtract(f, self._t_c, out=dd)
        dd -= self._t_k
        dd *= self._inv_md
        self._dd = dd
        np.add(user, b.block, out=out)  # q_d = q0 + δ, q̇_d = q̇0 + δ̇, q̈_d = q̈0 + δ̈
        self._f_prev[...] = f
        b.advance(f)

    def catch_up(self, periods: int) -> None:
        """Advance δ, δ̇ by `periods` more control periods with the last f held: called before a
        sample that arrives elapsed_periods = periods + 1 periods after the previous one, so the
        state is the exact solution of eq. 5 over the whole elapsed time."""
        if periods > 0:
            self._bank.advance_periods(self._f_prev, periods)
