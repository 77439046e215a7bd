"""exo7: the paper's section 4 reference robot, a BLEEX-like lower-limb exoskeleton (7 DOF).

Sagittal tree rooted at a FIXED hip axis (the world): ``torso`` (world->torso, carries the
backpack), then per side ``hip`` (torso->thigh), ``knee`` (thigh->shank), ``ankle`` (shank->foot).
All joint axes are pitch (0 1 0) and the robot faces +x, so B(q) has 0/1 entries (NOTES.md).
Joint order: torso, hip_l, knee_l, ankle_l, hip_r, knee_r, ankle_r; links: torso, thigh_l,
shank_l, foot_l, thigh_r, shank_r, foot_r.

Exoskeleton masses (a design choice, stated in ``urdf/exo7.urdf``): torso + backpack frame 6 kg
(COM 0.05 m behind, 0.25 m above the hip axis), thigh 3 kg, shank 2.5 kg (COMs 0.19 m below their
proximal joints), foot 1.5 kg (COM 0.08 m forward, 0.04 m below the ankle). Segment lengths from
Winter for 1.75 m: thigh 0.429, shank 0.431, foot 0.266, torso hip-to-shoulder 0.504.

Load (paper section 4): a 50 kg backpack on the torso, COM h_g = 0.32 m along +z of the torso,
j_l = 1 kg m², p_true = [50, 1, 16, 5.12]. It is NOT in the URDF: it enters through LoadSpec.
With the hip axis fixed, m_l has a zero regressor column and j_l, h_g² m_l enter only as their
sum (equal columns): see anthropometry-and-gait.md, "Identifiability".

Actuators: double-acting hydraulic cylinders at hips and knees (setpoint N, ±3000 N, 30 Hz),
torque motors at the ankles (±150 Nm) and the torso (±300 Nm), 80 Hz.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np

from .actuators import Actuator
from .robot import LoadSpec, RobotModel, from_urdf

JOINT_NAMES: tuple[str, ...] = ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r",
                                "ankle_r")
LINK_NAMES: tuple[str, ...] = ("torso", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r",
                               "foot_r")
#: anatomical angle (lean / flexion / dorsiflexion) = ANATOMICAL_SIGN * q
ANATOMICAL_SIGN: tuple[int, ...] = (+1, -1, +1, -1, -1, +1, -1)
#: anatomical ranges in degrees: torso lean, hip flexion, knee flexion, ankle dorsiflexion
ANATOMICAL_LIMITS_DEG: dict[str, tuple[float, float]] = {
    "torso": (-20.0, 45.0), "hip": (-25.0, 110.0), "knee": (0.0, 120.0), "ankle": (-40.0, 25.0)}
P_TRUE: tuple[float, ...] = (50.0, 1.0, 16.0, 5.12)
LOAD = LoadSpec(body="torso", axis=(0.0, 0.0, 1.0))

# Cuff frames in their link frames (m): mid-back strap, thigh, shank, foot plate.
CUFF_OFFSETS: tuple[tuple[float, float, float], ...] = (
    (-0.10, 0.0, 0.30), (0.08, 0.0, -0.20), (0.06, 0.0, -0.20), (0.10, 0.0, -0.05),
    (0.08, 0.0, -0.20), (0.06, 0.0, -0.20), (0.10, 0.0, -0.05))


def _joint_limits() -> np.ndarray:
    rows = []
    for name, sign in zip(JOINT_NAMES, ANATOMICAL_SIGN):
        lo, hi = ANATOMICAL_LIMITS_DEG[name.split("_")[0]]
        qa, qb = sign * math.radians(lo), sign * math.radians(hi)
        rows.append((min(qa, qb), max(qa, qb)))
    arr = np.array(rows)
    arr.setflags(write=False)
    return arr


#: joint position limits in q (rad), shape (7, 2); the URDF holds the same numbers
JOINT_LIMITS: np.ndarray = _joint_limits()

# Cylinder geometry (x, z) in m, parent point in the parent joint frame, child point in the
# child's. Chosen so r = dL/dq keeps one sign over the whole joint range, with L 0.20-0.38 m
# (stroke ratio below 2): hip r in [0.027, 0.080] m (the minimum only at full flexion),
# knee r in [0.036, 0.080] m.
_HIP_A, _HIP_B = (0.0739, 0.0306), (-0.0802, -0.2994)
_KNEE_A, _KNEE_B = (-0.0207, 0.0773), (-0.1033, -0.2494)
CYLINDER_LIMIT_N = 3000.0
CYLINDER_RATE_N_S = 60000.0
CYLINDER_BANDWIDTH_HZ = 30.0
MOTOR_BANDWIDTH_HZ = 300.0  # torque motors behind a current loop; 80 Hz was measured too slow for eq. 7 (docs/tuning.md)


def exo7_actuators() -> tuple[Actuator, ...]:
    acts = [Actuator("torso_motor", "torso", "motor", 300.0, 6000.0, MOTOR_BANDWIDTH_HZ)]
    for side in ("l", "r"):
        acts += [
            Actuator(f"hip_{side}_cyl", f"hip_{side}", "cylinder", CYLINDER_LIMIT_N,
                     CYLINDER_RATE_N_S, CYLINDER_BANDWIDTH_HZ, _HIP_A, _HIP_B),
            Actuator(f"knee_{side}_cyl", f"knee_{side}", "cylinder", CYLINDER_LIMIT_N,
                     CYLINDER_RATE_N_S, CYLINDER_BANDWIDTH_HZ, _KNEE_A, _KNEE_B),
            Actuator(f"ankle_{side}_motor", f"ankle_{side}", "motor", 150.0, 3000.0,
                     MOTOR_BANDWIDTH_HZ),
        ]
    return tuple(acts)


def urdf_path(user: bool = False) -> Path:
    """Path of ``exo7.urdf`` (the exoskeleton) or ``exo7_user.urdf`` (the wearer, Winter)."""
    name = "exo7_user.urdf" if user else "exo7.urdf"
    return Path(str(resources.files("exo_rt.model") / "urdf" / name))


def _cuff_placements() -> list:
    import pinocchio as pin
    return [pin.SE3(np.eye(3), np.array(off)) for off in CUFF_OFFSETS]


def load_exo7() -> RobotModel:
    """The exoskeleton (known robot) with the 50 kg backpack as LoadSpec and p_true."""
    return from_urdf(urdf_path(), JOINT_NAMES, LINK_NAMES, LOAD, exo7_actuators(),
                     p_true=P_TRUE, cuff_placements=_cuff_placements(), name="exo7")


def load_exo7_user() -> RobotModel:
    """The wearer's segments (Winter, 75 kg, 1.75 m) on the same tree; no load, same cuffs, for the
    plant's cuff placement and the user's own joint torques. Its actuators are exo7's (unused)."""
    return from_urdf(urdf_path(user=True), JOINT_NAMES, LINK_NAMES, None, exo7_actuators(),
                     cuff_placements=_cuff_placements(), name="exo7_user")
