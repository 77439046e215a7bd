"""The plant: the true robot with its true load, driven by actuators and by the user via cuffs.

Equation of motion (paper eqs. 6, 11; NOTES.md sign):

    M(q, p_true) q̈ + h(q, q̇, p_true) = τ_act + B f + τ_stop − τ_passive

solved for q̈ by Pinocchio's ABA on `robot.true_model(p_true)`. τ_passive = K q + C q̇ is the
model's passive spring/damper (the 1-DOF mass-spring-damper of section 2.2; zero for exo7),
τ_stop a one-sided stiff spring-damper at each joint position limit, f the cuff moments
(`cuffs.py`) and τ_act the actuators' delivered torque (`actuator_dynamics.py`).

Integration: fixed-step semi-implicit (symplectic) Euler, `substeps` per control period
(default 5 per 1 ms, h = 0.2 ms): v⁺ = v + h q̈(q, v), q⁺ = q + h v⁺. Chosen over RK4 because
(i) it costs one ABA per substep instead of four, (ii) it is symplectic: for the undamped
conservative part the energy error stays bounded (O(h), oscillating) instead of drifting, and
(iii) its stability limit ω h < 2 is far from the stiffest mode here: the foot cuff at
≈ 140 rad/s (ω h ≈ 0.03) and the end-stops engaged at ≈ 1200 rad/s (ω h ≈ 0.24); the tests
compute the spectral radius of the linearised substep map to check it.

Within a control period the setpoints are held (zero-order hold), the user's motion is
evaluated at every substep (one vectorised call per period), and the cylinders' moment arms
r(q) are evaluated once at the start of the period: over 1 ms at 3 rad/s the joint moves
3 mrad, which changes r by less than 0.3 % (|dr/dq| < 0.1 m/rad, r > 0.027 m) and saves
four geometry evaluations per period.

Pure: no I/O, no clocks, no threads; deterministic given the seed (only the sensors draw).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from exo_rt.model import RobotModel

from .actuator_dynamics import ActuatorDynamics
from .cuffs import CuffConfig, robot_cuffs
from .gait import GaitReference, Profile, SinusoidPath
from .sensors import Measurement, SensorConfig, SensorModel

FloatArray = NDArray[np.float64]

__all__ = ["PlantConfig", "PlantState", "Plant"]


@dataclass(frozen=True)
class PlantConfig:
    """Everything that defines one emulated plant (immutable; build a new one to change).

    p_true: the true load [m_l, j_l, h_g m_l, h_g² m_l] (None: `robot.p_true`).
    cuffs: per-link cuff k, c (None: the robot description's, `cuffs.robot_cuffs`).
    sensors: `SensorConfig` (default realistic; `SensorConfig.ideal()` for exact tests).
    substeps: integration substeps per `step` (default 5; h = dt / substeps).
    profile: the user's motion (None: `GaitReference.for_robot(robot)` for a robot whose
      description names gait sources, `SinusoidPath()` for a 1-joint robot without).
    q_init, v_init: initial robot state (None: on the user's motion, the paper's "desired
      position and velocity").
    joint_limits: (n, 2) [lower, upper] in q (None: `robot.joint_limits`, from the URDF).
    end_stop_stiffness: Nm/rad (N/m) of the limit springs; 2e4 keeps the penetration under
      the largest actuator torque (300 Nm torso motor) below 1 deg.
    end_stop_damping_ratio: ζ of the limit spring against the joint's own inertia M_ii.
    """

    p_true: tuple[float, ...] | None = None
    cuffs: CuffConfig | None = None
    sensors: SensorConfig = field(default_factory=SensorConfig)
    substeps: int = 5
    profile: Profile | None = None
    q_init: tuple[float, ...] | None = None
    v_init: tuple[float, ...] | None = None
    joint_limits: tuple[tuple[float, float], ...] | None = None
    end_stop_stiffness: float = 2.0e4
    end_stop_damping_ratio: float = 0.7

    def __post_init__(self) -> None:
        if not (isinstance(self.substeps, int) and not isinstance(self.substeps, bool) and 1 <= self.substeps <= 1000):
            raise ValueError(f"PlantConfig.substeps must be an int in [1, 1000], got {self.substeps!r}")
        for name in ("end_stop_stiffness", "end_stop_damping_ratio"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0.0):
                raise ValueError(f"PlantConfig.{name} must be a finite number >= 0, got {val!r}")
        if not isinstance(self.sensors, SensorConfig):
            raise ValueError(f"PlantConfig.sensors must be a SensorConfig, got {type(self.sensors).__name__}")
        if self.cuffs is not None and not isinstance(self.cuffs, CuffConfig):
            raise ValueError(f"PlantConfig.cuffs must be a CuffConfig or None, got {type(self.cuffs).__name__}")

    def with_(self, **changes: object) -> "PlantConfig":
        """A copy with some fields changed (dataclasses.replace)."""
        return replace(self, **changes)  # type: ignore[arg-type]


@dataclass
class PlantState:
    """The plant's truth after the last step. Arrays are read-only views of the plant's
    buffers, overwritten by the next step: `copy()` to keep them.

    a: q̈ of the last substep. q_user, v_user, a_user: the user's motion in joint coordinates.
    f_true: cuff moments (m,) the user applies to the robot. tau_act: actuators' joint torque.
    actuator_output: delivered force/torque per actuator (N or Nm). u_applied: the clamped,
    held setpoints. p: the true load.
    """

    t: float
    q: FloatArray
    v: FloatArray
    a: FloatArray
    q_user: FloatArray
    v_user: FloatArray
    a_user: FloatArray
    f_true: FloatArray
    tau_act: FloatArray
    actuator_output: FloatArray
    u_applied: FloatArray
    p: FloatArray

    def copy(self) -> "PlantState":
        return PlantState(
            self.t, *(np.array(getattr(self, k)) for k in (
                "q", "v", "a", "q_user", "v_user", "a_user", "f_true", "tau_act", "actuator_output", "u_applied", "p"
            ))
        )


def _readonly(x: FloatArray) -> FloatArray:
    view = x.view()
    view.flags.writeable = False
    return view


def _vector(x: Sequence[float] | FloatArray, n: int, what: str) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"Plant: {what} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"Plant: {what} must be finite, got {arr}")
    return arr


class Plant:
    """The emulated exoskeleton + user (module docstring). `robot` is the KNOWN robot model;
    the plant's truth uses `robot.true_model(p_true)`."""

    def __init__(self, robot: RobotModel, config: PlantConfig | None = None, seed: int = 0,
                 compiled: bool | None = None) -> None:
        cfg = config if config is not None else PlantConfig()
        self.robot = robot
        self.config = cfg
        n = robot.nv
        m = len(robot.link_names)
        self.n, self.m = n, m
        self._where = f"Plant({robot.name})"

        self._profile: Profile = cfg.profile if cfg.profile is not None else self._default_profile(robot)
        if self._profile.n != n:
            raise ValueError(f"{self._where}: profile has {self._profile.n} joints, the robot has {n}")
        cuffs = cfg.cuffs if cfg.cuffs is not None else robot_cuffs(robot)
        cuffs.check_links(robot.link_names)
        self.cuffs = cuffs
        self._k = np.array(cuffs.k)
        self._c = np.array(cuffs.c)

        self._mdata = robot.create_data()
        self._B, self._A = self._constant_cuff_map()
        # f = k⊙(A q0 − A q) + c⊙(A q̇0 − A q̇): the robot part as two matrices, once.
        self._KA = self._k[:, None] * self._A
        self._CA = self._c[:, None] * self._A
        # In joint space B f = B FU − (B K A) q − (B C A) q̇, FU the user's part (per substep).
        self._BKA = self._B @ self._KA
        self._BCA = self._B @ self._CA

        limits = np.asarray(cfg.joint_limits if cfg.joint_limits is not None else robot.joint_limits, dtype=np.float64)
        if limits.shape != (n, 2) or np.any(np.isnan(limits)) or np.any(limits[:, 0] >= limits[:, 1]):
            raise ValueError(f"{self._where}: joint_limits must be (n, 2) with lower < upper, got {limits}")
        self._lo = limits[:, 0].copy()
        self._hi = limits[:, 1].copy()
        self._k_stop = float(cfg.end_stop_stiffness)
        self._c_stop = np.zeros(n)

        self._q_init = None if cfg.q_init is None else _vector(cfg.q_init, n, "PlantConfig.q_init")
        self._v_init = None if cfg.v_init is None else _vector(cfg.v_init, n, "PlantConfig.v_init")
        self._has_passive = bool(np.any(robot.passive_stiffness) or np.any(robot.passive_damping))

        self.actuators = ActuatorDynamics(robot.actuators)
        self.sensors = SensorModel(n, m, cfg.sensors, np.random.default_rng(seed))

        # State and per-step workspace, all preallocated.
        self.t = 0.0
        self._q = np.zeros(n)
        self._v = np.zeros(n)
        self._a = np.zeros(n)
        # The user's motion [q0 | q̇0 | q̈0] adjacent, like the rows of the per-substep array,
        # so the end-of-period sample is one copy.
        self._qva0 = np.zeros(3 * n)
        self._q0, self._v0, self._a0 = self._qva0[:n], self._qva0[n:2 * n], self._qva0[2 * n:]
        self._f = np.zeros(m)
        self._tau_act = np.zeros(n)
        self._tau = np.zeros(n)
        self._tau_hold = np.zeros(n)
        self._stop = np.zeros(n)
        self._pen = np.zeros(n)
        self._tmp_n = np.zeros(n)
        self._tmp_m = np.zeros(m)
        self._passive = np.zeros(n)
        self._alloc_substeps(cfg.substeps)

        self._p = np.zeros(robot.n_load_params)
        self._model: pin.Model
        self._data: pin.Data
        p0 = robot.p_true if cfg.p_true is None else cfg.p_true
        self.set_load(p0)

        self._engine = None
        if compiled is not False:
            from exo_rt.control.compiled import enabled
            if compiled or enabled():
                if self.m != self.n:
                    if compiled:
                        raise ValueError(f"{self._where}: the compiled plant needs m = n cuffs")
                else:
                    from .compiled_plant import PlantEngine
                    self._engine = PlantEngine(self)
        ro = _readonly
        self._views = tuple(ro(x) for x in (
            self._q, self._v, self._a, self._q0, self._v0, self._a0, self._f, self._tau_act,
            self.actuators.y, self.actuators.u, self._p))
        self._reset_done = False

    @property
    def compiled(self) -> bool:
        """Whether `step` runs the numba kernels (plant_emulator.physics.compiled_kernels)."""
        return self._engine is not None

    # -- construction helpers ---------------------------------------------------------------
    @staticmethod
    def _default_profile(robot: RobotModel) -> Profile:
        desc = robot.description
        if desc is not None and getattr(desc, "has_gait", False):
            return GaitReference.for_robot(robot)
        if robot.nv == 1:
            return SinusoidPath()
        raise ValueError(f"Plant({robot.name}): no default user profile (the robot's description names no "
                         "gait sources): give PlantConfig.profile")

    def _constant_cuff_map(self) -> tuple[FloatArray, FloatArray]:
        """B, and A = Bᵀ; absolute link angles θ = A q need B independent of q (planar chain)."""
        B0 = self.robot.cuff_map(self._mdata, np.zeros(self.n)).copy()
        q_test = np.linspace(-0.4, 0.6, self.n)
        B1 = self.robot.cuff_map(self._mdata, q_test)
        if not np.allclose(B0, B1, atol=1e-12):
            raise ValueError(
                f"{self._where}: the cuff map B(q) changes with q; the plant's cuffs act in absolute "
                "link angles θ = Bᵀ q and need a planar chain with parallel axes"
            )
        return B0, np.ascontiguousarray(B0.T)

    def _alloc_substeps(self, S: int) -> None:
        self._S = S
        self._steps = np.arange(S + 1, dtype=np.float64)
        self._times = np.zeros(S + 1)
        n = self.n
        # [q0 | q̇0 | q̈0] per substep time in one array: a profile with `evaluate_stacked`
        # writes it in one go; Q0, V0, A0 are views of it.
        self._QVA = np.zeros((S + 1, 3 * n))
        self._Q0, self._V0, self._A0 = self._QVA[:, :n], self._QVA[:, n:2 * n], self._QVA[:, 2 * n:]
        self._stacked = getattr(self._profile, "evaluate_stacked", None)
        self._FU = np.zeros((S + 1, self.m))
        self._FUc = np.zeros((S + 1, self.m))
        self._BF = np.zeros((S + 1, self.n))  # B FU + τ_act per substep
        self._Y = np.zeros((S, self.n))
        self._BF_rows = tuple(self._BF[s] for s in range(S + 1))

    # -- public API -------------------------------------------------------------------------------
    def set_load(self, p: Sequence[float] | FloatArray | None) -> None:
        """Change the true load (e.g. a backpack picked up mid-run); the state is kept."""
        if self.robot.n_load_params == 0:
            if p is not None and np.size(p) != 0:
                raise ValueError(f"{self._where}: the robot has no load; p must be None or empty, got {p!r}")
            pt = None
        else:
            pt = _vector(p if p is not None else [], self.robot.n_load_params, "load p")
            if pt[0] < 0.0 or pt[1] < 0.0 or pt[3] < 0.0:
                raise ValueError(f"{self._where}: load p = {pt} is not physical (m_l, j_l, h_g² m_l must be >= 0)")
            self._p[:] = pt
        self._model = self.robot.true_model(pt)
        self._data = self._model.createData()
        # Critical-ish damping of each end-stop against the joint's own inertia.
        M = pin.crba(self._model, self._data, np.clip(self._q, self._lo, self._hi))
        self._c_stop[:] = 2.0 * self.config.end_stop_damping_ratio * np.sqrt(self._k_stop * np.abs(np.diag(M)))

    def reset(self, t0: float = 0.0) -> None:
        """Start at t0 on the user's motion (q = q0, q̇ = q̇0) or on q_init/v_init; actuators at 0."""
        if not math.isfinite(t0):
            raise ValueError(f"{self._where}.reset: t0 must be finite, got {t0}")
        self.t = float(t0)
        self._times[:1] = t0
        self._profile.evaluate(self.t, self._q0, self._v0, self._a0)
        self._q[:] = self._q0 if self._q_init is None else self._q_init
        self._v[:] = self._v0 if self._v_init is None else self._v_init
        self.actuators.reset()
        self.actuators.update_moment_arms(self._q)
        self.actuators.joint_torque(self._tau_act)
        self._tau_hold.fill(0.0)
        # FU row 0 = user part of f at t0.
        self._Q0[0] = self._q0
        self._V0[0] = self._v0
        self._user_cuff_terms(1)
        self._generalized_force(0, self._tau_act)
        self._a[:] = pin.aba(self._model, self._data, self._q, self._v, self._tau)
        self._cuff(0)
        self.sensors.reset()
        if self._engine is not None:
            self._engine.reset_sensors()
        else:
            self.sensors.sample(self._q, self._v, self._f, self._q0, self._v0, self._a0)
        self._reset_done = True

    def step(self, u_setpoints: FloatArray, dt: float) -> None:
        """Apply the actuator setpoints (N for cylinders, Nm for motors), held for dt."""
        self._check_dt(dt)
        if self._engine is not None:
            self._engine.step(u_setpoints, dt)
            return
        self.actuators.set_setpoint(u_setpoints)
        self._advance(dt, True)

    def step_torque(self, tau: FloatArray, dt: float) -> None:
        """Apply a generalized torque directly for dt, bypassing the actuators (tests, studies).
        The actuator states are frozen; tau_act reports tau."""
        self._check_dt(dt)
        if np.shape(tau) != (self.n,) or not np.all(np.isfinite(tau)):
            raise ValueError(f"{self._where}.step_torque: tau must be finite with shape ({self.n},), got {tau!r}")
        self._tau_hold[:] = tau
        self._advance(dt, False)

    @property
    def truth(self) -> PlantState:
        return PlantState(self.t, *self._views)

    def sense(self) -> Measurement:
        """The sensors' measurement at the current time (views; copy to keep)."""
        if not self._reset_done:
            raise RuntimeError(f"{self._where}.sense: call reset() first")
        if self._engine is not None:
            return self._engine.read(self.t)
        return self.sensors.read(self.t)

    def accel(self, q: FloatArray, v: FloatArray, tau: FloatArray, out: FloatArray | None = None) -> FloatArray:
        """q̈ = ABA(q, v, tau − τ_passive) on the true model: tau is every generalized force
        other than the passive joint terms (actuators + B f + end-stops)."""
        tau_eff = np.array(tau, dtype=np.float64)
        if self._has_passive:
            tau_eff -= self.robot.passive_torque(q, v, self._passive)
        a = pin.aba(self._model, self._data, q, v, tau_eff)
        if out is None:
            return np.array(a)
        out[:] = a
        return out

    @property
    def true_model(self) -> pin.Model:
        """The pin.Model the plant integrates (known robot + true load). Read-only."""
        return self._model

    @property
    def link_map(self) -> FloatArray:
        """A = Bᵀ: absolute link pitch θ = A q."""
        return _readonly(self._A)

    @property
    def cuff_map(self) -> FloatArray:
        return _readonly(self._B)

    def end_stop_torque(self, q: FloatArray, v: FloatArray, out: FloatArray) -> FloatArray:
        """One-sided spring-damper at the joint limits (zero inside); never pulls into a limit."""
        pen = self._pen
        # pen = clamp(q) − q: zero inside, pointing back into the range outside.
        np.maximum(q, self._lo, out=pen)
        np.minimum(pen, self._hi, out=pen)
        pen -= q
        if not np.logical_or.reduce(pen):  # = pen.any(), without the method's wrapper
            out.fill(0.0)
            return out
        return self._contact_torque(pen, v, out)

    def _contact_torque(self, pen: FloatArray, v: FloatArray, out: FloatArray) -> FloatArray:
        # In contact only (rare): small allocations here are acceptable.
        contact = pen != 0.0
        np.multiply(pen, self._k_stop, out=out)
        out -= np.where(contact, self._c_stop * v, 0.0)
        # A damper on the way out would pull the joint back in: keep only the pushing part.
        np.copyto(out, np.where(pen > 0.0, np.maximum(out, 0.0), np.where(pen < 0.0, np.minimum(out, 0.0), 0.0)))
        return out

    # -- internals ---------------------------------------------------------------------------------
    def _check_dt(self, dt: float) -> None:
        if not self._reset_done:
            raise RuntimeError(f"{self._where}.step: call reset() first")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"{self._where}.step: dt must be a finite number > 0, got {dt!r}")

    def _user_cuff_terms(self, rows: int) -> None:
        """FU = k⊙(A q0) + c⊙(A q̇0) for the first `rows` substep times (the user's part of f)."""
        Q0, V0, FU, FUc = self._Q0[:rows], self._V0[:rows], self._FU[:rows], self._FUc[:rows]
        np.dot(Q0, self._KA.T, out=FU)
        np.dot(V0, self._CA.T, out=FUc)
        FU += FUc

    def _cuff(self, row: int) -> FloatArray:
        """f = FU[row] − (K A) q − (C A) q̇ into self._f."""
        f = self._f
        np.dot(self._KA, self._q, out=f)
        np.dot(self._CA, self._v, out=self._tmp_m)
        f += self._tmp_m
        np.subtract(self._FU[row], f, out=f)
        return f

    def _generalized_force(self, row: int, tau_act: FloatArray) -> FloatArray:
        """τ = τ_act + B f + τ_stop − τ_passive into self._tau (reset; the loop inlines it)."""
        tau = self._tau
        np.dot(self._B, self._cuff(row), out=tau)
        tau += tau_act
        tau += self.end_stop_torque(self._q, self._v, self._stop)
        if self._has_passive:
            tau -= self.robot.passive_torque(self._q, self._v, self._passive)
        return tau

    def _advance(self, dt: float, use_actuators: bool) -> None:
        if self._engine is not None:
            self._engine.advance(dt, use_actuators)
            return
        S = self._S
        h = dt / S
        times = self._times
        np.multiply(self._steps, h, out=times)
        times += self.t
        if self._stacked is not None:
            self._stacked(times, self._QVA)
        else:
            self._profile.evaluate_into(times, self._Q0, self._V0, self._A0)
        self._user_cuff_terms(S + 1)
        BF = self._BF
        np.dot(self._FU, self._B.T, out=BF)
        act = self.actuators
        tau_act = self._tau_act
        if use_actuators:
            act.update_moment_arms(self._q)
            Y = act.advance_many(h, self._Y)
            Y *= act.r  # joint torques per substep
            BF[:S] += Y
            tau_act[:] = Y[S - 1]
        else:
            BF[:S] += self._tau_hold
            tau_act[:] = self._tau_hold
        q, v, tmp, tau, stop = self._q, self._v, self._tmp_n, self._tau, self._stop
        BKA, BCA, rows = self._BKA, self._BCA, self._BF_rows
        model, data, aba = self._model, self._data, pin.aba
        dot, multiply, subtract = np.dot, np.multiply, np.subtract
        maximum, minimum, nonzero = np.maximum, np.minimum, np.logical_or.reduce
        lo, hi, pen = self._lo, self._hi, self._pen
        passive = self._has_passive
        a = self._a
        for s in range(S):
            dot(BKA, q, out=tau)
            dot(BCA, v, out=tmp)
            tau += tmp
            subtract(rows[s], tau, out=tau)
            # end_stop_torque inlined: outside contact it is exactly zero, so nothing is added.
            maximum(q, lo, out=pen)
            minimum(pen, hi, out=pen)
            pen -= q
            if nonzero(pen):
                tau += self._contact_torque(pen, v, stop)
            if passive:
                tau -= self.robot.passive_torque(q, v, self._passive)
            a = aba(model, data, q, v, tau)
            multiply(a, h, out=tmp)
            v += tmp
            multiply(v, h, out=tmp)
            q += tmp
        self._a[:] = a
        self.t += dt
        np.copyto(self._qva0, self._QVA[S])
        self._cuff(S)
        self.sensors.sample(q, v, self._f, self._q0, self._v0, self._a0)
