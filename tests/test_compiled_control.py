"""The compiled control cycle (exo_rt.control.compiled) against the generic numpy pipeline, the
reference, step by step on random states (hypothesis) and on the real plant.

Elementwise arithmetic is the same operation for operation; sums (matrix products, the 4x4
inverse of the LS covariance) are explicit loops whose order differs from BLAS/LAPACK, so the
two agree to rounding: the bound below (1e-9 of each vector's largest entry) leaves four orders
of magnitude to what is measured (about 1e-13).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from exo_rt.control import make_law
from exo_rt.control.estimation import EstimatorSettings, UserMotionSettings
from exo_rt.control.pipeline import ControlPipeline
from exo_rt.model import load_exo7, load_onedof
from plant_emulator.physics.plant import Plant, PlantConfig
from plant_emulator.physics.sensors import Measurement

DT = 1e-3
TOL = 1e-9
LAWS7 = ("proposed", "common", "no_control", "fixed_load", "ls_paper", "ls_safeguarded", "lu_meng")


@pytest.fixture(scope="module")
def exo7():
    return load_exo7()


@pytest.fixture(scope="module")
def onedof():
    return load_onedof()


def _pair(robot, law, **kw):
    gen = ControlPipeline(robot, make_law(law, robot, DT), compiled=False, **kw)
    com = ControlPipeline(robot, make_law(law, robot, DT), compiled=True, **kw)
    assert not gen.compiled and com.compiled
    return gen, com


def _close(a, b, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, what
    fa, fb = np.isfinite(a), np.isfinite(b)
    assert np.array_equal(fa, fb), f"{what}: finiteness differs {a} vs {b}"
    if fa.any():
        scale = max(float(np.max(np.abs(a[fa]))), 1e-12)
        assert float(np.max(np.abs(a[fa] - b[fa]))) <= TOL * scale, f"{what}: {a} vs {b}"


def _compare(ga, cb, where):
    for name in ("u_desired", "u_applied", "tau"):
        _close(getattr(ga, name), getattr(cb, name), f"{where} {name}")
    for name in ("q_d", "v_d", "a_d", "e", "e0"):
        _close(getattr(ga.control, name), getattr(cb.control, name), f"{where} {name}")
    for name in ("v", "a", "q0", "v0", "a0", "tau_applied"):
        _close(getattr(ga.inp, name), getattr(cb.inp, name), f"{where} inp.{name}")
    if ga.control.p_hat is not None:
        _close(ga.control.p_hat, cb.control.p_hat, f"{where} p_hat")
        _close(ga.control.eps, cb.control.eps, f"{where} eps")
    for name in ("nonfinite", "wall", "saturated", "rate_limited"):
        assert np.array_equal(getattr(ga.flags, name), getattr(cb.flags, name)), f"{where} {name}"
    assert ga.inp.adapt_hold == cb.inp.adapt_hold
    dg, dc = ga.control.diagnostics, cb.control.diagnostics
    for key in ("frozen", "frozen_count", "diverged", "projected", "resets", "singular"):
        if key in dg:
            assert dg[key] == dc[key], f"{where} diagnostics[{key}]"
    if "cond_M_hat" in dg:
        _close(dg["cond_M_hat"], dc["cond_M_hat"], f"{where} cond_M_hat")


def _random_meas(rng, robot, t, scale):
    n = robot.nv
    lim = robot.joint_limits
    mid, half = lim.mean(axis=1), 0.5 * (lim[:, 1] - lim[:, 0])
    # mostly inside the walls, sometimes in them (scale > 1)
    q = mid + half * rng.uniform(-0.9, 0.9, n) * scale
    return Measurement(t, q, rng.normal(0, 1.0, n), rng.normal(0, 5.0, n) * scale,
                       q + rng.normal(0, 0.02, n), rng.normal(0, 1.0, n), rng.normal(0, 5.0, n))


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(law=st.sampled_from(LAWS7), seed=st.integers(0, 2**31 - 1),
       scale=st.sampled_from([0.3, 1.0, 1.15]), late=st.booleans(),
       mode=st.sampled_from(["difference", "filter", "difference_q"]))
def test_compiled_step_equals_the_generic_step_on_random_states(exo7, law, seed, scale, late, mode):
    est = (EstimatorSettings(mode="difference", use_drive_velocity=False) if mode == "difference_q"
           else EstimatorSettings(mode=mode))
    gen, com = _pair(exo7, law, estimator=est, user_motion=UserMotionSettings())
    rng = np.random.default_rng(seed)
    u0 = rng.normal(0, 20.0, 7)
    m = _random_meas(rng, exo7, 0.0, scale)
    gen.arm(m, u0)
    com.arm(m, u0)
    t = 0.0
    for k in range(25):
        el = int(rng.integers(1, 4)) if late else 1
        fresh = bool(rng.random() > 0.2) if late else True
        t += el * DT
        m = _random_meas(rng, exo7, t, scale)
        _compare(gen.step(m, el, fresh), com.step(m, el, fresh), f"{law} step {k}")


@pytest.mark.parametrize("law", LAWS7)
def test_compiled_pipeline_follows_the_generic_one_on_the_plant(exo7, law):
    plant = Plant(exo7, PlantConfig(), seed=2)
    plant.reset(0.0)
    gen, com = _pair(exo7, law)
    gen.reset()
    com.reset()
    u = np.zeros(7)
    for k in range(400):
        plant.step(u, DT)
        m = plant.sense()
        ga, cb = gen.step(m), com.step(m)
        _compare(ga, cb, f"{law} step {k}")
        u = ga.u_applied.copy()


@pytest.mark.parametrize("law", ["proposed", "common", "no_control"])
def test_compiled_1dof_is_bit_identical(onedof, law):
    """One joint: no sum has a second term to reorder, so every value is the same double."""
    plant = Plant(onedof, PlantConfig(), seed=0)
    plant.reset(0.0)
    gen, com = _pair(onedof, law)
    u = np.zeros(1)
    for _ in range(300):
        plant.step(u, DT)
        m = plant.sense()
        ga, cb = gen.step(m), com.step(m)
        assert np.array_equal(ga.u_applied, cb.u_applied) and np.array_equal(ga.tau, cb.tau)
        u = ga.u_applied.copy()


def test_unusable_estimate_and_bad_input_behave_as_the_generic_path(exo7):
    gen, com = _pair(exo7, "ls_paper")
    rng = np.random.default_rng(1)
    m = _random_meas(rng, exo7, 0.0, 0.3)
    for p in (gen, com):
        p.reset()
        p.step(m)
        p.law.adaptation.p_hat[0] = np.nan      # a diverged estimate
    ga, cb = gen.step(m), com.step(m)
    assert np.all(np.isnan(ga.tau)) and np.all(np.isnan(cb.tau))
    assert ga.control.diagnostics["diverged"] and cb.control.diagnostics["diverged"]
    _compare(ga, cb, "unusable")
    assert np.all(np.isfinite(cb.u_applied)) and cb.flags.nonfinite.all()
    bad = Measurement(0.0, m.q, m.v, np.full(7, np.nan), m.q0, m.v0, m.a0)
    for p in (gen, com):
        p.reset()
        with pytest.raises(ValueError, match="ControlInput.f"):
            p.step(bad)


def test_default_is_compiled_and_the_generic_path_stays_selectable(exo7):
    assert ControlPipeline(exo7, make_law("ls_safeguarded", exo7, DT)).compiled
    assert not ControlPipeline(exo7, make_law("ls_safeguarded", exo7, DT), compiled=False).compiled
