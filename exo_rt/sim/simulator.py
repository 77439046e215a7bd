"""Offline simulator: the project's plant physics and the SAME ControlPipeline the daemon calls.

Cycle (the emulator on the CAN bus uses exactly this ordering), k = 0..N−1:
    plant.step(u_applied_prev, dt)      # setpoint held over the period (zero-order hold)
    meas = plant.sense()
    out  = pipeline.step(meas)          # estimator → law → setpoints → limiter
    u_applied_prev = out.u_applied
    trace.record(...)
Load changes of the scenario are applied (Plant.set_load) at the first step with t ≥ t_change.
A run stops early once it is clearly unbounded (non-finite state or a joint 0.5 rad beyond its
range): the rest of the trace would only repeat that.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import sys
import time
from typing import Any, TextIO

import numpy as np

from exo_rt.control.pipeline import ControlPipeline
from exo_rt.sim.scenarios import Scenario
from exo_rt.sim.trace import Trace

_ESCAPE_RAD = 0.5


@dataclass
class RunResult:
    law: str
    trace: Trace
    robot: Any
    wall_seconds: float
    stopped_early: bool
    info_basis: Any = None


def _cond_every(law_name: str) -> int:
    # Lu-Meng reports cond(M̂) itself every step; the LS laws are sampled (a crba + svd each).
    return 0 if law_name == "lu_meng" else 10


def run_law(scenario: Scenario, law_name: str, seconds: float | None = None, seed: int = 0,
            progress: TextIO | None = sys.stderr, compiled_loop: bool = True) -> RunResult:
    """Simulate one law of `scenario` for `seconds` (default the scenario's) and trace it.
    compiled_loop: with a compiled plant and pipeline, run `_loop_compiled` (False: the
    generic `_loop`, its reference)."""
    duration = scenario.seconds if seconds is None else float(seconds)
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"run_law: seconds must be finite and > 0, got {seconds!r}")
    robot = scenario.make_robot()
    plant = scenario.make_plant(robot, seed)
    law = scenario.make_law(law_name, robot)
    pipe = scenario.make_pipeline(robot, law)
    dt = scenario.dt
    n_steps = max(1, int(round(duration / dt)))
    trace = Trace(n_steps, robot.nv, len(robot.link_names), robot.n_load_params)
    plant.reset(0.0)
    pipe.reset()
    u = np.zeros(robot.nv)
    if scenario.warm_start and law_name != "no_control":
        # The robot is worn and holding its posture at t0: start the actuators at the first
        # command instead of zero force (paper section 4.2 initial conditions).
        first = pipe.step(plant.sense())
        if np.all(np.isfinite(first.u_desired)):
            u = np.clip(first.u_desired, -pipe.limiter.limit, pipe.limiter.limit)
        pipe.reset(u)
        plant.actuators.reset(u)
    changes = sorted(scenario.load_changes)
    data = robot.create_data()
    every = _cond_every(law_name)
    lo, hi = robot.joint_limits[:, 0] - _ESCAPE_RAD, robot.joint_limits[:, 1] + _ESCAPE_RAD
    lo_l, hi_l = lo.tolist(), hi.tolist()
    next_report = 1.0
    rec = None
    if compiled_loop and pipe.compiled and plant.compiled:
        from exo_rt.control.compiled import load_kernels
        rec = load_kernels("exo_rt.sim.compiled_trace").CompiledRecorder.build(trace, plant, pipe,
                                                                               lo, hi)
    t0 = time.perf_counter()
    if rec is not None:
        stopped = _loop_compiled(scenario, law_name, plant, pipe, rec, robot, data, u, changes,
                                 n_steps, every, duration, progress)
    else:
        stopped = _loop(scenario, law_name, plant, pipe, trace, robot, data, u, changes,
                        n_steps, every, lo_l, hi_l, duration, progress)
    wall = time.perf_counter() - t0
    basis = None
    adapt = getattr(law, "adaptation", None)
    if adapt is not None and hasattr(adapt, "identified_basis"):
        basis = adapt.identified_basis()
    return RunResult(law_name, trace, robot, wall, stopped, basis)


def _loop(scenario: Scenario, law_name: str, plant: Any, pipe: ControlPipeline, trace: Trace,
          robot: Any, data: Any, u: np.ndarray, changes: list, n_steps: int, every: int,
          lo_l: list[float], hi_l: list[float], duration: float,
          progress: TextIO | None) -> bool:
    """The generic loop (module docstring); True if the run stopped early."""
    dt = scenario.dt
    ci = 0
    next_report = 1.0
    for k in range(n_steps):
        if ci < len(changes) and plant.t + 1e-12 >= changes[ci][0]:
            plant.set_load(changes[ci][1])
            ci += 1
        plant.step(u, dt)
        meas = plant.sense()
        out = pipe.step(meas)
        u = out.u_applied
        truth = plant.truth
        trace.record(truth, meas, out)
        q = truth.q
        if every and k % every == 0:
            trace.cond_M_hat[k] = _cond(robot, data, q, out.control.p_hat)
        # escaped (or NaN: every comparison fails) — a few Python floats beat three reductions
        if not all(a <= x <= b for a, x, b in zip(lo_l, q.tolist(), hi_l)):
            return True
        if progress is not None and plant.t >= next_report:
            progress.write(f"  {scenario.name} {law_name}: t = {plant.t:5.1f} / {duration:.1f} s\n")
            next_report += 1.0
    return False


def _loop_compiled(scenario: Scenario, law_name: str, plant: Any, pipe: ControlPipeline,
                   rec: Any, robot: Any, data: Any, u: np.ndarray, changes: list, n_steps: int,
                   every: int, duration: float, progress: TextIO | None) -> bool:
    """`_loop` for a compiled plant and pipeline: the same calls in the same order, minus the
    per-step Python around them (the engines' steps as bound closures, dt checked once, the
    trace row, limiter flag and escape check in one kernel: compiled_trace; the sensor noise
    drawn in blocks, the sampled cond(M̂) after the loop). Pinned to `_loop` bit for bit by
    tests/test_sim.py."""
    dt = scenario.dt
    plant._check_dt(dt)
    out = pipe.out
    pe, ce = plant._engine, pipe._engine
    # the engines' steps as closures with their lookups bound (pstep(u) is step(u, dt);
    # cstep(t) is step(meas, 1, True) on the plant's measurement object, meas.t = t)
    pstep, cstep = pe.bound_step(dt, out.u_applied), ce.bound_step(pe.read(plant.t))
    trace = rec.trace
    eps_norm, cond_M_hat = trace.eps_norm, trace.cond_M_hat
    ctrl = out.control
    q = plant.truth.q
    samples = _CondSamples(robot, n_steps, every, ctrl.p_hat) if every else None
    add_sample = samples.add if samples is not None else None
    record = _entry_record(rec)
    try:
        code = _run_compiled(plant, pstep, cstep, record, out, u, changes, n_steps, every,
                             eps_norm, cond_M_hat, ctrl, add_sample, q, scenario, law_name,
                             duration, progress)
    finally:
        pstep.release()  # the sensors' Generator as per-period draws leave it
    if samples is not None:
        samples.fill(robot, data, cond_M_hat)
    return bool(code & 2)


def _run_compiled(plant: Any, pstep: Any, cstep: Any, record: Any, out: Any, u: np.ndarray,
                  changes: list, n_steps: int, every: int, eps_norm: np.ndarray,
                  cond_M_hat: np.ndarray, ctrl: Any, add_sample: Any, q: np.ndarray,
                  scenario: Scenario, law_name: str, duration: float,
                  progress: TextIO | None) -> int:
    """The periods of `_loop_compiled`; returns the last trace code (2: escaped)."""
    eps = ctrl.eps
    diag = ctrl.diagnostics
    ci = 0
    n_changes = len(changes)
    t_change = changes[0][0] if changes else math.inf
    next_report = 1.0 if progress is not None else math.inf
    code = 0
    for k in range(n_steps):
        if plant.t + 1e-12 >= t_change:
            plant.set_load(changes[ci][1])
            ci += 1
            t_change = changes[ci][0] if ci < n_changes else math.inf
        pstep(u)
        t = plant.t
        cstep(t)
        u = out.u_applied
        code = record(k, t)
        if eps is not None:
            eps_norm[k] = math.sqrt(_dot(eps, eps))
        if diag:
            cond = diag.get("cond_M_hat")
            if cond is not None:
                cond_M_hat[k] = cond
        if every and k % every == 0:
            add_sample(k, q)
        if code & 2:
            return code
        if t >= next_report:
            progress.write(f"  {scenario.name} {law_name}: t = {t:5.1f} / {duration:.1f} s\n")
            next_report += 1.0
    return code & ~2


def _entry_record(rec: Any) -> Any:
    """rec.record through the trace kernel's native entry (its arguments are the recorder's
    own buffers, checked when it was built)."""
    from exo_rt.control.compiled import entry

    kernel = entry(type(rec).kernel())
    tr = rec.trace
    block, t_col, limited = tr._block, tr.t, tr.limited
    args = (rec.b0, rec.b1, rec.b2, rec.b3, rec.plan, rec.flags, rec.lohi)

    def record(k: int, t: float) -> int:
        code = kernel(block, k, *args)
        t_col[k] = t
        limited[k] = code & 1
        tr.k = k + 1
        return code
    return record


class _CondSamples:
    """cond(M(q, p̂)) of the sampled steps (`_cond`), computed after the loop: the loop keeps
    copies of q and p̂; `fill` builds the mass matrices as `_cond` does (RobotModel.mass_matrices)
    and takes every finite one's singular values in one call of the SVD gufunc, which hands
    each matrix to the same LAPACK routine as the per-step call (bit for bit: tests/test_sim.py
    pins the compiled loop's trace to the generic loop's)."""

    def __init__(self, robot: Any, n_steps: int, every: int, p_hat: np.ndarray | None) -> None:
        size = (n_steps + every - 1) // every
        self.k = np.zeros(size, dtype=np.int64)
        self.Q = np.zeros((size, robot.nv))
        self.count = 0
        # _cond's choice of p: none without a load, p̂ when the law has one, else p_true
        self.p_hat = p_hat if robot.n_load_params else None
        self.P = None
        if robot.n_load_params:
            self.P = np.zeros((size, robot.n_load_params))
            if p_hat is None:
                self.P[:] = robot.p_true

    def add(self, k: int, q: np.ndarray) -> None:
        i = self.count
        self.k[i] = k
        self.Q[i] = q
        if self.p_hat is not None:
            self.P[i] = self.p_hat
        self.count = i + 1

    def fill(self, robot: Any, data: Any, cond: np.ndarray) -> None:
        c = self.count
        if c == 0:
            return
        ks, Q = self.k[:c], self.Q[:c]
        P = None if self.P is None else self.P[:c]
        n = robot.nv
        Ms = np.zeros((c, n, n))
        ok = robot.mass_matrices(data, Q, P, Ms)
        finite = ok & np.isfinite(Ms).all(axis=(1, 2))
        sv = None
        if n > 1 and _raw_svd is not None and finite.any():
            with np.errstate(all="ignore"):
                sv = _raw_svd(Ms[finite], signature="d->d")
        j = 0
        for i in range(c):
            k = int(ks[i])
            if not ok[i]:
                cond[k] = math.inf
                continue
            if sv is not None and finite[i]:
                s_max, s_min = float(sv[j, 0]), float(sv[j, -1])
                j += 1
                if math.isfinite(s_max) and math.isfinite(s_min) and s_min > 0.0:
                    cond[k] = s_max / s_min
                    continue
            cond[k] = _cond_of(Ms[i])


_dot = getattr(np.dot, "_implementation", np.dot)


def _cond(robot: Any, data: Any, q: np.ndarray, p_hat: np.ndarray | None) -> float:
    if robot.n_load_params == 0:
        p = None
    elif p_hat is None:
        p = robot.p_true
    else:
        p = p_hat
    if p is not None and not np.all(np.isfinite(p)):
        return float("inf")
    try:
        M = robot.mass_matrix(data, q, p)
    except ValueError:
        return float("inf")
    return _cond_of(M)


_raw_svd = getattr(getattr(np.linalg, "_umath_linalg", None), "svd", None)


def _cond_of(M: np.ndarray) -> float:
    """float(np.linalg.cond(M)) (2-norm): s_max / s_min of the same singular values, from the
    gufunc without np.linalg's wrapper when M is finite and the result plain; else numpy.
    1 x 1 (the 1-DOF plant): |m| / |m| is exactly 1 for a finite non-zero m."""
    if M.shape == (1, 1):
        m = float(M[0, 0])
        if math.isfinite(m) and m != 0.0:
            return 1.0
    if _raw_svd is not None and np.isfinite(M).all():
        with np.errstate(all="ignore"):
            sv = _raw_svd(M, signature="d->d")
        s_max, s_min = float(sv[0]), float(sv[-1])
        if math.isfinite(s_max) and math.isfinite(s_min) and s_min > 0.0:
            return s_max / s_min
    return float(np.linalg.cond(M))
