"""Batch API of the offline simulator: many runs over users, loads, gait, seeds and controller
settings, on all cores through a process pool. The base the sweep engine (`exo_rt.sweep`) calls.

One run (`RunSpec`) is one offline scenario (`exo_rt.sim.scenarios`: robot, plant, sensors,
walking) under one `Case` (user, load with an optional change, gait speed, seed) with one
controller, simulated by `exo_rt.sim.simulator.run_law` and scored by `exo_rt.sim.metrics.compute`
(metrics.json's numbers), flattened to one row of named numbers (`flat_metrics`).

The controller comes from a complete daemon config (`RunSpec.config`, a TOML document): it is
validated by the daemon's own parser (`exo_rt.loop.config.parse_config`, so a value the daemon
refuses is refused here with the same key) and built exactly as the daemon builds it
(`pipeline_from_config`: `make_law` with the config's law, impedance, adaptation and p,
`ControlPipeline` with its estimator, limiter and user-motion filter, `check_inputs=False` as in
the daemon). Without a config the scenario's own controller runs (`RunSpec.controller` overrides
its make_law settings); the 1-DOF model has no daemon config yet.

How a case enters the plant (physical reasons: exo_rt.model.anthropometry, docs/sweep.md):
- user (height H, mass m): the stride period T = T_ref √(H/1.75 m) (Froude similarity), every
  cuff's stiffness and damping × (H/1.75 m)² (strap lever arm), and the user's own segment
  inertias (Winter, scaled) give the unassisted joint torques τ_u = M_u(q0) q̈0 + h_u(q0, q̇0)
  of the reference run, against which `effort_ratio` compares the interface torque B f;
- load: the true p = [m_l, j_l, h_g m_l, h_g² m_l] (PlantConfig.p_true) and a change
  (Plant.set_load at `change_at`); the controller's p̂(0) stays the config's;
- gait speed: GaitReference.speed_scale (stride frequency × speed, amplitudes kept);
- seed: the sensor noise.

The no-control reference of a case (`reference_spec`: τ = 0, no warm start, as
exo7-no-control) gives `interface_ratio.<link>` = interface RMS / the reference's.
"""

from __future__ import annotations

import math
import os
import socket
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from exo_rt.model.anthropometry import User
from exo_rt.sim.scenarios import Scenario, get as get_scenario

__all__ = ["LoadCase", "Case", "RunSpec", "RunOutcome", "BatchError", "load_p", "run",
           "run_many", "reference_spec", "flat_metrics", "pipeline_from_config", "parse_daemon_config",
           "trial_scenario", "default_workers"]

#: The gait reference of the walking scenarios is sized for this wearer (GaitReference default).
REFERENCE_STRIDE_PERIOD_S = 1.1


class BatchError(ValueError):
    """A run specification the simulator cannot run (names the field)."""


def load_p(mass: float, inertia: float, cog_height: float) -> tuple[float, float, float, float]:
    """p = [m_l, j_l, h_g m_l, h_g² m_l] of a rigid load (paper section 3; exo_rt.model.LoadSpec)."""
    return (float(mass), float(inertia), float(cog_height * mass), float(cog_height ** 2 * mass))


@dataclass(frozen=True)
class LoadCase:
    """The true load p (4,) and optionally the load after a change at `change_at` seconds."""

    name: str
    p: tuple[float, ...]
    change_at: float | None = None
    change_p: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if (self.change_at is None) != (self.change_p is None):
            raise BatchError(f"load {self.name!r}: change_at and change_p go together")
        if self.change_at is not None and not (math.isfinite(self.change_at) and self.change_at > 0):
            raise BatchError(f"load {self.name!r}: change_at must be > 0 s, got {self.change_at!r}")


@dataclass(frozen=True)
class Case:
    """The conditions of one run: who wears the robot, what it carries, how fast, which noise."""

    user: User | None = None
    load: LoadCase | None = None
    speed_scale: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed_scale) and 0.3 <= self.speed_scale <= 3.0):
            raise BatchError(f"case: speed_scale must be in [0.3, 3], got {self.speed_scale!r}")

    @property
    def user_name(self) -> str:
        return self.user.name if self.user is not None else "reference"

    @property
    def load_name(self) -> str:
        return self.load.name if self.load is not None else "scenario"

    @property
    def key(self) -> str:
        """Identifies the case (same key = same plant, user motion and noise)."""
        return f"{self.user_name}|{self.load_name}|{self.speed_scale:g}|{self.seed}"


