"""Model terms for control and plant: M, h, B, load regressor W and Y0, actuators, exo7, 1-DOF.

See docs/ARCHITECTURE.md, "exo_rt.model (contract)".
"""

from .actuators import Actuator, setpoints_from_torques, torques_from_setpoints
from .exo7 import ANATOMICAL_SIGN, JOINT_LIMITS, load_exo7, load_exo7_user
from .onedof import load_onedof
from .robot import LoadSpec, ModelData, RobotModel, from_urdf

__all__ = ["Actuator", "LoadSpec", "ModelData", "RobotModel", "from_urdf", "load_exo7",
           "load_exo7_user", "load_onedof", "ANATOMICAL_SIGN", "JOINT_LIMITS",
           "torques_from_setpoints", "setpoints_from_torques"]
