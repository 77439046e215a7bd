"""Closed-loop behaviour of the laws on real Pinocchio models (exo_rt.model), with a small
fixed-step plant written here (aba on robot.true_model(p) + the model's passive terms) and a
user coupled by a cuff spring-damper in absolute link angles (f = k Bᵀ(q_u − q) + c Bᵀ(q̇_u − q̇)).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from exo_rt.control import (AdaptationSettings, ControlInput, ImpedanceParams, is_physical,
                            make_law)
from exo_rt.model import load_exo7, load_onedof

DT = 1e-3


class User:
    """Kinematic user in joint coordinates: q_u = base + A sin(ω t + φ) per joint."""

    def __init__(self, base, amp, freq_hz, phase):
        self.base, self.amp = np.asarray(base, float), np.asarray(amp, float)
        self.w, self.phase = 2 * math.pi * np.asarray(freq_hz, float), np.asarray(phase, float)

    def state(self, t: float):
        s = np.sin(self.w * t + self.phase)
        c = np.cos(self.w * t + self.phase)
        return self.base + self.amp * s, self.amp * self.w * c, -self.amp * self.w**2 * s


class Plant:
    """RK4 on M(q,p) q̈ + h = τ + B f with the cuff recomputed at every stage (τ held)."""

    def __init__(self, robot, p, user: User, k_cuff: float, c_cuff: float, substeps: int):
        self.robot = robot
        self.user = user
        self.k, self.c = k_cuff, c_cuff
        self.substeps = substeps
        self.set_load(p)
        self.mdata = robot.create_data()
        self.passive = np.zeros(robot.nv)

    def set_load(self, p):
        self.model = self.robot.true_model(None if p is None else np.asarray(p, float))
        self.pdata = self.model.createData()

    def cuff(self, t, q, v):
        qu, vu, _ = self.user.state(t)
        B = self.robot.cuff_map(self.mdata, q)
        return B.T @ (self.k * (qu - q) + self.c * (vu - v)), B

    def accel(self, t, q, v, tau):
        f, B = self.cuff(t, q, v)
        rhs = tau + B @ f - self.robot.passive_torque(q, v, self.passive)
        return pin.aba(self.model, self.pdata, q, v, rhs).copy()

    def step(self, t, q, v, tau, dt):
        h = dt / self.substeps
        for i in range(self.substeps):
            ts = t + i * h
            a1 = self.accel(ts, q, v, tau)
            q2, v2 = q + 0.5 * h * v, v + 0.5 * h * a1
            a2 = self.accel(ts + 0.5 * h, q2, v2, tau)
            q3, v3 = q + 0.5 * h * v2, v + 0.5 * h * a2
            a3 = self.accel(ts + 0.5 * h, q3, v3, tau)
            q4, v4 = q + h * v3, v + h * a3
            a4 = self.accel(ts + h, q4, v4, tau)
            q = q + h / 6 * (v + 2 * v2 + 2 * v3 + v4)
            v = v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        return q, v


def run(law, plant: Plant, t_end: float, e_init: np.ndarray, on_step=None, lag: float = 0.0):
    """Close the loop; returns logs of t, e, e0, f and the law output history."""
    n = law.n
    q0, v0, _ = plant.user.state(0.0)
    q, v = q0 + e_init, v0.copy()
    tau_prev = np.zeros(n)
    inp = ControlInput.zeros(n)
    log = {k: [] for k in ("t", "e", "e0", "f", "p_hat", "eps", "q", "qd")}
    steps = int(round(t_end / DT))
    for k in range(steps):
        t = k * DT
        if on_step is not None:
            on_step(t, plant)
        qu, vu, au = plant.user.state(t - lag)  # lag: the motion sensors trail the user
        f, _ = plant.cuff(t, q, v)
        inp.t = t
        inp.q[:], inp.v[:] = q, v
        inp.a[:] = plant.accel(t, q, v, tau_prev)  # what an ideal estimator sees (held τ)
        inp.q0[:], inp.v0[:], inp.a0[:] = qu, vu, au
        inp.f[:] = f
        out = law.step(inp)
        tau_prev = out.tau.copy()
        log["t"].append(t)
        log["e"].append(out.e.copy())
        log["e0"].append(out.e0.copy())
        log["f"].append(f.copy())
        log["q"].append(q.copy())
        log["qd"].append(out.q_d.copy())
        if out.p_hat is not None:
            log["p_hat"].append(out.p_hat.copy())
        q, v = plant.step(t, q, v, tau_prev, DT)
    return {k: np.array(v) for k, v in log.items()}


def eq9_free_response(e0: np.ndarray, md: float, cd: float, kd: float, t: np.ndarray):
    """e(t) of M_d ë + C_d ė + K_d e = 0, e(0) = e0, ė(0) = 0 (eq. 9), overdamped case."""
    r1, r2 = np.roots([md, cd, kd]).real
    a = -r2 / (r1 - r2)
    b = r1 / (r1 - r2)
    return np.outer(a * np.exp(r1 * t) + b * np.exp(r2 * t), e0)


def exo7_user():
    return User(base=[0.05, 0.3, 0.4, 0.0, 0.1, 0.3, 0.05], amp=[0.08, 0.3, 0.35, 0.15, 0.3, 0.35, 0.15],
                freq_hz=[0.7, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9], phase=[0.0, 0, 1, 2, math.pi, 1 + math.pi, 2])


@pytest.fixture(scope="module")
def exo7():
    return load_exo7()


@pytest.mark.parametrize("which", ["onedof", "exo7"])
def test_proposed_law_tracking_error_follows_eq9_and_e0_follows_eq8(which, exo7):
    if which == "onedof":
        robot = load_onedof()
        imp = ImpedanceParams(1.0, 10.0, 100.0)  # eq. 10 (underdamped check below uses md=1)
        user = User([0.0], [0.05], [0.3], [0.3])
        e_init = np.array([0.02])
        md, cd, kd = 1.0, 10.0, 100.0
        tol = 1e-4  # measured 2.3e-5: 1 joint, slow poles (ωn = 10), smooth cuff moment
    else:
        robot = exo7
        imp = ImpedanceParams()  # eq. 36
        user = exo7_user()
        e_init = np.full(7, 0.02)
        md, cd, kd = 0.1, 10.0, 100.0
        # The law is sampled and held (dt = 1e-3) while the cuff moment, M(q) and h move inside
        # the period; with the light feet (0.022 kg m²) and the fast eq. 9 pole (≈ 89 s⁻¹) that
        # is a few percent of the 0.02 rad transient (measured 0.95e-3, and it halves with dt).
        tol = 1.5e-3
    plant = Plant(robot, robot.p_true if robot.n_load_params else None, user, 80.0, 2.0, substeps=10)
    law = make_law("proposed", robot, DT, impedance=imp)
    log = run(law, plant, 0.6, e_init)
    t = log["t"]
    e_pred = eq9_free_response(e_init, md, cd, kd, t) if which == "exo7" else None
    if which == "onedof":  # underdamped: ωn = 10, ζ = 0.5
        wn, z = 10.0, 0.5
        wd = wn * math.sqrt(1 - z * z)
        e_pred = np.outer(np.exp(-z * wn * t) * (np.cos(wd * t) + z * wn / wd * np.sin(wd * t)), e_init)
    err = np.max(np.abs(log["e"] - e_pred))
    assert err < tol, err
    assert np.max(np.abs(log["f"])) > 0.05  # the user does push: δ is not trivially zero
    # e0 = e + δ, δ from eq. 5 ⇒ e0 obeys eq. 8 with the same f; check e0 − δ against eq. 9
    delta = log["qd"] - (log["q"] - log["e0"])
    assert np.max(np.abs(log["e0"] - delta - e_pred)) < tol
    assert np.max(np.abs(delta)) > 5 * tol  # the compliance δ is large compared with the tolerance


def test_common_law_does_not_cancel_the_interface_moment():
    """Section 2.2 plant (1-DOF, eq. 10): with the common law e is driven by −f (eq. 4), so it
    does not decay as in eq. 9, and the user carries a larger interface force (paper figs. 3, 4)."""
    robot = load_onedof()
    user = User([0.0], [0.1], [1.0], [0.3])
    res = {}
    for name in ("proposed", "common"):
        plant = Plant(robot, None, user, 80.0, 2.0, substeps=4)
        # The law's q0 trails the user by 50 ms, so the cuff moment stays non-zero.
        res[name] = run(make_law(name, robot, DT, impedance=ImpedanceParams(1.0, 10.0, 100.0)),
                        plant, 2.0, np.zeros(1), lag=0.05)
    late = slice(1000, None)
    assert np.sqrt(np.mean(res["common"]["f"][late] ** 2)) > 0.5
    e_prop = np.max(np.abs(res["proposed"]["e"][late]))
    e_comm = np.max(np.abs(res["common"]["e"][late]))
    assert e_comm > 10 * e_prop


def test_no_control_outputs_zero_and_fixed_load_uses_given_p(exo7):
    inp = ControlInput.zeros(7)
    inp.q[:] = 0.2
    nc = make_law("no_control", exo7, DT).step(inp)
    assert not nc.tau.any() and np.allclose(nc.e, 0.2)
    tau_true = make_law("proposed", exo7, DT).step(inp).tau.copy()
    tau_wrong = make_law("fixed_load", exo7, DT, p=[60.0, 0.6, 10.0, 5.1]).step(inp).tau
    assert not np.allclose(tau_true, tau_wrong)
    tau_same = make_law("fixed_load", exo7, DT, p=exo7.p_true).step(inp).tau
    assert np.allclose(tau_true, tau_same)


def test_make_law_and_inputs_reject_bad_values(exo7):
    with pytest.raises(ValueError, match="unknown law 'pid'"):
        make_law("pid", exo7, DT)
    with pytest.raises(ValueError, match="unknown settings"):
        make_law("proposed", exo7, DT, gains=3)
    with pytest.raises(ValueError, match="dt must be finite"):
        make_law("proposed", exo7, 0.0)
    law = make_law("ls_safeguarded", exo7, DT)
    inp = ControlInput.zeros(7)
    inp.f = np.zeros(3)
    with pytest.raises(ValueError, match=r"ControlInput.f must be an array of shape \(7,\)"):
        law.step(inp)
    inp = ControlInput.zeros(7)
    inp.q[2] = np.nan
    with pytest.raises(ValueError, match="ControlInput.q is not finite"):
        law.step(inp)
    with pytest.raises(ValueError, match="no load parameters"):
        make_law("ls_paper", load_onedof(), DT)


def gait_with_load_change(exo7, name, p_change, t_change, t_end, settings=None):
    settings = settings or AdaptationSettings(forgetting=2.0)
    user = exo7_user()
    plant = Plant(exo7, exo7.p_true, user, 80.0, 2.0, substeps=1)
    law = make_law(name, exo7, DT, adaptation=settings)

    def on_step(t, pl):
        if p_change is not None and abs(t - t_change) < 0.5 * DT:
            pl.set_load(p_change)

    return law, run(law, plant, t_end, np.zeros(7), on_step)


def test_adaptive_law_identifies_combinations_and_tracks(exo7):
    law, log = gait_with_load_change(exo7, "ls_safeguarded", None, 0.0, 3.0)
    ad = law.adaptation
    names = ad.identified_combinations()
    assert sorted(names) == ["h_g m_l", "j_l + h_g^2 m_l"]
    est = dict(zip(names, ad.combination_values(law.p_hat)))
    assert est["h_g m_l"] == pytest.approx(16.0, rel=0.05)
    assert est["j_l + h_g^2 m_l"] == pytest.approx(6.12, rel=0.1)
    assert all(is_physical(p) for p in log["p_hat"])
    assert np.max(np.abs(log["e"][-500:])) < 2e-3
    assert law.out.diagnostics["frozen_count"] == 0


def test_load_change_is_retracked_by_safeguarded_not_by_paper(exo7):
    p2 = np.array([70.0, 1.5, 25.0, 9.0])
    t_change, t_end = 2.0, 5.0
    err = {}
    for name in ("ls_paper", "ls_safeguarded"):
        law, log = gait_with_load_change(exo7, name, p2, t_change, t_end)
        err[name] = abs(log["p_hat"][-1, 2] - p2[2])  # h_g m_l, the prominent combination
    # forgetting β = 2 s⁻¹: 3 s after the change the safeguarded estimate has covered > 85 % of
    # the step (measured 88 %); the paper's H has shrunk for 2 s and covered about 40 %.
    assert err["ls_safeguarded"] < 0.15 * (p2[2] - 16.0)
    assert err["ls_paper"] > 3 * err["ls_safeguarded"]


def lu_meng_run(exo7, p_hat0, t_end=1.0):
    """Lu-Meng on the gait; returns (max cond(M̂) seen, finished without blowing up)."""
    user = exo7_user()
    plant = Plant(exo7, exo7.p_true, user, 80.0, 2.0, substeps=1)
    # Γ = 2000 I as measured on this ideal plant (no sensors or delays); the scenarios use 600.
    law = make_law("lu_meng", exo7, DT, adaptation=AdaptationSettings(p_hat0=p_hat0), gamma=2000.0)
    q, v, _ = user.state(0.0)
    inp, tau_prev, conds = ControlInput.zeros(7), np.zeros(7), []
    for k in range(int(t_end / DT)):
        t = k * DT
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))) or np.max(np.abs(q)) > 10:
            return max(conds), False
        inp.q[:], inp.v[:], inp.a[:] = q, v, plant.accel(t, q, v, tau_prev)
        inp.q0[:], inp.v0[:], inp.a0[:] = user.state(t)
        inp.f[:] = plant.cuff(t, q, v)[0]
        out = law.step(inp)
        conds.append(out.diagnostics["cond_M_hat"])
        if not np.all(np.isfinite(out.tau)):
            return max(conds), False
        tau_prev = out.tau.copy()
        q, v = plant.step(t, q, v, tau_prev, DT)
    return max(conds), True


def test_lu_meng_works_when_M_hat_is_well_conditioned_and_fails_when_singular(exo7):
    cond_ok, ok = lu_meng_run(exo7, (60.0, 0.6, 10.0, 5.1))
    assert ok and cond_ok < 1e4
    # j_l + h_g² m_l = −5.1 is past −0.55 (the robot torso's own inertia about the hip axis,
    # exo_rt.sim.metrics.singular_inertia_value): M̂ indefinite, passing through singular
    cond_bad, ok_bad = lu_meng_run(exo7, (60.0, -2.5, 10.0, -2.6))
    assert not ok_bad
    assert cond_bad > 10 * cond_ok  # measured 3.6e4 vs 9.5e2
