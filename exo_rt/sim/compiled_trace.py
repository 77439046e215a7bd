"""The offline simulator's trace row as one numba kernel (issue 12), for a compiled plant and a
compiled pipeline: every per-step vector `Trace.record` concatenates is a fixed view of the
plant engine's buffer, the control engine's buffers or the plant's true load, so a row is a
gather through a plan built once per run, and the same call reports whether a limiter flag was
set (Trace.limited) and whether the joint left its range by the escape margin (run_law's stop).

Importing this module compiles the kernel or loads numba's cache (explicit signature,
`cache=True`); `exo_rt.control.compiled.warm_up()` imports it. tests/test_sim.py pins the
compiled loop's trace to the generic `Trace.record` bit for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from exo_rt.sim.trace import Trace

LIMITED, ESCAPED = 1, 2
_NAN = -1


@njit("int64(float64[:, ::1], int64, float64[::1], float64[::1], float64[::1], float64[::1], "
      "int64[:, ::1], boolean[:, ::1], float64[:, ::1])", cache=True, nogil=True)
def record_row(block, k, b0, b1, b2, b3, plan, FL, lohi):  # noqa: ANN001, ANN201
    """block[k] = the sources through plan (row 0: buffer 0-3 or −1 for NaN, row 1: index);
    returns LIMITED if any limiter flag is set, | ESCAPED if q = block[k, :n] is outside lohi
    (rows lo, hi; NaN is outside)."""
    row = block[k]
    for j in range(plan.shape[1]):
        b, i = plan[0, j], plan[1, j]
        if b == 0:
            row[j] = b0[i]
        elif b == 1:
            row[j] = b1[i]
        elif b == 2:
            row[j] = b2[i]
        elif b == 3:
            row[j] = b3[i]
        else:
            row[j] = np.nan
    code = 0
    for r in range(FL.shape[0]):
        for c in range(FL.shape[1]):
            if FL[r, c]:
                code = LIMITED
    for i in range(lohi.shape[1]):
        x = row[i]
        if not (lohi[0, i] <= x <= lohi[1, i]):
            code |= ESCAPED
            break
    return code


class CompiledRecorder:
    """`record(k, t)` writes Trace row k like `Trace.record(plant.truth, plant.sense(),
    pipe.out)` and returns the kernel's code. `build` returns None when a source is not a view
    the plan can name (the caller keeps the generic path)."""

    def __init__(self, trace: Trace, bufs: tuple[np.ndarray, ...], plan: np.ndarray,
                 flags: np.ndarray, lohi: np.ndarray) -> None:
        self.trace, self.plan, self.flags, self.lohi = trace, plan, flags, lohi
        self.b0, self.b1, self.b2, self.b3 = bufs

    @classmethod
    def build(cls, trace: Trace, plant: Any, pipe: Any, lo: np.ndarray,
              hi: np.ndarray) -> "CompiledRecorder | None":
        pe, ce = getattr(plant, "_engine", None), getattr(pipe, "_engine", None)
        if pe is None or ce is None:
            return None
        truth, meas, out = plant.truth, plant.sense(), pipe.out
        ctrl = out.control
        n_p = trace.n_p
        p_true = plant._p if n_p else np.zeros(1)
        bufs = (pe.B, ce.R.reshape(-1), ce.F, p_true)
        if not all(b.dtype == np.float64 and b.flags.c_contiguous for b in bufs):
            return None
        p_hat = ctrl.p_hat if (n_p and ctrl.p_hat is not None) else None
        sources = [truth.q, truth.v, out.inp.a, truth.q_user, ctrl.q_d, ctrl.e, out.u_desired,
                   out.u_applied, truth.tau_act, truth.f_true, meas.f,
                   p_hat if p_hat is not None else n_p, truth.p if n_p else 0]
        cols: list[tuple[int, int]] = []
        for x in sources:
            if isinstance(x, int):              # NaN columns (Trace.record's _nan_p)
                cols += [(_NAN, 0)] * x
                continue
            where = _locate(np.asarray(x), bufs)
            if where is None:
                return None
            cols += [(where[0], where[1] + j) for j in range(np.asarray(x).size)]
        plan = np.ascontiguousarray(np.array(cols, dtype=np.int64).reshape(-1, 2).T)
        if plan.shape[1] != trace._block.shape[1]:
            return None
        flags = out.flags.block
        if flags is None or flags.dtype != np.bool_ or not flags.flags.c_contiguous:
            return None
        return cls(trace, bufs, plan, flags, np.ascontiguousarray(np.stack([lo, hi]), dtype=np.float64))

    @staticmethod
    def kernel() -> object:
        return record_row

    def record(self, k: int, t: float) -> int:
        tr = self.trace
        code = record_row(tr._block, k, self.b0, self.b1, self.b2, self.b3, self.plan,
                          self.flags, self.lohi)
        tr.t[k] = t
        tr.limited[k] = code & LIMITED
        tr.k = k + 1
        return code


def _locate(x: np.ndarray, bufs: tuple[np.ndarray, ...]) -> tuple[int, int] | None:
    """(buffer, element offset) of the 1-D contiguous float64 view x inside one of bufs."""
    if x.ndim != 1 or x.dtype != np.float64 or (x.size > 1 and x.strides != (8,)):
        return None
    a = x.__array_interface__["data"][0]
    for i, b in enumerate(bufs):
        b0 = b.__array_interface__["data"][0]
        off, rem = divmod(a - b0, 8)
        if rem == 0 and 0 <= off and off + x.size <= b.size:
            return i, off
    return None
