"""The free-running emulator's SYNC phase discipline (plant_emulator.phase.PhaseLock) on
synthetic SYNC streams: pure, no processes, no clocks.

A simulated own clock (absolute deadlines t0 + k P, t0 moved only by the lock's corrections)
sees SYNCs of a controller clock at an arbitrary start phase, with jitter, late outliers and a
silent stretch; the lock must place the deadline ``lead`` before the SYNC arrival, never move
the clock by more than ``max_slew`` a period, and keep its phase without SYNCs."""

from __future__ import annotations

import random

import pytest

from plant_emulator.config import ConfigError, parse_config
from plant_emulator.phase import PhaseLock, wrap

P = 2_000_000  # 500 Hz, ns
LEAD = 200_000


def _run(lock: PhaseLock, sync_offset: int, periods: int, jitter: int = 0, late_every: int = 0,
         silent: range = range(0), seed: int = 0, t0: int = 0) -> tuple[list[int], list[int]]:
    """Own deadlines t0 + k P, t0 moved by the lock (``t0``: the moves of earlier runs); the
    controller's SYNC k arrives at sync_offset + k P (+ jitter, + a 1.5 ms late outlier every
    ``late_every``). Returns (phase errors seen, moves made)."""
    rng = random.Random(seed)
    errors, moves = [], []
    for k in range(periods):
        deadline = t0 + (k + 1) * P  # the step of deadline k is done: the next one is pending
        if k not in silent:
            arrival = sync_offset + k * P + rng.randint(0, jitter)
            if late_every and k % late_every == late_every - 1:
                arrival += 1_500_000
            errors.append(lock.observe(arrival, deadline))
        c = lock.correction()
        moves.append(c)
        t0 += c
    return errors, moves


def _phase(lock: PhaseLock, moves: list[int], sync_offset: int) -> int:
    """Where the clock's deadlines sit relative to SYNC arrival minus lead (0: locked)."""
    return wrap(sync_offset - lock.lead_ns - sum(moves), P)


@pytest.mark.parametrize("offset", [0, 150_000, 999_000, 1_000_000, 1_000_001, 1_900_000])
def test_the_lock_acquires_any_start_phase_with_a_bounded_slew(offset: int) -> None:
    lock = PhaseLock(P, LEAD, gain=0.25, max_slew_ns=20_000)
    _errors, moves = _run(lock, offset, 200)
    assert max(abs(c) for c in moves) <= 20_000  # never more than the slew bound a period
    assert abs(_phase(lock, moves, offset)) <= 4  # locked (to the rounding): deadline = arrival - lead
    # half a period at 20 us a period takes 50 periods: the bound did act on the far phases
    far = abs(wrap(offset - LEAD, P)) > 100_000
    assert (lock.slew_limited > 0) == far
    assert lock.locked >= 200 - 60


def test_jitter_and_late_syncs_move_the_phase_by_at_most_the_slew() -> None:
    """Up to 100 us of arrival jitter and a 1.5 ms late SYNC every 50: the phase stays within the
    jitter (the late one moves it by max_slew, and the next SYNCs take it back)."""
    lock = PhaseLock(P, LEAD, gain=0.25, max_slew_ns=20_000)
    _e, first = _run(lock, 700_000, 100)  # locked first
    t0, limited = sum(first), lock.slew_limited
    errors, moves = _run(lock, 700_000, 1000, jitter=100_000, late_every=50, seed=1, t0=t0)
    assert max(abs(c) for c in moves) <= 20_000
    assert lock.slew_limited > limited  # the outliers hit the bound (positive control of the clamp)
    # the deadlines never drift out of the window before the SYNC: within jitter + 2 slews
    drift = [abs(wrap(700_000 - LEAD - t0 - sum(moves[:i]), P)) for i in range(len(moves))]
    assert max(drift) <= 100_000 + 2 * 20_000
    # the outliers were seen (1.5 ms late wraps to 0.5 ms early: either way bounded by the slew)
    assert max(abs(e) for e in errors) > 400_000


