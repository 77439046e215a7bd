"""Absolute-deadline cycle clock and the timing statistics (exo_rt.loop.scheduler), without
timing asserts: the deadlines are arithmetic on the clock's own start, and a cycle made late on
purpose must be counted as an overrun and its passed deadlines dropped."""

from __future__ import annotations

import time

import numpy as np

from exo_rt.loop.scheduler import CycleClock, TimingStats, prefaulted

PERIOD = 2_000_000  # ns


def test_deadlines_are_absolute_from_the_start() -> None:
    c = CycleClock(PERIOD)
    c.start()
    for _ in range(5):
        c.wait()
        c.advance()
    assert c.k == 5 and c.overruns == 0
    assert c.deadline == c.t0 + 5 * PERIOD  # no drift: never measured from the wake-up


def test_a_late_cycle_is_an_overrun_and_skips_passed_deadlines() -> None:
    c = CycleClock(PERIOD)
    c.start()
    c.wait()
    time.sleep(3.5 * PERIOD * 1e-9)  # the cycle's work takes past two more deadlines
    c.advance()
    assert c.overruns == 1 and c.skipped >= 3
    assert c.deadline > time.monotonic_ns() - PERIOD  # the next deadline is one still ahead
    assert (c.deadline - c.t0) % PERIOD == 0


def test_summary_percentiles_come_from_the_recorded_window() -> None:
    s = TimingStats(window=100, period_ns=PERIOD)
    for i in range(250):  # wraps the window twice: only the last 100 count
        s.record(start=i * PERIOD + 1000 * (i % 10), deadline=i * PERIOD, compute_ns=10_000 + i,
                 latency_ns=50_000)
    out = s.summary(overruns=5)
    assert out["cycles"] == 250 and out["overrun_rate"] == 5 / 250
    assert out["compute_max_us"] == (10_000 + 249) / 1000
    assert out["jitter_max_us"] == 9.0 and out["latency_p50_us"] == 50.0


def _rss_kib() -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))


def test_the_window_is_mapped_when_allocated_not_while_the_loop_fills_it() -> None:
    n = 4_000_000  # 32 MB per array
    before = _rss_kib()
    a = prefaulted(n)
    mapped = _rss_kib() - before
    assert mapped > 0.9 * n * 8 / 1024  # every page resident before the first write
    a[:] = 1  # what the loop's writes would do: no new pages now
    assert _rss_kib() - before - mapped < 0.05 * n * 8 / 1024
    assert not np.any(prefaulted(10))


def test_a_phase_row_put_at_once_equals_its_phases_added_one_by_one() -> None:
    """CyclePhases.put (the daemon's one row write a cycle) against add per phase + end: the
    same ring, counts and summary, across the ring's wrap; and TimingStats' last period as a
    plain int is the one recorded."""
    import numpy as np

    from exo_rt.loop.phases import DAEMON_PHASES, CyclePhases
    from exo_rt.loop.scheduler import TimingStats

    rng = np.random.default_rng(0)
    a, b = CyclePhases(DAEMON_PHASES, 50), CyclePhases(DAEMON_PHASES, 50)
    t = TimingStats(8, 1_000_000)
    start = 0
    for _ in range(137):
        row = tuple(int(x) for x in rng.integers(0, 2_000_000, len(DAEMON_PHASES)))
        a.put(row)
        for i, ns in enumerate(row):
            b.add(i, ns)
        b.end()
        start += int(rng.integers(900_000, 1_100_000))
        t.record(start, start - 5, 100, 200)
        assert type(t.last_period) is int and t.last_period == t.period[(t.n - 1) % t.window]
    assert a.n == b.n == 137 and np.array_equal(a._ns, b._ns) and a.summary() == b.summary()
    assert a.summary()["busy"]["p50_us"] > 0
