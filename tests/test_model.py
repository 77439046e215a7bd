"""exo_rt.model: regressor identity, M, B, load parameters, errors (real Pinocchio models)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from exo_rt.model import (ANATOMICAL_SIGN, JOINT_LIMITS, LoadSpec, from_urdf, load_exo7,
                          load_exo7_user, load_onedof)
from exo_rt.model.actuators import Actuator
from exo_rt.model.exo7 import JOINT_NAMES, LINK_NAMES, exo7_actuators, urdf_path

RNG = np.random.default_rng(1234)


def _random_state(robot, rng):
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    q = rng.uniform(lo, hi)
    v, a = rng.normal(size=robot.nv) * 2.0, rng.normal(size=robot.nv) * 5.0
    return q, v, a


def _random_p(rng):
    return np.array([rng.uniform(0, 80), rng.uniform(0, 3), rng.uniform(-30, 30),
                     rng.uniform(0, 10)])


def _check_identity(robot, n_trials=20):
    data = robot.create_data()
    known = robot.model.createData()
    for _ in range(n_trials):
        q, v, a = _random_state(robot, RNG)
        p = _random_p(RNG)
        M = robot.mass_matrix(data, q, p).copy()
        h = robot.nonlinear(data, q, v, p).copy()
        W, Y0 = robot.load_regressor(data, q, v, a)
        np.testing.assert_allclose(M @ a + h, Y0 + W @ p, rtol=0, atol=1e-9)
        truth = robot.true_model(p)
        dif = pin.rnea(truth, truth.createData(), q, v, a) - pin.rnea(robot.model, known, q, v, a)
        np.testing.assert_allclose(W @ p, dif, rtol=0, atol=1e-9)
        # p=None must be the robot without load
        M0 = robot.mass_matrix(data, q, None)
        np.testing.assert_allclose(M0, pin.crba(robot.model, known, q), atol=1e-12)


def test_exo7_regressor_identity():
    _check_identity(load_exo7())


def test_exo7_p_true_and_pi():
    robot = load_exo7()
    np.testing.assert_array_equal(robot.p_true, [50, 1, 16, 5.12])
    pi = robot.load.pi_from_p(robot.p_true)
    inertia = pin.Inertia.FromDynamicParameters(pi)
    assert inertia.mass == pytest.approx(50.0)
    np.testing.assert_allclose(inertia.lever, [0, 0, 0.32], atol=1e-12)
    # about the COM: j_l on every axis
    np.testing.assert_allclose(inertia.inertia, np.eye(3) * 1.0, atol=1e-12)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        robot.load.pi_from_p(np.zeros(3))


def test_exo7_identifiability_property():
    """Fixed hip axis: m_l's column is zero, j_l's and h_g^2 m_l's columns are equal."""
    robot = load_exo7()
    data = robot.create_data()
    for _ in range(10):
        W, _ = robot.load_regressor(data, *_random_state(robot, RNG))
        np.testing.assert_allclose(W[:, 0], 0.0, atol=1e-12)
        np.testing.assert_allclose(W[:, 1], W[:, 3], atol=1e-12)
        assert np.linalg.norm(W[:, 2]) > 0 and np.linalg.norm(W[:, 1]) > 0


def test_mass_matrix_symmetric_positive_definite():
    robot = load_exo7()
    data = robot.create_data()
    for _ in range(10):
        q, _, _ = _random_state(robot, RNG)
        for p in (None, robot.p_true, _random_p(RNG)):
            M = robot.mass_matrix(data, q, p)
            assert np.array_equal(M, M.T)
            assert np.linalg.eigvalsh(M).min() > 0


def test_mass_matrix_follows_p_changes():
    robot = load_exo7()
    data = robot.create_data()
    q = np.zeros(7)
    m1 = robot.mass_matrix(data, q, robot.p_true)[0, 0]
    p2 = robot.p_true.copy()
    p2[3] += 1.0  # one more kg m^2 about the hip axis
    m2 = robot.mass_matrix(data, q, p2)[0, 0]
    assert m2 - m1 == pytest.approx(1.0, abs=1e-12)
    # the same array mutated in place must be noticed too
    p2[1] += 2.0
    assert robot.mass_matrix(data, q, p2)[0, 0] - m1 == pytest.approx(3.0, abs=1e-12)


