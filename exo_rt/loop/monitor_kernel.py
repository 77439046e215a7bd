"""numba kernel of one cycle of ``exo_rt.loop.faults.FaultMonitor``: ``observe``, ``silent_nodes``
and ``detect`` in one call.

The generic methods take some thirty numpy calls on arrays of 4 to 42 values a cycle (E2E window,
``health.silent``'s comparison, the packed buffer, the stuck detector's saturation masks, the
stale, E2E, drive and joint-limit reductions), 1-5 us each on this machine: about 60 us of the
daemon's "other" phase (docs/benchmarks.md, issue 11). This kernel does the same operations value
by value (the monitor's own arrays packed into two blocks, ``cycle``; ``cycle_arrays`` on their
views), in the same order of checks, and returns the cycle's fault code; it is pinned bit for
bit to the generic methods by tests/test_fault_monitor_fast.py (faults, silent counts, the E2E
window, the packed buffer and every stuck-detector array). Importing the module compiles the
kernel or loads it from numba's cache (``cache=True``): the daemon builds its monitor before the
loop, never inside a cycle.
"""

from __future__ import annotations

import math

from numba import njit

from exo_rt.loop.stuck_kernel import update as stuck_update

# the fault codes returned (exo_rt.loop.lifecycle.Fault's values; checked at import by faults.py)
NONE, BUS_TIMEOUT, E2E, LIMIT, ESTOP, DRIVE_FAULT, SENSOR_FAULT, BUS_OFF, SENSOR_STUCK = \
    0, 1, 2, 3, 5, 7, 8, 9, 12
# out[...]: what the caller reads besides the fault
OUT_SILENT, OUT_STUCK, OUT_DRIVE_ANY, OUT_WIN_POS = 0, 1, 2, 3
N_OUT = 4
# flags[...]: the cycle's scalar inputs (int64)
FL_DEFERRED, FL_BUS_OFF, FL_QUIET, FL_RESETTING, FL_COMPLETE = 0, 1, 2, 3, 4
N_FLAGS = 5
# cfg[...]: the settings (int64)
CF_TIMEOUT, CF_STALE_AFTER, CF_E2E_MAX, CF_PANEL_REQUIRED, CF_PANEL, CF_STUCK_ON, CF_WINDOW, \
    CF_CONFIRM = 0, 1, 2, 3, 4, 5, 6, 7
N_CFG = 8
NAN = math.nan

# The monitor's own arrays live in two blocks (one float64, one int64: each array passed to a
# kernel costs its unboxing, about 0.1-0.2 us, and the monitor has twenty), as views at these
# offsets, kept in the int64 block's header:
F_BUF, F_LO, F_HI, F_SBUF, F_QLO, F_QHI, F_THR, F_X0, F_DISP = range(9)  # float64 block parts
I_WSUM, I_IDX, I_REF, I_RUN, I_MOVED, I_STATE, I_FLAGS, I_CFG, I_OUT = range(9, 18)  # int64 parts
H_LEN = 18 + 18  # the header: each part's start, then its length


