"""hk4, the second shipped robot (bilateral hip-knee, ODrive motors, a load on the left shank):
model terms, identifiability, its walking user, and a stable adaptive walk (real Pinocchio, the
project's plant and pipeline)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from exo_rt.model import load_robot, load_user
from exo_rt.model.description import parse_combination, structural_basis
from plant_emulator.physics.gait import HIP_SERIES, KNEE_SERIES, GaitReference

RNG = np.random.default_rng(11)


@pytest.fixture(scope="module")
def hk4():
    return load_robot("hk4")


def _state(robot, rng):
    q = rng.uniform(robot.joint_limits[:, 0], robot.joint_limits[:, 1])
    return q, rng.normal(size=robot.nv) * 2.0, rng.normal(size=robot.nv) * 5.0


def _physical_p(rng):
    m, h = rng.uniform(0.1, 10.0), rng.uniform(-0.4, 0.4)
    return np.array([m, rng.uniform(0, 0.05), h * m, h * h * m + rng.uniform(0, 0.01)])


def test_hk4_joints_links_actuators(hk4):
    assert hk4.joint_names == ("hip_l", "knee_l", "hip_r", "knee_r")
    assert hk4.link_names == ("thigh_l", "shank_l", "thigh_r", "shank_r")
    assert [a.kind for a in hk4.actuators] == ["motor"] * 4
    assert [a.gear_ratio for a in hk4.actuators] == [30.0, 20.0, 30.0, 20.0]
    hip = hk4.actuators[0]
    assert hip.moment_arm(0.3) == 1.0  # setpoints at the joint
    assert hip.motor_torque(90.0) == pytest.approx(3.0)
    assert hip.motor_turns(2 * np.pi) == pytest.approx(30.0)
    np.testing.assert_array_equal(hk4.model.armature, [0.09, 0.04, 0.09, 0.04])
    np.testing.assert_array_equal(hk4.passive_damping, [0.5] * 4)


def test_hk4_cuff_map_is_its_link_map(hk4):
    """Thigh pitch = hip, shank pitch = hip + knee (relative angles, fixed pelvis)."""
    data = hk4.create_data()
    B = hk4.cuff_map(data, _state(hk4, RNG)[0])
    np.testing.assert_array_equal(B.T, [[1, 0, 0, 0], [1, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]])
    assert hk4.cuff_map_is_constant


def test_hk4_mass_matrix_symmetric_positive_definite(hk4):
    data = hk4.create_data()
    for _ in range(30):
        q, _, _ = _state(hk4, RNG)
        M = hk4.mass_matrix(data, q, _physical_p(RNG)).copy()
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0.04  # at least the reflected rotor inertia
    # the legs do not couple: the block structure of a tree with two branches
    assert np.all(M[:2, 2:] == 0.0)


def test_hk4_regressor_identity(hk4):
    """M(q, p) a + h(q, v, p) = Y0 + W p to 1e-9, and W p is the load's own inverse dynamics."""
    data = hk4.create_data()
    known = hk4.model.createData()
    for _ in range(30):
        q, v, a = _state(hk4, RNG)
        p = _physical_p(RNG)
        M = hk4.mass_matrix(data, q, p).copy()
        h = hk4.nonlinear(data, q, v, p).copy()
        W, Y0 = hk4.load_regressor(data, q, v, a)
        np.testing.assert_allclose(M @ a + h, Y0 + W @ p, rtol=0, atol=1e-9)
        truth = hk4.true_model(p)
        dif = pin.rnea(truth, truth.createData(), q, v, a) - pin.rnea(hk4.model, known, q, v, a)
        np.testing.assert_allclose(W @ p, dif, rtol=0, atol=1e-9)
        assert np.linalg.norm(W @ p) > 1e-3  # the load does act


def test_hk4_identifiability_structure(hk4):
    """Load on the moving shank: m_l enters (on the hip row only: a point mass at the knee axis
    exerts no knee torque), j_l and h_g² m_l only as their sum, the right leg never."""
    data = hk4.create_data()
    for _ in range(20):
        W = hk4.load_regressor_w(data, *_state(hk4, RNG))
        np.testing.assert_allclose(W[:, 1], W[:, 3], rtol=0, atol=1e-12)
        assert abs(W[0, 0]) > 1e-6 and W[1, 0] == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_array_equal(W[2:], 0.0)
    basis = structural_basis(hk4)
    assert basis.shape[0] == 3
    stated = np.array([parse_combination(c) for c in hk4.description.load.identified])
    assert np.linalg.matrix_rank(np.vstack([stated, basis]), tol=1e-6) == 3


