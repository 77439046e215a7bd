"""The last check before encoding (exo_rt.loop.safety.SetpointGate) and the joint-limit test,
against plain numpy statements of the same rules on random inputs with NaN and inf."""

from __future__ import annotations

import numpy as np

from exo_rt.control.limits import LimiterSettings
from exo_rt.loop.safety import SetpointGate
from exo_rt.model import load_exo7


def test_gate_zeroes_non_finite_and_clamps_to_the_limits() -> None:
    g = SetpointGate(load_exo7(), LimiterSettings(limit_scale=0.8), None, 0.05)
    rng = np.random.default_rng(0)
    fixed = 0
    for _ in range(5000):
        u = rng.normal(0.0, 1.2, 7) * g.u_max
        if rng.random() < 0.1:
            u[rng.integers(7)] = rng.choice([np.nan, np.inf, -np.inf])
        ref = np.where(np.isfinite(u), u, 0.0).clip(-g.u_max, g.u_max)
        was_ok = bool(np.all(np.isfinite(u)) and np.all(np.abs(u) <= g.u_max))
        assert g.check(u) is was_ok
        np.testing.assert_array_equal(u, ref)
        fixed += not was_ok
    assert fixed > 1000  # the inputs did exercise the slow path
    assert g.counters.clamped > 0 and g.counters.nonfinite > 0


def test_joint_limit_is_past_the_limit_by_more_than_the_margin() -> None:
    robot = load_exo7()
    g = SetpointGate(robot, LimiterSettings(), None, 0.05)
    rng = np.random.default_rng(1)
    for _ in range(5000):
        q = rng.uniform(-3.0, 3.0, 7)
        assert g.joint_limit_violated(q) == bool(np.any(q < g.fault_lo) or np.any(q > g.fault_hi))
    lim = np.asarray(robot.joint_limits)
    q = lim.mean(axis=1)
    q[2] = lim[2, 1] + 0.049
    assert not g.joint_limit_violated(q)  # within the margin
    q[2] = lim[2, 1] + 0.051
    assert g.joint_limit_violated(q)
    q[2] = np.nan
    assert not g.joint_limit_violated(q)  # NaN is the sensor check's fault, not a limit
