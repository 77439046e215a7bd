"""CommandLimiter on the real exo7 actuators and joint limits."""

import math

import numpy as np
import pytest

from exo_rt.control.limits import CommandLimiter, LimiterSettings
from exo_rt.model import load_exo7
from exo_rt.model.actuators import moment_arms


@pytest.fixture(scope="module")
def robot():
    return load_exo7()


def _mid(robot):
    return robot.joint_limits.mean(axis=1)


def test_saturation_and_rate_limit(robot):
    lim = CommandLimiter(robot, 1e-3)
    q, v = _mid(robot), np.zeros(7)
    limits = np.array([a.limit for a in robot.actuators])
    steps = np.array([a.rate_limit for a in robot.actuators]) * 1e-3
    out = lim.step(q, v, 10 * limits)
    assert np.allclose(out, steps)  # first step from 0: rate limited
    assert lim.flags.saturated.all() and lim.flags.rate_limited.all()
    for _ in range(2000):
        out = lim.step(q, v, 10 * limits)
    assert np.allclose(out, limits)
    assert np.allclose(lim.desired, limits)


def test_non_finite_command_is_never_passed_on(robot):
    lim = CommandLimiter(robot, 1e-3)
    lim.reset(np.full(7, 10.0))
    u = np.full(7, 10.0)
    u[2] = np.nan
    u[5] = np.inf
    out = lim.step(_mid(robot), np.zeros(7), u)
    assert np.all(np.isfinite(out))
    assert out[2] == pytest.approx(9.0) and out[5] == pytest.approx(9.0)
    assert lim.flags.nonfinite.tolist() == [False, False, True, False, False, True, False]


def test_wall_pushes_back_into_the_range_only(robot):
    s = LimiterSettings(rate_scale=1e3)
    lim = CommandLimiter(robot, 1e-3, s)
    q = _mid(robot)
    hi = robot.joint_limits[2, 1]
    q[2] = hi - s.wall_margin + math.radians(0.5)  # knee_l 0.5 deg into the wall
    out = lim.step(q, np.zeros(7), np.zeros(7))
    r = np.zeros(7)
    moment_arms(robot.actuators, q, r)
    tau = out * r
    assert tau[2] == pytest.approx(-s.wall_stiffness * math.radians(0.5), rel=1e-6)
    assert lim.flags.wall.tolist() == [False, False, True, False, False, False, False]
    # Moving back out fast: the damper must not pull the joint toward the limit.
    v = np.zeros(7)
    v[2] = -5.0
    out = lim.step(q, v, np.zeros(7))
    assert out[2] * r[2] <= 0.0


def test_bad_input_is_named(robot):
    with pytest.raises(ValueError, match="wall_margin"):
        CommandLimiter(robot, 1e-3, LimiterSettings(wall_margin=5.0))
    with pytest.raises(ValueError, match="rate_scale"):
        LimiterSettings(rate_scale=0)
    with pytest.raises(ValueError, match="u0"):
        CommandLimiter(robot, 1e-3).reset(np.full(3, 1.0))
