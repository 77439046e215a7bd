"""exo_rt.model.actuators: geometry, conversions, and exo7's torque capacity along walking."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from exo_rt.model import load_exo7, load_exo7_user, setpoints_from_torques, torques_from_setpoints
from exo_rt.model.actuators import Actuator, moment_arms
from exo_rt.model.exo7 import ANATOMICAL_SIGN, JOINT_LIMITS

# anthropometry-and-gait.md: 6-harmonic Fourier fits (deg), flexion/dorsiflexion positive
GAIT = {
    "hip": (14.20, [(19.69, -1.79), (-3.18, -2.76), (-0.45, 1.54), (-0.21, -0.34), (-0.20, 0.20),
                    (0.18, 0.00)]),
    "knee": (23.30, [(-2.14, -21.36), (-14.47, 6.60), (-1.78, 4.17), (-0.74, 0.96), (0.00, 0.60),
                     (0.07, 0.26)]),
    "ankle": (0.40, [(-1.60, 6.50), (1.15, -6.52), (-2.85, 0.57), (2.06, -0.50), (-0.30, -1.10),
                     (0.25, 0.09)]),
}
STRIDE_S = 1.1


def _series(name: str, t: float) -> tuple[float, float, float]:
    """Anatomical angle, rate, acceleration (rad, rad/s, rad/s²) of one joint at time t."""
    a0, pairs = GAIT[name]
    w = 2 * math.pi / STRIDE_S
    x, xd, xdd = a0, 0.0, 0.0
    for k, (a, b) in enumerate(pairs, start=1):
        c, s = math.cos(k * w * t), math.sin(k * w * t)
        x += a * c + b * s
        xd += k * w * (-a * s + b * c)
        xdd += -(k * w) ** 2 * (a * c + b * s)
    return math.radians(x), math.radians(xd), math.radians(xdd)


def walking_state(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """exo7 q, v, a along walking: right leg half a stride behind, torso 5 ± 2 deg at 2x stride."""
    q, v, a = np.zeros(7), np.zeros(7), np.zeros(7)
    w2 = 2 * 2 * math.pi / STRIDE_S
    q[0] = math.radians(5 + 2 * math.sin(w2 * t))
    v[0] = math.radians(2 * w2 * math.cos(w2 * t))
    a[0] = math.radians(-2 * w2 ** 2 * math.sin(w2 * t))
    for offset, t_leg in ((1, t), (4, t - STRIDE_S / 2)):
        for j, name in enumerate(("hip", "knee", "ankle")):
            x, xd, xdd = _series(name, t_leg)
            s = ANATOMICAL_SIGN[offset + j]
            q[offset + j], v[offset + j], a[offset + j] = s * x, s * xd, s * xdd
    return q, v, a


def peak_setpoints(with_user: bool, samples: int = 440) -> np.ndarray:
    """Peak |setpoint| per actuator over one stride of inverse dynamics with the 50 kg load."""
    robot = load_exo7()
    truth = robot.true_model(robot.p_true)
    dt = truth.createData()
    user = load_exo7_user().model if with_user else None
    du = user.createData() if with_user else None
    u, peak = np.zeros(7), np.zeros(7)
    for t in np.linspace(0, STRIDE_S, samples, endpoint=False):
        q, v, a = walking_state(float(t))
        tau = pin.rnea(truth, dt, q, v, a).copy()
        if with_user:
            tau += pin.rnea(user, du, q, v, a)
        setpoints_from_torques(robot.actuators, q, tau, u)
        np.maximum(peak, np.abs(u), out=peak)
    return peak


def test_walking_reference_inside_joint_limits():
    for t in np.linspace(0, STRIDE_S, 50):
        q, _, _ = walking_state(float(t))
        assert np.all(q >= JOINT_LIMITS[:, 0]) and np.all(q <= JOINT_LIMITS[:, 1])


def test_exo7_actuators_carry_walking_with_load_margin_1_5():
    limits = np.array([a.limit for a in load_exo7().actuators])
    peak = peak_setpoints(with_user=False)
    assert np.all(peak > 0)
    assert np.all(limits / peak >= 1.5), dict(zip(load_exo7().joint_names, limits / peak))


def test_moment_arm_is_dl_dq_and_keeps_sign_over_range():
    robot = load_exo7()
    for act, (lo, hi) in zip(robot.actuators, JOINT_LIMITS):
        for q in np.linspace(lo, hi, 61):
            if act.kind == "motor":
                assert act.moment_arm(q) == 1.0
                continue
            step = 1e-6
            fd = (act.length(q + step) - act.length(q - step)) / (2 * step)
            assert act.moment_arm(q) == pytest.approx(fd, abs=1e-6)
        if act.kind == "cylinder":
            r = np.array([act.moment_arm(q) for q in np.linspace(lo, hi, 200)])
            assert np.all(np.sign(r) == np.sign(r[0])), act.name
            assert 0.025 <= np.abs(r).min() and np.abs(r).max() <= 0.081, act.name
            lengths = [act.length(q) for q in np.linspace(lo, hi, 200)]
            assert max(lengths) < 2.0 * min(lengths)  # a buildable stroke


def test_vectorised_conversions_round_trip_and_match_scalar():
    robot = load_exo7()
    acts = robot.actuators
    rng = np.random.default_rng(7)
    q = rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1])
    u = rng.uniform(-1, 1, 7) * np.array([a.limit for a in acts])
    tau, u2, r = np.zeros(7), np.zeros(7), np.zeros(7)
    torques_from_setpoints(acts, q, u, tau)
    setpoints_from_torques(acts, q, tau, u2)
    np.testing.assert_allclose(u2, u, rtol=1e-12)
    moment_arms(acts, q, r)
    for i, act in enumerate(acts):
        assert tau[i] == pytest.approx(act.torque_from_setpoint(q[i], u[i]), rel=1e-12)
        assert act.setpoint_from_torque(q[i], tau[i]) == pytest.approx(u[i], rel=1e-12)
        assert r[i] == pytest.approx(act.moment_arm(q[i]), rel=1e-12)
    # power balance: cylinder force times extension rate equals torque times joint rate
    hip = acts[1]
    dq = 1e-6
    dl = hip.length(q[1] + dq) - hip.length(q[1] - dq)
    assert u[1] * dl == pytest.approx(tau[1] * 2 * dq, rel=1e-6)


def test_actuator_errors():
    with pytest.raises(ValueError, match="'bad'.*kind"):
        Actuator("bad", "hip", "piston", 1.0, 1.0, 1.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="limit must be"):
        Actuator("a", "hip", "motor", -5.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="on the joint axis"):
        Actuator("c", "knee", "cylinder", 1.0, 1.0, 1.0, (0.0, 0.0), (0.1, -0.2))
    acts = load_exo7().actuators
    with pytest.raises(ValueError, match=r"tau must have shape \(7,\)"):
        setpoints_from_torques(acts, np.zeros(7), np.zeros(6), np.zeros(7))
    with pytest.raises(ValueError, match=r"out must have shape \(7,\)"):
        torques_from_setpoints(acts, np.zeros(7), np.zeros(7), np.zeros(3))
