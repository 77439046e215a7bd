"""The plant: ABA forward dynamics, actuators, user + cuffs, sensors, gait reference.

The only plant implementation of the project (docs/ARCHITECTURE.md): the offline simulator and
the emulator process both call it. Pure: no I/O, no clocks, no threads; seeded.
"""

from .actuator_dynamics import ActuatorDynamics
from .cuffs import EXO7_CUFFS, ONEDOF_CUFFS, CuffConfig, cuff_moments, default_cuffs, robot_cuffs
from .gait import (
    EXO7_LINK_MAP,
    GaitJoint,
    GaitReference,
    KeyframeProfile,
    Profile,
    SinusoidPath,
    StandingProfile,
    link_pitch,
)
from .plant import Plant, PlantConfig, PlantState
from .sensors import Measurement, SensorConfig, SensorModel

__all__ = [
    "ActuatorDynamics", "CuffConfig", "EXO7_CUFFS", "ONEDOF_CUFFS", "cuff_moments", "default_cuffs",
    "robot_cuffs", "EXO7_LINK_MAP", "GaitJoint", "GaitReference", "KeyframeProfile", "Profile", "SinusoidPath", "StandingProfile",
    "link_pitch", "Plant", "PlantConfig", "PlantState", "Measurement", "SensorConfig", "SensorModel",
]
