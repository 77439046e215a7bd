"""Model terms for control and plant: M, h, B, load regressor W and Y0, actuators; robots from
their descriptions (`load_robot`: exo7, hk4, onedof shipped, or a lab's folder).

See docs/ARCHITECTURE.md, "exo_rt.model (contract)", and docs/robots.md.
"""

from .actuators import Actuator, setpoints_from_torques, torques_from_setpoints
from .description import (RobotDescription, RobotDescriptionError, load_description, load_robot,
                          load_user, resolve_robot, robot_names)
from .exo7 import ANATOMICAL_SIGN, JOINT_LIMITS, load_exo7, load_exo7_user
from .onedof import load_onedof
from .robot import LoadSpec, ModelData, RobotModel, from_model, from_urdf

__all__ = ["Actuator", "LoadSpec", "ModelData", "RobotModel", "from_model", "from_urdf",
           "load_exo7", "load_exo7_user", "load_onedof", "ANATOMICAL_SIGN", "JOINT_LIMITS",
           "torques_from_setpoints", "setpoints_from_torques", "RobotDescription",
           "RobotDescriptionError", "load_description", "load_robot", "load_user",
           "resolve_robot", "robot_names"]
