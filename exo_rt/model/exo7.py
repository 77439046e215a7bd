"""exo7: the paper's section 4 reference robot, a BLEEX-like lower-limb exoskeleton (7 DOF).

exo7 is a robot description like any other (``exo_rt/data/robots/exo7/robot.toml`` and its URDF:
the masses, geometry, actuators, cuffs and load are stated and justified there); this module only
keeps the names that existing code and tests import, all read from that description.

Sagittal tree rooted at a FIXED hip axis (the world): ``torso`` (world->torso, carries the
backpack), then per side ``hip`` (torso->thigh), ``knee`` (thigh->shank), ``ankle`` (shank->foot).
Joint order: torso, hip_l, knee_l, ankle_l, hip_r, knee_r, ankle_r; links: torso, thigh_l,
shank_l, foot_l, thigh_r, shank_r, foot_r.

Load (paper section 4): a 50 kg backpack on the torso, COM h_g = 0.32 m along +z of the torso,
j_l = 1 kg m², p_true = [50, 1, 16, 5.12]. It is NOT in the URDF: it enters through LoadSpec.
With the hip axis fixed, m_l has a zero regressor column and j_l, h_g² m_l enter only as their
sum (equal columns): see anthropometry-and-gait.md, "Identifiability".
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .actuators import Actuator
from .description import load_description, load_robot, load_user
from .robot import LoadSpec, RobotModel

_DESC = load_description("exo7")

JOINT_NAMES: tuple[str, ...] = _DESC.joint_names
LINK_NAMES: tuple[str, ...] = _DESC.link_names
#: anatomical angle (lean / flexion / dorsiflexion) = ANATOMICAL_SIGN * q
ANATOMICAL_SIGN: tuple[int, ...] = tuple(int(s) for s in _DESC.anatomical_sign)
#: anatomical ranges in degrees: torso lean, hip flexion, knee flexion, ankle dorsiflexion (the
#: design ranges exo7.urdf's limits were written from; tests cross-check the URDF against them)
ANATOMICAL_LIMITS_DEG: dict[str, tuple[float, float]] = {
    "torso": (-20.0, 45.0), "hip": (-25.0, 110.0), "knee": (0.0, 120.0), "ankle": (-40.0, 25.0)}
P_TRUE: tuple[float, ...] = _DESC.load.p_true if _DESC.load else ()
LOAD = LoadSpec(body=_DESC.load.body, axis=_DESC.load.axis) if _DESC.load else None
#: cuff frames in their link frames (m): mid-back strap, thigh, shank, foot plate
CUFF_OFFSETS: tuple[tuple[float, float, float], ...] = tuple(c.frame for c in _DESC.cuffs)


def _joint_limits() -> np.ndarray:
    rows = []
    for j in _DESC.joints:
        lo, hi = ANATOMICAL_LIMITS_DEG[j.gait]
        qa, qb = j.sign * math.radians(lo), j.sign * math.radians(hi)
        rows.append((min(qa, qb), max(qa, qb)))
    arr = np.array(rows)
    arr.setflags(write=False)
    return arr


#: joint position limits in q (rad), shape (7, 2), from the anatomical ranges; the URDF holds the
#: same numbers (to 1e-6)
JOINT_LIMITS: np.ndarray = _joint_limits()


def exo7_actuators() -> tuple[Actuator, ...]:
    return _DESC.actuators


def urdf_path(user: bool = False) -> Path:
    """Path of ``exo7.urdf`` (the exoskeleton). The wearer has no URDF: `load_exo7_user` builds
    it from Winter's segments (robot.toml ``[[user.segments]]``)."""
    if user:
        raise ValueError("exo7's wearer is built from Winter's segments, not a URDF: load_exo7_user()")
    return _DESC.urdf


def load_exo7() -> RobotModel:
    """The exoskeleton (known robot) with the 50 kg backpack as LoadSpec and p_true:
    ``load_robot("exo7")``."""
    return load_robot("exo7")


def load_exo7_user() -> RobotModel:
    """The wearer's segments (Winter, 75 kg, 1.75 m) on the same tree; no load, same cuffs, for the
    plant's cuff placement and the user's own joint torques: ``load_user("exo7")``."""
    return load_user("exo7")
