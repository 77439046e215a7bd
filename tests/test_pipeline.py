"""ControlPipeline with real Pinocchio models, real laws and the project's real plant."""

import numpy as np
import pytest

from exo_rt.control import make_law
from exo_rt.control.estimation import StateEstimator
from exo_rt.control.limits import CommandLimiter
from exo_rt.control.pipeline import ControlPipeline
from exo_rt.model import load_exo7, load_onedof
from exo_rt.model.actuators import setpoints_from_torques
from plant_emulator.physics.plant import Plant, PlantConfig
from plant_emulator.physics.sensors import SensorConfig


@pytest.fixture(scope="module")
def exo7():
    return load_exo7()


def test_pipeline_equals_its_parts_composed_by_hand(exo7):
    dt = 1e-3
    plant = Plant(exo7, PlantConfig(sensors=SensorConfig.ideal()), seed=1)
    plant.reset(0.0)
    pipe = ControlPipeline(exo7, make_law("proposed", exo7, dt))
    ref_law = make_law("proposed", exo7, dt)
    est, lim = StateEstimator(7, dt), CommandLimiter(exo7, dt)
    u = np.zeros(7)
    for _ in range(50):
        plant.step(u, dt)
        m = plant.sense()
        out = pipe.step(m)
        v, a = est.step(m.q, m.v)
        inp = out.inp.__class__(m.t, m.q.copy(), v.copy(), a.copy(), m.q0.copy(), m.v0.copy(),
                                m.a0.copy(), m.f.copy())
        tau = ref_law.step(inp).tau
        ud = setpoints_from_torques(exo7.actuators, m.q, tau, np.zeros(7))
        ua = lim.step(m.q, v, ud)
        np.testing.assert_allclose(out.tau, tau, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out.u_desired, ud, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out.u_applied, ua, rtol=1e-12, atol=1e-12)
        u = out.u_applied


def test_known_model_closed_loop_follows_the_user_on_the_1dof_plant():
    robot = load_onedof()
    dt = 1e-3
    plant = Plant(robot, PlantConfig(sensors=SensorConfig.ideal()), seed=0)
    plant.reset(0.0)
    pipe = ControlPipeline(robot, make_law("proposed", robot, dt, impedance={"Md": 1.0}))
    u, dev = np.zeros(1), []
    for _ in range(3000):
        plant.step(u, dt)
        out = pipe.step(plant.sense())
        u = out.u_applied
        dev.append(plant.truth.q[0] - plant.truth.q_user[0])
    amp = 0.05  # SinusoidPath default
    assert np.sqrt(np.mean(np.square(dev[1000:]))) < 0.01 * amp


def test_diverged_law_output_never_reaches_the_actuators(exo7):
    law = make_law("ls_paper", exo7, 1e-3)
    pipe = ControlPipeline(exo7, law)
    plant = Plant(exo7, PlantConfig(sensors=SensorConfig.ideal()), seed=0)
    plant.reset(0.0)
    pipe.step(plant.sense())
    law.adaptation.p_hat[:] = np.nan  # what a diverged unguarded estimate looks like
    out = pipe.step(plant.sense())
    assert not np.all(np.isfinite(out.u_desired))
    assert np.all(np.isfinite(out.u_applied)) and out.flags.nonfinite.all()


def test_pipeline_step_allocates_no_new_output_arrays(exo7):
    pipe = ControlPipeline(exo7, make_law("ls_safeguarded", exo7, 1e-3))
    plant = Plant(exo7, PlantConfig(sensors=SensorConfig.ideal()), seed=0)
    plant.reset(0.0)
    a = pipe.step(plant.sense())
    ids = (id(a.u_desired), id(a.u_applied), id(a.inp.q), id(a.inp.a))
    plant.step(a.u_applied, 1e-3)
    b = pipe.step(plant.sense())
    assert b is a and (id(b.u_desired), id(b.u_applied), id(b.inp.q), id(b.inp.a)) == ids


def test_arm_starts_the_desired_motion_at_the_measured_state(exo7):
    """Re-arming from the measured state: q_d = q at the first step (e = 0), so nothing jumps."""
    import numpy as np
    from exo_rt.control import make_law
    from exo_rt.control.pipeline import ControlPipeline
    from plant_emulator.physics.plant import Plant, PlantConfig
    from plant_emulator.physics.sensors import SensorConfig

    plant = Plant(exo7, PlantConfig(sensors=SensorConfig.ideal()), seed=0)
    plant.reset(0.0)
    for _ in range(200):  # hang limp for 0.2 s: the robot sags away from its user
        plant.step(np.zeros(7), 1e-3)
    meas = plant.sense()
    assert np.max(np.abs(meas.q - meas.q0)) > 1e-3
    pipe = ControlPipeline(exo7, make_law("ls_safeguarded", exo7, 1e-3))
    pipe.arm(meas)
    out = pipe.step(meas)
    np.testing.assert_allclose(out.control.q_d, meas.q, atol=1e-12)
    np.testing.assert_allclose(out.control.e, 0.0, atol=1e-12)
