"""GaitReference and the other user profiles: table keypoints, derivatives, conventions."""

from __future__ import annotations

import numpy as np
import pytest

from exo_rt.model import load_exo7
from exo_rt.model.exo7 import ANATOMICAL_SIGN
from plant_emulator.physics.gait import (
    EXO7_LINK_MAP,
    GaitReference,
    KeyframeProfile,
    SinusoidPath,
    StandingProfile,
    link_pitch,
)

PCT = np.array([0, 10, 20, 30, 40, 50, 55, 60, 65, 70, 75, 80, 90]) / 100.0
TABLE = {  # anthropometry-and-gait.md, anatomical degrees
    "hip": [30, 27, 19, 9, 0, -8, -10, -6, 2, 12, 20, 27, 32],
    "knee": [4, 16, 16, 8, 5, 12, 22, 36, 50, 60, 62, 55, 20],
    "ankle": [0, -3, 4, 8, 10, 8, 0, -12, -16, -10, -4, -1, 1],
}
# Stated fit residuals 0.3 / 0.3 / 0.9 deg plus 0.05 deg margin for the rounded coefficients.
RESIDUAL = {"hip": 0.35, "knee": 0.35, "ankle": 0.95}


@pytest.mark.parametrize("period", [1.1, 1.0])
def test_series_reproduces_table_keypoints_both_legs(period: float) -> None:
    g = GaitReference(stride_period=period)
    left = g.anatomical_deg_many(PCT * period)
    right = g.anatomical_deg_many(PCT * period + 0.5 * period)  # right leg half a cycle behind
    for j, name in enumerate(("hip", "knee", "ankle")):
        assert np.max(np.abs(left[:, 1 + j] - TABLE[name])) < RESIDUAL[name], name
        assert np.max(np.abs(right[:, 4 + j] - TABLE[name])) < RESIDUAL[name], name


def test_joint_coordinates_apply_anatomical_sign() -> None:
    g = GaitReference()
    Q, _, _ = g.evaluate_many([0.0])
    # Heel strike: hip flexed 30 deg (q < 0), torso leaning 5 deg forward (q > 0).
    assert Q[0, 1] == pytest.approx(-np.deg2rad(g_hip0 := 30.0), abs=np.deg2rad(0.35))
    assert g_hip0 == 30.0
    assert Q[0, 0] == pytest.approx(np.deg2rad(5.0))
    assert np.allclose(np.sign(g.sign), np.asarray(ANATOMICAL_SIGN))


def test_torso_lean_is_5_deg_plus_minus_2_at_twice_stride_frequency() -> None:
    g = GaitReference(stride_period=1.1)
    t = np.linspace(0.0, 1.1, 2001)
    torso = g.anatomical_deg_many(t)[:, 0]
    assert torso.max() == pytest.approx(7.0, abs=1e-3)
    assert torso.min() == pytest.approx(3.0, abs=1e-3)
    # Two full periods per stride: the half-stride shifted signal is the same.
    shifted = g.anatomical_deg_many(t + 0.55)[:, 0]
    assert np.allclose(torso, shifted, atol=1e-9)


@pytest.mark.parametrize("speed", [1.0, 1.7])
def test_velocity_and_acceleration_match_finite_differences(speed: float) -> None:
    g = GaitReference(speed_scale=speed)
    t = np.linspace(0.0, 2.2, 97)
    h = 1e-5
    Q, V, A = g.evaluate_many(t)
    Qp, Vp, _ = g.evaluate_many(t + h)
    Qm, Vm, _ = g.evaluate_many(t - h)
    assert np.max(np.abs((Qp - Qm) / (2 * h) - V)) < 1e-6
    assert np.max(np.abs((Vp - Vm) / (2 * h) - A)) < 1e-4
    assert np.max(np.abs(V)) > 1.0  # not trivially zero


def test_speed_scale_shortens_the_stride() -> None:
    slow = GaitReference(stride_period=1.1)
    fast = GaitReference(stride_period=1.1, speed_scale=2.0)
    t = np.linspace(0, 1, 11)
    assert np.allclose(fast.evaluate_many(t)[0], slow.evaluate_many(2 * t)[0])


def test_single_evaluate_matches_vectorised() -> None:
    g = GaitReference(phase0=0.3)
    q, v, a = np.empty(7), np.empty(7), np.empty(7)
    Q, V, A = g.evaluate_many([0.123, 0.7])
    g.evaluate(0.7, q, v, a)
    assert np.allclose(q, Q[1], atol=1e-14) and np.allclose(v, V[1], atol=1e-13) and np.allclose(a, A[1], atol=1e-12)


