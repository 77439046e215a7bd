"""The per-cycle shortcuts give the same numbers as the generic computations they replace.

- RobotModel.cuff_map: B cached at construction when the structure proves it constant (planar
  chains); the generic Jacobian path for everything else.
- RobotModel.load_regressor_w: W alone, equal to load_regressor's W.
- RobotModel.dynamics: M and h in one call, equal to mass_matrix and nonlinear.
- actuators.MomentArms: r(q) with preallocated buffers, equal to moment_arms.

The control step's own shortcuts are in tests/test_control_hot_paths.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from exo_rt.model import from_urdf, load_exo7, load_exo7_user, load_onedof
from exo_rt.model.exo7 import JOINT_NAMES, LINK_NAMES, LOAD, P_TRUE, exo7_actuators, urdf_path


def _random_q(robot, rng: np.random.Generator) -> np.ndarray:
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    return rng.uniform(lo, hi)


def _variant(tmp_path: Path, replace: tuple[str, str], count: int = 1) -> object:
    """exo7 with one textual change of its URDF (a different joint axis or placement)."""
    text = urdf_path().read_text()
    assert replace[0] in text
    path = tmp_path / "variant.urdf"
    path.write_text(text.replace(replace[0], replace[1], count))
    return from_urdf(path, JOINT_NAMES, LINK_NAMES, LOAD, exo7_actuators(), p_true=P_TRUE)


@pytest.mark.parametrize("make", [load_exo7, load_exo7_user, load_onedof])
def test_constant_cuff_map_equals_the_generic_path(make) -> None:
    robot = make()
    assert robot.cuff_map_is_constant
    data, ref = robot.create_data(), robot.create_data()
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = _random_q(robot, rng)
        B = robot.cuff_map(data, q)
        np.testing.assert_allclose(B, robot._cuff_map_generic(ref, q), rtol=0, atol=1e-14)


def test_cached_cuff_map_survives_a_caller_writing_into_it() -> None:
    robot = load_exo7()
    data = robot.create_data()
    q = np.zeros(robot.nv)
    robot.cuff_map(data, q)[:] = 123.0
    assert np.all(robot.cuff_map(data, q) != 123.0)


def test_non_planar_robot_takes_the_generic_path(tmp_path: Path) -> None:
    # hip_l about x: its rotation tilts the knee and ankle axes, B depends on q.
    robot = _variant(tmp_path, ('<origin xyz="0 0.1 0" rpy="0 0 0"/>\n    <axis xyz="0 1 0"/>',
                                '<origin xyz="0 0.1 0" rpy="0 0 0"/>\n    <axis xyz="1 0 0"/>'))
    assert not robot.cuff_map_is_constant
    data, ref = robot.create_data(), robot.create_data()
    q0, q1 = np.zeros(robot.nv), np.full(robot.nv, 0.4)
    B0 = robot.cuff_map(data, q0).copy()
    B1 = robot.cuff_map(data, q1)
    assert not np.allclose(B0, B1, atol=1e-6)
    np.testing.assert_array_equal(B1, robot._cuff_map_generic(ref, q1))


def test_tilted_joint_placement_takes_the_generic_path(tmp_path: Path) -> None:
    # Same axis letters, but a rolled knee placement makes the knee axis non-parallel: the
    # structural test refuses it (conservatively) and cuff_map computes B at every q.
    robot = _variant(tmp_path, ('<origin xyz="0 0 -0.429" rpy="0 0 0"/>',
                                '<origin xyz="0 0 -0.429" rpy="0.3 0 0"/>'))
    assert not robot.cuff_map_is_constant
    data, ref = robot.create_data(), robot.create_data()
    q = np.full(robot.nv, 0.5)
    np.testing.assert_array_equal(robot.cuff_map(data, q), robot._cuff_map_generic(ref, q))
    assert not np.isclose(robot.cuff_map(data, q)[2, 2], 1.0)  # the rolled knee's pitch share


def test_pitched_placement_keeps_axes_parallel_and_the_map_constant(tmp_path: Path) -> None:
    # A placement pitched about the common axis keeps every axis parallel: still constant.
    robot = _variant(tmp_path, ('<origin xyz="0 0 -0.429" rpy="0 0 0"/>',
                                '<origin xyz="0 0 -0.429" rpy="0 0.3 0"/>'))
    assert robot.cuff_map_is_constant
    data, ref = robot.create_data(), robot.create_data()
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = _random_q(robot, rng)
        np.testing.assert_allclose(robot.cuff_map(data, q), robot._cuff_map_generic(ref, q),
                                   rtol=0, atol=1e-14)


def test_linear_cuff_component_on_a_revolute_chain_takes_the_generic_path() -> None:
    robot = from_urdf(urdf_path(), JOINT_NAMES, LINK_NAMES, LOAD, exo7_actuators(), p_true=P_TRUE,
                      cuff_components=["tx"] * 7)
    assert not robot.cuff_map_is_constant
    data = robot.create_data()
    B0 = robot.cuff_map(data, np.zeros(robot.nv)).copy()
    assert not np.allclose(B0, robot.cuff_map(data, np.full(robot.nv, 0.5)), atol=1e-6)


def test_load_regressor_w_equals_load_regressor() -> None:
    robot = load_exo7()
    d1, d2 = robot.create_data(), robot.create_data()
    rng = np.random.default_rng(11)
    for _ in range(20):
        q, v, a = _random_q(robot, rng), rng.normal(size=7), rng.normal(size=7) * 5
        W, _ = robot.load_regressor(d1, q, v, a)
        np.testing.assert_array_equal(robot.load_regressor_w(d2, q, v, a), W)


def test_shape_checks_still_name_the_argument() -> None:
    robot = load_exo7()
    data = robot.create_data()
    with pytest.raises(ValueError, match="q must have shape"):
        robot.cuff_map(data, np.zeros(6))
    with pytest.raises(ValueError, match="a must have shape"):
        robot.load_regressor_w(data, np.zeros(7), np.zeros(7), [0.0] * 6)


def test_moment_arms_object_equals_moment_arms() -> None:
    from exo_rt.model.actuators import MomentArms, moment_arms

    robot = load_exo7()
    arms, out, ref = MomentArms(robot.actuators), np.zeros(7), np.zeros(7)
    rng = np.random.default_rng(13)
    for k in range(200):
        q = rng.uniform(robot.joint_limits[:, 0] - 0.5, robot.joint_limits[:, 1] + 0.5)
        if k % 50 == 7:
            q[1] = np.nan
        got = arms.compute(q, out)
        assert got is out
        moment_arms(robot.actuators, q, ref)
        assert np.array_equal(out, ref, equal_nan=True)
        assert np.array_equal(np.signbit(out), np.signbit(ref))
    with pytest.raises(ValueError, match="shape"):
        arms.compute(np.zeros(6), out)


@pytest.mark.parametrize("make", [load_exo7, load_onedof])
def test_dynamics_equals_mass_matrix_and_nonlinear(make) -> None:
    robot = make()
    d1, d2 = robot.create_data(), robot.create_data()
    rng = np.random.default_rng(17)
    for _ in range(30):
        q, v = _random_q(robot, rng), rng.normal(size=robot.nv)
        p = None if robot.n_load_params == 0 else robot.p_true * rng.uniform(0.5, 1.5, 4)
        M, h = robot.dynamics(d1, q, v, p)
        np.testing.assert_array_equal(M, robot.mass_matrix(d2, q, p))
        np.testing.assert_array_equal(h, robot.nonlinear(d2, q, v, p))