@dataclass(frozen=True)
class RunSpec:
    """One offline run (module docstring). config: a complete daemon config as a TOML document
    (its relative paths resolve against config_dir); law: run this law instead of the config's
    (e.g. "no_control"); controller: make_law settings over the scenario's own when config is
    None; reference: the flat metrics of the case's no-control run (adds the ratios); tag: the
    caller's id, returned unchanged."""

    scenario: str
    case: Case = field(default_factory=Case)
    config: Mapping[str, Any] | None = None
    config_dir: str | None = None
    law: str | None = None
    seconds: float | None = None
    settle_seconds: float = 1.0
    controller: Mapping[str, Any] | None = None
    warm_start: bool | None = None
    reference: Mapping[str, Any] | None = None
    tag: Any = None


@dataclass
class RunOutcome:
    """What one run gave: flat metrics (`flat_metrics`), the metrics.json entry (doc), the wall
    time of the simulation and of the whole run, where it ran; error instead of metrics when the
    run could not be built or failed (the batch goes on)."""

    tag: Any
    case: Case
    law: str
    metrics: dict[str, Any]
    doc: dict[str, Any] | None
    wall_seconds: float
    sim_wall_seconds: float
    host: str
    pid: int
    error: str | None = None


# ---- building one run -------------------------------------------------------------------------

def pipeline_from_config(cfg: Any, robot: Any, law_name: str | None = None) -> Any:
    """The ControlPipeline the daemon builds from a DaemonConfig (exo_rt.loop.daemon.Daemon):
    same law, settings, estimator, limiter and user-motion filter; tests pin the two together."""
    from exo_rt.control import make_law
    from exo_rt.control.pipeline import ControlPipeline

    c = cfg.controller
    law = make_law(law_name or c.law, robot, 1.0 / cfg.loop.rate_hz,
                   impedance=dict(c.impedance) or None, adaptation=dict(c.adaptation) or None,
                   p=c.p, check_inputs=False)
    return ControlPipeline(robot, law, cfg.estimation, cfg.limits, cfg.user_motion)


_ROBOTS: dict[str, Any] = {}
_CONFIGS: dict[str, Any] = {}
_CONTROL_SECTIONS = ("controller", "estimation", "limits")


@dataclass(frozen=True)
class _Scenario(Scenario):
    """A scenario whose robot model is loaded once per process (RobotModel is immutable)."""

    def make_robot(self) -> Any:
        robot = _ROBOTS.get(self.robot)
        if robot is None:
            robot = _ROBOTS[self.robot] = Scenario.make_robot(self)
        return robot


@dataclass(frozen=True)
class _ConfiguredScenario(_Scenario):
    """A scenario whose controller is a daemon config's (the lines of pipeline_from_config)."""

    daemon: Any = None

    def make_law(self, law: str, robot: Any) -> Any:
        c = self.daemon.controller
        from exo_rt.control import make_law
        return make_law(law, robot, self.dt, impedance=dict(c.impedance) or None,
                        adaptation=dict(c.adaptation) or None, p=c.p, check_inputs=False)

    def make_pipeline(self, robot: Any, law: Any) -> Any:
        from exo_rt.control.pipeline import ControlPipeline
        d = self.daemon
        return ControlPipeline(robot, law, d.estimation, d.limits, d.user_motion)


def parse_daemon_config(doc: Mapping[str, Any], base: str | Path | None) -> Any:
    """The DaemonConfig of a complete config document, checked by the daemon's own parser (errors
    name the key). Per process, everything but [controller], [estimation] and [limits] is
    parsed once (DBCs, buses); those three are checked for every document."""
    import json

    from exo_rt.loop.config import parse_config, parse_control_sections

    where = Path(base or ".").resolve()
    rest = {k: v for k, v in doc.items() if k not in _CONTROL_SECTIONS}
    key = f"{where}\n{json.dumps(rest, sort_keys=True, default=str)}"
    cfg = _CONFIGS.get(key)
    if cfg is None:
        cfg = _CONFIGS[key] = parse_config(doc, where, where / "<sweep trial>")
        return cfg
    robot = _ROBOTS.get(cfg.model)
    if robot is None:
        from exo_rt.model import load_exo7
        robot = _ROBOTS[cfg.model] = load_exo7()
    c, e, um, lim = parse_control_sections(doc, robot, cfg.loop.rate_hz)
    return replace(cfg, controller=c, estimation=e, user_motion=um, limits=lim)


