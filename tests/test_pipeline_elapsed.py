"""ControlPipeline.step(meas, elapsed_periods, fresh): late and incomplete feedback.

Every branch against an independent computation on real models: the impedance generator
(eq. 5) over k periods against the closed-form ZOH transition of k·dt, the estimators'
differences over k·dt, the user-motion filter's prediction over k periods on a motion it models
exactly, the drive model over k held periods, and fresh=False holding the adaptation.
"""

from __future__ import annotations

import numpy as np
import pytest

from exo_rt.control import make_law
from exo_rt.control.estimation import EstimatorSettings, UserMotionSettings
from exo_rt.control.filters import zoh_second_order
from exo_rt.control.pipeline import ControlPipeline
from exo_rt.model import load_exo7, load_onedof
from plant_emulator.physics.plant import Plant, PlantConfig
from plant_emulator.physics.sensors import Measurement, SensorConfig

DT = 1e-3


@pytest.fixture(scope="module")
def exo7():
    return load_exo7()


@pytest.fixture(scope="module")
def onedof():
    return load_onedof()


@pytest.fixture(params=[False, True], ids=["generic", "compiled"])
def compiled(request):
    return request.param


def _pipe(robot, law="proposed", compiled=False, **kw):
    return ControlPipeline(robot, make_law(law, robot, DT), compiled=compiled, **kw)


def _meas(n, t=0.0, q=0.0, v=0.0, f=0.0, q0=0.0, v0=0.0, a0=0.0) -> Measurement:
    full = lambda x: np.full(n, float(x))  # noqa: E731
    return Measurement(t, full(q), full(v), full(f), full(q0), full(v0), full(a0))


def test_elapsed_one_is_the_default_step_bit_for_bit(exo7, compiled):
    plant = Plant(exo7, PlantConfig(), seed=3)
    plant.reset(0.0)
    a, b = _pipe(exo7, "ls_safeguarded", compiled=compiled), _pipe(exo7, "ls_safeguarded", compiled=compiled)
    u = np.zeros(7)
    for _ in range(40):
        plant.step(u, DT)
        m = plant.sense()
        oa = a.step(m)
        ob = b.step(m, elapsed_periods=1, fresh=True)
        assert np.array_equal(oa.u_applied, ob.u_applied)
        assert np.array_equal(oa.control.p_hat, ob.control.p_hat)
        u = oa.u_applied.copy()


def test_impedance_generator_integrates_eq5_over_the_elapsed_time(onedof, compiled):
    """f constant, user at rest: after a sample k periods late, δ is Φ(k·dt) applied to the
    state; the pipeline that took it as one period is measurably off (positive control)."""
    k = 4
    pipe, naive = _pipe(onedof, compiled=compiled), _pipe(onedof, compiled=compiled)
    law = pipe.law
    md, cd, kd = (float(x[0]) for x in law.impedance.vectors(1))
    f = 2.0
    m = _meas(1, f=f)
    for p in (pipe, naive):
        p.reset()
        p.step(m)
    # After the first step δ = Φ(dt)·0 + Γ(dt) f; the next sample comes k periods later.
    late = _meas(1, t=k * DT, f=f)
    out = pipe.step(late, elapsed_periods=k)
    phi1, gam1 = zoh_second_order(cd / md, kd / md, 1.0 / md, DT)
    phik, gamk = zoh_second_order(cd / md, kd / md, 1.0 / md, k * DT)
    # state after the first step, then k − 1 more periods: altogether Φ((k−1)dt)(Γ(dt) f) + Γ((k−1)dt) f
    phik1, gamk1 = zoh_second_order(cd / md, kd / md, 1.0 / md, (k - 1) * DT)
    x1 = gam1 * f
    want = phik1 @ x1 + gamk1 * f
    assert np.allclose(want, phik @ np.zeros(2) + gamk * f, rtol=1e-12)  # = Γ(k dt) f from rest
    assert out.control.q_d[0] == pytest.approx(want[0], rel=1e-10)
    assert out.control.v_d[0] == pytest.approx(want[1], rel=1e-10)
    naive_out = naive.step(late)
    assert abs(naive_out.control.q_d[0] - want[0]) > 1e-3 * abs(want[0])


