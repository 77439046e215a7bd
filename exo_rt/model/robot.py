"""Robot model terms for the controllers and the plant: M(q, p), h(q, q̇, p), B(q), W, Y0.

The paper's plant (eqs. 6, 11) is  M(q) q̈ + h(q, q̇) = τ + B(q) f,  and with the load parameters
p entering linearly (section 3)  M q̈ + h = Y0(q, q̇, q̈) + W(q, q̇, q̈) p.  Y0 is the RNEA of the
KNOWN robot (no load) and W is taken from Pinocchio's joint-torque regressor: the ten columns of
the load body mapped onto p = [m_l, j_l, h_g m_l, h_g² m_l] by a fixed 10x4 matrix (LoadSpec).
Passive joint springs/dampers (the 1-DOF mass-spring-damper of section 2.2) are part of h and Y0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import pinocchio as pin

from .actuators import Actuator

# np.dot without its Python-level __array_function__ dispatcher (the same C function).
_dot = getattr(np.dot, "_implementation", np.dot)


_CUFF_COMPONENTS = {"tx": 0, "ty": 1, "tz": 2, "rx": 3, "ry": 4, "rz": 5}


@dataclass(frozen=True)
class LoadSpec:
    """A rigid load fixed on one body of the known robot.

    ``body``: the URDF link carrying the load. ``axis``: unit direction, in that link's frame, from
    the link frame origin to the load's COM (the COM sits at h_g·axis). The load's inertia about its
    own COM is j_l about every axis. p = [m_l, j_l, h_g m_l, h_g² m_l] (paper section 3).
    """

    body: str
    axis: tuple[float, float, float]
    # Filled by RobotModel from the link's placement in its joint: the map pi = P p (10x4).
    P: np.ndarray = field(default=None, repr=False, compare=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        axis = np.asarray(self.axis, dtype=np.float64)
        if axis.shape != (3,) or not np.all(np.isfinite(axis)):
            raise ValueError(f"LoadSpec {self.body!r}: axis must be 3 finite numbers, "
                             f"got {self.axis!r}")
        norm = float(np.linalg.norm(axis))
        if abs(norm - 1.0) > 1e-9:
            raise ValueError(f"LoadSpec {self.body!r}: axis must be a unit vector, |axis| = {norm}")
        object.__setattr__(self, "axis", tuple(float(x) for x in axis))
        if self.P is None:
            object.__setattr__(self, "P", load_param_map(axis, pin.SE3.Identity()))
        else:
            P = np.array(self.P, dtype=np.float64)
            if P.shape != (10, 4):
                raise ValueError(f"LoadSpec {self.body!r}: P must be (10, 4), got {P.shape}")
            P.setflags(write=False)
            object.__setattr__(self, "P", P)

    def pi_from_p(self, p: np.ndarray) -> np.ndarray:
        """The load's Pinocchio dynamic parameters [m, mc, I_origin] (10,) in its JOINT frame."""
        p = np.asarray(p, dtype=np.float64)
        if p.shape != (4,):
            raise ValueError(f"load parameters p must have shape (4,), got {p.shape}")
        return self.P @ p

    def placed(self, link_in_joint: pin.SE3) -> "LoadSpec":
        """The same load with P expressed in the joint frame that carries the link."""
        return LoadSpec(self.body, self.axis, load_param_map(np.array(self.axis), link_in_joint))


