"""Plant: forward dynamics, cuffs, actuators, end-stops, uncontrolled exo7, determinism."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from exo_rt.model import load_exo7, load_onedof
from plant_emulator.physics import (
    EXO7_CUFFS,
    CuffConfig,
    Plant,
    PlantConfig,
    SensorConfig,
    StandingProfile,
)

DT = 1e-3


@pytest.fixture(scope="module")
def exo7():
    return load_exo7()


@pytest.fixture(scope="module")
def onedof():
    return load_onedof()


def test_uncontrolled_exo7_with_load_stays_bounded(exo7) -> None:
    plant = Plant(exo7, PlantConfig(sensors=SensorConfig.ideal()), seed=0)
    plant.reset(0.0)
    u = np.zeros(7)
    f_peak = np.zeros(7)
    dev_peak = np.zeros(7)
    for _ in range(5000):
        plant.step(u, DT)
        tr = plant.truth
        f_peak = np.maximum(f_peak, np.abs(tr.f_true))
        dev_peak = np.maximum(dev_peak, np.abs(tr.q - tr.q_user))
    assert plant.t == pytest.approx(5.0)
    assert np.all(np.isfinite(tr.q))
    # The user carries the unpowered robot and its 50 kg backpack through the straps: the
    # robot follows within a few degrees, and the torso strap carries the largest moment.
    assert np.max(np.rad2deg(dev_peak)) < 6.0, np.rad2deg(dev_peak)
    assert np.argmax(f_peak) == 0 and 20.0 < f_peak[0] < 300.0, f_peak
    assert np.all(f_peak[1:] > 1.0)  # every cuff works


STAND = np.array([0.08, -0.2, 0.3, 0.05, -0.1, 0.25, -0.05])  # inside every limit


def _standing_cfg(**kw) -> PlantConfig:
    base = dict(sensors=SensorConfig.ideal(), profile=StandingProfile(STAND))
    base.update(kw)
    return PlantConfig(**base)


@pytest.mark.parametrize("which", ["exo7", "onedof"])
def test_aba_then_rnea_gives_back_the_applied_force(which: str, exo7, onedof) -> None:
    robot = exo7 if which == "exo7" else onedof
    plant = Plant(robot, PlantConfig(sensors=SensorConfig.ideal()), seed=0)
    rng = np.random.default_rng(5)
    model = plant.true_model
    data = model.createData()
    for _ in range(10):
        q = rng.uniform(-0.5, 0.5, robot.nv)
        v = rng.uniform(-2.0, 2.0, robot.nv)
        tau = rng.uniform(-100.0, 100.0, robot.nv)
        a = plant.accel(q, v, tau)
        back = pin.rnea(model, data, q, v, a) + robot.passive_torque(q, v, np.zeros(robot.nv))
        assert np.max(np.abs(back - tau)) < 1e-9
        # The same dynamics as the controller's model with the true load.
        md = robot.create_data()
        p = None if robot.n_load_params == 0 else robot.p_true
        lhs = robot.mass_matrix(md, q, p) @ a + robot.nonlinear(md, q, v, p)
        assert np.max(np.abs(lhs - tau)) < 1e-9


def _energy(plant: Plant, robot, q0: np.ndarray) -> float:
    model, data = plant.true_model, plant.true_model.createData()
    tr = plant.truth
    ke = pin.computeKineticEnergy(model, data, tr.q, tr.v)
    pe = pin.computePotentialEnergy(model, data, tr.q)
    dth = plant.link_map @ (q0 - tr.q)
    return ke + pe + 0.5 * float(np.sum(np.asarray(plant.cuffs.k) * dth**2))


def _energy_run(robot, substeps: int) -> tuple[np.ndarray, float]:
    cuffs = CuffConfig(k=EXO7_CUFFS.k, c=(0.0,) * 7)
    q_init = STAND + np.array([0.05, -0.15, 0.1, 0.1, 0.12, -0.1, -0.1])
    cfg = _standing_cfg(cuffs=cuffs, q_init=tuple(q_init), v_init=(0.0,) * 7, substeps=substeps)
    plant = Plant(robot, cfg, seed=0)
    plant.reset(0.0)
    e0 = _energy(plant, robot, STAND)
    model, data = plant.true_model, plant.true_model.createData()
    de, ke_max = [], 0.0
    for _ in range(3000):
        plant.step_torque(np.zeros(7), DT)
        tr = plant.truth
        assert np.all(tr.q > robot.joint_limits[:, 0]) and np.all(tr.q < robot.joint_limits[:, 1])
        de.append(_energy(plant, robot, STAND) - e0)
        ke_max = max(ke_max, pin.computeKineticEnergy(model, data, tr.q, tr.v))
    return np.array(de), ke_max


def test_undamped_conservative_case_has_bounded_energy_error(exo7) -> None:
    """Cuff springs without dampers to a standing user, zero torque, no stop contact: a
    conservative system (energy = kinetic + gravity + cuff springs). Semi-implicit Euler is
    first order: the energy error is O(h) (measured: about 1 % of the peak kinetic energy at
    h = 0.2 ms, with a slow rise of the mean because M(q) makes the Hamiltonian non-separable,
    where the scheme is not exactly symplectic). Halving h must halve the error: that is the
    integrator's signature; a wrong force (sign, missing term) would not shrink with h."""
    de5, ke = _energy_run(exo7, 5)
    de10, _ = _energy_run(exo7, 10)
    assert ke > 5.0  # a real oscillation
    err5, err10 = np.max(np.abs(de5)), np.max(np.abs(de10))
    assert err5 < 0.03 * ke, err5 / ke
    assert 0.4 < err10 / err5 < 0.6, err10 / err5
    drift5 = abs(de5[-500:].mean() - de5[:500].mean())
    assert drift5 < 0.02 * ke, drift5 / ke


