"""A wearer's body from height and mass: Winter's segment table scaled, and what follows from it.

Source: Winter, Biomechanics and Motor Control of Human Movement, table 4.1, as transcribed in
``shared/paper/anthropometry-and-gait.md``. Every entry of the table is a fraction: segment mass
of body mass, segment length of height, COM and radii of gyration of the segment length. So a
segment of a user of height H and mass m has

    mass = f_m m,   L = f_L H,   COM = f_com L (from the proximal joint),   I_cg = mass (rho_cg L)²,

and a user model built for the reference wearer (``exo7_user.urdf``: 75 kg, 1.75 m) becomes the
model of any other wearer by scaling masses by m/m_ref, every length (COMs, joint placements) by
H/H_ref and every inertia by (m/m_ref)(H/H_ref)² (`scale_model`): the table has no other
parameter, so this is exact for it.

What the project derives from height and mass (the physical reasons; docs/sweep.md):

- `stride_period`: walking of people of different size is dynamically similar at equal Froude
  number v²/(g l) (l the leg length, hip height 0.530 H), so stride length ∝ l and stride
  frequency ∝ √(g/l): T(H) = T_ref √(H/H_ref).
- `cuff_scale`: a strap at a fixed fraction of its segment, of linear stiffness k_lin, resists a
  relative rotation Δθ with the moment k_lin d² Δθ (d its distance from the joint), so the
  rotational stiffness and damping of every cuff scale with (H/H_ref)². Mass does not enter:
  soft-tissue stiffness is not in the table.
- the user's own segment inertias (`segments`, `scale_model`) give the joint torques the wearer
  needs to walk unassisted, against which the interface moments are compared.

Pure: no I/O; pinocchio is only imported by `scale_model`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

__all__ = [
    "REFERENCE_HEIGHT_M", "REFERENCE_MASS_KG", "HEIGHT_RANGE_M", "MASS_RANGE_KG", "BMI_RANGE",
    "JOINT_HEIGHT_FRACTIONS", "LEG_LENGTH_FRACTION", "SEGMENT_NAMES", "WINTER_TABLE",
    "AnthropometryError", "SegmentFractions", "Segment", "User", "segments", "stride_period",
    "cuff_scale", "scale_factors", "scale_model",
]

#: The reference wearer of the table's scaled columns and of ``exo7_user.urdf``.
REFERENCE_HEIGHT_M = 1.75
REFERENCE_MASS_KG = 75.0
#: Accepted ranges: adults of ordinary build, where the table's proportions (from adult
#: cadavers) are a fair model. Outside them a value is an error, not an extrapolation.
HEIGHT_RANGE_M = (1.40, 2.10)
MASS_RANGE_KG = (35.0, 160.0)
BMI_RANGE = (15.0, 45.0)


class AnthropometryError(ValueError):
    """A height, mass or user entry outside what the table models (names the key)."""


@dataclass(frozen=True)
class SegmentFractions:
    """One row of Winter's table 4.1: fractions of body mass, of height, of segment length."""

    mass: float      # segment mass / body mass
    length: float    # segment length / height
    com: float       # COM distance from the proximal joint / segment length
    rho_cg: float    # radius of gyration about the COM / segment length
    rho_prox: float  # radius of gyration about the proximal joint / segment length


#: Winter table 4.1 (anthropometry-and-gait.md). "hat" = head, arms and trunk (hip to shoulder).
WINTER_TABLE: dict[str, SegmentFractions] = {
    "foot": SegmentFractions(0.0145, 0.152, 0.50, 0.475, 0.690),
    "shank": SegmentFractions(0.0465, 0.246, 0.433, 0.302, 0.528),
    "thigh": SegmentFractions(0.100, 0.245, 0.433, 0.323, 0.540),
    "hat": SegmentFractions(0.678, 0.288, 0.626, 0.496, 0.798),
}
SEGMENT_NAMES: tuple[str, ...] = tuple(WINTER_TABLE)
#: Joint heights above the floor as fractions of height (standing).
JOINT_HEIGHT_FRACTIONS: dict[str, float] = {"ankle": 0.039, "knee": 0.285, "hip": 0.530,
                                            "shoulder": 0.818}
#: Leg length (hip height) / height: the pendulum length of the Froude scaling.
LEG_LENGTH_FRACTION = JOINT_HEIGHT_FRACTIONS["hip"]


@dataclass(frozen=True)
class Segment:
    """One segment of one user, SI units. com is measured from the proximal joint along the
    segment; inertia_cg about the COM, inertia_proximal about the proximal joint (the table's
    own rho_prox, which agrees with the parallel-axis value within the table's rounding)."""

    name: str
    mass: float
    length: float
    com: float
    inertia_cg: float
    inertia_proximal: float