def load_param_map(axis: np.ndarray, link_in_joint: pin.SE3) -> np.ndarray:
    """10x4 matrix P with pi = P p, pi = [m, m c_x, m c_y, m c_z, Ixx, Ixy, Iyy, Ixz, Iyz, Izz].

    With t, R the link frame in its joint frame and w = R·axis, the COM is c = t + h_g w, so
    m c = m_l t + (h_g m_l) w and the inertia about the joint origin (parallel axis),
    I = j_l 1 + m_l(|t|² 1 - t tᵀ) + h_g m_l (2 t·w 1 - t wᵀ - w tᵀ) + h_g² m_l (1 - w wᵀ),
    is linear in p.
    """
    t = np.array(link_in_joint.translation, dtype=np.float64)
    w = np.array(link_in_joint.rotation, dtype=np.float64) @ axis
    eye = np.eye(3)
    blocks = {  # coefficient matrices of the rotational inertia, by column of p
        0: t @ t * eye - np.outer(t, t),
        1: eye,
        2: 2.0 * (t @ w) * eye - np.outer(t, w) - np.outer(w, t),
        3: eye - np.outer(w, w),
    }
    P = np.zeros((10, 4))
    P[0, 0] = 1.0
    P[1:4, 0] = t
    P[1:4, 2] = w
    sym = ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))  # Pinocchio's order of I entries
    for row, (i, j) in enumerate(sym, start=4):
        for col, block in blocks.items():
            P[row, col] = block[i, j]
    P.setflags(write=False)
    return P


class ModelData:
    """Preallocated workspace for one RobotModel. One per thread / per user of the terms."""

    def __init__(self, robot: "RobotModel") -> None:
        n, k, m = robot.nv, robot.n_load_params, len(robot.link_names)
        self.data = robot.model.createData()            # known robot: Y0, regressor, B
        self._model_p = robot.model.copy()               # load inertia set from p here
        self._data_p = self._model_p.createData()
        self._p_bytes = b""                              # bytes of the p last set: none yet
        self.M = np.zeros((n, n))
        self.h = np.zeros(n)
        self.B = np.zeros((n, m))
        self.W = np.zeros((n, k))
        self.Y0 = np.zeros(n)
        self.passive = np.zeros(n)
        self.pi = np.zeros(10)                           # load body parameters being set
        if robot._B_const is not None:
            self.B[:] = robot._B_const


