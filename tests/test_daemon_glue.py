"""exo_rt.loop.glue_kernel (the daemon's work around the pipeline's step) against the numpy
statements it replaces (``Daemon._fill_measurement``, ``slot_cycle.min() >= k``, two ``copyto``,
``np.all(np.isfinite(tau))`` and ``SetpointGate.check``'s in-limits test), bit for bit, on random
values with NaN, ±inf, -0.0 and values at, just past and far past the limits; both answers of
every test occur (positive and negative controls)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from exo_rt.control.compiled import load_kernels
from exo_rt.loop.daemon import Daemon
from exo_rt.loop.hardware import Measurement

SPECIAL = (np.nan, np.inf, -np.inf, -0.0, 0.0)


class _Dm:
    def __init__(self, n: int, m: int) -> None:
        self.t = 0.0
        self.q, self.v, self.q0, self.v0, self.a0 = (np.zeros(n) for _ in range(5))
        self.f = np.zeros(m)


def _reference_fill(dm: _Dm, hw: Measurement, enc: bool) -> None:
    """Daemon._fill_measurement itself (the generic path) on a stand-in for the daemon."""
    Daemon._fill_measurement(SimpleNamespace(meas=dm, dt=1e-3, q0_from_encoders=enc), 100, hw)  # type: ignore[arg-type]


def test_fill_matches_the_copies_and_the_slot_check() -> None:
    glue = load_kernels("exo_rt.loop.glue_kernel")
    rng = np.random.default_rng(2)
    n, m = 7, 7
    hw = Measurement(n, m)
    fb = np.zeros(7 * n)  # the hardware's measurement arrays are views of one block
    hw.q, hw.v, hw.f, hw.q0, hw.v0, hw.a0 = (fb[i * n:(i + 1) * n] for i in range(6))
    answers = {True: 0, False: 0}
    for enc in (False, True):
        a, b = _Dm(n, m), _Dm(n, m)
        for trial in range(300):
            fb[:] = rng.normal(size=fb.size)
            fb[rng.integers(0, fb.size)] = SPECIAL[trial % 5]
            slots = rng.integers(95, 105, size=int(rng.integers(1, 12))).astype(np.int64)
            k = 100
            got = glue.fill(k, hw.q, hw.v, hw.f, hw.q0, hw.v0, hw.a0, a.q, a.v, a.f, a.q0, a.v0, a.a0,
                            enc, slots)
            _reference_fill(b, hw, enc)
            want = int(slots.min()) >= k
            assert got is want or got == want
            answers[bool(want)] += 1
            for name in ("q", "v", "f", "q0", "v0", "a0"):
                assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), (enc, trial, name)
    assert answers[True] > 20 and answers[False] > 20, answers


def test_post_matches_the_copies_the_finite_check_and_the_gate() -> None:
    glue = load_kernels("exo_rt.loop.glue_kernel")
    rng = np.random.default_rng(4)
    n = 7
    u_max = np.array([3000.0, 2500.0, 2500.0, 80.0, 2500.0, 2500.0, 80.0])
    ud_a, u_a, ud_b, u_b = (np.zeros(n) for _ in range(4))
    seen = {(f, g): 0 for f in (0, 1) for g in (0, 2)}
    for trial in range(2000):
        ud = rng.normal(size=n) * u_max * 0.5
        ua = np.clip(ud * 0.9, -u_max, u_max)
        tau = rng.normal(size=n) * 50.0
        kind = trial % 8
        j = int(rng.integers(0, n))
        if kind == 1:
            tau[j] = SPECIAL[int(rng.integers(0, 3))]
        elif kind == 2:
            ua[j] = u_max[j] * rng.choice([-1.0, 1.0])  # at the limit: within
        elif kind == 3:
            ua[j] = np.nextafter(u_max[j], np.inf) * rng.choice([-1.0, 1.0])  # just past
        elif kind == 4:
            ua[j] = SPECIAL[int(rng.integers(0, 5))]
        elif kind == 5:
            ua[j] = u_max[j] * 3.0
        elif kind == 6:
            tau[j], ua[j] = np.nan, np.nan
        fl = glue.post(ud, ua, tau, ud_a, u_a, u_max)
        np.copyto(ud_b, ud)
        np.copyto(u_b, ua)
        finite = bool(np.all(np.isfinite(tau)))
        within = all(-m <= x <= m for x, m in zip(u_b.tolist(), u_max.tolist()))
        assert (bool(fl & 1), bool(fl & 2)) == (finite, within), (trial, fl, tau, ua)
        assert ud_a.tobytes() == ud_b.tobytes() and u_a.tobytes() == u_b.tobytes(), trial
        seen[(fl & 1, fl & 2)] += 1
    assert all(c > 50 for c in seen.values()), seen


def test_slow_cycles_keep_their_phases_and_cpu_up_to_the_bound() -> None:
    """Daemon._note_slow: the first SLOW_CYCLES_KEPT slow cycles with their phases (us), busy as
    their sum and the thread's CPU beside it; every slow cycle counted after the bound too."""
    from exo_rt.loop.daemon import SLOW_CYCLES_KEPT

    d = SimpleNamespace(slow_cycles=[], slow_total=0)
    n = SLOW_CYCLES_KEPT + 5
    for k in range(n):
        Daemon._note_slow(d, k, 10_000_000_000 + k, 1_000 * k, (2_000_000, 300_000, 100_000, 50_000, 25_000),  # type: ignore[arg-type]
                          400_000)
    assert d.slow_total == n and len(d.slow_cycles) == SLOW_CYCLES_KEPT
    row = d.slow_cycles[3]
    assert row == {"cycle": 3, "t_monotonic_s": 10.000000003, "wake_late_us": 3.0, "busy_us": 2475.0,
                   "cpu_us": 400.0, "rx": 2000.0, "pipeline": 300.0, "tx": 100.0, "telemetry": 50.0,
                   "other": 25.0}
    assert d.slow_cycles[-1]["cycle"] == SLOW_CYCLES_KEPT - 1
