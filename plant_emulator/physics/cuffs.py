"""Cuffs: the spring-dampers that couple the user's segments to the robot's links.

In absolute link angles θ = A q (A = Bᵀ, NOTES.md), for each link i

    f_i = k_i (θu_i − θr_i) + c_i (θ̇u_i − θ̇r_i)

is the moment the USER applies to the ROBOT link (the user receives −f); a robot lagging
behind its user is pushed toward the user. In the plant it enters as B f (eq. 6).

Default values: each robot description's ``[[cuffs]] k, c`` (`robot_cuffs`). exo7's (link order
torso, thigh_l, shank_l, foot_l, thigh_r, shank_r, foot_r), also `EXO7_CUFFS`:

- torso k = 1500 Nm/rad, c = 40 Nm s/rad. The torso with the 50 kg backpack is an inverted
  pendulum on the hip axis: its gravity stiffness is about −(h_g m_l + m z_torso) g =
  −(16 + 6·0.25)·9.81 ≈ −172 Nm/rad (the hanging legs give back ≈ +68). The back strap must
  beat that several times so the unpowered robot stays up: 1500 leaves a net ≈ 1400 Nm/rad
  and the backpack's static moment at a 5 deg lean (≈ 14 Nm) costs ≈ 0.5 deg of strap
  deflection.
- thighs k = 800, c = 20; shanks k = 600, c = 15; feet k = 400, c = 10. Legs hang (stable
  gravity); these are strap stiffnesses of the order reported for soft exoskeleton
  interfaces and give the lowest robot-on-cuff mode ≈ 15 rad/s and the stiffest (the light
  foot) ≈ 140 rad/s, so h = 0.2 ms substeps resolve it by a factor ≈ 35 (ω h ≈ 0.03,
  semi-implicit Euler needs ω h < 2).

1-DOF (section 2.2): one linear cuff k = 1000 N/m, c = 20 N s/m. It is ten times the plant's
own spring (k = 100) so the user's path dominates, and its mode with m = 2 kg (ω ≈ 22 rad/s,
ζ ≈ 0.29 including the plant's c = 15) stays well below the paper's impedance bandwidth of
interest; both laws in the comparison see the same cuff.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = ["CuffConfig", "EXO7_CUFFS", "ONEDOF_CUFFS", "default_cuffs", "robot_cuffs", "cuff_moments"]


@dataclass(frozen=True)
class CuffConfig:
    """Per-link cuff stiffness k (Nm/rad or N/m) and damping c (Nm s/rad or N s/m)."""

    k: tuple[float, ...]
    c: tuple[float, ...]

    def __post_init__(self) -> None:
        k = tuple(float(x) for x in self.k)
        c = tuple(float(x) for x in self.c)
        if len(k) != len(c) or not k:
            raise ValueError(f"CuffConfig: k and c need the same non-zero length, got {len(k)} and {len(c)}")
        for name, vals in (("k", k), ("c", c)):
            bad = [i for i, x in enumerate(vals) if not (np.isfinite(x) and x >= 0.0)]
            if bad:
                raise ValueError(f"CuffConfig.{name}: entries {bad} must be finite and >= 0, got {vals}")
        object.__setattr__(self, "k", k)
        object.__setattr__(self, "c", c)

    @property
    def m(self) -> int:
        return len(self.k)

    def check_links(self, link_names: Sequence[str]) -> None:
        if self.m != len(link_names):
            raise ValueError(
                f"CuffConfig has {self.m} cuffs, the robot has {len(link_names)} links {tuple(link_names)}"
            )


EXO7_CUFFS = CuffConfig(
    k=(1500.0, 800.0, 600.0, 400.0, 800.0, 600.0, 400.0),
    c=(40.0, 20.0, 15.0, 10.0, 20.0, 15.0, 10.0),
)
ONEDOF_CUFFS = CuffConfig(k=(1000.0,), c=(20.0,))


def robot_cuffs(robot: object) -> CuffConfig:
    """The cuffs' k, c of the robot's description (``[[cuffs]] k, c``); a robot built without a
    description falls back on `default_cuffs` by its number of links."""
    desc = getattr(robot, "description", None)
    if desc is not None:
        return CuffConfig(k=desc.cuff_k, c=desc.cuff_c)
    return default_cuffs(len(robot.link_names))  # type: ignore[attr-defined]


def default_cuffs(m: int) -> CuffConfig:
    """The documented defaults for a robot with m cuffs (7: exo7, 1: the 1-DOF plant)."""
    if m == 7:
        return EXO7_CUFFS
    if m == 1:
        return ONEDOF_CUFFS
    raise ValueError(f"no default cuffs for a robot with {m} links: give PlantConfig.cuffs explicitly")


def cuff_moments(
    k: FloatArray,
    c: FloatArray,
    theta_user: FloatArray,
    dtheta_user: FloatArray,
    theta_robot: FloatArray,
    dtheta_robot: FloatArray,
    out: FloatArray,
    tmp: FloatArray,
) -> FloatArray:
    """f = k (θu − θr) + c (θ̇u − θ̇r) into out, (m,) arrays, tmp is scratch."""
    np.subtract(theta_user, theta_robot, out=out)
    out *= k
    np.subtract(dtheta_user, dtheta_robot, out=tmp)
    tmp *= c
    out += tmp
    return out