def test_exo7_identifies_two_combinations_hk4_three():
    """Positive and negative together: the same check gives 2 for the fixed-axis backpack."""
    assert structural_basis(load_robot("exo7")).shape[0] == 2
    assert structural_basis(load_robot("hk4")).shape[0] == 3


def test_walking_excites_all_three_combinations(hk4):
    """On the walking user's own motion (one stride of the gait table), the information matrix
    has rank 3 and its range is the description's three combinations."""
    gait = GaitReference.for_robot(hk4)
    t = np.linspace(0.0, gait.period, 400, endpoint=False)
    Q, V, A = gait.evaluate_many(t)
    data = hk4.create_data()
    info = np.zeros((4, 4))
    for q, v, a in zip(Q, V, A):
        W = hk4.load_regressor_w(data, q, v, a)
        info += W.T @ W
    sv = np.linalg.svd(info, compute_uv=False)
    assert int(np.sum(sv > 1e-6 * sv[0])) == 3
    assert sv[2] > 1e-4 * sv[0]  # well excited, not barely
    _, _, vt = np.linalg.svd(info)
    stated = np.array([parse_combination(c) for c in hk4.description.load.identified])
    assert np.linalg.matrix_rank(np.vstack([stated, vt[:3]]), tol=1e-6) == 3


def test_hk4_gait_follows_the_table_per_side(hk4):
    gait = GaitReference.for_robot(hk4)
    assert gait.n == 4
    period = gait.period
    t = np.array([0.0, 0.3, 0.61]) * period
    Q, _, _ = gait.evaluate_many(t)
    Qr, _, _ = gait.evaluate_many(t + 0.5 * period)  # the right leg half a cycle behind
    np.testing.assert_allclose(np.degrees(-Q[:, 0]), HIP_SERIES.value_deg(t / period), atol=1e-9)
    np.testing.assert_allclose(np.degrees(Q[:, 1]), KNEE_SERIES.value_deg(t / period), atol=1e-9)
    np.testing.assert_allclose(Qr[:, 2], Q[:, 0], atol=1e-12)
    np.testing.assert_allclose(Qr[:, 3], Q[:, 1], atol=1e-12)
    th, _, _ = gait.pitch_many(t)
    np.testing.assert_allclose(th[:, 1], Q[:, 0] + Q[:, 1])  # shank pitch


def test_hk4_user_model_from_winter_segments(hk4):
    user = load_user("hk4")
    assert user.joint_names == hk4.joint_names and user.cuff_frame_ids == hk4.cuff_frame_ids
    masses = [user.model.inertias[j].mass for j in range(1, 5)]
    np.testing.assert_allclose(masses, [7.5, 3.4875, 7.5, 3.4875])
    np.testing.assert_allclose(user.model.inertias[1].lever, [0, 0, -0.433 * 0.245 * 1.75], atol=1e-12)


@pytest.mark.parametrize("law", ["ls_safeguarded"])
def test_hk4_adaptive_walk_is_stable_and_helps(law):
    """A short hk4-adaptive run: stable, every link's interface moment well below the
    unpowered robot's (positive control: no_control on the same plant drags the user)."""
    from exo_rt.sim import metrics, scenarios
    from exo_rt.sim.simulator import run_law

    sc = scenarios.get("hk4-adaptive")
    r = run_law(sc, law, 3.0, 0, None)
    nc = run_law(sc, "no_control", 3.0, 0, None)
    m = metrics.compute(r.trace, r.robot, law, stopped_early=r.stopped_early)
    m0 = metrics.compute(nc.trace, nc.robot, "no_control", stopped_early=nc.stopped_early)
    assert m["stable"] and m0["stable"]
    ratio = np.array(m["interface_moment_rms"]) / np.array(m0["interface_moment_rms"])
    assert np.all(ratio < 0.1) and np.all(ratio > 0.0), ratio
    assert max(m0["interface_moment_rms"]) > 5.0  # the unpowered robot really loads the user