def _absolute_angle_map() -> np.ndarray:
    """T (links x joints): theta_link = T q for the exo7 tree (relative angles add up)."""
    parents = {"torso": None, "hip_l": "torso", "knee_l": "hip_l", "ankle_l": "knee_l",
               "hip_r": "torso", "knee_r": "hip_r", "ankle_r": "knee_r"}
    T = np.zeros((7, 7))
    for i, j in enumerate(JOINT_NAMES):
        k = j
        while k is not None:
            T[i, JOINT_NAMES.index(k)] = 1.0
            k = parents[k]
    return T


def test_exo7_cuff_map_is_absolute_angle_transpose():
    robot = load_exo7()
    data = robot.create_data()
    T = _absolute_angle_map()
    for _ in range(5):
        q, _, _ = _random_state(robot, RNG)
        np.testing.assert_allclose(robot.cuff_map(data, q), T.T, atol=1e-12)
    assert robot.link_names == LINK_NAMES


def test_cuff_map_power_consistency():
    """B f is the generalized force of f: B^T q̇ equals the cuff frames' pitch rates."""
    robot = load_exo7()
    data = robot.create_data()
    q, v, _ = _random_state(robot, RNG)
    B = robot.cuff_map(data, q)
    d = robot.model.createData()
    pin.forwardKinematics(robot.model, d, q, v)
    for i, fid in enumerate(robot.cuff_frame_ids):
        w = pin.getFrameVelocity(robot.model, d, fid, pin.LOCAL_WORLD_ALIGNED).angular
        assert B[:, i] @ v == pytest.approx(w[1], abs=1e-12)


def test_exo7_joint_limits_and_signs():
    assert ANATOMICAL_SIGN == (1, -1, 1, -1, -1, 1, -1)
    robot = load_exo7()
    np.testing.assert_allclose(robot.joint_limits, JOINT_LIMITS, atol=1e-6)
    deg = np.degrees(JOINT_LIMITS)
    np.testing.assert_allclose(deg[1], [-110, 25])   # hip flexion -25..110, q = -flexion
    np.testing.assert_allclose(deg[2], [0, 120])
    np.testing.assert_allclose(deg[3], [-25, 40])    # dorsiflexion -40..25, q = -dorsiflexion
    np.testing.assert_allclose(deg[0], [-20, 45])


def test_exo7_geometry_signs():
    """Positive torso q leans forward (+x), positive hip q moves the knee back, toes point +x."""
    robot = load_exo7()
    model, d = robot.model, robot.model.createData()
    fid = {n: model.getFrameId(n, pin.FrameType.BODY) for n in ("torso", "shank_l", "foot_l")}
    q = np.zeros(7)
    q[0] = 0.3
    pin.framesForwardKinematics(model, d, q)
    assert d.oMf[fid["torso"]].rotation[:, 2][0] > 0
    q = np.zeros(7)
    q[1] = 0.3  # hip extension
    pin.framesForwardKinematics(model, d, q)
    assert d.oMf[fid["shank_l"]].translation[0] < 0
    q = np.zeros(7)
    pin.framesForwardKinematics(model, d, q)
    assert d.oMf[fid["foot_l"]].translation[2] == pytest.approx(-0.86)
    user = load_exo7_user()
    masses = [user.model.inertias[j].mass for j in range(1, 8)]
    np.testing.assert_allclose(masses, [50.85, 7.5, 3.4875, 1.0875, 7.5, 3.4875, 1.0875])


def test_onedof():
    robot = load_onedof()
    data = robot.create_data()
    x, v, a = np.array([0.1]), np.array([-0.5]), np.array([2.0])
    assert robot.mass_matrix(data, x, None)[0, 0] == pytest.approx(2.0)
    assert robot.nonlinear(data, x, v, None)[0] == pytest.approx(15 * -0.5 + 100 * 0.1)
    assert robot.cuff_map(data, x)[0, 0] == pytest.approx(1.0)
    W, Y0 = robot.load_regressor(data, x, v, a)
    assert W.shape == (1, 0)
    assert Y0[0] == pytest.approx(2 * 2.0 + 15 * -0.5 + 100 * 0.1)
    assert robot.p_true.shape == (0,)
    with pytest.raises(ValueError, match="no load"):
        robot.mass_matrix(data, x, np.ones(4))