def test_link_map_is_transpose_of_model_cuff_map() -> None:
    robot = load_exo7()
    data = robot.create_data()
    q = np.random.default_rng(1).uniform(-0.5, 0.5, 7)
    B = robot.cuff_map(data, q)
    assert np.array_equal(B.T, EXO7_LINK_MAP)


def test_pitch_is_link_map_of_joint_motion() -> None:
    g = GaitReference()
    t = np.array([0.0, 0.4])
    th, dth, _ = g.pitch_many(t)
    Q, V, _ = g.evaluate_many(t)
    # Left shank pitch = torso + hip_l + knee_l (hip is relative to the trunk), foot adds ankle.
    assert np.allclose(th[:, 2], Q[:, 0] + Q[:, 1] + Q[:, 2])
    assert np.allclose(th[:, 6], Q[:, 0] + Q[:, 4] + Q[:, 5] + Q[:, 6])
    assert np.allclose(dth, link_pitch(EXO7_LINK_MAP, V))


def test_standing_is_constant() -> None:
    p = StandingProfile([0.1, -0.2, 0.3])
    Q, V, A = p.evaluate_many([0.0, 5.0])
    assert np.allclose(Q, [[0.1, -0.2, 0.3]] * 2) and not V.any() and not A.any()


def test_keyframes_blend_smoothly_and_hold() -> None:
    p0, p1 = np.zeros(2), np.array([1.0, -2.0])
    kf = KeyframeProfile([(0.0, p0), (1.0, p1), (2.0, p1), (3.0, p0)])
    Q, V, A = kf.evaluate_many([-1.0, 0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0])
    assert np.allclose(Q[0], p0) and np.allclose(Q[1], p0)
    assert np.allclose(Q[2], 0.5 * p1)  # quintic is symmetric about the midpoint
    assert np.allclose(Q[3:6], p1) and not V[4].any()  # the hold
    assert np.allclose(Q[6:], p0) and not V[7].any()
    # Peak velocity of the quintic: 15/8 of the mean rate.
    assert V[2] == pytest.approx(15 / 8 * p1)
    # C2: velocity and acceleration vanish at keyframes; derivatives agree with differences.
    t = np.linspace(0.05, 2.95, 59)
    h = 1e-6
    Q, V, A = kf.evaluate_many(t)
    assert np.allclose((kf.evaluate_many(t + h)[0] - kf.evaluate_many(t - h)[0]) / (2 * h), V, atol=1e-6)
    assert np.allclose((kf.evaluate_many(t + h)[1] - kf.evaluate_many(t - h)[1]) / (2 * h), A, atol=1e-4)
    _, V1, A1 = kf.evaluate_many([1.0])
    assert np.allclose(V1, 0) and np.allclose(A1, 0)


def test_sinusoid_path_derivatives() -> None:
    s = SinusoidPath(amplitudes=(0.05, 0.01), omegas=(1.0, 3.0), phases=(0.0, 0.5), offset=0.1)
    t = np.linspace(0, 6, 31)
    h = 1e-6
    Q, V, A = s.evaluate_many(t)
    assert Q.shape == (31, 1)
    assert np.allclose((s.evaluate_many(t + h)[0] - s.evaluate_many(t - h)[0]) / (2 * h), V, atol=1e-7)
    assert np.allclose((s.evaluate_many(t + h)[1] - s.evaluate_many(t - h)[1]) / (2 * h), A, atol=1e-6)
    q, v, a = np.empty(1), np.empty(1), np.empty(1)
    s.evaluate(t[7], q, v, a)
    assert q[0] == Q[7, 0] and v[0] == pytest.approx(V[7, 0]) and a[0] == pytest.approx(A[7, 0])


def test_bad_input_is_named() -> None:
    with pytest.raises(ValueError, match="stride_period"):
        GaitReference(stride_period=0.0)
    with pytest.raises(ValueError, match="speed_scale"):
        GaitReference(speed_scale=float("nan"))
    with pytest.raises(ValueError, match="keyframe 1"):
        KeyframeProfile([(0.0, [0.0]), (0.0, [1.0])])
    with pytest.raises(ValueError, match="keyframe 1 posture has 2"):
        KeyframeProfile([(0.0, [0.0]), (1.0, [1.0, 2.0])])
    with pytest.raises(ValueError, match="times must be finite"):
        GaitReference().evaluate_many([0.0, float("inf")])
    with pytest.raises(ValueError, match="SinusoidPath"):
        SinusoidPath(amplitudes=(1.0,), omegas=(1.0, 2.0), phases=(0.0,))