class RobotModel:
    """Immutable model of the KNOWN robot (no load) plus its load spec, cuffs and actuators."""

    def __init__(self, model: pin.Model, joint_names: Sequence[str], link_names: Sequence[str],
                 cuff_frame_ids: Sequence[int], cuff_components: Sequence[int],
                 load: LoadSpec | None, load_joint_id: int, actuators: Sequence[Actuator],
                 p_true: np.ndarray, passive_stiffness: np.ndarray, passive_damping: np.ndarray,
                 name: str = "robot", description: object = None) -> None:
        self._model = model
        self.name = name
        #: the robot description it was built from (exo_rt.model.description), or None
        self.description = description
        self.joint_names: tuple[str, ...] = tuple(joint_names)
        self.link_names: tuple[str, ...] = tuple(link_names)
        self.cuff_frame_ids: tuple[int, ...] = tuple(int(i) for i in cuff_frame_ids)
        self.cuff_components: tuple[int, ...] = tuple(int(i) for i in cuff_components)
        self.load = load
        self.load_joint_id = int(load_joint_id)
        self.actuators: tuple[Actuator, ...] = tuple(actuators)
        self.p_true = _frozen(p_true)
        self.passive_stiffness = _frozen(passive_stiffness)
        self.passive_damping = _frozen(passive_damping)
        self._has_passive = bool(np.any(self.passive_stiffness) or np.any(self.passive_damping))
        self.joint_limits = _frozen(np.column_stack(
            [model.lowerPositionLimit, model.upperPositionLimit]))
        # Whether this Pinocchio's Python crba returns the mirrored matrix (4.x does): probed once
        # so the per-cycle path skips the mirroring when it is not needed.
        probe_q = pin.neutral(model) + 0.3
        probe = pin.crba(model, model.createData(), probe_q)
        self._crba_symmetric = bool(np.array_equal(probe, probe.T)) and model.nv > 0
        self._strict_lower = np.tril_indices(model.nv, -1)
        if load is not None:
            self._pi_known = _frozen(model.inertias[load_joint_id].toDynamicParameters())
            self._load_cols = slice(10 * (load_joint_id - 1), 10 * load_joint_id)
        self._vec_shape = (model.nv,)
        self._B_const: np.ndarray | None = None
        if _cuff_map_is_constant(model, self.cuff_components):
            self._B_const = _frozen(self._cuff_map_generic(self.create_data(), pin.neutral(model)))
        self._sealed = True

    def __setattr__(self, name: str, value: object) -> None:
        # Shared by controllers and plant: a silent change would desynchronise them.
        if getattr(self, "_sealed", False):
            raise AttributeError(f"RobotModel is immutable: cannot set {name!r}")
        object.__setattr__(self, name, value)

    # -- read-only views -------------------------------------------------------------------
    @property
    def model(self) -> pin.Model:
        """The known robot's pin.Model. Treat as read-only (use true_model for a loaded copy)."""
        return self._model

    @property
    def nv(self) -> int:
        return self._model.nv

    @property
    def n_load_params(self) -> int:
        return 0 if self.load is None else 4

    def create_data(self) -> ModelData:
        return ModelData(self)

    # -- per-cycle terms ---------------------------------------------------------------------
    def mass_matrix(self, data: ModelData, q: np.ndarray, p: np.ndarray | None) -> np.ndarray:
        """M(q, p) (n, n), symmetric (eq. 6 with the load of section 3). p=None: no load."""
        self._check_vec(q, "q")
        model, pdata = self._select(data, p)
        np.copyto(data.M, pin.crba(model, pdata, q))
        if not self._crba_symmetric:
            # crba's contract is the upper triangle; this binding did not mirror it.
            data.M[self._strict_lower] = data.M.T[self._strict_lower]
        return data.M

    def mass_matrices(self, data: ModelData, qs: np.ndarray, ps: np.ndarray | None,
                      out: np.ndarray) -> np.ndarray:
        """out[i] = mass_matrix(data, qs[i], ps[i]) for every row (ps None: no load), the same
        calls in the same order without the per-call checks (qs (k, n), ps (k, n_p) float64,
        validated once here). Returns a bool mask: False where ps[i] is not finite or gives
        the load a vanishing mass (mass_matrix raises ValueError there; out[i] is not written).
        For the simulator's sampled cond(M̂), computed after its loop."""
        k = qs.shape[0]
        if qs.shape != (k, self.nv) or out.shape[0] != k:
            raise ValueError(f"{self.name}: mass_matrices wants qs ({k}, {self.nv}) and out ({k}, ...)")
        ok = np.ones(k, dtype=bool)
        if ps is None or self.load is None:
            model, pdata = self._select(data, None if ps is None else ps[0])
            for i in range(k):
                out[i] = pin.crba(model, pdata, qs[i])
        else:
            if ps.shape != (k, 4) or ps.dtype != np.float64:
                raise ValueError(f"{self.name}: mass_matrices wants ps ({k}, 4) float64")
            model, pdata = data._model_p, data._data_p
            inertias, jid, P, pik, pi = model.inertias, self.load_joint_id, self.load.P, self._pi_known, data.pi
            from_dyn, crba = pin.Inertia.FromDynamicParameters, pin.crba
            last = data._p_bytes
            for i in range(k):
                p = ps[i]
                key = p.tobytes()
                if key != last:     # _select / _load_inertia, operation for operation
                    if not math.isfinite(sum(p.tolist())):
                        ok[i] = False
                        continue
                    _dot(P, p, out=pi)
                    pi += pik
                    if abs(pi[0]) < 1e-12:
                        ok[i] = False
                        continue
                    inertias[jid] = from_dyn(pi)
                    last = key
                out[i] = crba(model, pdata, qs[i])
            data._p_bytes = last
        if not self._crba_symmetric:
            for i in range(k):
                if ok[i]:
                    M = out[i]
                    M[self._strict_lower] = M.T[self._strict_lower]
        return ok

    def nonlinear(self, data: ModelData, q: np.ndarray, v: np.ndarray,
                  p: np.ndarray | None) -> np.ndarray:
        """h(q, q̇, p) = C q̇ + G + passive (eq. 6), with load parameters p (None: no load)."""
        self._check_vec(q, "q")
        self._check_vec(v, "v")
        model, pdata = self._select(data, p)
        np.copyto(data.h, pin.nonLinearEffects(model, pdata, q, v))
        if self._has_passive:
            data.h += self.passive_torque(q, v, data.passive)
        return data.h

    def dynamics(self, data: ModelData, q: np.ndarray, v: np.ndarray,
                 p: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(M(q, p), h(q, q̇, p)) as `mass_matrix` then `nonlinear` compute them (the same
        Pinocchio calls in the same order), with one check and one load selection: what every
        law needs each cycle. Returns the arrays Pinocchio's bindings return (data.M and data.h
        are not written: the per-cycle caller needs no second copy); like every term here,
        valid until the next model call on `data`."""
        self._check_vec(q, "q")
        self._check_vec(v, "v")
        model, pdata = self._select(data, p)
        M = pin.crba(model, pdata, q)
        if not self._crba_symmetric:
            M[self._strict_lower] = M.T[self._strict_lower]
        h = pin.nonLinearEffects(model, pdata, q, v)
        if self._has_passive:
            h += self.passive_torque(q, v, data.passive)
        return M, h

    def cuff_map(self, data: ModelData, q: np.ndarray) -> np.ndarray:
        """B(q) (n, m): column i is the cuff i frame Jacobian row of its moment axis (pitch for
        exo7, LOCAL_WORLD_ALIGNED), so B f is the generalized force of the cuff moments f (eq. 6).

        When `cuff_map_is_constant` (planar chains such as exo7, see `_cuff_map_is_constant`)
        B was computed once at construction and is only copied (the caller may scribble on it).
        """
        self._check_vec(q, "q")
        if self._B_const is not None:
            np.copyto(data.B, self._B_const)
            return data.B
        return self._cuff_map_generic(data, q)

    @property
    def cuff_map_is_constant(self) -> bool:
        """True when B(q) is proven configuration-independent and `cuff_map` skips Pinocchio."""
        return self._B_const is not None

    def _cuff_map_generic(self, data: ModelData, q: np.ndarray) -> np.ndarray:
        """B(q) from the frame Jacobians at q (any robot)."""
        model, d = self._model, data.data
        pin.computeJointJacobians(model, d, q)
        for i, (fid, comp) in enumerate(zip(self.cuff_frame_ids, self.cuff_components)):
            data.B[:, i] = pin.getFrameJacobian(model, d, fid, pin.LOCAL_WORLD_ALIGNED)[comp]
        return data.B

    def load_regressor(self, data: ModelData, q: np.ndarray, v: np.ndarray,
                       a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(W (n, 4), Y0 (n,)) with M(q,p) a + h(q,v,p) = Y0 + W p (section 3, eq. 13 onward).

        W: columns of pin.computeJointTorqueRegressor for the load body times LoadSpec.P.
        """
        self.load_regressor_w(data, q, v, a)
        np.copyto(data.Y0, pin.rnea(self._model, data.data, q, v, a))
        if self._has_passive:
            data.Y0 += self.passive_torque(q, v, data.passive)
        return data.W, data.Y0

    def load_regressor_w(self, data: ModelData, q: np.ndarray, v: np.ndarray,
                         a: np.ndarray) -> np.ndarray:
        """W (n, 4) of `load_regressor` alone: the adaptive laws need no Y0, and skipping its
        RNEA saves a Pinocchio pass per cycle."""
        self._check_vec(q, "q")
        self._check_vec(v, "v")
        self._check_vec(a, "a")
        if self.load is not None:
            reg = pin.computeJointTorqueRegressor(self._model, data.data, q, v, a)
            _dot(reg[:, self._load_cols], self.load.P, out=data.W)
        return data.W

    def passive_torque(self, q: np.ndarray, v: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Passive joint spring/damper torque K q + C q̇ (part of h). true_model does NOT hold it:
        a plant built on true_model must add this term itself."""
        np.multiply(self.passive_stiffness, q, out=out)
        out += self.passive_damping * v
        return out

    def true_model(self, p: np.ndarray | None) -> pin.Model:
        """A copy of the known model with the load inertia set from p (the plant's truth)."""
        model = self._model.copy()
        if p is not None and self.load is not None:
            model.inertias[self.load_joint_id] = self._load_inertia(p, "true_model")
        return model

    # -- helpers -------------------------------------------------------------------------------
    def _select(self, data: ModelData, p: np.ndarray | None) -> tuple[pin.Model, pin.Data]:
        if p is None or self.load is None:
            if p is not None and np.size(p) != 0:
                raise ValueError(f"{self.name}: has no load, p must be None or empty, "
                                 f"got shape {np.shape(p)}")
            return self._model, data.data
        if type(p) is np.ndarray and p.shape == (4,) and p.dtype == np.float64:
            key = p.tobytes()  # the per-cycle case, without np.shape / asarray
        else:
            if np.shape(p) != (4,):
                raise ValueError(f"{self.name}: load parameters p must have shape (4,), "
                                 f"got {np.shape(p)}")
            key = p.tobytes() if isinstance(p, np.ndarray) else np.asarray(p, np.float64).tobytes()
        # Resetting the inertia allocates: only when p changed (bytes compare is the cheapest).
        if key != data._p_bytes:
            data._model_p.inertias[self.load_joint_id] = self._load_inertia(p, "p", data.pi)
            data._p_bytes = key
        return data._model_p, data._data_p

    def _load_inertia(self, p: np.ndarray, where: str,
                      out: np.ndarray | None = None) -> pin.Inertia:
        assert self.load is not None
        p = np.asarray(p, dtype=np.float64)
        # out: a preallocated (10,) buffer on the per-cycle path (p̂ changes every cycle)
        pi = self.load.P @ p if out is None else _dot(self.load.P, p, out=out)
        pi += self._pi_known
        # sum() of a 4-list is the cheapest finiteness test (NaN/inf propagate through it)
        if not math.isfinite(sum(p.tolist())) or abs(pi[0]) < 1e-12:
            raise ValueError(f"{self.name}: load parameters {where}={np.asarray(p)!r} give body "
                             f"{self.load.body!r} a total mass {pi[0]!r}: must be finite, non-zero")
        return pin.Inertia.FromDynamicParameters(pi)

    def _check_vec(self, x: np.ndarray, name: str) -> None:
        # Exact ndarrays (every per-cycle caller) skip np.shape's dispatch.
        if type(x) is np.ndarray and x.shape == self._vec_shape:
            return
        if np.shape(x) != (self._model.nv,):
            raise ValueError(f"{self.name}: {name} must have shape ({self._model.nv},), "
                             f"got {np.shape(x)}")


# 1-DOF joints that rotate about (R*) or slide along (P*) one axis, fixed in their parent frame.
_REVOLUTE = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")
_PRISMATIC = ("JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned")


def _cuff_map_is_constant(model: pin.Model, cuff_components: Sequence[int]) -> bool:
    """Whether B(q) is independent of q, decided from the structure (not by sampling q).

    Prismatic joints do not rotate anything. If every revolute joint's axis is parallel to one
    world direction u at the neutral configuration, each joint rotation is about a line parallel
    to u, which maps u onto itself; by induction along the tree every axis stays parallel to u at
    any q, so the angular Jacobian columns (u for an ancestor revolute joint, 0 otherwise, in
    LOCAL_WORLD_ALIGNED) are constant, and so are the rows rx/ry/rz of B. Linear rows (tx/ty/tz)
    depend on q through the lever arms unless there is no revolute joint at all (then every
    prismatic axis keeps its direction too). Anything else takes the generic path.
    """
    kinds = [model.joints[j].shortname() for j in range(1, model.njoints)]
    if not all(k in _REVOLUTE or k in _PRISMATIC for k in kinds):
        return False
    revolute = [j for j, k in enumerate(kinds, start=1) if k in _REVOLUTE]
    if not revolute:
        return True
    if any(c < 3 for c in cuff_components):
        return False
    data = model.createData()
    pin.computeJointJacobians(model, data, pin.neutral(model))
    axes = []
    for j in revolute:
        col = model.joints[j].idx_v
        axes.append(np.array(pin.getJointJacobian(model, data, j, pin.WORLD)[3:, col]))
    u = axes[0] / np.linalg.norm(axes[0])
    return all(np.linalg.norm(np.cross(u, a)) <= 1e-12 * np.linalg.norm(a) for a in axes)


def _frozen(x: np.ndarray) -> np.ndarray:
    arr = np.array(x, dtype=np.float64)
    arr.setflags(write=False)
    return arr


def from_urdf(path: str | Path, joint_names: Sequence[str], cuff_links: Sequence[str],
              load: LoadSpec | None, actuators: Sequence[Actuator], *,
              p_true: Sequence[float] | None = None,
              cuff_placements: Sequence[pin.SE3] | None = None,
              cuff_components: Sequence[str] | None = None,
              passive_stiffness: Sequence[float] | None = None,
              passive_damping: Sequence[float] | None = None,
              armature: Sequence[float] | None = None,
              joint_limits: np.ndarray | None = None,
              name: str | None = None, description: object = None) -> RobotModel:
    """Build a RobotModel from a URDF of the known robot (no load).

    ``joint_names`` must list every moving joint of the URDF in Pinocchio's order (it becomes q's
    order). ``cuff_links``: one link per cuff (order of f); ``cuff_components``: which Jacobian row
    the cuff acts along ("ry" pitch moment by default, "tx" for a linear force, ...).
    ``armature``: reflected rotor inertia per joint, added to M's diagonal (Pinocchio's
    ``model.armature``: crba, rnea and aba all include it). ``joint_limits``: (n, 2) position
    limits replacing the URDF's. ``description``: the robot description it came from
    (`exo_rt.model.description`), kept as ``robot.description``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"URDF not found: {path}")
    try:
        model = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as exc:
        raise ValueError(f"{path}: cannot parse URDF: {exc}") from exc
    return from_model(model, joint_names, cuff_links, load, actuators, p_true=p_true,
                      cuff_placements=cuff_placements, cuff_components=cuff_components,
                      passive_stiffness=passive_stiffness, passive_damping=passive_damping,
                      armature=armature, joint_limits=joint_limits, name=name or path.stem,
                      description=description)


def from_model(model: pin.Model, joint_names: Sequence[str], cuff_links: Sequence[str],
               load: LoadSpec | None, actuators: Sequence[Actuator], *,
               p_true: Sequence[float] | None = None,
               cuff_placements: Sequence[pin.SE3] | None = None,
               cuff_components: Sequence[str] | None = None,
               passive_stiffness: Sequence[float] | None = None,
               passive_damping: Sequence[float] | None = None,
               armature: Sequence[float] | None = None,
               joint_limits: np.ndarray | None = None,
               name: str = "robot", description: object = None) -> RobotModel:
    """`from_urdf` on a pin.Model already built (the model is taken over, not copied)."""
    where = name
    _check_joints(model, list(joint_names), where)
    n = model.nv
    if armature is not None:
        model.armature = _vec_or_zeros(armature, n, "armature", where)
    if joint_limits is not None:
        lim = np.asarray(joint_limits, dtype=np.float64)
        if lim.shape != (n, 2) or not np.all(np.isfinite(lim)) or np.any(lim[:, 0] >= lim[:, 1]):
            raise ValueError(f"{where}: joint_limits must be ({n}, 2) finite with lower < upper")
        model.lowerPositionLimit = lim[:, 0].copy()
        model.upperPositionLimit = lim[:, 1].copy()

    m = len(cuff_links)
    placements = list(cuff_placements) if cuff_placements is not None else [pin.SE3.Identity()] * m
    comps = list(cuff_components) if cuff_components is not None else ["ry"] * m
    if len(placements) != m or len(comps) != m:
        raise ValueError(f"{where}: cuff_placements/cuff_components need {m} entries "
                         f"(one per cuff link), got {len(placements)}/{len(comps)}")
    frame_ids, comp_ids = [], []
    for link, placement, comp in zip(cuff_links, placements, comps):
        if comp not in _CUFF_COMPONENTS:
            raise ValueError(f"{where}: cuff on {link!r}: component must be one of "
                             f"{sorted(_CUFF_COMPONENTS)}, got {comp!r}")
        lid = _link_frame(model, link, where, "cuff link")
        lf = model.frames[lid]
        frame = pin.Frame(f"cuff_{link}", lf.parentJoint, lid, lf.placement * placement,
                          pin.FrameType.OP_FRAME)
        frame_ids.append(model.addFrame(frame))
        comp_ids.append(_CUFF_COMPONENTS[comp])

    load_jid = 0
    if load is not None:
        lid = _link_frame(model, load.body, where, "load body")
        load_jid = model.frames[lid].parentJoint
        if load_jid == 0:
            raise ValueError(f"{where}: load body {load.body!r} is fixed to the world; "
                             "its load cannot enter the dynamics")
        load = load.placed(model.frames[lid].placement)
        pt = np.zeros(4) if p_true is None else np.asarray(p_true, dtype=np.float64)
        if pt.shape != (4,):
            raise ValueError(f"{where}: p_true must have shape (4,), got {pt.shape}")
    else:
        if p_true is not None and len(p_true) != 0:
            raise ValueError(f"{where}: p_true given but there is no load")
        pt = np.zeros(0)

    acts = tuple(actuators)
    if [a.joint for a in acts] != list(joint_names):
        raise ValueError(f"{where}: actuators must be one per joint in joint order "
                         f"{list(joint_names)}, got joints {[a.joint for a in acts]}")
    stiff = _vec_or_zeros(passive_stiffness, n, "passive_stiffness", where)
    damp = _vec_or_zeros(passive_damping, n, "passive_damping", where)
    return RobotModel(model, joint_names, cuff_links, frame_ids, comp_ids, load, load_jid, acts,
                      pt, stiff, damp, name=where, description=description)


def _check_joints(model: pin.Model, joint_names: list[str], where: str) -> None:
    moving = [model.names[j] for j in range(1, model.njoints)]
    unknown = [j for j in joint_names if j not in moving]
    if unknown:
        raise ValueError(f"{where}: unknown joint name(s) {unknown}; the URDF's moving joints "
                         f"are {moving}")
    if joint_names != moving:
        raise ValueError(f"{where}: joint_names must list every moving joint in the model's order "
                         f"{moving}, got {joint_names}")
    if model.nq != model.nv:
        raise ValueError(f"{where}: only 1-DOF revolute/prismatic joints are supported "
                         f"(nq={model.nq} != nv={model.nv}; continuous or free joints present)")


def _link_frame(model: pin.Model, link: str, where: str, what: str) -> int:
    for fid, frame in enumerate(model.frames):
        if frame.name == link and frame.type == pin.FrameType.BODY:
            return fid
    bodies = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
    raise ValueError(f"{where}: unknown {what} {link!r}; links are {bodies}")


def _vec_or_zeros(x: Sequence[float] | None, n: int, name: str, where: str) -> np.ndarray:
    if x is None:
        return np.zeros(n)
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: {name} must be {n} finite numbers, got shape {arr.shape}")
    return arr
