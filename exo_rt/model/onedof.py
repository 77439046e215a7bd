"""The paper's section 2.2 plant: an actuated mass-spring-damper, m ẍ + c ẋ + k x = u + f (eq. 10
setting: m = 2, c = 15, k = 100). A prismatic joint along x carries the mass; c, k are passive
joint terms, so h = c ẋ + k x. No load (W is (1, 0)); one cuff with B = 1 (a linear force).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from .actuators import Actuator
from .robot import RobotModel, from_urdf

MASS, DAMPING, STIFFNESS = 2.0, 15.0, 100.0


def onedof_actuators() -> tuple[Actuator, ...]:
    # Generous limit: section 2.2 compares laws, not saturation.
    return (Actuator("x_motor", "x", "motor", 1000.0, 1.0e6, 1000.0),)


def load_onedof() -> RobotModel:
    path = Path(str(resources.files("exo_rt.model") / "urdf" / "onedof.urdf"))
    return from_urdf(path, ("x",), ("mass",), None, onedof_actuators(), cuff_components=("tx",),
                     passive_stiffness=(STIFFNESS,), passive_damping=(DAMPING,), name="onedof")
