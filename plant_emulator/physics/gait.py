"""User motion profiles: the kinematic source the emulated user follows.

Every profile gives the user's motion in ROBOT JOINT coordinates (q0, q̇0, q̈0; the paper's
"measured user motion", NOTES.md) either for one time into preallocated outputs
(`evaluate`, used every plant substep) or vectorised over an array of times (`evaluate_many`,
for plotting and for batching the substeps of one control period).

Profiles:

- `GaitReference`: normal walking from the 6-harmonic Fourier fit of
  `shared/paper/anthropometry-and-gait.md` (hip, knee, ankle in anatomical degrees), the right
  leg half a cycle behind the left, plus a torso lean. The table has no trunk; the project's
  choice is a 5 deg forward lean oscillating ±2 deg at twice the stride frequency (the trunk
  pitches once per step, i.e. twice per stride), phase zero at left heel strike. Which angle
  drives which robot joint, on which side and with which sign is the robot description's
  (``[[joints]] gait, side, sign``; `GaitReference.for_robot`).
- `StandingProfile`: a constant posture.
- `KeyframeProfile`: (time, posture) keyframes joined by quintic blends with zero velocity and
  acceleration at every keyframe (so repeated postures are holds); used to drive the robot into
  a singular-inertia posture (paper fig. 14).
- `SinusoidPath`: a sum of sinusoids for the 1-DOF plant (paper section 2.2).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "GAIT_SOURCES",
    "GaitJoint",
    "EXO7_ANATOMICAL_SIGN",
    "EXO7_LINK_MAP",
    "FourierSeries",
    "HIP_SERIES",
    "KNEE_SERIES",
    "ANKLE_SERIES",
    "Profile",
    "GaitReference",
    "StandingProfile",
    "KeyframeProfile",
    "SinusoidPath",
    "link_pitch",
]

# exo7's robot joint coordinate = sign × anatomical angle (its own inverse, signs are ±1): torso
# forward lean = +q, hip flexion = −q, knee flexion = +q, ankle dorsiflexion = −q (its robot.toml).
EXO7_ANATOMICAL_SIGN: FloatArray = np.array((1, -1, 1, -1, -1, 1, -1), dtype=np.float64)
EXO7_ANATOMICAL_SIGN.flags.writeable = False

#: what can drive a robot joint: the trunk lean, a leg angle of the table, or nothing (q0 = 0)
GAIT_SOURCES: tuple[str, ...] = ("torso", "hip", "knee", "ankle", "none")


@dataclass(frozen=True)
class GaitJoint:
    """How one robot joint follows the walking user: ``gait`` (one of GAIT_SOURCES), ``side``
    ("l", "r"; legs only: the right leg runs half a cycle behind) and ``sign`` (anatomical
    angle = sign × q). The robot description's `JointSpec` has the same three fields."""

    gait: str
    side: str | None = None
    sign: float = 1.0

# Absolute link pitch θ = A q for the exo7 tree (world → torso at the fixed hip axis, torso →
# thigh → shank → foot per side, so the hip angle is the thigh relative to the trunk, as in the
# anatomical tables); rows are links torso, thigh_l, shank_l, foot_l, thigh_r, shank_r, foot_r.
# A = Bᵀ (NOTES.md); the tests check it against the model's cuff_map.
EXO7_LINK_MAP: FloatArray = np.array(
    [
        [1, 0, 0, 0, 0, 0, 0],
        [1, 1, 0, 0, 0, 0, 0],
        [1, 1, 1, 0, 0, 0, 0],
        [1, 1, 1, 1, 0, 0, 0],
        [1, 0, 0, 0, 1, 0, 0],
        [1, 0, 0, 0, 1, 1, 0],
        [1, 0, 0, 0, 1, 1, 1],
    ],
    dtype=np.float64,
)
EXO7_LINK_MAP.flags.writeable = False


@dataclass(frozen=True)
class FourierSeries:
    """q(φ) = a0 + Σ_k a_k cos(2πkφ) + b_k sin(2πkφ), φ ∈ [0, 1) over a stride, degrees."""

    a0: float
    a: tuple[float, ...]
    b: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.a) != len(self.b) or len(self.a) == 0:
            raise ValueError(
                f"FourierSeries: a and b need the same non-zero length, got {len(self.a)} and {len(self.b)}"
            )

    def value_deg(self, phase: FloatArray | float) -> FloatArray:
        """Series value in degrees at stride phase(s) φ (cycles)."""
        phi = np.asarray(phase, dtype=np.float64)[..., None]
        k = np.arange(1, len(self.a) + 1, dtype=np.float64)
        arg = 2.0 * np.pi * k * phi
        return self.a0 + np.cos(arg) @ np.asarray(self.a) + np.sin(arg) @ np.asarray(self.b)