def test_difference_estimator_divides_by_the_elapsed_time(onedof, compiled):
    """q̇ ramps at c rad/s²: q̈ = Δq̇ / (k dt) is c for any k; taken as one period it is k·c."""
    c, k = 3.0, 5
    for use_v in (True, False):
        est = EstimatorSettings(mode="difference", use_drive_velocity=use_v)
        pipe = _pipe(onedof, estimator=est, compiled=compiled)
        pipe.reset()
        if use_v:
            samples = [(0.0, 0.0), (k * DT, c * k * DT)]   # (t, v)
            for i, (t, v) in enumerate(samples):
                out = pipe.step(_meas(1, t=t, v=v), elapsed_periods=1 if i == 0 else k)
            assert out.inp.a[0] == pytest.approx(c, rel=1e-9)
        else:
            # q = v0 t: three samples k periods apart; the rate is v0, the acceleration 0 once
            # two differences exist; the second difference of q = c t²/2 is c.
            ts = [0.0, k * DT, 2 * k * DT]
            for i, t in enumerate(ts):
                out = pipe.step(_meas(1, t=t, q=0.5 * c * t * t), elapsed_periods=1 if i == 0 else k)
            assert out.inp.v[0] == pytest.approx(0.5 * c * (ts[2] + ts[1]), rel=1e-9)
            assert out.inp.a[0] == pytest.approx(c, rel=1e-6)
        naive = _pipe(onedof, estimator=est, compiled=compiled)
        naive.reset()
        naive.step(_meas(1))
        bad = naive.step(_meas(1, t=k * DT, v=c * k * DT) if use_v
                         else _meas(1, t=k * DT, q=0.5 * c * (k * DT) ** 2))
        if use_v:
            assert bad.inp.a[0] == pytest.approx(k * c, rel=1e-9)


def test_filter_estimator_advances_over_the_elapsed_time(onedof, compiled):
    """Mode "filter": a late sample held over k periods = k one-period steps with that sample."""
    est = EstimatorSettings(mode="filter")
    late, steady = _pipe(onedof, estimator=est, compiled=compiled), _pipe(onedof, estimator=est, compiled=compiled)
    for p in (late, steady):
        p.reset()
        p.step(_meas(1, v=0.0))
    k = 6
    m = _meas(1, v=1.0)
    out_late = late.step(m, elapsed_periods=k)
    for _ in range(k):
        out_steady = steady.step(m)
    np.testing.assert_allclose(out_late.inp.v, out_steady.inp.v, rtol=1e-12)
    np.testing.assert_allclose(out_late.inp.a, out_steady.inp.a, rtol=1e-12)
    one = _pipe(onedof, estimator=est, compiled=compiled)
    one.reset()
    one.step(_meas(1, v=0.0))
    assert abs(one.step(m).inp.v[0] - out_late.inp.v[0]) > 1e-3


def test_user_motion_filter_predicts_over_the_elapsed_time(onedof, compiled):
    """The constant-acceleration model is exact for a parabola: after converging, a sample k
    periods late (prediction over k periods) stays on the motion; taken as one period it
    does not."""
    um = UserMotionSettings(predict_samples=1)
    late, naive = _pipe(onedof, user_motion=um, compiled=compiled), _pipe(onedof, user_motion=um, compiled=compiled)
    acc = 2.0
    motion = lambda t: (0.1 + 0.3 * t + 0.5 * acc * t * t, 0.3 + acc * t, acc)  # noqa: E731
    for p in (late, naive):
        p.reset()
        for i in range(3000):
            t = i * DT
            q0, v0, a0 = motion(t)
            p.step(_meas(1, t=t, q0=q0, v0=v0, a0=a0))
    k = 7
    t = (3000 - 1 + k) * DT
    q0, v0, a0 = motion(t)
    out = late.step(_meas(1, t=t, q0=q0, v0=v0, a0=a0), elapsed_periods=k)
    want = motion(t + DT)  # predict_samples = 1
    assert out.inp.q0[0] == pytest.approx(want[0], abs=1e-9)
    assert out.inp.v0[0] == pytest.approx(want[1], abs=1e-7)
    bad = naive.step(_meas(1, t=t, q0=q0, v0=v0, a0=a0))
    assert abs(bad.inp.q0[0] - want[0]) > 1e-6