def _gait(profile: Any, user: User | None, speed: float, where: str) -> Any:
    from plant_emulator.physics.gait import GaitReference

    if user is None and speed == 1.0:
        return profile
    if not isinstance(profile, GaitReference):
        raise BatchError(f"{where}: users and gait speed apply to walking scenarios; this one's "
                         f"user follows a {type(profile).__name__}")
    period = profile.stride_period if user is None else user.stride_period(profile.stride_period)
    return GaitReference(stride_period=period, speed_scale=profile.speed_scale * speed,
                         torso_lean_deg=math.degrees(profile.torso_lean),
                         torso_swing_deg=math.degrees(profile.torso_swing), phase0=profile.phase0,
                         sign=profile.sign)


def trial_scenario(spec: RunSpec) -> tuple[Scenario, str]:
    """The scenario of a run spec with the case applied, and the law it runs."""
    from plant_emulator.physics.cuffs import CuffConfig, default_cuffs
    from plant_emulator.physics.gait import GaitReference, SinusoidPath

    base = get_scenario(spec.scenario)
    where = f"run {spec.case.key}"
    plant = dict(base.plant)
    case = spec.case
    # The scenario's own factories run here, once, so the case can change what they built.
    profile = plant.get("profile")
    profile = profile() if callable(profile) else profile
    robot_n = 1 if base.robot == "onedof" else 7
    if profile is None:
        profile = GaitReference() if robot_n == 7 else SinusoidPath()
    plant["profile"] = _gait(profile, case.user, case.speed_scale, where)
    if case.user is not None:
        cuffs = plant.get("cuffs")
        cuffs = cuffs() if callable(cuffs) else cuffs
        cuffs = cuffs if cuffs is not None else default_cuffs(robot_n)
        s = case.user.cuff_scale
        plant["cuffs"] = CuffConfig(tuple(k * s for k in cuffs.k), tuple(c * s for c in cuffs.c))
    changes = base.load_changes
    if case.load is not None:
        plant["p_true"] = tuple(case.load.p)
        changes = (((case.load.change_at, tuple(case.load.change_p)),)
                   if case.load.change_at is not None else ())
    laws = base.laws
    fields: dict[str, Any] = dict(plant=plant, load_changes=changes)
    if spec.warm_start is not None:
        fields["warm_start"] = spec.warm_start
    if spec.config is not None:
        cfg = parse_daemon_config(spec.config, spec.config_dir)
        law = spec.law or cfg.controller.law
        merged = {**_scenario_fields(base), **fields, "dt": 1.0 / cfg.loop.rate_hz,
                  "laws": tuple(dict.fromkeys((*laws, law)))}
        sc: Scenario = _ConfiguredScenario(**merged, daemon=cfg)
        robot = sc.make_robot()
        if robot.name != cfg.model:
            raise BatchError(f"{where}: scenario {base.name!r} simulates {robot.name}, the daemon "
                             f"config controls {cfg.model}")
        return sc, law
    law = spec.law or laws[0]
    common = dict(base.common_settings)
    for k, v in (spec.controller or {}).items():
        if isinstance(v, Mapping) and isinstance(common.get(k), Mapping):
            common[k] = {**common[k], **v}
        else:
            common[k] = v
    merged = {**_scenario_fields(base), **fields, "common_settings": common,
              "laws": tuple(dict.fromkeys((*laws, law)))}
    sc = _Scenario(**merged)
    return sc, law


def _scenario_fields(sc: Scenario) -> dict[str, Any]:
    return {f: getattr(sc, f) for f in Scenario.__dataclass_fields__}


def reference_spec(spec: RunSpec) -> RunSpec:
    """The no-control run of the same case (τ = 0, the robot dragged from rest, exo7-no-control)."""
    return replace(spec, law="no_control", warm_start=False, reference=None,
                   tag=("reference", spec.case.key))


# ---- metrics ---------------------------------------------------------------------------------

def _num(x: Any) -> float:
    if x is None or isinstance(x, bool):
        return float("nan") if x is None else float(x)
    try:
        v = float(x)
    except (TypeError, ValueError):
        return float("nan")
    return v


def _max(values: Iterable[Any]) -> float:
    vals = [_num(v) for v in values]
    if not vals:
        return float("nan")
    if any(math.isnan(v) for v in vals):
        return float("nan")
    return max(vals)