def test_cuff_pushes_a_lagging_robot_toward_the_user(exo7) -> None:
    q_init = STAND.copy()
    q_init[2] -= 0.05  # left knee behind the user: shank_l and foot_l lag by 0.05 rad
    plant = Plant(exo7, _standing_cfg(q_init=tuple(q_init)), seed=0)
    plant.reset(0.0)
    f = plant.truth.f_true
    k = np.asarray(EXO7_CUFFS.k)
    expect = np.zeros(7)
    expect[2], expect[3] = 0.05 * k[2], 0.05 * k[3]
    assert np.allclose(f, expect, atol=1e-9)
    assert (plant.cuff_map @ f)[2] > 0  # generalized push on the knee toward the user
    err0 = plant.truth.q_user[2] - plant.truth.q[2]
    for _ in range(20):
        plant.step_torque(np.zeros(7), DT)
    assert plant.truth.v[2] > 0 and plant.truth.q_user[2] - plant.truth.q[2] < err0
    # The user receives −f; a robot AHEAD gets pulled back.
    q_init[2] += 0.1
    ahead = Plant(exo7, _standing_cfg(q_init=tuple(q_init)), seed=0)
    ahead.reset(0.0)
    assert ahead.truth.f_true[2] < 0 and ahead.truth.f_true[3] < 0


def test_end_stop_keeps_the_joint_at_its_limit(exo7) -> None:
    lo_knee = exo7.joint_limits[2, 0]
    hi_ankle = exo7.joint_limits[3, 1]
    plant = Plant(exo7, _standing_cfg(cuffs=CuffConfig(k=(1500.0,) + (0.0,) * 6, c=(40.0,) + (0.0,) * 6)), seed=0)
    plant.reset(0.0)
    tau = np.zeros(7)
    tau[2] = -150.0  # drive the left knee into its 0 rad stop
    tau[3] = 150.0  # and the ankle into its upper stop
    worst_knee, worst_ankle = 0.0, 0.0
    for _ in range(1500):
        plant.step_torque(tau, DT)
        worst_knee = min(worst_knee, plant.truth.q[2] - lo_knee)
        worst_ankle = max(worst_ankle, plant.truth.q[3] - hi_ankle)
    # Impact after a free 0.65 rad swing of the light foot at full torque: a few degrees.
    assert np.rad2deg(-worst_knee) < 3.0 and np.rad2deg(worst_ankle) < 3.0
    # Resting on the stop: penetration = (applied + gravity) / stiffness, small and steady.
    assert lo_knee - np.deg2rad(0.6) < plant.truth.q[2] < lo_knee and abs(plant.truth.v[2]) < 1e-3
    assert hi_ankle < plant.truth.q[3] < hi_ankle + np.deg2rad(0.6) and abs(plant.truth.v[3]) < 1e-3


def test_substep_is_stable_for_the_stiffest_modes(exo7) -> None:
    """Spectral radius of the linearised semi-implicit Euler substep with every cuff and every
    end-stop engaged (worst case) stays <= 1: no mode is amplified."""
    plant = Plant(exo7, _standing_cfg(), seed=0)
    model = plant.true_model
    M = pin.crba(model, model.createData(), STAND)
    M = np.triu(M) + np.triu(M, 1).T
    K = plant._BKA + plant.config.end_stop_stiffness * np.eye(7)
    C = plant._BCA + np.diag(plant._c_stop)
    h = DT / plant.config.substeps
    Mi = np.linalg.inv(M)
    I = np.eye(7)
    Av = np.hstack([-h * Mi @ K, I - h * Mi @ C])  # v⁺ in terms of (q, v)
    Aq = np.hstack([I, np.zeros((7, 7))]) + h * Av  # q⁺ = q + h v⁺
    Phi = np.vstack([Aq, Av])
    rho = np.max(np.abs(np.linalg.eigvals(Phi)))
    assert rho <= 1.0 + 1e-12, rho
    omega_max = np.sqrt(np.max(np.linalg.eigvals(Mi @ K).real))
    assert omega_max * h < 0.5, omega_max * h  # far from the ω h < 2 limit