def test_applied_torque_model_advances_over_the_held_periods(exo7):
    """τ_applied after k periods with the setpoint held = k single-period pushes."""
    a, b = _pipe(exo7, "ls_safeguarded"), _pipe(exo7, "ls_safeguarded")
    u0 = np.linspace(-50.0, 50.0, 7)
    for p in (a, b):
        p.reset(u0 * 0.0)
        p.limiter.applied[:] = u0       # the setpoint held since the last cycle
    k = 4
    ra = a._advance_applied(k).copy()
    for _ in range(k):
        rb = b._advance_applied(1)
    assert np.array_equal(ra, rb)
    assert np.array_equal(a._drive_y, b._drive_y)
    c = _pipe(exo7, "ls_safeguarded")
    c.reset(u0 * 0.0)
    c.limiter.applied[:] = u0
    assert not np.allclose(c._advance_applied(1), ra)


@pytest.mark.parametrize("law", ["ls_safeguarded", "ls_paper", "lu_meng"])
def test_stale_sample_never_steps_the_adaptation(exo7, compiled, law):
    plant = Plant(exo7, PlantConfig(sensors=SensorConfig.ideal()), seed=0)
    plant.reset(0.0)
    pipe = _pipe(exo7, law, compiled=compiled)
    u = np.zeros(7)
    for _ in range(30):
        plant.step(u, DT)
        u = pipe.step(plant.sense()).u_applied.copy()
    ad = pipe.law.adaptation
    flt = ad.filter
    if compiled:
        from exo_rt.control.compiled import kernels as K

        eng = pipe._engine

        def state():  # the adaptation's whole compiled state: filters, p̂, H, P, memory, scalars
            keys = (K.O_FX, K.O_FXD, K.O_PHAT, K.O_H, K.O_P, K.O_GOOD, K.O_INFO, K.O_SC)
            return np.concatenate([eng.F[eng.I[k]:eng.I[k + 1]] for k in keys])
    else:
        def state():
            return np.array(flt._bank.state)
    before = (ad.p_hat.copy(), getattr(ad, "P", np.zeros(1)).copy(), state())
    plant.step(u, DT)
    m = plant.sense()
    out = pipe.step(m, fresh=False)
    assert np.all(np.isfinite(out.tau))
    assert np.array_equal(ad.p_hat, before[0])
    assert np.array_equal(out.control.p_hat, before[0])
    assert np.array_equal(getattr(ad, "P", np.zeros(1)), before[1])
    assert np.array_equal(state(), before[2])   # filters (compiled: the whole adaptation state)
    # positive control: the same sample, fresh, moves the estimate
    pipe.step(m, fresh=True)
    assert not np.array_equal(ad.p_hat, before[0])


@pytest.mark.parametrize("bad", [0, -2, 1.5, True, "2", None])
def test_elapsed_periods_must_be_an_int_at_least_one(onedof, compiled, bad):
    pipe = _pipe(onedof, compiled=compiled)
    pipe.reset()
    with pytest.raises(ValueError, match="elapsed_periods"):
        pipe.step(_meas(1), elapsed_periods=bad)
    pipe.step(_meas(1), elapsed_periods=np.int64(2))  # numpy ints are ints