def flat_metrics(doc: Mapping[str, Any], robot: Any, reference: Mapping[str, Any] | None = None,
                 effort: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """One row of named numbers from a metrics.json entry (exo_rt.sim.metrics.compute).

    Per joint/link/actuator values are `<metric>.<name>`, their maximum `<metric>_max`; ratios to
    the case's no-control reference (`interface_ratio`) and to the user's unassisted joint
    torque (`effort_ratio`) when given. A missing value (an unstable run's) is NaN."""
    row: dict[str, Any] = {"stable": bool(doc["stable"]), "stopped_early": bool(doc["stopped_early"]),
                           "seconds_simulated": _num(doc["seconds_simulated"]),
                           "blow_up_seconds": _num(doc.get("blow_up_seconds"))}
    links, joints = doc["links"], doc["joints"]
    for key, names, vals in (("interface_rms", links, doc["interface_moment_rms"]),
                             ("interface_peak", links, doc["interface_moment_peak"]),
                             ("tracking_rms", joints, doc["tracking_rms_deg"]),
                             ("tracking_peak", joints, doc["tracking_peak_deg"]),
                             ("user_deviation_rms", joints, doc["user_deviation_rms_deg"])):
        for n, v in zip(names, vals):
            row[f"{key}.{n}"] = _num(v)
        row[f"{key}_max"] = _max(vals)
    limits = [a.limit for a in robot.actuators]
    ratios = [_num(p) / lim for p, lim in zip(doc["actuator_peak"], limits)]
    desired = [_num(p) / lim for p, lim in zip(doc["actuator_desired_peak"], limits)]
    for a, r, d in zip(doc["actuators"], ratios, desired):
        row[f"actuator_peak_ratio.{a}"] = r
        row[f"actuator_desired_ratio.{a}"] = d
    row["actuator_peak_ratio_max"] = _max(ratios)
    row["actuator_desired_ratio_max"] = _max(desired)
    row["limited_fraction"] = _num(doc["limited_fraction"])
    ident = doc.get("identified") or []
    errs = []
    for x in ident:
        e = _num(x["rel_error"])
        row[f"ident_error.{x['combination']}"] = e
        errs.append(e)
    row["ident_error_max"] = _max(errs) if ident else float("nan")
    if "reconverge_seconds" in doc:
        row["reconverge_seconds"] = _num(doc["reconverge_seconds"])
    cond = doc.get("cond_M_hat") or {}
    row["cond_M_hat_max"] = _num(cond.get("max"))
    if reference is not None:
        rr = []
        for n in links:
            ref = _num(reference.get(f"interface_rms.{n}"))
            r = row[f"interface_rms.{n}"] / ref if ref > 0 else float("nan")
            row[f"interface_ratio.{n}"] = r
            rr.append(r)
        row["interface_ratio_max"] = _max(rr)
    if effort is not None:
        er = []
        for n in joints:
            base = _num(effort.get(f"user_torque_rms.{n}"))
            mine = _num(effort.get(f"interface_torque_rms.{n}"))
            r = mine / base if base > 0 else float("nan")
            row[f"effort_ratio.{n}"] = r
            er.append(r)
        row["effort_ratio_max"] = _max(er)
    return row


def _user_model(robot: Any, user: User | None) -> Any:
    """The wearer's Pinocchio model on the robot's tree (Winter, scaled), or None."""
    if robot.name != "exo7":
        return None
    from exo_rt.model import load_exo7_user
    from exo_rt.model.anthropometry import scale_model

    ref = load_exo7_user().model
    return ref if user is None else scale_model(ref, user.height, user.mass)


def _effort(trace: Any, robot: Any, profile: Any, user: User | None, settle: float,
            with_user_torque: bool) -> dict[str, float]:
    """RMS over t ≥ settle of the interface torque B f per joint and, for the reference run, of
    the user's unassisted joint torque τ_u = RNEA_user(q0, q̇0, q̈0) (module docstring)."""
    import pinocchio as pin

    t = trace.view("t")
    k0 = int(np.searchsorted(t, settle)) if t.size and t[-1] > settle else 0
    out: dict[str, float] = {}
    f = trace.view("f_true")[k0:]
    if not len(f):
        return out
    data = robot.create_data()
    B = np.array(robot.cuff_map(data, trace.q[max(k0, 0)]))
    if not robot.cuff_map_is_constant:
        return out  # B(q) per sample is not needed by any shipped robot
    with np.errstate(invalid="ignore", over="ignore"):
        bf = np.sqrt(np.mean((f @ B.T) ** 2, axis=0))
    for n, v in zip(robot.joint_names, bf):
        out[f"interface_torque_rms.{n}"] = float(v)
    if with_user_torque:
        model = _user_model(robot, user)
        if model is not None and hasattr(profile, "evaluate_many"):
            Q, V, A = profile.evaluate_many(t[k0:])
            d = model.createData()
            tau = np.array([pin.rnea(model, d, Q[i], V[i], A[i]) for i in range(0, len(Q), 5)])
            for n, v in zip(robot.joint_names, np.sqrt(np.mean(tau ** 2, axis=0))):
                out[f"user_torque_rms.{n}"] = float(v)
    return out


def run(spec: RunSpec) -> RunOutcome:
    """One run (module docstring). Never raises for a failing run: the error is in the outcome."""
    from exo_rt.sim import metrics
    from exo_rt.sim.simulator import run_law

    t0 = time.perf_counter()
    host, pid = socket.gethostname(), os.getpid()
    law = spec.law or "?"
    try:
        sc, law = trial_scenario(spec)
        r = run_law(sc, law, spec.seconds, spec.case.seed, progress=None)
        t_change = sc.load_changes[0][0] if sc.load_changes else None
        doc = metrics.compute(r.trace, r.robot, law, stopped_early=r.stopped_early,
                              settle_seconds=spec.settle_seconds, load_change_t=t_change)
        doc["wall_seconds"] = r.wall_seconds
        is_ref = law == "no_control"
        profile = sc.plant["profile"]
        effort = _effort(r.trace, r.robot, profile, spec.case.user, spec.settle_seconds, is_ref)
        if spec.reference is not None:
            effort = {**{k: v for k, v in spec.reference.items() if k.startswith("user_torque_rms.")},
                      **effort}
        row = flat_metrics(doc, r.robot, spec.reference, effort if spec.reference is not None else None)
        row.update(effort)
        return RunOutcome(spec.tag, spec.case, law, row, doc, time.perf_counter() - t0,
                          r.wall_seconds, host, pid)
    except Exception as exc:  # noqa: BLE001 - a batch reports failing runs, it does not stop
        return RunOutcome(spec.tag, spec.case, law, {}, None, time.perf_counter() - t0, 0.0, host,
                          pid, f"{type(exc).__name__}: {exc}")


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def run_many(specs: Sequence[RunSpec], workers: int | None = None,
             on_done: Callable[[RunOutcome], None] | None = None,
             with_reference: bool = False) -> list[RunOutcome]:
    """Every spec, in order of `specs`, on `workers` processes (default all cores; 1: in this
    process, no pool). with_reference: first the no-control run of every distinct case, then
    the specs with their reference set (interface_ratio, effort_ratio). on_done is called in this
    process as each run finishes."""
    specs = list(specs)
    if with_reference:
        refs: dict[str, RunSpec] = {}
        for s in specs:
            refs.setdefault(s.case.key, reference_spec(s))
        ref_out = {o.case.key: o for o in _map(list(refs.values()), workers, on_done)}
        bad = [o for o in ref_out.values() if o.error]
        if bad:
            raise BatchError(f"reference run of case {bad[0].case.key} failed: {bad[0].error}")
        specs = [replace(s, reference=ref_out[s.case.key].metrics) for s in specs]
    return _map(specs, workers, on_done)


def _map(specs: list[RunSpec], workers: int | None, on_done: Callable[[RunOutcome], None] | None) -> list[RunOutcome]:
    n = default_workers() if workers is None else int(workers)
    if n < 1:
        raise BatchError(f"workers must be >= 1, got {workers!r}")
    out: list[RunOutcome | None] = [None] * len(specs)
    if n == 1 or len(specs) <= 1:
        for i, s in enumerate(specs):
            out[i] = run(s)
            if on_done is not None:
                on_done(out[i])
        return out  # type: ignore[return-value]
    import multiprocessing as mp

    # forkserver: the workers start from a clean interpreter (no threads of the caller's, e.g. a
    # Ray driver's, inherited half-way) and import the simulator once each.
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["exo_rt.sim.batch"])
    with ProcessPoolExecutor(max_workers=min(n, len(specs)), mp_context=ctx) as pool:
        futs = {pool.submit(run, s): i for i, s in enumerate(specs)}
        for fut in as_completed(futs):
            i = futs[fut]
            out[i] = fut.result()
            if on_done is not None:
                on_done(out[i])
    return out  # type: ignore[return-value]