def test_without_syncs_the_clock_keeps_its_phase() -> None:
    lock = PhaseLock(P, LEAD)
    _errors, moves = _run(lock, 1_234_567, 400)
    locked = sum(moves)
    _errors, moves2 = _run(lock, 1_234_567 + 500_000, 300, silent=range(0, 300), t0=locked)
    assert moves2 == [0] * 300 and lock.observed == 400  # silence: no move at all
    _errors, moves3 = _run(lock, 1_234_567 + 500_000, 300, t0=locked)  # the controller is back, shifted
    assert sum(abs(c) for c in moves3) > 0
    assert abs(wrap(1_234_567 + 500_000 - LEAD - locked - sum(moves3), P)) <= 4


def test_bad_settings_are_refused_and_the_config_keys_checked(tmp_path) -> None:
    with pytest.raises(ValueError, match="lead"):
        PhaseLock(P, P)
    with pytest.raises(ValueError, match="gain"):
        PhaseLock(P, LEAD, gain=0.0)
    assert PhaseLock(P, LEAD).max_slew_ns == P // 100
    base = {"emulator": {"dbc": "fd"}, "bus": [{"name": "b", "interface": "virtual", "channel": "x"}]}
    cfg = parse_config(base, "ok.toml", tmp_path)
    assert (cfg.sync_phase, cfg.sync_lead, cfg.sync_slew) == ("lock", 0.1, 0.01)
    for key, val, msg in (("sync_phase", "pll", r"key 'sync_phase' must be one of \['lock', 'free'\]"),
                          ("sync_lead", 0.5, r"key 'sync_lead' must be a share of the period in \[0, 0.5\)"),
                          ("sync_slew", 0.0, r"key 'sync_slew' must be > 0.0"),
                          ("sync_slew", 0.2, r"key 'sync_slew' must be a share of the period in \(0, 0.1\]")):
        d = {"emulator": {"dbc": "fd", key: val}, "bus": base["bus"]}
        with pytest.raises(ConfigError, match=r"bad.toml \[emulator\]: " + msg):
            parse_config(d, "bad.toml", tmp_path)


def test_the_report_reads_the_command_ordering_from_the_emulator() -> None:
    from exo_rt.bench.report import command_ordering

    got = command_ordering({"cmd_age_hist": [90, 6, 3, 1], "phase_lock": {"observed": 100}})
    assert got == {"command_age_hist": [90, 6, 3, 1], "offline_ordering_ratio": 0.9,
                   "phase_lock": {"observed": 100}}
    # lockstep (no histogram counted) and a run without a DONE: nothing claimed
    assert command_ordering({"cmd_age_hist": [0, 0, 0, 0]})["offline_ordering_ratio"] is None
    assert command_ordering(None) == {"command_age_hist": None, "offline_ordering_ratio": None,
                                      "phase_lock": None}


def test_the_compared_window_ends_with_the_walk(tmp_path) -> None:
    """Truth rows on the monotonic clock, the walk's end on the wall clock: the running window
    (cycles) is cut at the last cycle stepped before the walk ended, never lengthened."""
    import numpy as np

    from exo_rt.bench.report import walk_window

    wall = 100.0 + 0.002 * np.arange(50)
    sync = np.r_[[-1] * 10, np.arange(40)]
    np.savez(tmp_path / "truth.npz", wall=wall, sync=sync, t=np.zeros(50))
    now = (1_000_000.0, 100.0)  # time.time() 1e6 when time.monotonic() was 100
    end = 1_000_000.0 + 0.002 * 30 + 1e-4  # the walk ended just after row 30 (cycle 20)
    assert walk_window(tmp_path / "truth.npz", (5, None), end, now) == (5, 21)
    assert walk_window(tmp_path / "truth.npz", (5, 12), end, now) == (5, 12)  # never lengthened
    assert walk_window(tmp_path / "truth.npz", (5, None), None, now) == (5, None)  # no walk end known
