"""The control step's shortcuts give the same numbers, bit for bit, as the generic computations
they replace (the per-cycle cost work of exo_rt.control; tests/test_hot_paths.py has the model's).

- CommandLimiter: the all-finite / all-inside-the-walls fast tests and min/max for np.clip,
  against the per-entry computation written out here.
- DesiredImpedance.step_block: eq. 5 on stacked rows, against the per-row statements.
- LSAdaptation.update: one state buffer, cheaper guards and the |ε_f|² divergence shortcut,
  against the update written out here in its original statement order.
- _inv, _cond_and_solve: numpy's gufuncs without the np.linalg wrappers, against np.linalg,
  including the singular and non-finite cases.
- the laws' in-place staging (ControlPipeline fills law.staging_input()) against staging by copy,
  and ControlPipeline's one-r(q)-per-cycle against torques_from_setpoints / setpoints_from_torques.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_rt.control import AdaptationSettings, ControlInput, make_law
from exo_rt.control.adaptation import (LSAdaptation, _all_finite2, _eps_above, _inv,
                                       project_physical)
from exo_rt.control.baselines import _cond_and_solve
from exo_rt.control.estimation import StateEstimator, UserMotionFilter
from exo_rt.control.filters import RegressorFilter, FilterParams
from exo_rt.control.impedance import DesiredImpedance
from exo_rt.control.limits import CommandLimiter, LimiterSettings
from exo_rt.control.pipeline import ControlPipeline
from exo_rt.control.types import ImpedanceParams
from exo_rt.model import load_exo7
from exo_rt.model.actuators import moment_arms, setpoints_from_torques, torques_from_setpoints

DT = 1e-3


@pytest.fixture(scope="module")
def exo7():
    return load_exo7()


def _same(a, b) -> bool:
    """Bit-for-bit equal arrays (NaN where NaN, same signed zeros)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b)))) and \
        bool(np.array_equal(np.signbit(a), np.signbit(b)))


# --- CommandLimiter ---------------------------------------------------------------------------

def _reference_limiter_step(lim: CommandLimiter, applied: np.ndarray, q, v, u_desired):
    """The limiter's per-entry computation (module docstring order), on a copy of its state."""
    s = lim.settings
    u = np.array(u_desired, dtype=np.float64)
    nonfinite = ~np.isfinite(u)
    if nonfinite.any():
        u[nonfinite] = (applied * s.nonfinite_decay)[nonfinite]
    pen = np.maximum(lim.inner_lo - q, 0.0) + np.minimum(lim.inner_hi - q, 0.0)
    wall = pen != 0.0
    tw = np.zeros_like(u)
    if wall.any():
        tw = pen * s.wall_stiffness - v * s.wall_damping
        tw = np.where(pen > 0, np.maximum(tw, 0.0), np.minimum(tw, 0.0)) * wall
        u = u + tw / moment_arms(lim.actuators, q, np.zeros_like(u))
    saturated = np.abs(u) > lim.limit
    u = np.clip(u, -lim.limit, lim.limit)
    lo, hi = applied - lim.max_step, applied + lim.max_step
    rate = (u < lo) | (u > hi)
    return np.clip(u, lo, hi), u, dict(nonfinite=nonfinite, wall=wall, saturated=saturated,
                                       rate_limited=rate), tw


def test_limiter_fast_paths_equal_the_per_entry_computation(exo7) -> None:
    rng = np.random.default_rng(5)
    lim = CommandLimiter(exo7, DT, LimiterSettings(rate_scale=50.0))
    lo, hi = exo7.joint_limits[:, 0], exo7.joint_limits[:, 1]
    limit = np.array([a.limit for a in exo7.actuators])
    for k in range(600):
        q = rng.uniform(lo - 0.02, hi + 0.02) if k % 3 == 0 else rng.uniform(lo + 0.05, hi - 0.05)
        if k % 97 == 5:
            q[rng.integers(7)] = np.nan
        v = rng.normal(size=7)
        u = rng.normal(size=7) * limit * (2.0 if k % 5 == 0 else 0.3)
        if k % 11 == 3:
            u[rng.integers(7)] = [np.nan, np.inf, -np.inf][k % 3]
        r = moment_arms(exo7.actuators, q, np.zeros(7)) if k % 2 else None
        applied_before = lim.applied.copy()
        want_applied, want_desired, want_flags, want_tw = _reference_limiter_step(
            lim, applied_before, q, v, u)
        got = lim.step(q, v, u, r)
        assert _same(got, want_applied) and _same(lim.desired, want_desired), k
        for name, want in want_flags.items():
            assert np.array_equal(getattr(lim.flags, name), want), (k, name)
        assert _same(lim.wall_torque, want_tw), k