# anthropometry-and-gait.md, fit residuals 0.3 / 0.3 / 0.9 deg against the keypoint table.
HIP_SERIES = FourierSeries(
    14.20,
    (19.69, -3.18, -0.45, -0.21, -0.20, 0.18),
    (-1.79, -2.76, 1.54, -0.34, 0.20, 0.00),
)
KNEE_SERIES = FourierSeries(
    23.30,
    (-2.14, -14.47, -1.78, -0.74, 0.00, 0.07),
    (-21.36, 6.60, 4.17, 0.96, 0.60, 0.26),
)
ANKLE_SERIES = FourierSeries(
    0.40,
    (-1.60, 1.15, -2.85, 2.06, -0.30, 0.25),
    (6.50, -6.52, 0.57, -0.50, -1.10, 0.09),
)


class Profile(Protocol):
    """A kinematic user: joint-space position, velocity and acceleration as functions of t."""

    @property
    def n(self) -> int: ...

    def evaluate(self, t: float, q: FloatArray, v: FloatArray, a: FloatArray) -> None:
        """Write q0(t), q̇0(t), q̈0(t) into the preallocated (n,) outputs."""
        ...

    def evaluate_into(self, t: FloatArray, Q: FloatArray, V: FloatArray, A: FloatArray) -> None:
        """Write the motion at the times t (T,) into preallocated (T, n) outputs (plant substeps)."""
        ...

    def evaluate_many(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(Q, V, A), each (len(t), n), for an array of times."""
        ...


def link_pitch(link_map: FloatArray, q: FloatArray) -> FloatArray:
    """Absolute link pitch θ = A q; works on (n,) or (T, n) joint arrays."""
    q = np.asarray(q, dtype=np.float64)
    return q @ np.asarray(link_map).T


def _check_finite_time(t: float, where: str) -> float:
    t = float(t)
    if not np.isfinite(t):
        raise ValueError(f"{where}: time must be finite, got {t}")
    return t


def _as_times(t: FloatArray | Sequence[float] | float, where: str) -> FloatArray:
    arr = np.atleast_1d(np.asarray(t, dtype=np.float64))
    if arr.ndim != 1:
        raise ValueError(f"{where}: times must be a 1-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: times must be finite")
    return arr


class GaitReference:
    """Normal walking in a robot's joint coordinates (see the module docstring).

    stride_period: s per stride at speed_scale 1 (default 1.1 s, the slow end of the table's
    1.0 to 1.1 s). speed_scale: multiplies the stride frequency (2 → twice as fast; the joint
    amplitudes stay, as a first approximation). phase0: stride phase at t = 0 (cycles, 0 =
    left heel strike). The right leg lags by half a cycle.
    joints: one `GaitJoint` (or description `JointSpec`) per robot joint, in q order (None:
    exo7's, from its description); sign: per-joint signs replacing the joints' (None: theirs);
    link_map: A with absolute link pitch θ = A q, for
    `pitch_many` (None: exo7's when joints is None). `for_robot(robot)` takes both from a robot.
    """

    def __init__(
        self,
        stride_period: float = 1.1,
        speed_scale: float = 1.0,
        torso_lean_deg: float = 5.0,
        torso_swing_deg: float = 2.0,
        phase0: float = 0.0,
        sign: FloatArray | Sequence[float] | None = None,
        series: tuple[FourierSeries, FourierSeries, FourierSeries] = (HIP_SERIES, KNEE_SERIES, ANKLE_SERIES),
        joints: Sequence[GaitJoint] | None = None,
        link_map: FloatArray | None = None,
    ) -> None:
        for name, val in (("stride_period", stride_period), ("speed_scale", speed_scale)):
            if not (np.isfinite(val) and val > 0.0):
                raise ValueError(f"GaitReference: {name} must be finite and > 0, got {val}")
        for name, val in (("torso_lean_deg", torso_lean_deg), ("torso_swing_deg", torso_swing_deg), ("phase0", phase0)):
            if not np.isfinite(val):
                raise ValueError(f"GaitReference: {name} must be finite, got {val}")
        if joints is None:
            from exo_rt.model.description import load_description
            joints = load_description("exo7").joints
            link_map = EXO7_LINK_MAP if link_map is None else link_map
        self.joints = tuple(GaitJoint(j.gait, j.side, float(j.sign)) for j in joints)
        if not self.joints:
            raise ValueError("GaitReference: joints must name at least one joint")
        if sign is not None:  # per-joint signs replacing the joints' own
            sg = np.asarray(sign, dtype=np.float64)
            if sg.shape != (len(self.joints),):
                raise ValueError(f"GaitReference: sign must have {len(self.joints)} entries, got {sg}")
            self.joints = tuple(GaitJoint(j.gait, j.side, float(x)) for j, x in zip(self.joints, sg))
        for i, j in enumerate(self.joints):
            if j.gait not in GAIT_SOURCES:
                raise ValueError(f"GaitReference: joints[{i}].gait must be one of {list(GAIT_SOURCES)}, got {j.gait!r}")
            if j.gait in ("hip", "knee", "ankle") and j.side not in ("l", "r"):
                raise ValueError(f"GaitReference: joints[{i}] ({j.gait}) needs side 'l' or 'r', got {j.side!r}")
        self.n = n = len(self.joints)
        sign_arr = np.array([j.sign for j in self.joints], dtype=np.float64)
        if not np.all(np.abs(sign_arr) == 1.0):
            raise ValueError(f"GaitReference: every joint's sign must be ±1, got {sign_arr}")
        if link_map is not None:
            lm = np.asarray(link_map, dtype=np.float64)
            if lm.ndim != 2 or lm.shape[1] != n:
                raise ValueError(f"GaitReference: link_map must have {n} columns, got shape {lm.shape}")
            link_map = lm
        self.stride_period = float(stride_period)
        self.speed_scale = float(speed_scale)
        self.period = self.stride_period / self.speed_scale
        self.omega = 2.0 * np.pi / self.period
        self.phase0 = float(phase0)
        self.torso_lean = np.deg2rad(torso_lean_deg)
        self.torso_swing = np.deg2rad(torso_swing_deg)
        self.sign = sign_arr.copy()
        self.link_map = link_map

        nh = len(series[0].a)
        if any(len(s.a) != nh for s in series):
            raise ValueError("GaitReference: hip, knee and ankle series need the same number of harmonics")
        if nh < 2:
            raise ValueError("GaitReference: needs at least 2 harmonics (the torso uses the second)")
        self._k = np.arange(1, nh + 1, dtype=np.float64)
        G, self._offset = self._build_map(series, nh)
        # Basis arguments [2πkφ_l | 2πkφ_r] = t·rate + phase, φ_r = φ_l − ½; cos and sin parts of
        # the map are split so each is one contiguous array call.
        self._rate = np.tile(self._k * (2.0 * np.pi / self.period), 2)
        self._phase = np.concatenate([self._k * (2.0 * np.pi * self.phase0), self._k * (2.0 * np.pi * (self.phase0 - 0.5))])
        nh2 = 2 * nh
        self._Gc = np.ascontiguousarray(np.vstack([G[0:nh], G[nh2 : nh2 + nh]]))
        self._Gs = np.ascontiguousarray(np.vstack([G[nh:nh2], G[nh2 + nh :]]))
        self._ws: dict[int, tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]] = {}
        self._q1 = np.empty((1, n))
        self._v1 = np.empty((1, n))
        self._a1 = np.empty((1, n))
        self._t1 = np.empty(1)

    @classmethod
    def for_robot(cls, robot: object, **settings: float) -> "GaitReference":
        """The walking user of `robot` (a RobotModel built from a description): its joints' gait
        sources and A = Bᵀ as the link map. settings: the other constructor arguments."""
        desc = getattr(robot, "description", None)
        if desc is None or not getattr(desc, "has_gait", False):
            raise ValueError(f"GaitReference.for_robot: robot {getattr(robot, 'name', robot)!r} has no "
                             "gait sources in its description ([[joints]] gait = ...)")
        data = robot.create_data()  # type: ignore[attr-defined]
        B = np.array(robot.cuff_map(data, np.zeros(robot.nv)))  # type: ignore[attr-defined]
        return cls(joints=desc.joints, link_map=B.T, **settings)  # type: ignore[arg-type]

    def _build_map(self, series: tuple[FourierSeries, ...], nh: int) -> tuple[FloatArray, FloatArray]:
        """Linear map from the harmonic basis to [q0 | q̇0 | q̈0] (3n columns).

        Basis per time: [cos 2πkφ_l, sin 2πkφ_l, cos 2πkφ_r, sin 2πkφ_r], k = 1..nh. The series
        is differentiated analytically (exact q̇0, q̈0) and the anatomical signs and the joints'
        gait sources are folded in, so one evaluation is a handful of array calls for any number
        of times. The torso swing sin(2·2πφ_l) is the left leg's second sine harmonic.
        """
        k = self._k
        w = self.omega * k
        n = self.n
        G = np.zeros((4 * nh, 3 * n))
        offset = np.zeros(3 * n)
        by_source = {"hip": 0, "knee": 1, "ankle": 2}
        w2 = 2.0 * self.omega
        for col, jt in enumerate(self.joints):
            sg = self.sign[col]
            if jt.gait == "torso":
                G[nh + 1, col] = sg * self.torso_swing  # sin(2·2πφ_l)
                G[1, n + col] = sg * self.torso_swing * w2  # cos(2·2πφ_l)
                G[nh + 1, 2 * n + col] = -sg * self.torso_swing * w2 * w2
                offset[col] = sg * self.torso_lean
                continue
            if jt.gait == "none":
                continue
            s = series[by_source[jt.gait]]
            c0 = 2 * nh * (1 if jt.side == "r" else 0)  # cos block start, sin block = c0 + nh
            a = np.deg2rad(np.asarray(s.a))
            b = np.deg2rad(np.asarray(s.b))
            G[c0 : c0 + nh, col] = sg * a
            G[c0 + nh : c0 + 2 * nh, col] = sg * b
            G[c0 : c0 + nh, n + col] = sg * w * b
            G[c0 + nh : c0 + 2 * nh, n + col] = -sg * w * a
            G[c0 : c0 + nh, 2 * n + col] = -sg * w * w * a
            G[c0 + nh : c0 + 2 * nh, 2 * n + col] = -sg * w * w * b
            offset[col] = sg * np.deg2rad(s.a0)
        return G, offset

    def _workspace(self, T: int) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        ws = self._ws.get(T)
        if ws is None:
            nh2 = 2 * self._k.size
            n3 = 3 * self.n
            ws = (np.zeros((T, nh2)), np.zeros((T, nh2)), np.zeros((T, nh2)), np.zeros((T, n3)), np.zeros((T, n3)))
            self._ws[T] = ws
        return ws

    # -- preallocated -------------------------------------------------------------------
    def evaluate_stacked(self, t: FloatArray, out: FloatArray) -> None:
        """Write [q0 | q̇0 | q̈0] at the times t (T,) into a preallocated C-contiguous (T, 3n)
        array (the plant keeps its per-substep motion in one, so nothing is copied)."""
        arg, c, s, _, tmp = self._workspace(t.shape[0])
        np.multiply.outer(t, self._rate, out=arg)
        arg += self._phase
        np.cos(arg, out=c)
        np.sin(arg, out=s)
        np.dot(c, self._Gc, out=out)
        np.dot(s, self._Gs, out=tmp)
        out += tmp
        out += self._offset

    def evaluate_into(self, t: FloatArray, Q: FloatArray, V: FloatArray, A: FloatArray) -> None:
        """Write q0, q̇0, q̈0 at the times t (T,) into preallocated (T, n) outputs."""
        res = self._workspace(t.shape[0])[3]
        self.evaluate_stacked(t, res)
        n = self.n
        Q[:] = res[:, 0:n]
        V[:] = res[:, n : 2 * n]
        A[:] = res[:, 2 * n : 3 * n]

    def evaluate(self, t: float, q: FloatArray, v: FloatArray, a: FloatArray) -> None:
        self._t1[0] = _check_finite_time(t, "GaitReference.evaluate")
        self.evaluate_into(self._t1, self._q1, self._v1, self._a1)
        q[:] = self._q1[0]
        v[:] = self._v1[0]
        a[:] = self._a1[0]

    def evaluate_many(self, t: FloatArray | Sequence[float]) -> tuple[FloatArray, FloatArray, FloatArray]:
        tt = _as_times(t, "GaitReference.evaluate_many")
        Q = np.empty((tt.size, self.n))
        V = np.empty_like(Q)
        A = np.empty_like(Q)
        self.evaluate_into(tt, Q, V, A)
        return Q, V, A

    def anatomical_deg_many(self, t: FloatArray | Sequence[float]) -> FloatArray:
        """The same motion in anatomical degrees (flexion/dorsiflexion/forward lean positive)."""
        Q, _, _ = self.evaluate_many(t)
        return np.rad2deg(Q * self.sign)

    def pitch_many(self, t: FloatArray | Sequence[float]) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Absolute user segment pitch angles θ, θ̇, θ̈ (link order), each (len(t), m)."""
        if self.link_map is None:
            raise ValueError("GaitReference.pitch_many: no link_map (give one, or use for_robot)")
        Q, V, A = self.evaluate_many(t)
        return link_pitch(self.link_map, Q), link_pitch(self.link_map, V), link_pitch(self.link_map, A)


class StandingProfile:
    """A constant posture (joint coordinates), zero velocity and acceleration."""

    def __init__(self, posture: FloatArray | Sequence[float]) -> None:
        p = np.asarray(posture, dtype=np.float64).ravel()
        if p.size == 0 or not np.all(np.isfinite(p)):
            raise ValueError(f"StandingProfile: posture must be a non-empty finite vector, got {posture!r}")
        self.posture = p.copy()
        self.posture.flags.writeable = False

    @property
    def n(self) -> int:
        return int(self.posture.size)

    def evaluate(self, t: float, q: FloatArray, v: FloatArray, a: FloatArray) -> None:
        _check_finite_time(t, "StandingProfile.evaluate")
        q[:] = self.posture
        v.fill(0.0)
        a.fill(0.0)

    def evaluate_into(self, t: FloatArray, Q: FloatArray, V: FloatArray, A: FloatArray) -> None:
        for j in range(t.shape[0]):
            self.evaluate(float(t[j]), Q[j], V[j], A[j])

    def evaluate_many(self, t: FloatArray | Sequence[float]) -> tuple[FloatArray, FloatArray, FloatArray]:
        tt = _as_times(t, "StandingProfile.evaluate_many")
        Q = np.broadcast_to(self.posture, (tt.size, self.n)).copy()
        return Q, np.zeros_like(Q), np.zeros_like(Q)


@dataclass(frozen=True)
class _Blend:
    t0: float
    duration: float
    q0: FloatArray
    dq: FloatArray


class KeyframeProfile:
    """Keyframes (t_i, posture_i) joined by quintic blends s(τ) = 10τ³ − 15τ⁴ + 6τ⁵.

    The quintic has zero velocity and acceleration at both ends, so the profile is C² and each
    keyframe is a momentary stop; two consecutive keyframes with the same posture make a hold.
    Before the first keyframe and after the last one the posture is held.
    """

    def __init__(self, keyframes: Sequence[tuple[float, FloatArray | Sequence[float]]]) -> None:
        if len(keyframes) < 1:
            raise ValueError("KeyframeProfile: needs at least one (time, posture) keyframe")
        times = []
        postures = []
        for i, kf in enumerate(keyframes):
            try:
                t_i, p_i = kf
            except (TypeError, ValueError):
                raise ValueError(f"KeyframeProfile: keyframe {i} must be a (time, posture) pair, got {kf!r}") from None
            t_i = float(t_i)
            p = np.asarray(p_i, dtype=np.float64).ravel()
            if not np.isfinite(t_i):
                raise ValueError(f"KeyframeProfile: keyframe {i} time must be finite, got {t_i}")
            if not np.all(np.isfinite(p)):
                raise ValueError(f"KeyframeProfile: keyframe {i} posture must be finite, got {p}")
            if postures and p.shape != postures[0].shape:
                raise ValueError(
                    f"KeyframeProfile: keyframe {i} posture has {p.size} entries, keyframe 0 has {postures[0].size}"
                )
            if times and t_i <= times[-1]:
                raise ValueError(
                    f"KeyframeProfile: keyframe times must increase strictly; keyframe {i} at {t_i} after {times[-1]}"
                )
            times.append(t_i)
            postures.append(p)
        self.times = np.array(times)
        self.postures = np.array(postures)  # (K, n)

    @property
    def n(self) -> int:
        return int(self.postures.shape[1])

    def evaluate(self, t: float, q: FloatArray, v: FloatArray, a: FloatArray) -> None:
        t = _check_finite_time(t, "KeyframeProfile.evaluate")
        times = self.times
        if t <= times[0] or times.size == 1:
            q[:] = self.postures[0]
            v.fill(0.0)
            a.fill(0.0)
            return
        if t >= times[-1]:
            q[:] = self.postures[-1]
            v.fill(0.0)
            a.fill(0.0)
            return
        i = int(np.searchsorted(times, t, side="right")) - 1
        T = times[i + 1] - times[i]
        tau = (t - times[i]) / T
        s, ds, dds = _quintic(tau)
        p0 = self.postures[i]
        dp = self.postures[i + 1] - p0
        np.multiply(dp, s, out=q)
        q += p0
        np.multiply(dp, ds / T, out=v)
        np.multiply(dp, dds / (T * T), out=a)

    def evaluate_into(self, t: FloatArray, Q: FloatArray, V: FloatArray, A: FloatArray) -> None:
        for j in range(t.shape[0]):
            self.evaluate(float(t[j]), Q[j], V[j], A[j])

    def evaluate_many(self, t: FloatArray | Sequence[float]) -> tuple[FloatArray, FloatArray, FloatArray]:
        tt = _as_times(t, "KeyframeProfile.evaluate_many")
        Q = np.empty((tt.size, self.n))
        V = np.empty_like(Q)
        A = np.empty_like(Q)
        for j, tj in enumerate(tt):
            self.evaluate(float(tj), Q[j], V[j], A[j])
        return Q, V, A


def _quintic(tau: float) -> tuple[float, float, float]:
    """Minimum-jerk blend s(τ) and its first two τ-derivatives, τ ∈ [0, 1]."""
    t2 = tau * tau
    t3 = t2 * tau
    s = t3 * (10.0 - 15.0 * tau + 6.0 * t2)
    ds = 30.0 * t2 * (1.0 - 2.0 * tau + t2)
    dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2)
    return s, ds, dds


@dataclass(frozen=True)
class SinusoidPath:
    """1-DOF user path x(t) = offset + Σ amplitude_k sin(ω_k t + phase_k) (paper section 2.2).

    Default: 0.05 sin(t), a slow motion of the same frequency as the paper's f = 0.1 sin t.
    """

    amplitudes: tuple[float, ...] = (0.05,)
    omegas: tuple[float, ...] = (1.0,)
    phases: tuple[float, ...] = (0.0,)
    offset: float = 0.0
    _arr: tuple[FloatArray, FloatArray, FloatArray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (len(self.amplitudes) == len(self.omegas) == len(self.phases)) or not self.amplitudes:
            raise ValueError(
                "SinusoidPath: amplitudes, omegas and phases need the same non-zero length, got "
                f"{len(self.amplitudes)}, {len(self.omegas)}, {len(self.phases)}"
            )
        arrs = tuple(np.asarray(x, dtype=np.float64) for x in (self.amplitudes, self.omegas, self.phases))
        if not all(np.all(np.isfinite(x)) for x in arrs) or not np.isfinite(self.offset):
            raise ValueError("SinusoidPath: all parameters must be finite")
        object.__setattr__(self, "_arr", arrs)

    @property
    def n(self) -> int:
        return 1

    def evaluate(self, t: float, q: FloatArray, v: FloatArray, a: FloatArray) -> None:
        t = _check_finite_time(t, "SinusoidPath.evaluate")
        amp, w, ph = self._arr
        x = 0.0
        dx = 0.0
        ddx = 0.0
        for k in range(amp.size):
            arg = w[k] * t + ph[k]
            s, c = np.sin(arg), np.cos(arg)
            x += amp[k] * s
            dx += amp[k] * w[k] * c
            ddx -= amp[k] * w[k] * w[k] * s
        q[0] = self.offset + x
        v[0] = dx
        a[0] = ddx

    def evaluate_into(self, t: FloatArray, Q: FloatArray, V: FloatArray, A: FloatArray) -> None:
        for j in range(t.shape[0]):
            self.evaluate(float(t[j]), Q[j], V[j], A[j])

    def evaluate_many(self, t: FloatArray | Sequence[float]) -> tuple[FloatArray, FloatArray, FloatArray]:
        tt = _as_times(t, "SinusoidPath.evaluate_many")
        amp, w, ph = self._arr
        arg = tt[:, None] * w + ph
        Q = (self.offset + np.sin(arg) @ amp)[:, None]
        V = (np.cos(arg) @ (amp * w))[:, None]
        A = (-np.sin(arg) @ (amp * w * w))[:, None]
        return Q, V, A
