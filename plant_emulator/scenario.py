"""Scenario settings -> the plant's configuration, taken from the offline simulator's scenarios.

``exo_rt.sim.scenarios`` is the one definition (so emulator and simulator cannot disagree); the
emulator accepts its exo7 names (exo7-known, exo7-adaptive, exo7-singular, exo7-load-change,
exo7-no-control) and the aliases ``walking`` (exo7-known: gait with the 50 kg load, the default),
``load_change``, ``singular_inertia`` (the load taken off at 2 s: the controller's estimated
inertia goes singular, paper fig. 14), plus ``standing`` (a constant posture, defined here).
[scenario] overrides: gait_speed, cuff_k/cuff_c, load, sensors, load_change_s/load_after.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from exo_rt.model import RobotModel
from plant_emulator.physics import (CuffConfig, EXO7_CUFFS, GaitReference, PlantConfig,
                                    SensorConfig, StandingProfile)

from .config import ScenarioConfig

__all__ = ["plant_config", "load_changes", "STANDING_POSTURE", "ALIASES"]

# torso 5 deg lean, hips 10 deg flexed, knees 10 deg flexed, ankles neutral (robot coordinates:
# hip flexion is -q, knee flexion +q; exo_rt.model.exo7.ANATOMICAL_SIGN)
STANDING_POSTURE = tuple(math.radians(x) for x in (5.0, -10.0, 10.0, 0.0, -10.0, 10.0, 0.0))


ALIASES = {"walking": "exo7-known", "load_change": "exo7-load-change", "singular_inertia": "exo7-singular"}


def _sim_scenario(name: str) -> Any:
    from exo_rt.sim import scenarios
    sc = scenarios.get(ALIASES.get(name, name))
    if sc.robot != "exo7":
        raise ValueError(f"scenario {name!r} is for robot {sc.robot!r}; the bench emulates exo7")
    return sc


def load_changes(sc: ScenarioConfig) -> tuple[tuple[float, tuple[float, ...]], ...]:
    """(t, p) load switches: the simulator's scenario's, or the [scenario] load_change_s override."""
    if sc.name == "standing":
        return ()
    base = _sim_scenario(sc.name).load_changes
    if sc.name == "load_change" and (sc.load_change_s, sc.load_after) != (5.0, (0.0, 0.0, 0.0, 0.0)):
        return ((sc.load_change_s, sc.load_after),)
    return tuple(base)


def plant_config(robot: RobotModel, sc: ScenarioConfig) -> PlantConfig:
    """The simulator's scenario (exo_rt.sim.scenarios) with the [scenario] overrides applied."""
    kwargs: dict[str, Any] = {}
    if sc.name != "standing":
        kwargs = {k: (v() if callable(v) else v) for k, v in _sim_scenario(sc.name).plant.items()}
    if sc.sensors == "ideal":
        kwargs["sensors"] = SensorConfig.ideal()
    elif "sensors" not in kwargs:
        kwargs["sensors"] = SensorConfig.realistic()
    if sc.cuff_k is not None or sc.cuff_c is not None:
        kwargs["cuffs"] = CuffConfig(k=sc.cuff_k or EXO7_CUFFS.k, c=sc.cuff_c or EXO7_CUFFS.c)
    if sc.name == "standing":
        kwargs["profile"] = StandingProfile(np.array(STANDING_POSTURE))
    elif sc.gait_speed != 1.0:
        kwargs["profile"] = GaitReference(speed_scale=sc.gait_speed)
    if sc.load is not None:
        kwargs["p_true"] = sc.load
    return PlantConfig(**kwargs)