def _check_number(value: Any, where: str, lo: float, hi: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise AnthropometryError(f"{where}: must be a finite number ({unit}), got {value!r}")
    v = float(value)
    if not (lo <= v <= hi):
        raise AnthropometryError(f"{where}: {v:g} {unit} is outside [{lo:g}, {hi:g}] {unit}, "
                                 "the adult range Winter's table models")
    return v


def _check_body(height: Any, mass: Any, where: str = "user") -> tuple[float, float]:
    h = _check_number(height, f"{where}.height", *HEIGHT_RANGE_M, "m")
    m = _check_number(mass, f"{where}.mass", *MASS_RANGE_KG, "kg")
    bmi = m / (h * h)
    if not (BMI_RANGE[0] <= bmi <= BMI_RANGE[1]):
        raise AnthropometryError(
            f"{where}: height {h:g} m and mass {m:g} kg give a body-mass index of {bmi:.1f} kg/m², "
            f"outside [{BMI_RANGE[0]:g}, {BMI_RANGE[1]:g}] where the table's mass fractions hold")
    return h, m


def segments(height: float = REFERENCE_HEIGHT_M, mass: float = REFERENCE_MASS_KG,
             where: str = "user") -> dict[str, Segment]:
    """Every segment of Winter's table for a user of `height` (m) and `mass` (kg)."""
    h, m = _check_body(height, mass, where)
    out = {}
    for name, f in WINTER_TABLE.items():
        seg_m, seg_l = f.mass * m, f.length * h
        out[name] = Segment(name, seg_m, seg_l, f.com * seg_l, seg_m * (f.rho_cg * seg_l) ** 2,
                            seg_m * (f.rho_prox * seg_l) ** 2)
    return out


def stride_period(height: float, reference_period: float, reference_height: float = REFERENCE_HEIGHT_M) -> float:
    """Stride period of a user of `height` walking dynamically similar (equal Froude number) to
    a reference walker of `reference_height` with stride period `reference_period`:
    T = T_ref √(H / H_ref) (module docstring)."""
    h = _check_number(height, "user.height", *HEIGHT_RANGE_M, "m")
    if not (math.isfinite(reference_period) and reference_period > 0):
        raise AnthropometryError(f"stride_period: reference_period must be > 0, got {reference_period!r}")
    return float(reference_period) * math.sqrt(h / reference_height)


def cuff_scale(height: float, reference_height: float = REFERENCE_HEIGHT_M) -> float:
    """Factor on every cuff's rotational stiffness and damping: (H / H_ref)² (module docstring)."""
    h = _check_number(height, "user.height", *HEIGHT_RANGE_M, "m")
    return (h / reference_height) ** 2


def scale_factors(height: float, mass: float, reference_height: float = REFERENCE_HEIGHT_M,
                  reference_mass: float = REFERENCE_MASS_KG) -> tuple[float, float, float]:
    """(mass factor, length factor, inertia factor) from the reference wearer to this one."""
    h, m = _check_body(height, mass)
    sm, sl = m / reference_mass, h / reference_height
    return sm, sl, sm * sl * sl


def scale_model(model: Any, height: float, mass: float, reference_height: float = REFERENCE_HEIGHT_M,
                reference_mass: float = REFERENCE_MASS_KG) -> Any:
    """A copy of a user's ``pin.Model`` built for the reference wearer (e.g. ``exo7_user.urdf``),
    scaled to `height` and `mass`: body masses × m/m_ref, COMs and joint placements × H/H_ref,
    rotational inertias × (m/m_ref)(H/H_ref)² (exact for Winter's table, module docstring)."""
    import pinocchio as pin

    sm, sl, si = scale_factors(height, mass, reference_height, reference_mass)
    out = pin.Model(model)
    for j in range(1, out.njoints):
        I = out.inertias[j]
        out.inertias[j] = pin.Inertia(I.mass * sm, I.lever * sl, I.inertia * si)
        M = out.jointPlacements[j]
        out.jointPlacements[j] = pin.SE3(M.rotation, M.translation * sl)
    for f in out.frames:
        f.placement = pin.SE3(f.placement.rotation, f.placement.translation * sl)
        if hasattr(f, "inertia"):
            fi = f.inertia
            f.inertia = pin.Inertia(fi.mass * sm, fi.lever * sl, fi.inertia * si)
    return out


@dataclass(frozen=True)
class User:
    """A wearer: a name, height (m) and mass (kg), checked against the table's range."""

    name: str
    height: float = REFERENCE_HEIGHT_M
    mass: float = REFERENCE_MASS_KG

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise AnthropometryError(f"user.name: must be a non-empty string, got {self.name!r}")
        h, m = _check_body(self.height, self.mass, f"user {self.name!r}")
        object.__setattr__(self, "height", h)
        object.__setattr__(self, "mass", m)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "user") -> "User":
        """From a TOML table {name, height, mass}; errors name `where` and the key."""
        if not isinstance(d, Mapping):
            raise AnthropometryError(f"{where}: expected a table with height and mass, got {d!r}")
        unknown = sorted(set(d) - {"name", "height", "mass"})
        if unknown:
            raise AnthropometryError(f"{where}: unknown key(s) {unknown}; known: ['height', 'mass', 'name']")
        for k in ("height", "mass"):
            if k not in d:
                raise AnthropometryError(f"{where}.{k}: missing (required)")
        h, m = _check_body(d["height"], d["mass"], where)
        name = d.get("name", f"{h:g}m-{m:g}kg")
        if not isinstance(name, str) or not name:
            raise AnthropometryError(f"{where}.name: must be a non-empty string, got {name!r}")
        return cls(name, h, m)

    @property
    def is_reference(self) -> bool:
        return self.height == REFERENCE_HEIGHT_M and self.mass == REFERENCE_MASS_KG

    def segments(self) -> dict[str, Segment]:
        return segments(self.height, self.mass, f"user {self.name!r}")

    def stride_period(self, reference_period: float) -> float:
        return stride_period(self.height, reference_period)

    @property
    def cuff_scale(self) -> float:
        return cuff_scale(self.height)
