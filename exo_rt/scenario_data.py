"""Scenario data: the offline experiments per robot, as plain numbers and names.

The one definition both the offline simulator (``exo_rt.sim.scenarios``: laws, pipeline, metrics)
and the emulator (``plant_emulator.scenario``: the plant on the bus) build from, so the two cannot
disagree. This module imports neither of them (nor anything else of the project): it is data.

A scenario names its robot (a shipped description, ``exo_rt.model.load_robot``), the plant
(`PlantData`: the user's motion, sensors, true load, cuffs), the laws compared and their
settings, load changes, what to plot. ``plant_emulator.scenario.plant_kwargs(robot, data)`` is the
one place where `PlantData` becomes a plant configuration.

Project choices common to the exo7 scenarios (documented in docs/tuning.md):
- impedance: the paper's eq. 36 C_d = 10 I, K_d = 100 I, but M_d per joint
  (torso 1.0, hips 0.3, knees 0.1, ankles 0.03 kg m²) instead of 0.1 I: eq. 7 scales the cuff
  feedback by M M_d⁻¹, and with the torso's M ≈ 11.4 kg m² the paper's 0.1 gives a 114× gain whose
  closed-loop cuff mode (≈ (C_d + c_cuff)/M_d = 500 rad/s) no real actuator with 1-3 ms of
  sensor and actuation delay can follow: every controlled exo7 run diverged (docs/tuning.md).
  The per-joint values keep M_ii/M_d,i ≤ 12 and make no link heavier than it is (ankle
  M ≈ 0.022 > 0.03 would be 1.4×; 0.03 is the measured compromise). Adaptation eq. 37
  (H(0) = 200 I, k_c = 50, p̂(0) = [60, 0.6, 10, 5.1], filter a = 5, λ1 = 7, λ2 = 12);
- state estimation: drive velocity as measured, acceleration by backward difference (the
  adaptation's eq. 34 filter does the smoothing), the user motion through the IMU Kalman filter
  predicting one period ahead (IMU latency 2 − encoder latency 1), see exo_rt.control.estimation;
- the user's trunk pitch: 5 deg forward ± 3 deg at twice the stride frequency (the gait table
  has no trunk; ±3 deg is within normal walking and is what excites j_l + h_g² m_l);
- sensors: the plant's realistic encoders / IMUs / cuff sensors, except that the cuff sensors are
  tared (per-link bias 0): an untared bias b yields a true interface moment ≈ b k_cuff/(K_d + k_cuff)
  through eq. 8 and would dominate the ≤ 10 % interface criterion;
- the robot starts holding its posture: the actuators start at the law's first setpoint (the
  paper's "initial conditions equal to the desired values"), not at zero force.

hk4 (docs/robots.md, "hk4 tuning"): the same structure with hk4's own M_d and adaptation
settings (its load is 20 times lighter than exo7's backpack).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

__all__ = ["UserMotion", "PlantData", "ScenarioData", "SCENARIOS", "STANDING_DEG", "get", "names",
           "for_robot", "find", "paper_names", "EXO7_IMPEDANCE", "HK4_IMPEDANCE", "HK4_ADAPTATION"]


@dataclass(frozen=True)
class UserMotion:
    """The user's motion. kind "gait": walking from the gait table on the robot's gait sources
    (plant_emulator.physics.gait.GaitReference settings); "path": a sum of sinusoids per joint
    (SinusoidPath, the 1-DOF plant); "standing": a constant posture, anatomical degrees per gait
    source (`STANDING_DEG` when empty)."""

    kind: str = "gait"
    torso_swing_deg: float = 2.0
    torso_lean_deg: float = 5.0
    stride_period: float = 1.1
    speed_scale: float = 1.0
    amplitudes: tuple[float, ...] = ()
    omegas: tuple[float, ...] = ()
    phases: tuple[float, ...] = ()
    posture_deg: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in ("gait", "path", "standing"):
            raise ValueError(f"UserMotion.kind must be 'gait', 'path' or 'standing', got {self.kind!r}")


@dataclass(frozen=True)
class PlantData:
    """A scenario's plant. sensors: "realistic" or "ideal", then `sensor_changes` (SensorConfig
    fields, e.g. cuff_bias_sigma = 0 for tared cuff sensors); p_true: the true load (None: the
    description's); cuff_k, cuff_c: per cuff (None: the description's)."""

    user: UserMotion = field(default_factory=UserMotion)
    sensors: str = "realistic"
    sensor_changes: Mapping[str, float] = field(default_factory=dict)
    p_true: tuple[float, ...] | None = None
    cuff_k: tuple[float, ...] | None = None
    cuff_c: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.sensors not in ("realistic", "ideal"):
            raise ValueError(f"PlantData.sensors must be 'realistic' or 'ideal', got {self.sensors!r}")


@dataclass(frozen=True)
class ScenarioData:
    """One offline experiment as data (exo_rt.sim.scenarios.Scenario builds from it).

    impedance / adaptation: settings common to every law (make_law's ``impedance`` and
    ``adaptation``); law_settings: per law; estimator: EstimatorSettings fields (None: the
    pipeline's default); user_motion_filter: the IMU Kalman filter with the plant's sensor noise
    and latency (False: IMU samples used as measured); aliases: other names the emulator accepts
    for this scenario's plant (``[scenario] name``)."""

    name: str
    description: str
    robot: str
    seconds: float
    laws: tuple[str, ...]
    figures: tuple[str, ...]
    plant: PlantData
    dt: float = 1e-3
    impedance: Mapping[str, Any] | None = None
    adaptation: Mapping[str, Any] | None = None
    law_settings: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    load_changes: tuple[tuple[float, tuple[float, ...]], ...] = ()
    plot_joints: tuple[str, ...] = ()
    warm_start: bool = True
    estimator: Mapping[str, Any] | None = None
    user_motion_filter: bool = False
    aliases: tuple[str, ...] = ()
    paper: bool = False  # one of the paper's experiments (what `exo-rt paper` runs by default)

    def common_settings(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.impedance is not None:
            out["impedance"] = dict(self.impedance)
        if self.adaptation is not None:
            out["adaptation"] = dict(self.adaptation)
        return out


#: anatomical degrees per gait source of the emulator's "standing" posture: torso 5 deg lean,
#: hips and knees 10 deg flexed, ankles neutral
STANDING_DEG: dict[str, float] = {"torso": 5.0, "hip": 10.0, "knee": 10.0, "ankle": 0.0, "none": 0.0}

SCENARIOS: dict[str, ScenarioData] = {}


def _register(s: ScenarioData) -> None:
    if s.name in SCENARIOS:
        raise ValueError(f"scenario {s.name!r} defined twice")
    SCENARIOS[s.name] = s


# -- paper section 2.2 (onedof) --------------------------------------------------------------------

def _onedof_user_path() -> UserMotion:
    """Section 2.2 step one: the path eq. 4/5 yields for the known user force f = 0.1 sin t,
    m_d δ̈ + c_d δ̇ + k_d δ = f (eq. 10 values), in steady state δ = A sin(t + φ),
    A = 0.1 / |k_d − m_d + j c_d|, φ = −atan2(c_d, k_d − m_d). The user moves along it."""
    md, cd, kd = 1.0, 10.0, 100.0
    amp = 0.1 / math.hypot(kd - md, cd)
    return UserMotion(kind="path", amplitudes=(amp,), omegas=(1.0,), phases=(-math.atan2(cd, kd - md),))


_register(ScenarioData(
    name="paper-1dof",
    description=("Section 2.2 (figs. 3, 4): mass-spring-damper m=2, c=15, k=100, impedance "
                 "m_d=1, c_d=10, k_d=100 (eq. 10). Step one: the common law with the known user "
                 "force f = 0.1 sin t gives the desired path (steady state of eq. 5). Step two: "
                 "the user moves along that path, coupled by the cuff k = 1000 N/m, c = 20 N s/m "
                 "(plant_emulator.physics.cuffs.ONEDOF_CUFFS); common (eq. 3) and proposed (eq. 7) "
                 "laws on the same plant and user; compare the true interface force."),
    robot="onedof", seconds=20.0, laws=("proposed", "common", "no_control"),
    figures=("onedof",), paper=True,
    # Section 2.2 is a noise-free comparison; 0.2 N cuff noise would exceed its 0.1 N forces.
    plant=PlantData(user=_onedof_user_path(), sensors="ideal"),
    impedance={"Md": 1.0, "Cd": 10.0, "Kd": 100.0},
    plot_joints=("x",)))


# -- exo7 (paper section 4) ------------------------------------------------------------------------

EXO7_20KG: tuple[float, ...] = (20.0, 0.4, 6.4, 2.048)  # same h_g = 0.32 m, j_l scaled with mass
_EXO7_LAWS = ("ls_safeguarded", "ls_paper", "lu_meng", "proposed", "no_control")
#: Project impedance for exo7 (module docstring): eq. 36's C_d and K_d, M_d per joint.
EXO7_IMPEDANCE: dict[str, Any] = {"Md": (1.0, 0.3, 0.1, 0.03, 0.3, 0.1, 0.03),
                                  "Cd": 10.0, "Kd": 100.0}
EXO7_TORSO_SWING_DEG = 3.0
#: Lu-Meng gradient gain Γ = 600 I, the same in exo7-adaptive and exo7-singular (measured:
#: exo_rt.control.baselines.LuMengLaw docstring; 2000 diverged even with M̂ well conditioned).
LU_MENG_GAMMA = 600.0
_EXO7_PLANT = PlantData(user=UserMotion(torso_swing_deg=EXO7_TORSO_SWING_DEG),
                        sensor_changes={"cuff_bias_sigma": 0.0})
_EXO7_PLOT = ("knee_l", "hip_r", "torso")


def _exo7(**fields: Any) -> dict[str, Any]:
    """The settings every controlled exo7 scenario shares (module docstring)."""
    out: dict[str, Any] = dict(robot="exo7", plant=_EXO7_PLANT, impedance=EXO7_IMPEDANCE,
                               estimator={"mode": "difference"}, user_motion_filter=True,
                               plot_joints=_EXO7_PLOT, paper=True)
    out.update(fields)
    return out


_register(ScenarioData(
    name="exo7-known",
    description=("Figs. 8, 9: walking with the 50 kg backpack, known model, proposed law (eq. 7) "
                 "against the common law (eq. 3) and no control."),
    seconds=12.0, laws=("proposed", "common", "no_control"),
    figures=("tracking", "interface", "actuators"), aliases=("walking",), **_exo7()))

_register(ScenarioData(
    name="exo7-adaptive",
    description=("Figs. 10-13: walking with the 50 kg backpack, unknown load, p̂(0) = [60, 0.6, "
                 "10, 5.1]; safeguarded LS, paper LS (eq. 27), Lu-Meng and the known-model law."),
    seconds=12.0, laws=_EXO7_LAWS,
    figures=("tracking", "interface", "actuators", "p_hat", "cond"),
    law_settings={"lu_meng": {"gamma": LU_MENG_GAMMA}}, **_exo7()))

_register(ScenarioData(
    name="exo7-singular",
    description=("Fig. 14: the backpack is taken off at t = 2 s (true load → 0) while walking "
                 "continues; Lu-Meng with the same Γ = 600 I that converges in exo7-adaptive. "
                 "q are relative angles with the legs hanging from the torso joint, and the load "
                 "enters M only through j_l + h_g² m_l on the torso diagonal, so det M̂ = "
                 "det M(q, 0)·(1 + (ĵ_l + ĥ_g² m̂_l)[M(q, 0)⁻¹]_00): M̂ is singular exactly where "
                 "that estimate reaches −I_torso_robot = −0.55 kg m² (the robot torso's own "
                 "inertia about the hip axis), only 0.55 below the new truth 0. As the estimate "
                 "falls toward 0, the torso row of Φ = M_d M̂⁻¹ W grows like 1/(0.55 + ĵ + ĥ²m̂) "
                 "and the gradient step with it, the estimate overshoots through −0.55, M̂ turns "
                 "indefinite and the run diverges (metrics: singular.crossing_seconds, "
                 "cond_above_seconds). The LS laws run the same scenario (no inverse; the "
                 "safeguarded one also projects p̂ onto physical loads)."),
    seconds=10.0, laws=("lu_meng", "ls_paper", "ls_safeguarded"),
    figures=("tracking", "p_hat", "cond"),
    load_changes=((2.0, (0.0, 0.0, 0.0, 0.0)),),
    law_settings={"lu_meng": {"gamma": LU_MENG_GAMMA}}, aliases=("singular_inertia",), **_exo7()))

_register(ScenarioData(
    name="exo7-load-change",
    description=("50 kg → 20 kg backpack (same h_g) at t = 6 s via Plant.set_load; the "
                 "safeguarded LS (forgetting) re-converges, the paper's LS (H shrinks forever) "
                 "is shown too. reconverge_seconds: time after the change until every "
                 "identified combination stays within 5 % of the new truth to the end. 14 s run. "
                 "With eq. 18's ε no forgetting β met ≤ 3 s (7.9 s at β = 2/s; 0.13 kg m² bias "
                 "in j_l + h_g² m_l). Measured (seed 0, docs/tuning.md): the applied-torque ε "
                 "(one-period-old, drive-lagged setpoints) removes that bias, the covariance-metric "
                 "projection stops j_l ≥ 0 from blocking the fall of j_l + h_g² m_l, and the "
                 "covariance reset on the detected change (6.20 s) gives reconverge_seconds "
                 "= 2.02 s with β = 2/s."),
    seconds=14.0, laws=("ls_safeguarded", "ls_paper"),
    figures=("p_hat", "interface"),
    load_changes=((6.0, EXO7_20KG),), aliases=("load_change",), **_exo7()))

_register(ScenarioData(
    name="exo7-no-control",
    description="The unpowered robot dragged by the user (τ = 0): the reference interface moments.",
    robot="exo7", seconds=12.0, laws=("no_control",),
    figures=("tracking", "interface"),
    plant=_EXO7_PLANT, plot_joints=_EXO7_PLOT, warm_start=False, paper=True))


# -- hk4 (a bilateral hip-knee exoskeleton on ODrive motors, docs/robots.md) ------------------------

#: hk4's impedance: eq. 36's C_d, K_d, M_d per joint (hips, knees; docs/robots.md "hk4 tuning")
HK4_IMPEDANCE: dict[str, Any] = {"Md": (0.3, 0.1, 0.3, 0.1), "Cd": 10.0, "Kd": 100.0}
#: hk4's adaptation: p̂(0) off the truth [2.5, 0.004, 0.625, 0.15625] by +40 % in m_l, −36 % in
#: h_g m_l, −36 % in j_l + h_g² m_l (physical: m (h² m) ≥ (h m)²). H(0) = 20 I, not exo7's 200:
#: the safeguarded law's covariance reset restarts from H0, and with 200 (for loads 20 times
#: heavier) the second after the reset drove ĥ_g m_l and ĥ_g² m̂_l the wrong way until the
#: overestimated knee inertia's cuff mode went unstable (docs/robots.md, "hk4 tuning")
HK4_ADAPTATION: dict[str, Any] = {"p_hat0": (3.5, 0.002, 0.40, 0.10), "H0": 20.0, "k_c": 50.0}
HK4_P_TRUE: tuple[float, ...] = (2.5, 0.004, 0.625, 0.15625)
HK4_1KG: tuple[float, ...] = (1.0, 0.0016, 0.25, 0.0625)  # same h_g = 0.25 m, j_l scaled with mass
_HK4_LAWS = ("ls_safeguarded", "ls_paper", "proposed", "no_control")
_HK4_PLANT = PlantData(sensor_changes={"cuff_bias_sigma": 0.0})
_HK4_PLOT = ("hip_l", "knee_l", "knee_r")


def _hk4(**fields: Any) -> dict[str, Any]:
    out: dict[str, Any] = dict(robot="hk4", plant=_HK4_PLANT, impedance=HK4_IMPEDANCE,
                               adaptation=HK4_ADAPTATION, estimator={"mode": "difference"},
                               user_motion_filter=True, plot_joints=_HK4_PLOT)
    out.update(fields)
    return out


_register(ScenarioData(
    name="hk4-adaptive",
    description=("hk4 walking with a 2.5 kg load on the left shank (COM 0.25 m below the knee), "
                 "unknown to the controller: p̂(0) = [3.5, 0.002, 0.40, 0.10] against the truth "
                 "[2.5, 0.004, 0.625, 0.15625]; safeguarded LS, paper LS (eq. 27), the known-model "
                 "law (eq. 7) and no control. The load sits on a moving link, so m_l, h_g m_l and "
                 "j_l + h_g² m_l are identifiable (robot.toml, docs/robots.md)."),
    seconds=12.0, laws=_HK4_LAWS,
    figures=("tracking", "interface", "actuators", "p_hat"), aliases=("walking",), **_hk4()))

_register(ScenarioData(
    name="hk4-load-change",
    description=("hk4: the 2.5 kg shank load is swapped for a 1 kg one (same h_g) at t = 6 s while "
                 "walking continues; the safeguarded LS re-converges (reconverge_seconds), the "
                 "paper's LS (H shrinks forever) is shown too."),
    seconds=12.0, laws=("ls_safeguarded", "ls_paper"),
    figures=("p_hat", "interface"), load_changes=((6.0, HK4_1KG),),
    aliases=("load_change",), **_hk4()))

_register(ScenarioData(
    name="hk4-no-control",
    description="hk4 unpowered, dragged by the user (τ = 0): the reference interface moments.",
    robot="hk4", seconds=12.0, laws=("no_control",),
    figures=("tracking", "interface"),
    plant=_HK4_PLANT, plot_joints=_HK4_PLOT, warm_start=False))


# -- lookup ---------------------------------------------------------------------------------------

def names() -> list[str]:
    return list(SCENARIOS)


def paper_names() -> list[str]:
    """The paper's experiments (paper-1dof, exo7-*), what `exo-rt paper` runs by default."""
    return [s.name for s in SCENARIOS.values() if s.paper]


def get(name: str) -> ScenarioData:
    """The scenario called `name` (ValueError naming the known ones otherwise)."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known scenarios: {names()}") from None


def for_robot(robot: str) -> list[ScenarioData]:
    """The scenarios of one robot (by its description's name), in definition order."""
    return [s for s in SCENARIOS.values() if s.robot == robot]


def find(name: str, robot: str) -> ScenarioData:
    """The scenario of `robot` called `name`, by full name ("hk4-adaptive"), short name
    ("adaptive") or alias ("walking"); ValueError naming that robot's scenarios otherwise."""
    mine = for_robot(robot)
    for s in mine:
        if name in (s.name, s.name.removeprefix(f"{robot}-")) or name in s.aliases:
            return s
    other = SCENARIOS.get(name)
    if other is not None:
        raise ValueError(f"scenario {name!r} is for robot {other.robot!r}, not {robot!r}; "
                         f"{robot}'s scenarios: {[s.name for s in mine]}")
    raise ValueError(f"unknown scenario {name!r} for robot {robot!r}; its scenarios: "
                     f"{[s.name for s in mine] or 'none'}")