def test_determinism_with_a_seed(exo7) -> None:
    def run(seed: int) -> np.ndarray:
        plant = Plant(exo7, PlantConfig(), seed=seed)
        plant.reset(0.0)
        rng = np.random.default_rng(99)
        out = []
        for _ in range(200):
            plant.step(rng.uniform(-200, 200, 7), DT)
            m = plant.sense()
            out.append(np.concatenate([m.q, m.v, m.f, m.q0, m.v0, m.a0, plant.truth.q]))
        return np.array(out)

    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a[:, :42], c[:, :42])
    assert np.array_equal(a[:, 42:], c[:, 42:])  # the seed drives the sensors, not the physics


def test_sensor_latency_through_the_plant(exo7) -> None:
    sc = SensorConfig(**{**SensorConfig.ideal().__dict__, "encoder_latency": 2})
    plant = Plant(exo7, PlantConfig(sensors=sc), seed=0)
    plant.reset(0.0)
    history = [plant.truth.q.copy()]
    for _ in range(5):
        plant.step(np.zeros(7), DT)
        history.append(plant.truth.q.copy())
    assert np.array_equal(plant.sense().q, history[-3])
    assert np.array_equal(plant.sense().q0, plant.truth.q_user)


def test_actuators_drive_the_plant_and_set_load_changes_the_truth(exo7) -> None:
    plant = Plant(exo7, _standing_cfg(), seed=0)
    plant.reset(0.0)
    u = np.zeros(7)
    u[1] = 1000.0  # hip_l cylinder, N
    u[3] = 1e4  # ankle motor far beyond its 150 Nm limit: clamped
    for _ in range(200):
        plant.step(u, DT)
    tr = plant.truth
    assert tr.u_applied[3] == 150.0 and tr.u_applied[1] == 1000.0
    assert tr.actuator_output[1] == pytest.approx(1000.0, rel=1e-6)  # 30 Hz lag settled in 0.2 s
    r_hip = exo7.actuators[1].moment_arm(float(tr.q[1]))
    assert tr.tau_act[1] == pytest.approx(r_hip * tr.actuator_output[1], rel=0.01)
    f_loaded = tr.f_true[0]
    plant.set_load([0.0, 0.0, 0.0, 0.0])
    assert np.array_equal(plant.truth.p, np.zeros(4))
    for _ in range(1000):
        plant.step(np.zeros(7), DT)
    # Without the backpack the torso strap carries much less moment at the same lean.
    assert abs(plant.truth.f_true[0]) < 0.5 * abs(f_loaded)


def test_bad_input_is_named(exo7, onedof) -> None:
    plant = Plant(exo7, PlantConfig(), seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        plant.step(np.zeros(7), DT)
    plant.reset(0.0)
    with pytest.raises(ValueError, match=r"setpoint must have shape \(7,\)"):
        plant.step(np.zeros(6), DT)
    with pytest.raises(ValueError, match="not finite for actuator.*hip_l_cyl"):
        plant.step(np.array([0, np.nan, 0, 0, 0, 0, 0.0]), DT)
    with pytest.raises(ValueError, match="dt must be"):
        plant.step(np.zeros(7), 0.0)
    with pytest.raises(ValueError, match="load p must have shape"):
        plant.set_load([1.0, 2.0])
    with pytest.raises(ValueError, match="not physical"):
        plant.set_load([-1.0, 0, 0, 0])
    with pytest.raises(ValueError, match="profile has 7 joints, the robot has 1"):
        Plant(onedof, PlantConfig(profile=StandingProfile(np.zeros(7))), seed=0)
    with pytest.raises(ValueError, match="CuffConfig has 7 cuffs"):
        Plant(onedof, PlantConfig(cuffs=EXO7_CUFFS), seed=0)
    with pytest.raises(ValueError, match="substeps"):
        PlantConfig(substeps=0)
    with pytest.raises(ValueError, match="no load"):
        Plant(onedof, PlantConfig(), seed=0).set_load([1.0, 0, 0, 0])


def test_onedof_plant_follows_its_user_through_the_cuff(onedof) -> None:
    plant = Plant(onedof, PlantConfig(sensors=SensorConfig.ideal()), seed=0)
    plant.reset(0.0)
    for _ in range(6000):
        plant.step(np.zeros(1), DT)
    tr = plant.truth
    # Quasi-static: the cuff carries the plant's own spring, f ≈ k x + c ẋ + m ẍ.
    expect = 100.0 * tr.q[0] + 15.0 * tr.v[0] + 2.0 * tr.a[0]
    assert tr.f_true[0] == pytest.approx(expect, abs=2e-3)
    assert abs(tr.q[0] - tr.q_user[0]) < 0.15 * 0.05
