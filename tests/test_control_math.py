"""Pure math of exo_rt.control: impedance generator (eq. 5), filter (eqs. 34-35), LS update (eq. 27),
projection and the excitation monitor. No robot model needed."""

import math

import numpy as np
import pytest

from exo_rt.control.adaptation import (AdaptationSettings, LSAdaptation, format_combination,
                                       is_physical, project_physical)
from exo_rt.control.filters import FilterParams, RegressorFilter, expm_small
from exo_rt.control.impedance import DesiredImpedance
from exo_rt.control.types import ImpedanceParams


def step_response(m: float, c: float, k: float, t: np.ndarray) -> np.ndarray:
    """Analytic δ(t) of m δ̈ + c δ̇ + k δ = 1, δ(0) = δ̇(0) = 0 (underdamped or overdamped)."""
    wn = math.sqrt(k / m)
    zeta = c / (2 * math.sqrt(k * m))
    if zeta < 1:
        wd = wn * math.sqrt(1 - zeta**2)
        return (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))) / k
    r1, r2 = np.roots([m, c, k]).real
    return (1 + (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r1 - r2)) / k


def test_expm_matches_rotation():
    th = 2.7
    e = expm_small(np.array([[0.0, -th], [th, 0.0]]))
    assert np.allclose(e, [[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], atol=1e-13)


@pytest.mark.parametrize("params", [ImpedanceParams(), ImpedanceParams(1.0, (10.0, 30.0), 100.0)])
def test_desired_impedance_is_exact_for_a_held_step(params):
    n, dt = 2, 1e-3
    gen = DesiredImpedance(params, n, dt)
    md, cd, kd = params.vectors(n)
    q0 = np.array([0.3, -0.2])
    z = np.zeros(n)
    f = np.array([1.0, 1.0])
    qd, vd, ad = np.zeros(n), np.zeros(n), np.zeros(n)
    steps = 1500
    got = np.zeros((steps, n))
    acc0 = None
    for k in range(steps):
        gen.step(q0, z, z, f, qd, vd, ad)
        got[k] = qd - q0
        if k == 0:
            acc0 = ad.copy()
    t = np.arange(steps) * dt
    for j in range(n):
        want = step_response(md[j], cd[j], kd[j], t)
        assert np.max(np.abs(got[:, j] - want)) < 1e-12
    assert np.allclose(acc0, f / md)  # δ(0) = δ̇(0) = 0 so δ̈(0) = f / M_d
    gen.reset()
    gen.step(q0, z, z, z, qd, vd, ad)
    assert np.array_equal(qd, q0) and not vd.any() and not ad.any()


def test_desired_impedance_adds_user_motion():
    gen = DesiredImpedance(ImpedanceParams(), 3, 1e-3)
    q0, v0, a0 = np.array([1.0, 2, 3]), np.array([0.1, 0.2, 0.3]), np.array([5.0, 6, 7])
    out = [np.zeros(3) for _ in range(3)]
    gen.step(q0, v0, a0, np.zeros(3), *out)
    assert np.array_equal(out[0], q0) and np.array_equal(out[1], v0) and np.array_equal(out[2], a0)


@pytest.mark.parametrize("bad", [dict(Md=0.0), dict(Cd=-1.0), dict(Kd=float("nan")),
                                 dict(Md=(0.1, -0.1))])
def test_impedance_params_reject_bad_values(bad):
    with pytest.raises(ValueError, match="ImpedanceParams"):
        ImpedanceParams(**bad)


def test_regressor_filter_dc_gain_and_poles():
    fp = FilterParams()
    dt = 1e-3
    filt = RegressorFilter(fp, dt, n=3, n_p=4)
    eps = np.array([1.0, -2.0, 0.5])
    W = np.arange(12.0).reshape(3, 4) - 5
    for _ in range(8000):  # 8 s ≫ 1/3 s slowest time constant
        eps_f, W_f = filt.step(eps, W)
    assert fp.dc_gain == pytest.approx(5 / 12)
    assert np.allclose(eps_f, eps * 5 / 12, rtol=1e-9)
    assert np.allclose(W_f, W * 5 / 12, rtol=1e-9)
    want = np.sort(np.exp(np.roots([1, 7, 12]) * dt).real)
    assert np.allclose(np.sort(filt.discrete_poles().real), want, rtol=1e-12)
    assert np.allclose(want, np.exp([-4 * dt, -3 * dt]))


def test_regressor_filter_keeps_eps_equal_W_ptilde_for_constant_ptilde():
    rng = np.random.default_rng(1)
    filt = RegressorFilter(FilterParams(), 1e-3, n=7, n_p=4)
    pt = np.array([10.0, -0.4, -6.0, -0.02])
    for _ in range(500):
        W = rng.normal(size=(7, 4))
        eps_f, W_f = filt.step(W @ pt, W)
        assert np.allclose(eps_f, W_f @ pt, atol=1e-12)


def ideal_run(mode: str, steps: int, rng: np.random.Generator, p_true: np.ndarray, W_fn):
    ad = LSAdaptation(AdaptationSettings(mode=mode, filter=None), 1e-3, n=7)
    vs = [ad.lyapunov(p_true)]
    for k in range(steps):
        W = W_fn(k, rng)
        ad.update(W @ (ad.p_hat - p_true), W)
        vs.append(ad.lyapunov(p_true))
        eig = np.linalg.eigvalsh(ad.H)
        assert np.array_equal(ad.H, ad.H.T) and eig.min() > 0
    return ad, np.array(vs)


def exo_like_W(k, rng):
    """Exo7-like structure: zero m_l column, equal j_l and h_g^2 m_l columns."""
    W = np.zeros((7, 4))
    W[0, 1] = W[0, 3] = 2 * math.sin(0.01 * k) + rng.normal(scale=0.3)
    W[0, 2] = 9.81 * math.sin(0.3 + 0.2 * math.sin(0.006 * k))
    W[1:, 1] = W[1:, 3] = 0.1 * rng.normal(size=6)
    W[1:, 2] = rng.normal(size=6)
    return W


def test_paper_mode_lyapunov_never_increases_and_H_stays_spd():
    p_true = np.array([50.0, 1.0, 16.0, 5.12])
    ad, vs = ideal_run("paper", 3000, np.random.default_rng(0), p_true,
                       lambda k, rng: rng.normal(size=(7, 4)))
    assert np.all(np.diff(vs) <= 1e-9 * vs[:-1])
    assert vs[-1] < 1e-3 * vs[0]
    assert np.allclose(ad.p_hat, p_true, atol=1e-2)


def test_excitation_monitor_names_exo7_combinations():
    p_true = np.array([50.0, 1.0, 16.0, 5.12])
    ad, vs = ideal_run("paper", 4000, np.random.default_rng(2), p_true, exo_like_W)
    assert np.all(np.diff(vs) <= 1e-9 * vs[:-1])
    assert ad.excitation_rank() == 2
    assert sorted(ad.identified_combinations()) == ["h_g m_l", "j_l + h_g^2 m_l"]
    got = dict(zip(ad.identified_combinations(), ad.combination_values(ad.p_hat)))
    true = dict(zip(ad.identified_combinations(), ad.combination_values(p_true)))
    assert true["h_g m_l"] == pytest.approx(16.0) and true["j_l + h_g^2 m_l"] == pytest.approx(6.12)
    assert got["h_g m_l"] == pytest.approx(16.0, abs=0.05)
    assert got["j_l + h_g^2 m_l"] == pytest.approx(6.12, abs=0.05)
    assert ad.p_hat[0] == pytest.approx(60.0)  # m_l never excited: stays at p̂(0)


def test_format_combination():
    assert format_combination(np.array([0, 1, 0, 1.0]), ["a", "b", "c", "d"]) == "b + d"
    assert format_combination(np.array([2, 0, -0.5, 0]), ["a", "b", "c", "d"]) == "2 a - 0.5 c"


@pytest.mark.parametrize("p", [[-5, 1, 16, 5.12], [50, -1, 16, 5.12], [50, 1, 16, 1.0],
                               [1, 0, 16, -3], [-10, 0, 2, -10], [60, 0.8, 10, 0.5]])
def test_projection_lands_on_physical_set_and_is_idempotent(p):
    p = np.array(p, dtype=float)
    assert not is_physical(p)
    assert project_physical(p)
    assert is_physical(p)
    before = p.copy()
    assert not project_physical(p)
    assert np.array_equal(p, before)


def test_projection_is_the_nearest_point_in_its_metric():
    rng = np.random.default_rng(3)
    w = np.array([1.0, 1.0, 2.0, 1.0])  # metric dm² + dj² + 2dc² + ds²
    for _ in range(30):
        p = rng.normal(scale=10, size=4)
        proj = p.copy()
        project_physical(proj)
        d_best = np.sum(w * (proj - p) ** 2)
        cand = rng.normal(scale=10, size=(2000, 4))
        ok = [c for c in cand if is_physical(c)]
        assert all(np.sum(w * (c - p) ** 2) >= d_best - 1e-9 for c in ok)


def test_physical_point_is_untouched():
    p = np.array([50.0, 1.0, 16.0, 5.12])
    assert not project_physical(p) and np.array_equal(p, [50.0, 1.0, 16.0, 5.12])


def test_safeguarded_projection_keeps_estimate_physical():
    p_true = np.array([50.0, 1.0, 16.0, 5.12])
    ad = LSAdaptation(AdaptationSettings(mode="safeguarded", filter=None), 1e-3, n=7)
    rng = np.random.default_rng(4)
    # A biased, noisy ε pushes the estimate toward negative inertia; projection must hold it.
    for _ in range(3000):
        W = rng.normal(size=(7, 4))
        eps = W @ (ad.p_hat - p_true) + 40.0 * np.abs(W[:, 1])
        ad.update(eps, W)
        assert is_physical(ad.p_hat, tol=1e-9)
        assert np.linalg.eigvalsh(ad.H).min() > 0
    paper = LSAdaptation(AdaptationSettings(mode="paper", filter=None), 1e-3, n=7)
    rng = np.random.default_rng(4)
    for _ in range(3000):
        W = rng.normal(size=(7, 4))
        paper.update(W @ (paper.p_hat - p_true) + 40.0 * np.abs(W[:, 1]), W)
    assert not is_physical(paper.p_hat)  # the same data drives the paper's law out


def test_freeze_and_revert_on_nan():
    ad = LSAdaptation(AdaptationSettings(mode="safeguarded"), 1e-3, n=7)
    rng = np.random.default_rng(5)
    p_true = np.array([50.0, 1.0, 16.0, 5.12])
    for _ in range(50):
        W = rng.normal(size=(7, 4))
        ad.step(W @ (ad.p_hat - p_true), W)
    p_good, H_good = ad.p_hat.copy(), ad.H.copy()
    W = rng.normal(size=(7, 4))
    eps = W @ (ad.p_hat - p_true)
    eps[3] = np.nan
    ad.step(eps, W)
    assert ad.frozen and ad.frozen_count == 1
    assert np.array_equal(ad.p_hat, p_good) and np.array_equal(ad.H, H_good)
    W2 = W.copy()
    W2[0, 0] = np.inf
    ad.step(W @ (ad.p_hat - p_true), W2)
    assert ad.frozen_count == 2
    ad.step(W @ (ad.p_hat - p_true), W)  # recovers: filter state was not poisoned
    assert not ad.frozen and np.all(np.isfinite(ad.p_hat)) and not np.array_equal(ad.p_hat, p_good)
    # the paper's law has no guard: NaN reaches p̂
    paper = LSAdaptation(AdaptationSettings(mode="paper", filter=None), 1e-3, n=7)
    paper.update(eps, W)
    assert not np.all(np.isfinite(paper.p_hat)) and paper.diverged


def test_safeguarded_tracks_a_load_change_paper_does_not():
    rng = np.random.default_rng(6)
    dt = 1e-3
    modes = {m: LSAdaptation(AdaptationSettings(mode=m, filter=None), dt, n=7)
             for m in ("paper", "safeguarded")}
    p1 = np.array([50.0, 1.0, 16.0, 5.12])
    p2 = np.array([80.0, 1.5, 30.0, 11.0])
    for k in range(20000):
        p = p1 if k < 10000 else p2
        W = rng.normal(size=(7, 4))
        for ad in modes.values():
            ad.update(W @ (ad.p_hat - p), W)
    err = {m: np.linalg.norm(ad.p_hat - p2) for m, ad in modes.items()}
    assert err["safeguarded"] < 0.05 * np.linalg.norm(p2 - p1)
    assert err["paper"] > 10 * err["safeguarded"]


@pytest.mark.parametrize("bad", [dict(mode="fast"), dict(k_c=-1.0), dict(H0=-1.0),
                                 dict(p_hat0=(1.0, float("nan"), 0.0, 0.0))])
def test_adaptation_settings_reject_bad_values(bad):
    with pytest.raises(ValueError, match="AdaptationSettings"):
        s = AdaptationSettings(**bad)
        s.h0_matrix()
