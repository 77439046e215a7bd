"""Scenarios of the offline simulator: `Scenario` objects built from the scenario data.

The data (robot, plant, user motion, duration, laws compared, load changes, the project's
choices and why) live in ``exo_rt.scenario_data``, shared with the emulator
(``plant_emulator.scenario``), which imports nothing from here. `get(name)` returns a `Scenario`;
the emulator and the daemon name the same scenario and call `scenario.make_robot()`,
`scenario.make_plant(robot, seed)`, `scenario.make_law(law, robot)`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from exo_rt import scenario_data
from exo_rt.control import make_law as _make_law
from exo_rt.scenario_data import (EXO7_20KG, EXO7_IMPEDANCE, EXO7_TORSO_SWING_DEG,  # noqa: F401
                                  HK4_ADAPTATION, HK4_IMPEDANCE, LU_MENG_GAMMA, ScenarioData)


@dataclass(frozen=True)
class Scenario:
    """One offline experiment. robot: a shipped robot name or a description path
    (`exo_rt.model.load_robot`); plant: PlantConfig fields (values or zero-arg factories; from
    the scenario data by `plant_emulator.scenario.plant_fields`); law_settings: per-law
    `make_law` settings; load_changes: (t, p) pairs applied with `Plant.set_load` when t is
    reached."""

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

    @classmethod
    def from_data(cls, d: ScenarioData) -> "Scenario":
        """The simulator's scenario of one `ScenarioData`."""
        est = None
        if d.estimator is not None:
            fields_ = dict(d.estimator)

            def est() -> Any:
                from exo_rt.control.estimation import EstimatorSettings
                return EstimatorSettings(**fields_)
        um = _imu_user_motion if d.user_motion_filter else None
        from plant_emulator.scenario import plant_fields
        return cls(name=d.name, description=d.description, robot=d.robot, seconds=d.seconds,
                   laws=tuple(d.laws), figures=tuple(d.figures), dt=d.dt,
                   plant=plant_fields(d.robot, d.plant),
                   law_settings={k: dict(v) for k, v in d.law_settings.items()},
                   common_settings=d.common_settings(), load_changes=tuple(d.load_changes),
                   plot_joints=tuple(d.plot_joints), warm_start=d.warm_start, estimator=est,
                   user_motion=um)

    def make_robot(self) -> Any:
        from exo_rt.model import load_robot
        return load_robot(self.robot)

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


def _imu_user_motion() -> Any:
    """The IMU Kalman filter with the plant's realistic IMU noise, predicting the IMU's latency
    beyond the encoders' (exo_rt.control.estimation)."""
    from exo_rt.control.estimation import UserMotionSettings
    from plant_emulator.physics.sensors import SensorConfig
    s = SensorConfig()
    return UserMotionSettings(angle_noise=s.imu_angle_noise, rate_noise=s.imu_rate_noise,
                              accel_noise=s.imu_accel_noise,
                              predict_samples=s.imu_latency - s.encoder_latency)


SCENARIOS: dict[str, Scenario] = {n: Scenario.from_data(d) for n, d in scenario_data.SCENARIOS.items()}


def names() -> list[str]:
    return list(SCENARIOS)


def get(name: str) -> Scenario:
    """The scenario called `name` (ValueError naming the known ones otherwise)."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known scenarios: {names()}") from None


def for_robot(robot: str) -> list[str]:
    """Names of the scenarios of one robot."""
    return [d.name for d in scenario_data.for_robot(robot)]


def find(name: str, robot: str) -> Scenario:
    """The scenario of `robot` by full name, short name ("adaptive") or alias (ValueError
    naming that robot's scenarios otherwise)."""
    return SCENARIOS[scenario_data.find(name, robot).name]
