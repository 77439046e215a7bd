"""Trace: preallocated per-step record of one simulated run (no per-step allocation)."""

from __future__ import annotations

import numpy as np


class Trace:
    """Arrays (N x n) filled row by row by `record`; `k` rows are valid (`view()` trims).

    t, q, v (plant truth), a_est (the estimator's q̈), q_user (the user's true motion q0),
    q_d, e (= q − q_d, eq. 9), f_true (cuff moments, plant truth), f_meas, u_desired, u_applied,
    tau_act (delivered joint torque), p_hat (N x n_p), p_true, cond_M_hat, eps_norm.
    """

    FIELDS_N = ("q", "v", "a_est", "q_user", "q_d", "e", "u_desired", "u_applied", "tau_act")

    def __init__(self, n_steps: int, n: int, m: int, n_p: int):
        if n_steps < 1:
            raise ValueError(f"Trace: n_steps must be >= 1, got {n_steps}")
        self.capacity, self.n, self.m, self.n_p = n_steps, n, m, n_p
        self.t = np.zeros(n_steps)
        for name in self.FIELDS_N:
            setattr(self, name, np.zeros((n_steps, n)))
        self.f_true = np.zeros((n_steps, m))
        self.f_meas = np.zeros((n_steps, m))
        self.p_hat = np.full((n_steps, n_p), np.nan)
        self.p_true = np.zeros((n_steps, n_p))
        self.cond_M_hat = np.full(n_steps, np.nan)
        self.eps_norm = np.full(n_steps, np.nan)
        self.limited = np.zeros(n_steps, dtype=bool)
        self.k = 0

    def record(self, truth, meas, out) -> None:
        """Row k from the plant truth, the measurement and the pipeline output."""
        k = self.k
        ctrl = out.control
        self.t[k] = truth.t
        self.q[k] = truth.q
        self.v[k] = truth.v
        self.a_est[k] = out.inp.a
        self.q_user[k] = truth.q_user
        self.q_d[k] = ctrl.q_d
        self.e[k] = ctrl.e
        self.u_desired[k] = out.u_desired
        self.u_applied[k] = out.u_applied
        self.tau_act[k] = truth.tau_act
        self.f_true[k] = truth.f_true
        self.f_meas[k] = meas.f
        if self.n_p:
            self.p_true[k] = truth.p
            if ctrl.p_hat is not None:
                self.p_hat[k] = ctrl.p_hat
        if ctrl.eps is not None:
            self.eps_norm[k] = float(np.sqrt(ctrl.eps @ ctrl.eps))
        cond = ctrl.diagnostics.get("cond_M_hat") if ctrl.diagnostics else None
        if cond is not None:
            self.cond_M_hat[k] = cond
        self.limited[k] = out.flags.any()
        self.k = k + 1

    def view(self, name: str) -> np.ndarray:
        return getattr(self, name)[: self.k]
