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


def _health(nodes: int, unprotected: int) -> "HardwareHealth":
    from exo_rt.loop.hardware import HardwareHealth

    return HardwareHealth(tuple(range(1, nodes + 1)), np.array([1, 2, 1, 5, 1][:nodes], dtype=np.int64),
                          np.zeros(nodes, dtype=np.int64), np.zeros(nodes, dtype=np.int64),
                          np.zeros(nodes, dtype=np.int64), panel=nodes - 1,
                          unprotected=tuple(f"m{i}" for i in range(unprotected)),
                          unprotected_age=np.zeros(unprotected, dtype=np.int64),
                          unprotected_budget=np.arange(1, unprotected + 1, dtype=np.int64))


def test_compiled_cycle_matches_observe_silent_detect() -> None:
    """``FaultMonitor.cycle`` (the compiled kernel, exo_rt.loop.monitor_kernel) against
    observe + silent_nodes + detect (the generic methods, with the numpy stuck detector) on one
    random stream of cycles that produces every fault of the chain, and no fault (positive and
    negative controls): the fault, the silent count, the stuck channel, the E2E window and its
    sums, the packed buffers and every array of the stuck detector, bit for bit, every cycle."""
    from exo_rt.loop.hardware import Measurement
    from exo_rt.loop.lifecycle import Fault, State
    from exo_rt.loop.stuck import StuckDetector, default_channels

    cfg = load_config(resolve_config("exo7-bench-fd"), budget_check=False)
    s = cfg.lifecycle
    lo, hi = cfg.bus.measurement_ranges()
    n, m = 7, 7
    joints, links = [f"j{i}" for i in range(n)], [f"l{i}" for i in range(m)]
    chans = default_channels(joints, links, [0, 1, 2, 3, 4, 5, 6], [True] * (5 * n + m))
    qlo, qhi = np.full(n, -1.0), np.full(n, 1.0)

    def limit(q: np.ndarray) -> bool:
        return any(x < a or x > b for x, a, b in zip(q.tolist(), qlo.tolist(), qhi.tolist()))

    def monitor(compiled: bool) -> FaultMonitor:
        st = StuckDetector(s.stuck(), chans, compiled=compiled)
        return FaultMonitor(s, 5, (lo, hi), limit, 3, st, joint_limits=(qlo, qhi) if compiled else None,
                            compiled=compiled)

    fast, ref = monitor(True), monitor(False)
    assert fast._kernel is not None and ref._kernel is None
    meas, health = Measurement(n, m), _health(5, 2)
    rng = np.random.default_rng(5)
    seen: dict[Fault, int] = {}
    frozen, frozen_val, event, quiet = -1, 0.0, 0, State.RUNNING
    states = list(State)
    for c in range(2100):
        t = c * 0.02
        base = 0.4 * np.sin(t + np.arange(n))
        meas.q[:], meas.v[:], meas.q0[:] = base, 2.0 * np.cos(t + np.arange(n)), base + 1e-3
        meas.v0[:], meas.a0[:] = meas.v, -base
        meas.f[:] = 20.0 * np.sin(0.5 * t + np.arange(m))
        meas.panel[:] = 0.0
        meas.drive_faulted[:] = False
        meas.complete = True
        health.bus_off = False
        health.node_age[:] = rng.integers(0, 3, 5)
        health.unprotected_age[:] = rng.integers(0, 3, 2)
        health.e2e_errors[:] = 0
        state = State.RUNNING
        if c % 150 == 0:  # a new regime: one kind of trouble (or none) for the next cycles
            event = (c // 150) % 14
            frozen = int(rng.integers(0, 5 * n + m)) if event == 13 else -1
            frozen_val = float(fast._buf[frozen]) if frozen >= 0 else 0.0
            quiet = states[int(rng.integers(0, len(states)))]
        r = rng.random()
        if event == 1 and r < 0.05:
            health.bus_off = True
        elif event == 2 and r < 0.05:
            meas.panel[3] = 1.0
        elif event == 3:
            state = quiet
        elif event == 4 and r < 0.1:
            health.node_age[int(rng.integers(0, 5))] = int(rng.integers(140, 900))
        elif event == 5 and r < 0.1:
            health.unprotected_age[int(rng.integers(0, 2))] = int(rng.integers(140, 400))
        elif event == 6:
            health.e2e_errors[:] = rng.integers(0, 2, 5) * (rng.random(5) < 0.4)
        elif event == 7 and r < 0.1:
            meas.drive_faulted[int(rng.integers(0, n))] = True
            fast.resetting = ref.resetting = int(rng.integers(0, 2))
        elif event == 8 and r < 0.1:
            i = int(rng.integers(0, 5 * n + m))
            special = [np.nan, np.inf, -np.inf, 14.0, -300.0]
            (meas.q, meas.v, meas.f, meas.q0, meas.v0)[min(i // n, 4)][i % n] = special[int(rng.integers(0, 5))]
        elif event == 9 and r < 0.1:
            meas.q[int(rng.integers(0, n))] = float(rng.choice([-1.5, 1.5, -1.0, 1.0]))
        elif event == 10 and r < 0.2:
            meas.f[int(rng.integers(0, m))] = float(rng.choice([lo[2 * n], hi[2 * n]]))  # saturated
        elif event == 11 and r < 0.05:
            fast.defer(Fault.ADAPTATION)
            ref.defer(Fault.ADAPTATION)
        elif event == 12 and r < 0.3:
            meas.complete = False
        if frozen >= 0:  # a channel frozen while its reference moves: SENSOR_STUCK after the window
            arrays = (meas.q, meas.v, meas.f, meas.q0, meas.v0, meas.a0)
            sizes = (n, n, m, n, n, n)
            i = frozen
            for a, size in zip(arrays, sizes):
                if i < size:
                    a[i] = frozen_val
                    break
                i -= size
        if c == 1000:  # the hardware's arrays rebound: checked again by the dispatcher, then native
            health.node_age = health.node_age.copy()
            meas.q = meas.q.copy()
        ref.observe(health)
        want_silent = ref.silent_nodes(health)
        want = ref.detect(meas, health, state, want_silent)
        got = fast.cycle(meas, health, state)
        assert got is want, (c, event, got, want)
        assert fast.silent == want_silent, c
        assert fast.stuck_channel == ref.stuck_channel, c
        for name in ("_win", "_sum", "_buf", "_sbuf"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=f"{name} cycle {c}")
        for name in ("_x0", "_run", "_moved", "_ring", "_disp"):
            np.testing.assert_array_equal(getattr(fast.stuck, name), getattr(ref.stuck, name),
                                          err_msg=f"stuck {name} cycle {c}")
        assert int(fast._out[3]) == ref._i
        assert fast._hw_checked[0] is meas.q and fast._hw_checked[9] is health.node_age
        fast.after_detect(meas)
        ref.after_detect(meas)
        seen[want] = seen.get(want, 0) + 1
    every = {Fault.NONE, Fault.BUS_OFF, Fault.ESTOP, Fault.BUS_TIMEOUT, Fault.E2E, Fault.DRIVE_FAULT,
             Fault.SENSOR_FAULT, Fault.SENSOR_STUCK, Fault.LIMIT, Fault.ADAPTATION}
    assert every <= set(seen), seen