# --- DesiredImpedance -------------------------------------------------------------------------

def test_stacked_impedance_generator_equals_the_per_row_statements() -> None:
    rng = np.random.default_rng(2)
    params = ImpedanceParams(Md=(0.1, 0.2, 0.1, 0.3, 0.1, 0.2, 0.1), Cd=10.0, Kd=(100.0,) * 7)
    gen, ref = DesiredImpedance(params, 7, DT), DesiredImpedance(params, 7, DT)
    md, cd, kd = params.vectors(7)
    bank = ref._bank
    qd = np.zeros((3, 7))
    for _ in range(200):
        q0, v0, a0, f = rng.normal(size=(4, 7))
        gen.step(q0, v0, a0, f, *qd)
        # eq. 5 as written before the rows were stacked
        dd = (f - cd * bank.xd) - kd * bank.x
        dd *= 1.0 / md
        want = (q0 + bank.x, v0 + bank.xd, a0 + dd)
        bank.advance(f)
        for got_row, want_row in zip(qd, want):
            assert _same(got_row, want_row)
        assert _same(gen.delta_dd, dd)


# --- LSAdaptation -----------------------------------------------------------------------------

class _ReferenceLS:
    """LSAdaptation.update in its original statement order (separate p̂, H, P buffers, guards as
    sums of numpy reductions, np.linalg.inv, the full divergence test)."""

    def __init__(self, ad: LSAdaptation):
        self.ad = ad
        self.p_hat, self.H, self.P = ad.p_hat.copy(), ad.H.copy(), ad.P.copy()
        self.good = (self.p_hat.copy(), self.H.copy(), self.P.copy())
        self.info = ad.info.copy()
        self.e2_fast = self.e2_slow = self.since = 0.0
        self.frozen_count = self.resets = 0

    def _fin(self, a, b) -> bool:
        return math.isfinite(a.sum() + b.sum())

    def _revert(self):
        self.p_hat, self.H, self.P = (x.copy() for x in self.good)
        self.frozen_count += 1

    def update(self, eps_f, W_f):
        ad, s = self.ad, self.ad.settings
        self.frozen = self.projected = False
        if not self._fin(eps_f, W_f):
            self._revert()
            self.frozen = True
            return
        e2 = float(np.dot(eps_f, eps_f))
        self.e2_fast += ad._a_fast * (e2 - self.e2_fast)
        self.e2_slow += ad._a_slow * (e2 - self.e2_slow)
        self.since += ad.dt
        if self.since >= s.reset_holdoff_s and self.e2_fast > s.reset_ratio * self.e2_slow + s.reset_floor:
            self.P = ad._P0.copy()
            self.resets += 1
            self.since = 0.0
        wtw = np.dot(W_f.T, W_f) * ad.dt
        self.info += wtw
        self.P = self.P * ad._keep + ad._bP0 + wtw
        self.P = (self.P + self.P.T) * 0.5
        H = np.linalg.inv(self.P)
        self.H = (H + H.T) * 0.5
        self.p_hat = self.p_hat - np.dot(self.H, np.dot(W_f.T, eps_f)) * ad.dt
        if self.p_hat[1] < 0.0:
            self.p_hat -= self.H[:, 1] * (self.p_hat[1] / self.H[1, 1])
            self.p_hat[1] = 0.0
            self.projected = True
        self.projected = project_physical(self.p_hat) or self.projected
        if not self._fin(self.p_hat, self.H):
            self._revert()
            self.frozen = True
            return
        self.good = (self.p_hat.copy(), self.H.copy(), self.P.copy())
        self.diverged = bool(not np.all(np.isfinite(self.p_hat))
                             or np.max(np.abs(self.p_hat)) > s.p_bound
                             or np.abs(eps_f).max() > s.eps_bound)


