"""FaultMonitor._implausible (plain floats, the daemon's every cycle) against the numpy reference
``implausible`` bit for bit, over the shipped bench config's signal ranges: values inside, at, just
past and far past each limit, NaN, ±inf, -0.0, and the all-plausible buffer (positive control)."""

from __future__ import annotations

import numpy as np

from exo_rt.loop.config import load_config
from exo_rt.loop.faults import FaultMonitor, implausible
from exo_rt.resources import resolve_config


def test_implausible_matches_the_numpy_reference() -> None:
    cfg = load_config(resolve_config("exo7-bench-fd"), budget_check=False)
    lo, hi = cfg.bus.measurement_ranges()
    mon = FaultMonitor(cfg.lifecycle, 0, (lo, hi), lambda q: False, 3)
    n = lo.size
    assert n >= 20 and mon._buf.shape == (n,)
    rng = np.random.default_rng(11)
    mid = np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (lo + hi), 0.0)
    special = np.array([np.nan, np.inf, -np.inf, -0.0, 0.0])
    verdicts = {True: 0, False: 0}
    for trial in range(600):
        b = mid.copy()
        for i in rng.choice(n, size=rng.integers(0, 4), replace=False):
            kind = rng.integers(0, 6)
            if kind == 0:
                b[i] = special[rng.integers(0, special.size)]
            elif kind == 1:
                b[i] = lo[i] if rng.random() < 0.5 else hi[i]  # at a limit: plausible
            elif kind == 2:
                b[i] = np.nextafter(lo[i], -np.inf) if rng.random() < 0.5 else np.nextafter(hi[i], np.inf)
            elif kind == 3:
                b[i] = lo[i] + (hi[i] - lo[i]) * rng.random()
            else:
                b[i] = (hi[i] - lo[i]) * rng.normal(0.0, 2.0)
        np.copyto(mon._buf, b)
        want = implausible(b, lo, hi)
        assert mon._implausible() is want, (trial, b)
        verdicts[want] += 1
    # both answers were exercised, the all-plausible midpoint among them
    assert verdicts[True] > 100 and verdicts[False] > 100, verdicts
    np.copyto(mon._buf, mid)
    assert mon._implausible() is False and implausible(mid, lo, hi) is False
