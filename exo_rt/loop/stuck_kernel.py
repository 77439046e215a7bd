"""numba kernel of ``exo_rt.loop.stuck.StuckDetector.update``: one loop over the channels.

The numpy statement of the rule takes about 15 calls on ~40 values, tens of microseconds a cycle
on this machine; this loop does the same operations channel by channel (equal, count, ring,
displacement, streak) and is pinned bit for bit to the numpy path by tests/test_stuck_sensors.py.
Importing the module compiles the kernel or loads it from numba's cache (``cache=True``): the
daemon builds its detector before the loop, never inside a cycle.
"""

from __future__ import annotations

from numba import njit


@njit("i8(f8[:], i8[:], i8[:], f8[:], f8[:], i8[:], i8[:], f8[:, :], i8[:], f8[:], i8, i8)", cache=True)
def update(packed, idx, ref_idx, thr, x0, run, moved, ring, state, disp, window, confirm):  # pragma: no cover
    """One sample; ``state`` = [ring position, samples so far]; returns the first stuck channel
    or -1. Arrays are the detector's (module ``exo_rt.loop.stuck``)."""
    pos = state[0]
    samples = state[1]
    old = (pos + 1) % window if samples >= window - 1 else 0
    first = -1
    for i in range(idx.shape[0]):
        x = packed[idx[i]]
        r = packed[ref_idx[i]]
        if x == x0[i]:
            run[i] += 1
        else:
            run[i] = 1
            x0[i] = x
        ring[pos, i] = r
        d = abs(r - ring[old, i])
        disp[i] = d
        if d >= thr[i]:
            moved[i] += 1
        else:
            moved[i] = 0
        if first < 0 and run[i] >= window and moved[i] >= confirm:
            first = i
    state[0] = (pos + 1) % window
    state[1] = samples + 1
    return first
