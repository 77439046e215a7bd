"""Trace: preallocated per-step record of one simulated run (no per-step allocation)."""

from __future__ import annotations

import math

import numpy as np

# np.dot without its Python-level dispatcher (the same C function)
_dot = getattr(np.dot, "_implementation", np.dot)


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
        # One row per step holds every per-step vector (the fields below are column views of
        # it), so `record` writes a step with one concatenate instead of a dozen copies.
        widths = [n] * len(self.FIELDS_N) + [m, m, n_p, n_p]
        self._block = np.zeros((n_steps, sum(widths)))
        cols, c = [], 0
        for w in widths:
            cols.append(slice(c, c + w))
            c += w
        for name, sl in zip(self.FIELDS_N, cols):
            setattr(self, name, self._block[:, sl])
        self.f_true, self.f_meas, self.p_hat, self.p_true = (self._block[:, sl] for sl in cols[-4:])
        self.p_hat[...] = np.nan
        self.cond_M_hat = np.full(n_steps, np.nan)
        self.eps_norm = np.full(n_steps, np.nan)
        self.limited = np.zeros(n_steps, dtype=bool)
        self.k = 0
        self._nan_p = np.full(n_p, np.nan)

    def record(self, truth, meas, out) -> None:
        """Row k from the plant truth, the measurement and the pipeline output."""
        k = self.k
        ctrl = out.control
        self.t[k] = truth.t
        p_hat = ctrl.p_hat if (self.n_p and ctrl.p_hat is not None) else self._nan_p
        p_true = truth.p if self.n_p else self._nan_p
        np.concatenate((truth.q, truth.v, out.inp.a, truth.q_user, ctrl.q_d, ctrl.e,
                        out.u_desired, out.u_applied, truth.tau_act, truth.f_true, meas.f,
                        p_hat, p_true), out=self._block[k])
        eps = ctrl.eps
        if eps is not None:
            self.eps_norm[k] = math.sqrt(_dot(eps, eps))
        cond = ctrl.diagnostics.get("cond_M_hat") if ctrl.diagnostics else None
        if cond is not None:
            self.cond_M_hat[k] = cond
        self.limited[k] = out.flags.any()
        self.k = k + 1

    def view(self, name: str) -> np.ndarray:
        return getattr(self, name)[: self.k]
