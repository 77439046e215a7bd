"""ActuatorDynamics: first-order lag, rate limit, setpoint clamp, batched = stepwise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_rt.model.exo7 import exo7_actuators
from plant_emulator.physics import ActuatorDynamics


@pytest.fixture()
def dyn() -> ActuatorDynamics:
    d = ActuatorDynamics(exo7_actuators())
    d.reset()
    return d


def test_lag_reaches_63_percent_at_one_time_constant(dyn: ActuatorDynamics) -> None:
    acts = dyn.actuators
    # Small steps so the rate limit never bites: ω u < rate_limit.
    u = np.array([0.5 * a.rate_limit / (2 * math.pi * a.bandwidth_hz) for a in acts])
    dyn.set_setpoint(u)
    h = 1e-5
    t_cross = np.full(dyn.n, np.nan)
    for k in range(1, 4000):
        dyn.advance(h)
        hit = np.isnan(t_cross) & (dyn.y >= (1 - math.exp(-1)) * u)
        t_cross[hit] = k * h
    tau = np.array([1 / (2 * math.pi * a.bandwidth_hz) for a in acts])
    assert np.all(np.abs(t_cross - tau) <= h + 1e-12), (t_cross, tau)


def test_rate_limit_caps_the_slew(dyn: ActuatorDynamics) -> None:
    u = np.array([a.limit for a in dyn.actuators])
    dyn.set_setpoint(u)
    h = 2e-4
    Y = np.zeros((5, dyn.n))
    dyn.advance_many(h, Y)
    slew = np.diff(np.vstack([np.zeros(dyn.n), Y]), axis=0) / h
    assert np.all(slew <= dyn.rate_limit * (1 + 1e-12))
    assert np.allclose(slew[0], dyn.rate_limit)  # the full step asks for more: capped


def test_setpoint_clamped_to_limit(dyn: ActuatorDynamics) -> None:
    u = np.array([-10 * a.limit for a in dyn.actuators])
    held = dyn.set_setpoint(u)
    assert np.array_equal(held, -dyn.limit)
    Y = np.zeros((5, dyn.n))
    for _ in range(400):
        dyn.advance_many(2e-4, Y)
    assert np.allclose(dyn.y, -dyn.limit)


def test_batched_equals_stepwise() -> None:
    a = ActuatorDynamics(exo7_actuators())
    b = ActuatorDynamics(exo7_actuators())
    a.reset()
    b.reset()
    rng = np.random.default_rng(0)
    Y = np.zeros((5, a.n))
    for _ in range(50):
        u = rng.uniform(-1, 1, a.n) * a.limit * rng.choice([0.01, 1.0])
        a.set_setpoint(u)
        b.set_setpoint(u)
        a.advance_many(2e-4, Y)
        for k in range(5):
            b.advance(2e-4)
            assert np.allclose(Y[k], b.y, rtol=1e-12, atol=1e-9)


def test_moment_arm_and_bad_input(dyn: ActuatorDynamics) -> None:
    q = np.linspace(-0.3, 0.3, 7)
    r = dyn.update_moment_arms(q)
    for i, act in enumerate(dyn.actuators):
        assert r[i] == pytest.approx(act.moment_arm(float(q[i])))
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        dyn.set_setpoint(np.zeros(3))
    with pytest.raises(ValueError, match="substep"):
        dyn.advance(-1.0)
