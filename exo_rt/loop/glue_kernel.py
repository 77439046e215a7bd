"""numba kernels of the daemon's work around ``ControlPipeline.step`` in a running cycle.

Before the step (``fill``): the hardware's measurement into the pipeline's (six ``np.copyto``,
``Daemon._fill_measurement``) and whether every feedback slot holds this cycle's sample
(``slot_cycle.min() >= k``, the usual case of exo_rt.loop.feedback's policy). After it (``post``):
the desired and applied setpoints into the command (two ``np.copyto``), whether the law's torque
is finite (``np.all(np.isfinite(tau))``) and whether the setpoints are finite and within
``±u_max`` (``SetpointGate.check``'s usual case). About a dozen numpy calls on 7 values, 1-5 us
each inside a cycle (docs/benchmarks.md, issue 11), in two calls. Pinned bit for bit to the numpy
statements by tests/test_daemon_glue.py. Importing the module compiles the kernels or loads them
from numba's cache (``cache=True``): the daemon imports it before the loop.
"""

from __future__ import annotations

import math

from numba import njit


@njit("b1(i8, f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], "
      "b1, i8[:])", cache=True)
def fill(k, hq, hv, hf, hq0, hv0, ha0, q, v, f, q0, v0, a0, q0_from_encoders, slot_cycle):  # pragma: no cover
    """The measurement copied (with ``q0_from_encoders`` the user motion is the robot's own,
    one sample old: q0 = the previous q, v0 = the previous v, a0 = 0); True if every slot's
    sample is of cycle ``k`` or later."""
    n = q.shape[0]
    if q0_from_encoders:
        for j in range(n):
            q0[j] = q[j]
            v0[j] = v[j]
            a0[j] = 0.0
    else:
        for j in range(n):
            q0[j] = hq0[j]
            v0[j] = hv0[j]
            a0[j] = ha0[j]
    for j in range(n):
        q[j] = hq[j]
        v[j] = hv[j]
    for j in range(f.shape[0]):
        f[j] = hf[j]
    for s in range(slot_cycle.shape[0]):
        if slot_cycle[s] < k:
            return False
    return True


@njit("i8(f8[:], f8[:], f8[:], f8[:], f8[:], f8[:])", cache=True)
def post(ud_src, ua_src, tau, u_desired, u, u_max):  # pragma: no cover
    """u_desired, u = the pipeline's desired and applied setpoints; returns bit 0: τ finite,
    bit 1: every u finite and within ±u_max (NaN fails the comparison)."""
    for j in range(u.shape[0]):
        u_desired[j] = ud_src[j]
        u[j] = ua_src[j]
    flags = 1
    for j in range(tau.shape[0]):
        if not math.isfinite(tau[j]):
            flags = 0
            break
    ok = True
    for j in range(u.shape[0]):
        m = u_max[j]
        x = u[j]
        if not (-m <= x and x <= m):
            ok = False
            break
    return flags | (2 if ok else 0)