@pytest.mark.parametrize("eps_scale", [1.0, 3e5])  # 3e5: the ε divergence test trips at times
def test_ls_update_equals_its_original_statement_order(eps_scale: float) -> None:
    rng = np.random.default_rng(int(eps_scale))
    ad = LSAdaptation(AdaptationSettings(mode="safeguarded", reset_holdoff_s=0.05), DT, 7)
    ref = _ReferenceLS(ad)
    p_true = np.array([50.0, 1.0, 16.0, 5.12])
    projected = diverged = False
    for k in range(800):
        W = rng.normal(size=(7, 4)) * (3.0 if k < 400 else 0.3)
        if k == 400:
            p_true = np.array([20.0, 0.2, 4.0, 1.0])  # a load change: the reset detector fires
        eps = W @ (ad.p_hat - p_true) + rng.normal(size=7) * eps_scale * (k % 7 == 0)
        if k % 131 == 17:
            eps[3] = np.nan  # freeze-and-revert
        ad.update(eps, W)
        ref.update(eps, W)
        assert _same(ad.p_hat, ref.p_hat) and _same(ad.H, ref.H) and _same(ad.P, ref.P), k
        assert (ad.frozen, ad.projected, ad.frozen_count, ad.resets) == \
            (ref.frozen, ref.projected, ref.frozen_count, ref.resets), k
        if not ad.frozen:
            assert ad.diverged == ref.diverged, k
            diverged |= ad.diverged
        projected |= ad.projected
    assert ad.resets >= 1 and ad.frozen_count >= 1 and projected
    assert diverged == (eps_scale > 1.0)


def test_guard_sums_and_eps_bound_shortcut() -> None:
    rng = np.random.default_rng(9)
    for _ in range(200):
        a, b = rng.normal(size=7) * 1e3, rng.normal(size=(7, 4))
        k = rng.integers(0, 4)
        if k == 1:
            a[rng.integers(7)] = np.nan
        elif k == 2:
            b[rng.integers(7), rng.integers(4)] = -np.inf
        assert _all_finite2(a, b) == math.isfinite(a.sum() + b.sum())
        bound = float(rng.choice([1e2, 1e3, 3e3]))
        e2 = float(np.dot(a, a))
        full = bool(np.abs(a).max() > bound)
        assert _eps_above(a, bound) == full
        if e2 < bound * bound:  # the update's shortcut: then the full test must say False
            assert not full


def _outcome(fn):
    """fn()'s result, or the type of what it raised."""
    try:
        return fn()
    except Exception as exc:  # noqa: BLE001 - the point is to compare whatever happens
        return type(exc)


def _same_outcome(a, b) -> bool:
    if isinstance(a, type) or isinstance(b, type):
        return a is b
    if isinstance(a, tuple):
        return len(a) == len(b) and all(_same_outcome(x, y) for x, y in zip(a, b))
    return _same(a, b)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_raw_inverse_equals_np_linalg_inv_and_keeps_its_errors() -> None:
    rng = np.random.default_rng(4)
    for _ in range(100):
        A = rng.normal(size=(4, 4))
        P = A @ A.T + 0.1 * np.eye(4)
        assert _same(_inv(P, P.reshape(-1)), np.linalg.inv(P)) and _same(_inv(P), np.linalg.inv(P))
    for bad in (np.zeros((4, 4)), np.diag([np.nan, 1.0, 1.0, 1.0]), np.diag([np.inf, 1, 1, 1.0]),
                np.full((4, 4), np.inf)):
        want = _outcome(lambda: np.linalg.inv(bad))
        assert _same_outcome(_outcome(lambda: _inv(bad)), want)
        assert _same_outcome(_outcome(lambda: _inv(bad, bad.reshape(-1))), want)
    with pytest.raises(np.linalg.LinAlgError):
        _inv(np.zeros((4, 4)))


