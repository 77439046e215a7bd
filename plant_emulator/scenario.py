"""Scenario settings -> the plant's configuration (the same physics objects the simulator uses).

Scenarios: ``walking`` (default: normal gait with the 50 kg load), ``load_change`` (walking, the
load switches to ``load_after`` at ``load_change_s``), ``standing`` (constant posture),
``singular_inertia`` (standing, then a slow quintic move into a posture with the legs folded
under the torso; the controller's *estimated* inertia is what goes singular in the paper's fig. 14,
the true plant stays regular). If ``exo_rt.sim.scenarios`` defines the scenario with
``plant_config(name, **overrides)``, that definition wins so the emulator and the offline
simulator cannot disagree.
"""

from __future__ import annotations

import math

import numpy as np

from exo_rt.model import RobotModel
from plant_emulator.physics import (CuffConfig, EXO7_CUFFS, GaitReference, KeyframeProfile, PlantConfig,
                                    SensorConfig, StandingProfile)

from .config import ScenarioConfig

__all__ = ["plant_config", "STANDING_POSTURE"]

# torso 5 deg lean, hips 10 deg flexed, knees 10 deg flexed, ankles neutral (robot coordinates:
# hip flexion is -q, knee flexion +q; exo_rt.model.exo7.ANATOMICAL_SIGN)
STANDING_POSTURE = tuple(math.radians(x) for x in (5.0, -10.0, 10.0, 0.0, -10.0, 10.0, 0.0))
FOLDED_POSTURE = tuple(math.radians(x) for x in (20.0, -100.0, 110.0, 10.0, -100.0, 110.0, 10.0))


def _external(sc: ScenarioConfig) -> PlantConfig | None:
    try:
        from exo_rt.sim import scenarios  # type: ignore[attr-defined]
    except ImportError:
        return None
    fn = getattr(scenarios, "plant_config", None)
    if fn is None:
        return None
    try:
        return fn(sc.name, gait_speed=sc.gait_speed, cuff_k=sc.cuff_k, cuff_c=sc.cuff_c, load=sc.load)
    except (KeyError, TypeError):
        return None


def plant_config(robot: RobotModel, sc: ScenarioConfig) -> PlantConfig:
    ext = _external(sc)
    if ext is not None:
        return ext
    sensors = SensorConfig.ideal() if sc.sensors == "ideal" else SensorConfig.realistic()
    cuffs = None
    if sc.cuff_k is not None or sc.cuff_c is not None:
        cuffs = CuffConfig(k=sc.cuff_k or EXO7_CUFFS.k, c=sc.cuff_c or EXO7_CUFFS.c)
    if sc.name in ("walking", "load_change"):
        profile = GaitReference(speed_scale=sc.gait_speed)
    elif sc.name == "standing":
        profile = StandingProfile(np.array(STANDING_POSTURE))
    else:  # singular_inertia
        profile = KeyframeProfile([(0.0, STANDING_POSTURE), (1.0, STANDING_POSTURE),
                                   (4.0, FOLDED_POSTURE), (60.0, FOLDED_POSTURE)])
    return PlantConfig(p_true=sc.load if sc.load is not None else tuple(robot.p_true), cuffs=cuffs,
                       sensors=sensors, profile=profile)