SECOND_URDF = """<?xml version="1.0"?>
<robot name="arm3">
  <link name="world"/>
  <link name="base"><inertial><origin xyz="0.1 0 0.05"/><mass value="2"/>
    <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.01"/></inertial></link>
  <link name="upper"><inertial><origin xyz="0.2 0.01 0"/><mass value="1.5"/>
    <inertia ixx="0.01" ixy="0.001" ixz="0" iyy="0.05" iyz="0" izz="0.05"/></inertial></link>
  <link name="fore"><inertial><origin xyz="0.15 0 0.02"/><mass value="1.0"/>
    <inertia ixx="0.005" ixy="0" ixz="0.0005" iyy="0.02" iyz="0" izz="0.02"/></inertial></link>
  <link name="tool"><inertial><origin xyz="0.03 0 0"/><mass value="0.3"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <joint name="yaw" type="revolute"><parent link="world"/><child link="base"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <origin xyz="0.05 0 0.1" rpy="0.3 0 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/>
    <origin xyz="0.4 0 0" rpy="0 0.2 0.1"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="flange" type="fixed"><parent link="fore"/><child link="tool"/>
    <origin xyz="0.3 0 0" rpy="0 0.5 0"/></joint>
</robot>
"""


def _second_robot(tmp_path: Path, body: str, axis=(0.6, 0.0, 0.8)):
    path = tmp_path / "arm3.urdf"
    path.write_text(SECOND_URDF)
    acts = [Actuator(f"m_{j}", j, "motor", 10.0, 100.0, 50.0) for j in ("yaw", "shoulder", "elbow")]
    return from_urdf(path, ("yaw", "shoulder", "elbow"), ("upper", "fore"), LoadSpec(body, axis),
                     acts, p_true=(2.0, 0.1, 0.4, 0.1))


@pytest.mark.parametrize("body", ["upper", "fore", "tool"])
def test_regressor_identity_generic_urdf(tmp_path, body):
    """Another tree (3-D axes, load on a middle body, on the last body, and behind a fixed joint)."""
    robot = _second_robot(tmp_path, body)
    _check_identity(robot, n_trials=10)
    data = robot.create_data()
    W, _ = robot.load_regressor(data, *_random_state(robot, RNG))
    assert np.linalg.norm(W[:, 0]) > 1e-6  # here m_l is excited: it is not a property of the code