def test_cond_and_solve_equal_np_linalg_and_keep_its_errors() -> None:
    rng = np.random.default_rng(8)
    for scale in (1.0, 1e-9, 1e9):
        for _ in range(30):
            M = rng.normal(size=(7, 7)) * scale
            rhs = rng.normal(size=(7, 5))
            cond, x = _cond_and_solve(M, rhs)
            assert cond == float(np.linalg.cond(M)) and _same(x, np.linalg.solve(M, rhs))
    inf_diag, nan_diag = np.eye(7), np.eye(7)
    inf_diag[2, 2], nan_diag[4, 4] = np.inf, np.nan
    for bad in (np.ones((7, 7)), np.zeros((7, 7)), inf_diag, nan_diag, np.diag([1e-300] * 7)):
        rhs = np.ones((7, 5))
        want = _outcome(lambda: (float(np.linalg.cond(bad)), np.linalg.solve(bad, rhs)))
        assert _same_outcome(_outcome(lambda: _cond_and_solve(bad, rhs)), want)


def test_filter_difference_step_equals_step_of_the_difference() -> None:
    rng = np.random.default_rng(6)
    f1, f2 = RegressorFilter(FilterParams(), DT, 7, 4), RegressorFilter(FilterParams(), DT, 7, 4)
    for _ in range(50):
        eps, wp, W = rng.normal(size=7), rng.normal(size=7), rng.normal(size=(7, 4))
        a = f1.step_difference(eps, wp, W)
        b = f2.step(eps - wp, W)
        assert _same(a[0], b[0]) and _same(a[1], b[1])


def test_user_motion_filter_into_a_block_equals_its_own_rows() -> None:
    rng = np.random.default_rng(1)
    f1, f2 = UserMotionFilter(7, DT), UserMotionFilter(7, DT)
    out = np.zeros((3, 7))
    for _ in range(50):
        z = rng.normal(size=(3, 7))
        got = f1.step(*z, out=out)
        want = f2.step(*z)
        assert all(np.shares_memory(g, r) for g, r in zip(got, out)) and _same(out, np.array(want))


# --- laws and pipeline --------------------------------------------------------------------------

def _inputs(exo7, rng, k: int) -> ControlInput:
    q = exo7.joint_limits.mean(axis=1) + 0.2 * np.sin(0.01 * k + np.arange(7))
    return ControlInput(k * DT, q, 0.5 * np.cos(0.01 * k + np.arange(7)), rng.normal(size=7),
                        q + 0.01, rng.normal(size=7) * 0.1, rng.normal(size=7), rng.normal(size=7) * 5,
                        rng.normal(size=7) * 20)


@pytest.mark.parametrize("name", ["proposed", "common", "ls_safeguarded", "ls_paper", "lu_meng"])
def test_in_place_staging_equals_staging_by_copy(exo7, name: str) -> None:
    rng = np.random.default_rng(3)
    own, other = make_law(name, exo7, DT), make_law(name, exo7, DT)
    staged = own.staging_input()
    for k in range(100):
        inp = _inputs(exo7, rng, k)
        for field in ("q", "v", "a", "q0", "v0", "a0", "f"):
            getattr(staged, field)[...] = getattr(inp, field)
        staged.t, staged.tau_applied = inp.t, inp.tau_applied
        a, b = own.step(staged), other.step(inp)
        for field in ("tau", "q_d", "v_d", "a_d", "e", "e0", "p_hat", "eps"):
            x, y = getattr(a, field), getattr(b, field)
            assert (x is None and y is None) or _same(x, y), (k, field)
        assert a.diagnostics == b.diagnostics
    staged.q[2] = np.nan
    with pytest.raises(ValueError, match="ControlInput.q"):
        own.step(staged)


