"""The compiled plant period (plant_emulator.physics.compiled_kernels) against the generic
numpy Plant, the reference, on the same setpoints, seeds and load changes.

The sensors draw from the plant's Generator in the generic order, the integration, actuators,
end-stops and passive terms are the same operations; only the cuff sums (k⊙A q ... as loops
instead of BLAS) are reordered, so states agree to rounding (1e-9 of each vector's scale,
measured about 1e-15) and the 1-DOF plant (one-term sums) bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from exo_rt.model import load_exo7, load_onedof
from plant_emulator.physics.plant import Plant, PlantConfig
from plant_emulator.physics.sensors import SensorConfig

DT = 1e-3
TOL = 1e-9


@pytest.fixture(scope="module")
def exo7():
    return load_exo7()


def _close(a, b, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(float(np.max(np.abs(a))), 1e-12)
    assert float(np.max(np.abs(a - b))) <= TOL * scale, f"{what}: {a} vs {b}"


def _compare(pa, pb, where):
    ta, tb = pa.truth, pb.truth
    assert ta.t == tb.t
    for name in ("q", "v", "a", "q_user", "v_user", "a_user", "f_true", "tau_act",
                 "actuator_output", "u_applied"):
        _close(getattr(ta, name), getattr(tb, name), f"{where} {name}")
    ma, mb = pa.sense(), pb.sense()
    for name in ("q", "v", "f", "q0", "v0", "a0"):
        _close(getattr(ma, name), getattr(mb, name), f"{where} meas.{name}")


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), amp=st.sampled_from([10.0, 300.0, 3000.0]),
       ideal=st.booleans(), torque=st.booleans())
def test_compiled_plant_equals_the_generic_plant(exo7, seed, amp, ideal, torque):
    cfg = PlantConfig(sensors=SensorConfig.ideal() if ideal else SensorConfig())
    pa = Plant(exo7, cfg, seed=seed, compiled=False)
    pb = Plant(exo7, cfg, seed=seed, compiled=True)
    assert not pa.compiled and pb.compiled
    rng = np.random.default_rng(seed)
    for p in (pa, pb):
        p.reset(0.0)
    for k in range(60):
        u = rng.normal(0.0, amp, 7)   # large amplitudes: rate limits and end-stops engage
        if torque and k % 3 == 0:
            pa.step_torque(u * 0.01, DT)
            pb.step_torque(u * 0.01, DT)
        else:
            pa.step(u, DT)
            pb.step(u, DT)
        if k == 30:
            for p in (pa, pb):
                p.set_load([20.0, 0.5, 6.0, 2.0])
        _compare(pa, pb, f"step {k}")


def test_compiled_1dof_plant_is_bit_identical():
    robot = load_onedof()
    pa = Plant(robot, PlantConfig(), seed=4, compiled=False)
    pb = Plant(robot, PlantConfig(), seed=4, compiled=True)
    for p in (pa, pb):
        p.reset(0.0)
    u = np.array([0.5])
    for _ in range(500):
        pa.step(u, DT)
        pb.step(u, DT)
        assert np.array_equal(pa.truth.q, pb.truth.q) and np.array_equal(pa.sense().f, pb.sense().f)


def test_compiled_plant_rejects_a_non_finite_setpoint_like_the_generic_one(exo7):
    pb = Plant(exo7, PlantConfig(), seed=0, compiled=True)
    pb.reset(0.0)
    u = np.zeros(7)
    u[2] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        pb.step(u, DT)


@pytest.fixture(scope="module")
def profiles():
    from exo_rt.model import load_robot
    from plant_emulator.physics.gait import GaitReference, KeyframeProfile, SinusoidPath, StandingProfile
    exo7, hk4 = load_exo7(), load_robot("hk4")
    return [
        (exo7, GaitReference.for_robot(exo7), True),
        (exo7, GaitReference.for_robot(exo7, speed_scale=1.7, phase0=0.3), True),
        (hk4, GaitReference.for_robot(hk4), True),
        (load_onedof(), SinusoidPath((0.05, 0.02, 0.1), (1.0, 3.3, 0.2), (0.0, 0.4, -1.0), 0.1), True),
        (exo7, StandingProfile(np.linspace(-0.2, 0.3, 7)), True),
        (exo7, KeyframeProfile([(0.0, np.zeros(7)), (5.0, np.full(7, 0.1))]), False),
    ]


def _max_ulps(a: np.ndarray, b: np.ndarray) -> int:
    """The largest distance between a and b in units in the last place (IEEE order)."""
    ia = np.asarray(a, dtype=np.float64).view(np.int64)
    ib = np.asarray(b, dtype=np.float64).view(np.int64)
    ia = np.where(ia < 0, np.int64(-2**63) - ia, ia)
    ib = np.where(ib < 0, np.int64(-2**63) - ib, ib)
    return int(np.max(np.abs(ia - ib))) if ia.size else 0


@settings(max_examples=8, deadline=None)
@given(t0=st.floats(0.0, 5e3), seed=st.integers(0, 2**31 - 1))
def test_compiled_user_motion_is_the_profiles_own_bit_for_bit(profiles, t0, seed):
    """The user's motion the kernels evaluate (gait reference, sinusoids, standing; numba's
    sin/cos are libm's as numpy's, the gait's products accumulate with FMA in np.dot's order)
    equals the profile's numpy code at every substep time; a keyframe profile stays in Python."""
    from plant_emulator.physics.gait import GaitReference

    rng = np.random.default_rng(seed)
    for robot, profile, compiled in profiles:
        cfg = PlantConfig(profile=profile)
        pa = Plant(robot, cfg, seed=seed, compiled=False)
        pb = Plant(robot, cfg, seed=seed, compiled=True)
        assert pb._engine.gait_compiled is compiled
        for p in (pa, pb):
            p.reset(t0)
        for _ in range(3):
            u = rng.normal(0.0, 20.0, robot.nv)
            pa.step(u, DT)
            pb.step(u, DT)
            assert np.array_equal(pa._times, pb._times)
            # Bit for bit where np.dot's BLAS kernel sums in the order the kernel's FMAs do
            # (OpenBLAS's Haswell dgemm here); a CPU where OpenBLAS picks another kernel may
            # reorder the gait's two small products: a few units in the last place, no more.
            ulp = 0 if np.array_equal(pa._QVA, pb._QVA) else _max_ulps(pa._QVA, pb._QVA)
            assert ulp <= (4 if isinstance(profile, GaitReference) else 0), (type(profile).__name__, ulp)
            assert _max_ulps(pa.truth.q_user, pb.truth.q_user) <= (4 if isinstance(profile, GaitReference) else 0)



