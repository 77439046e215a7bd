"""The paper's section 2.2 plant: an actuated mass-spring-damper, m ẍ + c ẋ + k x = u + f (eq. 10
setting: m = 2, c = 15, k = 100). A robot description like any other
(``exo_rt/data/robots/onedof/robot.toml``): a prismatic joint along x carries the mass; c, k are
passive joint terms, so h = c ẋ + k x. No load (W is (1, 0)); one cuff with B = 1 (a linear force).
"""

from __future__ import annotations

from .actuators import Actuator
from .robot import RobotModel

MASS, DAMPING, STIFFNESS = 2.0, 15.0, 100.0


def onedof_actuators() -> tuple[Actuator, ...]:
    from .description import load_description
    return load_description("onedof").actuators


def load_onedof() -> RobotModel:
    from .description import load_robot
    return load_robot("onedof")
