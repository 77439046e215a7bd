"""Scenario data -> the plant's configuration: the one place where a scenario's `PlantData`
(``exo_rt.scenario_data``, shared with the offline simulator) becomes `PlantConfig` fields.

The offline simulator (``exo_rt.sim.scenarios.Scenario.make_plant``) and the emulator
(`plant_config`) both call `plant_fields`, so they cannot build different plants from one
scenario. The emulator accepts, for its robot, the robot's scenario names (full, e.g.
``exo7-adaptive``, or short, ``adaptive``) and their aliases: ``walking`` (exo7-known /
hk4-adaptive: walking with the load, the default), ``load_change``, ``singular_inertia`` (exo7:
the load taken off at 2 s, paper fig. 14), plus ``standing`` (a constant posture, defined here
from `exo_rt.scenario_data.STANDING_DEG` and the robot's gait sources).
[scenario] overrides: gait_speed, cuff_k/cuff_c, load, sensors, load_change_s/load_after.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from exo_rt import scenario_data
from exo_rt.model import RobotModel
from exo_rt.model.description import RobotDescription, load_description
from exo_rt.scenario_data import PlantData, ScenarioData, UserMotion
from plant_emulator.physics import (CuffConfig, GaitReference, PlantConfig, SensorConfig,
                                    SinusoidPath, StandingProfile)

if TYPE_CHECKING:  # the simulator imports this module: no bus configuration needed for it
    from .config import ScenarioConfig

__all__ = ["plant_fields", "plant_kwargs", "plant_config", "load_changes", "standing_posture", "resolve",
           "STANDING_POSTURE", "ALIASES"]

# exo7's standing posture in robot coordinates (torso 5 deg lean, hips and knees 10 deg flexed,
# ankles neutral: hip flexion is -q, knee flexion +q), kept for readers of this name;
# `standing_posture(robot)` computes it for any robot
STANDING_POSTURE = tuple(math.radians(x) for x in (5.0, -10.0, 10.0, 0.0, -10.0, 10.0, 0.0))

# exo7's aliases, kept for readers of this name; each scenario's own are in exo_rt.scenario_data
ALIASES = {"walking": "exo7-known", "load_change": "exo7-load-change", "singular_inertia": "exo7-singular"}


def _robot_name(robot: RobotModel | None) -> str:
    desc = getattr(robot, "description", None) if robot is not None else None
    return desc.name if desc is not None else "exo7"


def resolve(name: str, robot: RobotModel | None = None) -> ScenarioData:
    """The scenario data the emulator's ``[scenario] name`` means for `robot` (default exo7)."""
    return scenario_data.find(name, _robot_name(robot))


def standing_posture(robot: RobotModel) -> np.ndarray:
    """q of the "standing" posture: `STANDING_DEG` per gait source times each joint's sign."""
    desc = robot.description
    if desc is None:
        raise ValueError(f"robot {robot.name!r} has no description: no gait sources for 'standing'")
    return np.array([math.radians(j.sign * scenario_data.STANDING_DEG[j.gait]) for j in desc.joints])


def _profile(desc: RobotDescription, user: UserMotion) -> Any:
    if user.kind == "path":
        return SinusoidPath(amplitudes=user.amplitudes, omegas=user.omegas, phases=user.phases)
    if user.kind == "standing":
        deg = {**scenario_data.STANDING_DEG, **dict(user.posture_deg)}
        return StandingProfile(np.array([math.radians(j.sign * deg[j.gait]) for j in desc.joints]))
    return GaitReference(stride_period=user.stride_period, speed_scale=user.speed_scale,
                         torso_lean_deg=user.torso_lean_deg, torso_swing_deg=user.torso_swing_deg,
                         joints=desc.joints)


def plant_fields(robot: str | RobotDescription, data: PlantData) -> dict[str, Callable[[], Any]]:
    """PlantConfig fields of a scenario's plant on a robot (name, path or description), as
    zero-arg factories (each call builds fresh objects). Cuffs and load default to the robot
    description's, which `Plant` takes when they are not given."""
    desc = robot if isinstance(robot, RobotDescription) else load_description(robot)

    def sensors() -> SensorConfig:
        base = SensorConfig.ideal() if data.sensors == "ideal" else SensorConfig.realistic()
        return replace(base, **dict(data.sensor_changes)) if data.sensor_changes else base

    out: dict[str, Callable[[], Any]] = {"sensors": sensors, "profile": lambda: _profile(desc, data.user)}
    if data.cuff_k is not None or data.cuff_c is not None:
        k, c = data.cuff_k or desc.cuff_k, data.cuff_c or desc.cuff_c
        out["cuffs"] = lambda: CuffConfig(k=k, c=c)
    if data.p_true is not None:
        p = tuple(data.p_true)
        out["p_true"] = lambda: p
    return out


def plant_kwargs(robot: RobotModel, data: PlantData) -> dict[str, Any]:
    """`plant_fields` built: the PlantConfig keyword arguments of a scenario's plant."""
    desc = robot.description
    if desc is None:
        raise ValueError(f"robot {robot.name!r} was not built from a description (load_robot)")
    return {k: f() for k, f in plant_fields(desc, data).items()}


def load_changes(sc: ScenarioConfig, robot: RobotModel | None = None) -> tuple[tuple[float, tuple[float, ...]], ...]:
    """(t, p) load switches: the scenario's, or the [scenario] load_change_s override."""
    if sc.name == "standing":
        return ()
    data = resolve(sc.name, robot)
    if "load_change" in data.aliases and (sc.load_change_s, sc.load_after) != (5.0, (0.0, 0.0, 0.0, 0.0)):
        return ((sc.load_change_s, sc.load_after),)
    return tuple(data.load_changes)


def plant_config(robot: RobotModel, sc: ScenarioConfig) -> PlantConfig:
    """The scenario's plant (exo_rt.scenario_data) on `robot` with the [scenario] overrides."""
    if sc.name == "standing":
        data = PlantData(user=UserMotion(kind="standing"))
    else:
        data = resolve(sc.name, robot).plant
    if sc.gait_speed != 1.0:
        if data.user.kind != "gait":
            raise ValueError(f"[scenario] gait_speed: scenario {sc.name!r} has no gait to speed up")
        data = replace(data, user=replace(data.user, speed_scale=sc.gait_speed))
    if sc.sensors == "ideal":
        data = replace(data, sensors="ideal", sensor_changes={})
    kwargs = plant_kwargs(robot, data)
    if sc.cuff_k is not None or sc.cuff_c is not None:
        desc = robot.description
        kwargs["cuffs"] = CuffConfig(k=sc.cuff_k or desc.cuff_k, c=sc.cuff_c or desc.cuff_c)
    if sc.load is not None:
        kwargs["p_true"] = sc.load
    return PlantConfig(**kwargs)
