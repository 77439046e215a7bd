"""Scenarios as data: robot, plant, user motion, duration, laws compared, load changes.

`get(name)` returns a `Scenario`; the emulator and the daemon name the same scenario and call
`scenario.make_robot()`, `scenario.make_plant(robot, seed)`, `scenario.make_law(law, robot)`.

Project choices common to the exo7 scenarios (documented in summary.md):
- impedance: the paper's eq. 36 C_d = 10 I, K_d = 100 I, but M_d per joint
  (torso 1.0, hips 0.3, knees 0.1, ankles 0.03 kg m²) instead of 0.1 I: eq. 7 scales the cuff
  feedback by M M_d⁻¹, and with the torso's M ≈ 11.4 kg m² the paper's 0.1 gives a 114× gain whose
  closed-loop cuff mode (≈ (C_d + c_cuff)/M_d = 500 rad/s) no real actuator with 1-3 ms of
  sensor and actuation delay can follow: every controlled exo7 run diverged (docs/tuning.md).
  The per-joint values keep M_ii/M_d,i ≤ 12 and make no link heavier than it is (ankle
  M ≈ 0.022 > 0.03 would be 1.4×; 0.03 is the measured compromise). Adaptation eq. 37
  (H(0) = 200 I, k_c = 50, p̂(0) = [60, 0.6, 10, 5.1], filter a = 5, λ1 = 7, λ2 = 12);
- state estimation: drive velocity as measured, acceleration by backward difference (the
  adaptation's eq. 34 filter does the smoothing), the user motion through the IMU Kalman filter
  predicting one period ahead (IMU latency 2 − encoder latency 1), see exo_rt.control.estimation;
- the user's trunk pitch: 5 deg forward ± 3 deg at twice the stride frequency (the gait table
  has no trunk; ±3 deg is within normal walking and is what excites j_l + h_g² m_l);
- sensors: the plant's realistic encoders / IMUs / cuff sensors, except that the cuff sensors are
  tared (per-link bias 0): an untared bias b yields a true interface moment ≈ b k_cuff/(K_d + k_cuff)
  through eq. 8 and would dominate the ≤ 10 % interface criterion;
- the robot starts holding its posture: the actuators start at the law's first setpoint (the
  paper's "initial conditions equal to the desired values"), not at zero force.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
from typing import Any, Callable

import numpy as np

from exo_rt.control import make_law as _make_law

EXO7_20KG: tuple[float, ...] = (20.0, 0.4, 6.4, 2.048)  # same h_g = 0.32 m, j_l scaled with mass


def _sensors(**changes: Any) -> Any:
    from plant_emulator.physics.sensors import SensorConfig
    return replace(SensorConfig(), cuff_bias_sigma=0.0, **changes)


def _ideal_sensors() -> Any:
    # Section 2.2 is a noise-free comparison; 0.2 N cuff noise would exceed its 0.1 N forces.
    from plant_emulator.physics.sensors import SensorConfig
    return SensorConfig.ideal()


def onedof_user_path() -> Any:
    """Section 2.2 step one: the path eq. 4/5 yields for the known user force f = 0.1 sin t,
    m_d δ̈ + c_d δ̇ + k_d δ = f (eq. 10 values), in steady state δ = A sin(t + φ),
    A = 0.1 / |k_d − m_d + j c_d|, φ = −atan2(c_d, k_d − m_d). The user moves along it."""
    from plant_emulator.physics.gait import SinusoidPath
    md, cd, kd = 1.0, 10.0, 100.0
    amp = 0.1 / math.hypot(kd - md, cd)
    return SinusoidPath(amplitudes=(amp,), omegas=(1.0,), phases=(-math.atan2(cd, kd - md),))


@dataclass(frozen=True)
class Scenario:
    """One offline experiment. plant: PlantConfig field overrides (values or zero-arg
    factories); law_settings: per-law `make_law` settings; load_changes: (t, p) pairs applied with
    `Plant.set_load` when t is reached; identify: report identified combinations."""

    name: str
    description: str
    robot: str
    seconds: float
    laws: tuple[str, ...]
    figures: tuple[str, ...]
    dt: float = 1e-3
    plant: dict[str, Any] = field(default_factory=dict)
    law_settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    common_settings: dict[str, Any] = field(default_factory=dict)
    load_changes: tuple[tuple[float, tuple[float, ...]], ...] = ()
    plot_joints: tuple[str, ...] = ()
    warm_start: bool = True
    estimator: Any = None      # EstimatorSettings (None: the pipeline's default)
    user_motion: Any = None    # UserMotionSettings (None: IMU samples used as measured)

    def make_robot(self) -> Any:
        from exo_rt.model import load_exo7, load_onedof
        if self.robot == "exo7":
            return load_exo7()
        if self.robot == "onedof":
            return load_onedof()
        raise ValueError(f"scenario {self.name!r}: unknown robot {self.robot!r} (exo7, onedof)")

    def make_plant(self, robot: Any, seed: int = 0) -> Any:
        from plant_emulator.physics.plant import Plant, PlantConfig
        kwargs = {k: (v() if callable(v) else v) for k, v in self.plant.items()}
        return Plant(robot, PlantConfig(**kwargs), seed=seed)

    def make_pipeline(self, robot: Any, law: Any) -> Any:
        """The ControlPipeline (estimator, user-motion filter, law, limiter) of this scenario:
        the daemon builds the same one from its config."""
        from exo_rt.control.pipeline import ControlPipeline
        est = self.estimator() if callable(self.estimator) else self.estimator
        um = self.user_motion() if callable(self.user_motion) else self.user_motion
        return ControlPipeline(robot, law, est, None, um)

    def make_law(self, law: str, robot: Any) -> Any:
        if law not in self.laws:
            raise ValueError(f"scenario {self.name!r}: law {law!r} is not compared here; "
                             f"choose one of {list(self.laws)}")
        settings = dict(self.common_settings)
        settings.update(self.law_settings.get(law, {}))
        return _make_law(law, robot, self.dt, **settings)


_EXO7_LAWS = ("ls_safeguarded", "ls_paper", "lu_meng", "proposed", "no_control")

#: Project impedance for exo7 (module docstring): eq. 36's C_d and K_d, M_d per joint.
EXO7_IMPEDANCE: dict[str, Any] = {"Md": (1.0, 0.3, 0.1, 0.03, 0.3, 0.1, 0.03),
                                  "Cd": 10.0, "Kd": 100.0}
EXO7_TORSO_SWING_DEG = 3.0
#: Lu-Meng gradient gain Γ = 600 I, the same in exo7-adaptive and exo7-singular (measured:
#: exo_rt.control.baselines.LuMengLaw docstring; 2000 diverged even with M̂ well conditioned).
LU_MENG_GAMMA = 600.0


def _exo7_gait() -> Any:
    from plant_emulator.physics.gait import GaitReference
    return GaitReference(torso_swing_deg=EXO7_TORSO_SWING_DEG)


def _exo7_estimator() -> Any:
    from exo_rt.control.estimation import EstimatorSettings
    return EstimatorSettings(mode="difference")


def _exo7_user_motion() -> Any:
    from exo_rt.control.estimation import UserMotionSettings
    from plant_emulator.physics.sensors import SensorConfig
    s = SensorConfig()
    return UserMotionSettings(angle_noise=s.imu_angle_noise, rate_noise=s.imu_rate_noise,
                              accel_noise=s.imu_accel_noise,
                              predict_samples=s.imu_latency - s.encoder_latency)


def _exo7(**fields: Any) -> dict[str, Any]:
    """The settings every controlled exo7 scenario shares (module docstring)."""
    plant = {"sensors": _sensors, "profile": _exo7_gait}
    plant.update(fields.pop("plant", {}))
    common = {"impedance": EXO7_IMPEDANCE}
    common.update(fields.pop("common_settings", {}))
    return dict(plant=plant, common_settings=common, estimator=_exo7_estimator,
                user_motion=_exo7_user_motion, plot_joints=_EXO7_PLOT, **fields)
_EXO7_PLOT = ("knee_l", "hip_r", "torso")

SCENARIOS: dict[str, Scenario] = {}


def _register(s: Scenario) -> None:
    SCENARIOS[s.name] = s


_register(Scenario(
    name="paper-1dof",
    description=("Section 2.2 (figs. 3, 4): mass-spring-damper m=2, c=15, k=100, impedance "
                 "m_d=1, c_d=10, k_d=100 (eq. 10). Step one: the common law with the known user "
                 "force f = 0.1 sin t gives the desired path (steady state of eq. 5). Step two: "
                 "the user moves along that path, coupled by the cuff k = 1000 N/m, c = 20 N s/m "
                 "(plant_emulator.physics.cuffs.ONEDOF_CUFFS); common (eq. 3) and proposed (eq. 7) "
                 "laws on the same plant and user; compare the true interface force."),
    robot="onedof", seconds=20.0, laws=("proposed", "common", "no_control"),
    figures=("onedof",),
    plant={"profile": onedof_user_path, "sensors": _ideal_sensors},
    common_settings={"impedance": {"Md": 1.0, "Cd": 10.0, "Kd": 100.0}},
    plot_joints=("x",)))

_register(Scenario(
    name="exo7-known",
    description=("Figs. 8, 9: walking with the 50 kg backpack, known model, proposed law (eq. 7) "
                 "against the common law (eq. 3) and no control."),
    robot="exo7", seconds=12.0, laws=("proposed", "common", "no_control"),
    figures=("tracking", "interface", "actuators"), **_exo7()))

_register(Scenario(
    name="exo7-adaptive",
    description=("Figs. 10-13: walking with the 50 kg backpack, unknown load, p̂(0) = [60, 0.6, "
                 "10, 5.1]; safeguarded LS, paper LS (eq. 27), Lu-Meng and the known-model law."),
    robot="exo7", seconds=12.0, laws=_EXO7_LAWS,
    figures=("tracking", "interface", "actuators", "p_hat", "cond"),
    law_settings={"lu_meng": {"gamma": LU_MENG_GAMMA}}, **_exo7()))

_register(Scenario(
    name="exo7-singular",
    description=("Fig. 14: the backpack is taken off at t = 2 s (true load → 0) while walking "
                 "continues; Lu-Meng with the same Γ = 600 I that converges in exo7-adaptive. "
                 "q are relative angles with the legs hanging from the torso joint, and the load "
                 "enters M only through j_l + h_g² m_l on the torso diagonal, so det M̂ = "
                 "det M(q, 0)·(1 + (ĵ_l + ĥ_g² m̂_l)[M(q, 0)⁻¹]_00): M̂ is singular exactly where "
                 "that estimate reaches −I_torso_robot = −0.55 kg m² (the robot torso's own "
                 "inertia about the hip axis), only 0.55 below the new truth 0. As the estimate "
                 "falls toward 0, the torso row of Φ = M_d M̂⁻¹ W grows like 1/(0.55 + ĵ + ĥ²m̂) "
                 "and the gradient step with it, the estimate overshoots through −0.55, M̂ turns "
                 "indefinite and the run diverges (metrics: singular.crossing_seconds, "
                 "cond_above_seconds). The LS laws run the same scenario (no inverse; the "
                 "safeguarded one also projects p̂ onto physical loads)."),
    robot="exo7", seconds=10.0, laws=("lu_meng", "ls_paper", "ls_safeguarded"),
    figures=("tracking", "p_hat", "cond"),
    load_changes=((2.0, (0.0, 0.0, 0.0, 0.0)),),
    law_settings={"lu_meng": {"gamma": LU_MENG_GAMMA}}, **_exo7()))

_register(Scenario(
    name="exo7-load-change",
    description=("50 kg → 20 kg backpack (same h_g) at t = 6 s via Plant.set_load; the "
                 "safeguarded LS (forgetting) re-converges, the paper's LS (H shrinks forever) "
                 "is shown too. reconverge_seconds: time after the change until every "
                 "identified combination stays within 5 % of the new truth to the end. 14 s run. "
                 "With eq. 18's ε no forgetting β met ≤ 3 s (7.9 s at β = 2/s; 0.13 kg m² bias "
                 "in j_l + h_g² m_l). Measured (seed 0, docs/tuning.md): the applied-torque ε "
                 "(one-period-old, drive-lagged setpoints) removes that bias, the covariance-metric "
                 "projection stops j_l ≥ 0 from blocking the fall of j_l + h_g² m_l, and the "
                 "covariance reset on the detected change (6.20 s) gives reconverge_seconds "
                 "= 2.02 s with β = 2/s."),
    robot="exo7", seconds=14.0, laws=("ls_safeguarded", "ls_paper"),
    figures=("p_hat", "interface"),
    load_changes=((6.0, EXO7_20KG),), **_exo7()))

_register(Scenario(
    name="exo7-no-control",
    description="The unpowered robot dragged by the user (τ = 0): the reference interface moments.",
    robot="exo7", seconds=12.0, laws=("no_control",),
    figures=("tracking", "interface"),
    plant={"sensors": _sensors, "profile": _exo7_gait}, plot_joints=_EXO7_PLOT, warm_start=False))


def names() -> list[str]:
    return list(SCENARIOS)


def get(name: str) -> Scenario:
    """The scenario called `name` (ValueError naming the known ones otherwise)."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known scenarios: {names()}") from None