def test_pipeline_equals_the_generic_actuator_and_limiter_calls(exo7) -> None:
    """ControlPipeline computes r(q) once per cycle (MomentArms) and hands it to the limiter;
    composing the generic per-call functions by hand gives the same bits."""
    from plant_emulator.physics.plant import Plant, PlantConfig

    plant = Plant(exo7, PlantConfig(), seed=2)
    plant.reset(0.0)
    pipe = ControlPipeline(exo7, make_law("ls_safeguarded", exo7, DT), compiled=False)
    law = make_law("ls_safeguarded", exo7, DT)
    est, lim = StateEstimator(7, DT), CommandLimiter(exo7, DT)
    acts = exo7.actuators
    drive_y, hist, pos = np.zeros(7), np.zeros((2, 7)), 0
    om = np.array([2.0 * math.pi * a.bandwidth_hz for a in acts])
    keep = np.exp(-om * DT)
    mean = (1.0 - keep) / (om * DT)
    u = np.zeros(7)
    for _ in range(300):
        plant.step(u, DT)
        m = plant.sense()
        out = pipe.step(m)
        v, a = est.step(m.q, m.v)
        y = drive_y - lim.applied
        hist[pos] = y * mean + lim.applied
        drive_y = lim.applied + y * keep
        pos = (pos + 1) % 2
        tau_applied = torques_from_setpoints(acts, m.q, hist[pos], np.zeros(7))
        hold = bool(lim.flags.saturated.any())
        inp = ControlInput(m.t, m.q.copy(), v.copy(), a.copy(), m.q0.copy(), m.v0.copy(),
                           m.a0.copy(), m.f.copy(), tau_applied, hold)
        tau = law.step(inp).tau
        ud = setpoints_from_torques(acts, m.q, tau, np.zeros(7))
        ua = lim.step(m.q, v, ud)
        assert _same(out.inp.tau_applied, tau_applied) and out.inp.adapt_hold == hold
        assert _same(out.tau, tau) and _same(out.u_desired, ud) and _same(out.u_applied, ua)
        u = out.u_applied


@pytest.mark.parametrize("filter_form", ["swapped", "eq34"])
def test_skipped_symmetrisation_of_P_changes_nothing(filter_form: str) -> None:
    """`step` skips (P + Pᵀ)/2 when P provably stays symmetric; a twin forced to symmetrise
    gives the same bits, and P is exactly symmetric at every step."""
    rng = np.random.default_rng(12)
    settings = AdaptationSettings(mode="safeguarded", filter_form=filter_form)
    fast, slow = LSAdaptation(settings, DT, 7), LSAdaptation(settings, DT, 7)
    assert fast._P_stays_symmetric
    slow._P_stays_symmetric = False
    p_true = np.array([50.0, 1.0, 16.0, 5.12])
    for k in range(500):
        W = rng.normal(size=(7, 4)) * 3.0
        eps = W @ (fast.p_hat - p_true) + rng.normal(size=7) * 0.1
        fast.step(eps, W, hold=(k % 9 == 0))
        slow.step(eps, W, hold=(k % 9 == 0))
        assert _same(fast.p_hat, slow.p_hat) and _same(fast.H, slow.H) and _same(fast.P, slow.P)
        assert np.array_equal(fast.P, fast.P.T)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_step_guard_on_the_filter_block_equals_the_generic_guard() -> None:
    """`step` checks the filter's whole output block [u_f | W_f] with ε_f; the generic `update`
    checks ε_f and W_f. Same decisions, including a poisoned filter state."""
    rng = np.random.default_rng(21)
    settings = AdaptationSettings(mode="safeguarded")
    fast, ref = LSAdaptation(settings, DT, 7), LSAdaptation(settings, DT, 7)
    p_true = np.array([50.0, 1.0, 16.0, 5.12])
    for k in range(300):
        W = rng.normal(size=(7, 4)) * 3.0
        eps = W @ (fast.p_hat - p_true) + rng.normal(size=7) * 0.1
        if k in (100, 200):
            for ad in (fast, ref):  # the filter state itself goes bad (as an overflow would)
                ad.filter._bank.block[0, 2 + (k == 200), 1] = np.nan if k == 100 else np.inf
        fast.step(eps, W)
        np.dot(W, ref.p_hat, out=ref._wp)
        u_f, W_f = ref.filter.step_difference(eps, ref._wp, W)
        eps_f = np.dot(W_f, ref.p_hat)
        eps_f += u_f
        ref.update(eps_f, W_f)
        assert _same(fast.p_hat, ref.p_hat) and _same(fast.H, ref.H) and _same(fast.P, ref.P), k
        assert (fast.frozen, fast.frozen_count) == (ref.frozen, ref.frozen_count), k
    assert fast.frozen_count > 0