def test_bound_step_with_noise_blocks_equals_step_bit_for_bit(exo7):
    # the simulator's closure: sensor noise drawn 3 periods at a time (refills inside the run),
    # a period through `step` in the middle (another u), and the Generator released where
    # per-period draws leave it
    pa = Plant(exo7, PlantConfig(), seed=5, compiled=True)
    pb = Plant(exo7, PlantConfig(), seed=5, compiled=True)
    u_bound = np.array([20.0, 150.0, -100.0, 5.0, 150.0, -100.0, 5.0])
    other = u_bound * 0.5
    for p in (pa, pb):
        p.reset(0.0)
    run = pb._engine.bound_step(DT, u_bound, noise_block=3)
    for k in range(12):
        u = other if k in (0, 7) else u_bound
        pa.step(u, DT)
        run(u)
        ma, mb = pa.sense(), pb.sense()
        for name in ("q", "v", "f", "q0", "v0", "a0"):
            assert np.array_equal(getattr(ma, name), getattr(mb, name)), (k, name)
        assert np.array_equal(pa.truth.q, pb.truth.q) and pa.t == pb.t
    assert pa.sensors.rng.bit_generator.state != pb.sensors.rng.bit_generator.state  # block ahead
    run.release()
    assert pa.sensors.rng.bit_generator.state == pb.sensors.rng.bit_generator.state
    assert not np.array_equal(pa.sense().f, pa.truth.f_true)   # positive control: noisy cuffs