@njit(cache=True)
def cycle_arrays(q, v, f, q0, v0, a0, panel, faulted, e2e_errors, node_age, node_budget, unprot_age,
                 unprot_budget, win, wsum, buf, lo, hi, sbuf, qlo, qhi, s_idx, s_ref, s_thr, s_x0, s_run,
                 s_moved, s_ring, s_state, s_disp, flags, cfg, out):  # pragma: no cover
    """One cycle (module docstring): returns the fault code; ``out`` = [silent nodes, stuck
    channel or -1, any drive faulted, the E2E window's row]."""
    # observe: the E2E window moves on by one row (row -= old, += new: the same sums)
    nw = win.shape[0]
    i = (out[OUT_WIN_POS] + 1) % nw
    out[OUT_WIN_POS] = i
    for j in range(e2e_errors.shape[0]):
        e = e2e_errors[j]
        wsum[j] += e - win[i, j]
        win[i, j] = e
    # silent nodes: no usable frame for more than timeout × the node's budget
    timeout = cfg[CF_TIMEOUT]
    silent = 0
    for j in range(node_age.shape[0]):
        if node_age[j] > timeout * node_budget[j]:
            silent += 1
    out[OUT_SILENT] = silent
    # the packed measurement [q, v, f, q0, v0, a0]
    n = q.shape[0]
    m = f.shape[0]
    buf[0:n] = q
    buf[n:2 * n] = v
    buf[2 * n:2 * n + m] = f
    buf[2 * n + m:3 * n + m] = q0
    buf[3 * n + m:4 * n + m] = v0
    buf[4 * n + m:5 * n + m] = a0
    # the stuck detector on complete cycles, a value at its range limit as NaN (saturated)
    stuck = -1
    if cfg[CF_STUCK_ON] != 0 and flags[FL_COMPLETE] != 0:
        for j in range(buf.shape[0]):
            x = buf[j]
            sbuf[j] = x if not (x == lo[j] or x == hi[j]) else NAN
        stuck = stuck_update(sbuf, s_idx, s_ref, s_thr, s_x0, s_run, s_moved, s_ring, s_state, s_disp,
                             cfg[CF_WINDOW], cfg[CF_CONFIRM])
    out[OUT_STUCK] = -1
    drive_any = False
    for j in range(faulted.shape[0]):
        if faulted[j]:
            drive_any = True
            break
    out[OUT_DRIVE_ANY] = 1 if drive_any else 0
    # the chain, first match wins (FaultMonitor.detect)
    if flags[FL_DEFERRED] != NONE:
        return flags[FL_DEFERRED]
    if flags[FL_BUS_OFF] != 0:
        return BUS_OFF
    if panel[3] > 0.5:
        return ESTOP
    if flags[FL_QUIET] != 0:
        return NONE
    if cfg[CF_PANEL_REQUIRED] != 0:
        pi = cfg[CF_PANEL]
        if pi < 0 or node_age[pi] > timeout * node_budget[pi]:
            return ESTOP
    if silent:
        return BUS_TIMEOUT
    stale_after = cfg[CF_STALE_AFTER]
    for j in range(unprot_age.shape[0]):
        if unprot_age[j] > stale_after * unprot_budget[j]:
            return BUS_TIMEOUT
    e2e_max = 0
    for j in range(wsum.shape[0]):
        if j == 0 or wsum[j] > e2e_max:
            e2e_max = wsum[j]
    if e2e_max > cfg[CF_E2E_MAX]:
        return E2E
    if flags[FL_RESETTING] == 0 and drive_any:
        return DRIVE_FAULT
    for j in range(buf.shape[0]):
        x = buf[j]
        if x < lo[j] or x > hi[j] or not math.isfinite(x):
            return SENSOR_FAULT
    if stuck >= 0:
        out[OUT_STUCK] = stuck
        return SENSOR_STUCK
    for j in range(n):
        x = q[j]
        if x < qlo[j] or x > qhi[j]:
            return LIMIT
    return NONE


@njit(cache=True)
def _part(block, ib, j):  # pragma: no cover
    """Part ``j`` of a block (its start at ib[j], its length at ib[18 + j])."""
    return block[ib[j]:ib[j] + ib[18 + j]]


@njit("i8(f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], b1[:], i8[:], i8[:], i8[:], i8[:], i8[:], "
      "f8[:], i8[:], i8[:, :], f8[:, :], i8, i8, i8, i8, i8, i8)", cache=True)
def cycle(q, v, f, q0, v0, a0, panel, faulted, e2e_errors, node_age, node_budget, unprot_age,
          unprot_budget, fb, ib, win, s_ring, deferred, bus_off, quiet, resetting, complete,
          panel_index):  # pragma: no cover
    """One cycle over the hardware's arrays and the monitor's blocks (``fb``, ``ib``, the E2E
    window ``win``, the stuck detector's ring) and the cycle's scalar inputs (``flags``, and the
    panel's node index into ``cfg``): ``cycle_arrays`` on the blocks' views."""
    fl = _part(ib, ib, I_FLAGS)
    fl[FL_DEFERRED], fl[FL_BUS_OFF], fl[FL_QUIET] = deferred, bus_off, quiet
    fl[FL_RESETTING], fl[FL_COMPLETE] = resetting, complete
    ib[ib[I_CFG] + CF_PANEL] = panel_index
    return cycle_arrays(q, v, f, q0, v0, a0, panel, faulted, e2e_errors, node_age, node_budget,
                        unprot_age, unprot_budget, win, _part(ib, ib, I_WSUM), _part(fb, ib, F_BUF),
                        _part(fb, ib, F_LO), _part(fb, ib, F_HI), _part(fb, ib, F_SBUF),
                        _part(fb, ib, F_QLO), _part(fb, ib, F_QHI), _part(ib, ib, I_IDX),
                        _part(ib, ib, I_REF), _part(fb, ib, F_THR), _part(fb, ib, F_X0),
                        _part(ib, ib, I_RUN), _part(ib, ib, I_MOVED), s_ring, _part(ib, ib, I_STATE),
                        _part(fb, ib, F_DISP), _part(ib, ib, I_FLAGS), _part(ib, ib, I_CFG),
                        _part(ib, ib, I_OUT))