def test_second_robot_cuff_map_matches_frame_jacobian(tmp_path):
    robot = _second_robot(tmp_path, "fore")
    data = robot.create_data()
    q, _, _ = _random_state(robot, RNG)
    B = robot.cuff_map(data, q).copy()
    d = robot.model.createData()
    for i, fid in enumerate(robot.cuff_frame_ids):
        J = pin.computeFrameJacobian(robot.model, d, q, fid, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(B[:, i], J[4], atol=1e-12)


def test_from_urdf_errors(tmp_path):
    path = urdf_path()
    acts = exo7_actuators()
    load = LoadSpec("torso", (0, 0, 1))
    with pytest.raises(ValueError, match="unknown joint name.*'hip_x'"):
        from_urdf(path, ("torso", "hip_x", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r"),
                  LINK_NAMES, load, acts)
    with pytest.raises(ValueError, match="model's order"):
        from_urdf(path, ("hip_l", "torso", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r"),
                  LINK_NAMES, load, acts)
    with pytest.raises(ValueError, match="unknown cuff link 'calf'"):
        from_urdf(path, JOINT_NAMES, ("torso", "calf"), load, acts)
    with pytest.raises(ValueError, match="unknown load body 'backpack'"):
        from_urdf(path, JOINT_NAMES, LINK_NAMES, LoadSpec("backpack", (0, 0, 1)), acts)
    with pytest.raises(ValueError, match="unit vector"):
        LoadSpec("torso", (0, 0, 2))
    with pytest.raises(ValueError, match="actuators must be one per joint"):
        from_urdf(path, JOINT_NAMES, LINK_NAMES, load, acts[:3])
    with pytest.raises(ValueError, match="passive_stiffness must be 7"):
        from_urdf(path, JOINT_NAMES, LINK_NAMES, load, acts, passive_stiffness=np.zeros(3))
    with pytest.raises(ValueError, match="component must be one of"):
        from_urdf(path, JOINT_NAMES, ("torso",), load, acts, cuff_components=("yaw",))
    with pytest.raises(FileNotFoundError, match="nope.urdf"):
        from_urdf(tmp_path / "nope.urdf", JOINT_NAMES, LINK_NAMES, load, acts)
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(ValueError, match="bad.urdf"):
        from_urdf(bad, JOINT_NAMES, LINK_NAMES, load, acts)


def test_per_cycle_shape_errors():
    robot = load_exo7()
    data = robot.create_data()
    q = np.zeros(7)
    with pytest.raises(ValueError, match=r"q must have shape \(7,\)"):
        robot.mass_matrix(data, np.zeros(6), robot.p_true)
    with pytest.raises(ValueError, match=r"p must have shape \(4,\)"):
        robot.nonlinear(data, q, q, np.zeros(3))
    with pytest.raises(ValueError, match=r"v must have shape"):
        robot.load_regressor(data, q, np.zeros(8), q)
    with pytest.raises(ValueError, match="total mass"):
        robot.mass_matrix(data, q, np.array([-6.0, 0, 0, 0]))  # cancels the 6 kg torso frame



def test_mass_matrix_mirroring_fallback_gives_same_matrix():
    """The upper-triangle mirroring path (for a crba binding that returns only the upper half)."""
    robot = load_exo7()
    data = robot.create_data()
    q, _, _ = _random_state(robot, RNG)
    expected = robot.mass_matrix(data, q, robot.p_true).copy()
    object.__setattr__(robot, "_crba_symmetric", False)
    np.testing.assert_array_equal(robot.mass_matrix(data, q, robot.p_true), expected)


def test_non_finite_p_is_rejected():
    robot = load_exo7()
    data = robot.create_data()
    with pytest.raises(ValueError, match="must be finite"):
        robot.nonlinear(data, np.zeros(7), np.zeros(7), np.array([50.0, np.nan, 16.0, 5.12]))


def test_robot_model_is_immutable():
    robot = load_exo7()
    with pytest.raises(AttributeError, match="immutable"):
        robot.p_true = np.zeros(4)
    with pytest.raises(ValueError):
        robot.p_true[0] = 1.0  # read-only array


def test_mass_matrices_equal_mass_matrix_row_by_row():
    # the simulator's sampled cond(M̂) after its loop: the same matrices, bit for bit, and the
    # rows mass_matrix refuses (non-finite p, vanishing load mass) flagged instead of raising
    robot = load_exo7()
    rng = np.random.default_rng(4)
    k = 6
    qs = rng.uniform(-0.5, 0.5, (k, robot.nv))
    ps = np.stack([robot.p_true * rng.uniform(0.5, 1.5, 4) for _ in range(k)])
    ps[2] = ps[1]                          # a repeated p: the inertia is not set again
    ps[3, 0] = np.nan
    ps[4] = [-6.0, 0, 0, 0]                # cancels the 6 kg torso frame
    out = np.full((k, robot.nv, robot.nv), -1.0)
    ok = robot.mass_matrices(robot.create_data(), qs, ps, out)
    assert ok.tolist() == [True, True, True, False, False, True]
    ref = robot.create_data()
    for i in (0, 1, 2, 5):
        assert np.array_equal(out[i], robot.mass_matrix(ref, qs[i], ps[i]))
    assert (out[3] == -1.0).all() and (out[4] == -1.0).all()
    none = np.zeros((k, robot.nv, robot.nv))
    assert robot.mass_matrices(robot.create_data(), qs, None, none).all()
    assert np.array_equal(none[5], robot.mass_matrix(ref, qs[5], None))
    with pytest.raises(ValueError, match="mass_matrices"):
        robot.mass_matrices(robot.create_data(), qs[:, :3], ps, out)
