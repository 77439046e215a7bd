"""The safeguarded law's additions for load changes (AdaptiveLaw / AdaptationSettings /
ControlPipeline docstrings, docs/tuning.md): the applied-torque ε, the covariance-metric
projection, the applied-torque history of the pipeline. Real exo7 model, no mocks."""

from __future__ import annotations

import numpy as np

from exo_rt.control import AdaptationSettings, ControlInput, make_law
from exo_rt.control.adaptation import LSAdaptation, is_physical
from exo_rt.control.pipeline import AppliedTorqueSettings, ControlPipeline
from exo_rt.model import load_exo7
from exo_rt.model.actuators import torques_from_setpoints

DT = 1e-3


def _input(n: int, seed: int = 1) -> ControlInput:
    rng = np.random.default_rng(seed)
    inp = ControlInput.zeros(n)
    inp.q[:] = rng.uniform(-0.3, 0.3, n)
    inp.v[:] = rng.uniform(-1, 1, n)
    inp.a[:] = rng.uniform(-3, 3, n)
    inp.q0[:] = inp.q + rng.uniform(-0.01, 0.01, n)
    inp.v0[:] = inp.v + rng.uniform(-0.05, 0.05, n)
    inp.a0[:] = rng.uniform(-3, 3, n)
    inp.f[:] = rng.uniform(-2, 2, n)
    return inp


def test_applied_eps_equals_eq18_when_the_commanded_torque_acted():
    robot = load_exo7()
    eq18 = make_law("ls_safeguarded", robot, DT, adaptation={"eps_form": "eq18"})
    applied = make_law("ls_safeguarded", robot, DT)
    assert applied.settings.resolved_eps_form() == "applied"
    assert make_law("ls_paper", robot, DT).settings.resolved_eps_form() == "eq18"
    inp = _input(robot.nv)
    out18 = eq18.step(inp)
    inp.tau_applied = out18.tau.copy()
    out_ap = applied.step(inp)
    np.testing.assert_allclose(out_ap.tau, out18.tau, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out_ap.eps, out18.eps, rtol=1e-9, atol=1e-6 * np.abs(out18.eps).max())


def test_covariance_projection_keeps_the_identified_sum_and_does_not_raise_V():
    # exo7's structure: j_l and h_g² m_l enter only as their sum; drive ĵ_l below 0.
    s = AdaptationSettings(mode="safeguarded", filter=None, forgetting=0.0, reset_ratio=0.0,
                           p_hat0=(60.0, 0.8, 16.0, 5.3))
    p_true = np.array([20.0, 0.4, 6.4, 2.048])
    for metric in ("covariance", "euclidean"):
        ad = LSAdaptation(AdaptationSettings(**{**s.__dict__, "projection_metric": metric}), DT, 2)
        W = np.array([[0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 1.0, 0.0]])
        v = [ad.lyapunov(p_true)]
        for _ in range(2000):
            ad.update(W @ (ad.p_hat - p_true), W)
            v.append(ad.lyapunov(p_true))
        assert is_physical(ad.p_hat)
        err = abs(ad.p_hat[1] + ad.p_hat[3] - 2.448)  # measured 0.0071 (cov.), 0.099 (Eucl.)
        if metric == "covariance":
            assert err < 0.02, ad.p_hat
            assert all(b <= a * (1 + 1e-9) + 1e-12 for a, b in zip(v, v[1:]))
        else:  # the clip of ĵ_l keeps pushing the sum back up: slower
            assert err > 0.05, ad.p_hat


def test_pipeline_tau_applied_is_the_delayed_drive_output():
    robot = load_exo7()
    n = robot.nv
    law = make_law("ls_safeguarded", robot, DT)
    pipe = ControlPipeline(robot, law, applied_torque=AppliedTorqueSettings(delay_samples=1,
                                                                             drive_lag=False))
    u0 = np.linspace(-1.0, 1.0, n)
    pipe.reset(u0)

    class M:  # one measurement sample (fields of MeasurementLike)
        t = 0.0
        q = np.zeros(n); v = np.zeros(n); f = np.zeros(n)
        q0 = np.zeros(n); v0 = np.zeros(n); a0 = np.zeros(n)

    applied = [u0.copy()]
    seen = []
    for k in range(4):
        M.t = k * DT
        out = pipe.step(M)
        seen.append(out.inp.tau_applied.copy())
        applied.append(out.u_applied.copy())
    for k in range(1, 4):  # at step k: the setpoints applied over the period before the last
        want = torques_from_setpoints(robot.actuators, M.q, applied[k - 1], np.zeros(n))
        np.testing.assert_allclose(seen[k], want)
