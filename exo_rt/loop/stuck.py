"""Stuck-sensor detection: a channel frozen while an independent channel says it must move.

Pure: no I/O, no clock; one ``update`` per executed cycle with that cycle's raw measurement (the
hardware's decoded values, before any filter or prediction), preallocated state.

Why "frozen" alone is no fault: a quantised encoder on a robot at rest repeats its value for as
long as the wearer stands still, and while the bench holds the robot at the user's initial
posture every frame carries the same sample. A channel is only implausible when it stays frozen
while the thing it measures moves, and "moves" has to come from another sensor: a frozen encoder
is detected by the user's segment angle from the IMU (the robot is strapped to the user: when the
user's knee turns by δ, the robot's knee turns with it), a frozen IMU channel by the encoder of
the same joint or by the cuff on the link that joint carries (a controller that follows a frozen
IMU holds the robot still: the encoders stop with it, the cuff moments do not), a frozen cuff
moment by the encoder of the joint that carries the cuff's link.
At rest nothing moves, so nothing is detected; no reference, no detection.

Rule, per monitored channel ``x`` with reference ``r`` and threshold ``δ`` (``StuckSettings``):

    frozen(c)  = the last ``window`` samples of x are identical (bit for bit: a decoded DBC value
                 that did not change on the wire)
    moved(c)   = |r(c) − r(c − window + 1)| >= δ, the reference's displacement across those same
                 samples, true for ``confirm`` consecutive cycles (one glitching reference sample
                 is not motion)
    stuck(c)   = frozen(c) and moved(c)

so a channel is never called stuck fewer than ``window`` samples after it froze (counted from the
last sample it still carried before freezing), and is called stuck at the first cycle after that
in which its reference has moved by δ within the window for ``confirm`` cycles in a row. A slow
drift of the reference (an IMU's angle estimate walking off at rest) moves less than δ within one
window and is never motion. The thresholds are far above the sensors' noise (defaults: 0.05 rad
against 5e-3 rad IMU angle noise; 0.5 rad/s against 1e-2 rad/s rate noise), so a reference at
rest never moves by chance.

Channels are indices into the packed measurement vector the fault monitor already builds,
``[q (n), v (n), f (m), q0 (n), v0 (n), a0 (n)]``; ``default_channels`` pairs them as above for a
robot with ``n`` joints and ``m`` cuff links, leaving out what the bus does not carry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["StuckChannel", "StuckDetector", "StuckSettings", "default_channels", "link_joints",
           "packed_names", "present_on_bus"]

ANGLE, RATE, MOMENT = "angle", "rate", "moment"


@dataclass(frozen=True)
class StuckSettings:
    """``window`` samples (0 = detection off), ``confirm`` cycles, thresholds by reference kind."""

    window: int = 50
    confirm: int = 5
    angle_rad: float = 0.05
    rate_rad_s: float = 0.5
    moment_nm: float = 10.0

    def __post_init__(self) -> None:
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 0 \
                or self.window == 1:
            raise ValueError(f"stuck window must be 0 (off) or an integer >= 2 samples, got {self.window!r}")
        if isinstance(self.confirm, bool) or not isinstance(self.confirm, int) or self.confirm < 1:
            raise ValueError(f"stuck confirm must be an integer >= 1 cycles, got {self.confirm!r}")
        for name in ("angle_rad", "rate_rad_s", "moment_nm"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"stuck {name} must be a finite number > 0, got {v!r}")

    @property
    def enabled(self) -> bool:
        return self.window > 0

    def threshold(self, kind: str) -> float:
        return {ANGLE: self.angle_rad, RATE: self.rate_rad_s, MOMENT: self.moment_nm}[kind]


@dataclass(frozen=True)
class StuckChannel:
    """Channel ``index`` is checked against reference ``ref`` (both packed-vector indices)."""

    index: int
    ref: int
    kind: str  # ANGLE, RATE or MOMENT: which threshold the reference's displacement is held to
    name: str  # for the log line: "position knee_l"
    ref_name: str


def packed_names(joints: Sequence[str], links: Sequence[str]) -> list[str]:
    """Names of the packed measurement vector's entries, in its order."""
    out = [f"position {j}" for j in joints] + [f"velocity {j}" for j in joints]
    out += [f"cuff moment {link}" for link in links]
    for what in ("user angle", "user rate", "user accel"):
        out += [f"{what} {j}" for j in joints]
    return out


def default_channels(joints: Sequence[str], links: Sequence[str], link_joint: Sequence[int],
                     present: Sequence[bool] | np.ndarray) -> list[StuckChannel]:
    """The module docstring's pairing for ``n`` joints and ``m`` cuff links.

    ``link_joint[l]``: index of the joint whose motion moves cuff link ``l`` (the joint the link
    hangs from); ``present``: per packed entry, whether the bus carries it (a channel or a
    reference the bus does not carry, e.g. a robot without IMUs, is never checked: its zeros
    would look frozen)."""
    n, m = len(joints), len(links)
    names = packed_names(joints, links)
    if len(present) != len(names):
        raise ValueError(f"present: expected {len(names)} entries (5 n + m), got {len(present)}")
    if len(link_joint) != m or any(not -1 <= j < n for j in link_joint):
        raise ValueError(f"link_joint: expected {m} joint indices in [0, {n}) or -1, got {list(link_joint)}")
    Q, V, F, Q0, V0, A0 = 0, n, 2 * n, 2 * n + m, 3 * n + m, 4 * n + m
    pairs: list[tuple[int, int, str]] = []
    for i in range(n):
        pairs += [(Q + i, Q0 + i, ANGLE), (V + i, V0 + i, RATE),  # the robot's joint, by the user's
                  (Q0 + i, Q + i, ANGLE), (V0 + i, V + i, RATE), (A0 + i, V + i, RATE)]  # and back
    pairs += [(F + k, Q + link_joint[k], ANGLE) for k in range(m) if link_joint[k] >= 0]
    # and the user's segment angle by the cuff on the link its joint carries: a frozen IMU angle
    # makes a controller that follows it hold the robot still (the encoders stop too), while the
    # user pulls on the cuffs
    pairs += [(Q0 + link_joint[k], F + k, MOMENT) for k in range(m) if link_joint[k] >= 0]
    return [StuckChannel(c, r, kind, names[c], names[r]) for c, r, kind in pairs
            if present[c] and present[r]]


class StuckDetector:
    """The module docstring's rule over ``channels``; ``update`` once per executed cycle."""

    def __init__(self, settings: StuckSettings, channels: Sequence[StuckChannel],
                 compiled: bool | None = None) -> None:
        """``compiled``: the numba kernel (exo_rt.loop.stuck_kernel; default: when
        exo_rt.control.compiled.enabled()) or the numpy statement of the same rule."""
        self.settings = settings
        self.channels = tuple(channels)
        c = len(self.channels)
        self.enabled = settings.enabled and c > 0
        w = max(settings.window, 2)
        self._idx = np.array([ch.index for ch in self.channels], dtype=np.int64)
        self._ref_idx = np.array([ch.ref for ch in self.channels], dtype=np.int64)
        self._thr = np.array([settings.threshold(ch.kind) for ch in self.channels])
        self._x = np.zeros(c)
        self._x0 = np.full(c, np.nan)  # the value of the current frozen run (NaN: none yet)
        self._r = np.zeros(c)
        self._ring = np.zeros((w, c))  # the reference's last ``window`` samples
        self._run = np.zeros(c, dtype=np.int64)  # samples in the current frozen run
        self._moved = np.zeros(c, dtype=np.int64)  # consecutive cycles the reference moved
        self._same = np.zeros(c, dtype=bool)
        self._new = np.zeros(c, dtype=bool)
        self._disp = np.zeros(c)
        self._ok = np.zeros(c, dtype=bool)
        self._stuck = np.zeros(c, dtype=bool)
        self.samples = 0
        self._pos = 0
        self.window = w
        self.confirm = settings.confirm
        if compiled is None:
            from exo_rt.control.compiled import enabled

            compiled = enabled()
        self._kernel = None
        if compiled and self.enabled:
            from exo_rt.control.compiled import load_kernels

            self._kernel = load_kernels("exo_rt.loop.stuck_kernel").update
            self._state = np.zeros(2, dtype=np.int64)

    def reset(self) -> None:
        """Forget every run (e.g. a sensor node restarted)."""
        self._x0.fill(np.nan)
        self._run.fill(0)
        self._moved.fill(0)
        self.samples = 0
        self._pos = 0
        if self._kernel is not None:
            self._state.fill(0)

    def update(self, packed: np.ndarray) -> int:
        """Take this cycle's packed measurement; the first stuck channel's position in
        ``channels``, or -1 if none (or detection is off)."""
        if not self.enabled:
            return -1
        if self._kernel is not None:
            return int(self._kernel(packed, self._idx, self._ref_idx, self._thr, self._x0, self._run,
                                    self._moved, self._ring, self._state, self._disp, self.window,
                                    self.confirm))
        return self._update_numpy(packed)

    def _update_numpy(self, packed: np.ndarray) -> int:
        x, r = self._x, self._r
        np.take(packed, self._idx, out=x)
        np.take(packed, self._ref_idx, out=r)
        # a run continues while the value repeats bit for bit (NaN never does: no run)
        same, new = self._same, self._new
        np.equal(x, self._x0, out=same)
        np.logical_not(same, out=new)
        run = self._run
        run += 1
        run *= same
        run += new  # a new run starts with this sample
        np.copyto(self._x0, x, where=new)
        # the reference's displacement across the window (before it holds ``window`` samples:
        # since the first one)
        w = self.window
        ring = self._ring
        ring[self._pos] = r
        oldest = ring[(self._pos + 1) % w] if self.samples >= w - 1 else ring[0]
        self._pos = (self._pos + 1) % w
        self.samples += 1
        disp = self._disp
        np.subtract(r, oldest, out=disp)
        np.abs(disp, out=disp)
        np.greater_equal(disp, self._thr, out=self._ok)
        moved = self._moved
        moved += 1
        moved *= self._ok
        np.greater_equal(run, w, out=self._stuck)
        np.greater_equal(moved, self.confirm, out=self._ok)
        self._stuck &= self._ok
        if not self._stuck.any():
            return -1
        return int(np.argmax(self._stuck))

    def frozen_value(self, i: int) -> float:
        return float(self._x0[i])

    def describe(self, i: int) -> str:
        """One line for the log: which channel, its frozen value and what its reference did."""
        ch = self.channels[i]
        return (f"{ch.name} frozen at {self._x0[i]:.6g} for {int(self._run[i])} samples while "
                f"{ch.ref_name} moved {self._disp[i]:.4g} within {self.window} samples "
                f"(threshold {self._thr[i]:.4g})")


def link_joints(robot: object) -> list[int]:
    """Per cuff link, the index (in ``robot.joint_names``) of the joint its cuff frame hangs
    from: the joint whose motion moves that link (from the URDF tree, not from names); -1 if
    that joint is not actuated (no encoder to check the cuff against)."""
    model = robot.model  # type: ignore[attr-defined]
    names = list(robot.joint_names)  # type: ignore[attr-defined]
    out = []
    for fid in robot.cuff_frame_ids:  # type: ignore[attr-defined]
        joint = model.names[model.frames[fid].parentJoint]
        out.append(names.index(joint) if joint in names else -1)
    return out


PACKED_ROLES = (("position", "joint"), ("velocity", "joint"), ("cuff", "link"), ("user_angle", "joint"),
                ("user_rate", "joint"), ("user_accel", "joint"))


def present_on_bus(desc: object, joints: Sequence[str], links: Sequence[str]) -> list[bool]:
    """Per packed entry, whether the bus description maps a signal to it (``desc.ref(role,
    owner)``, exo_rt.loop.busdesc): what the bus does not carry stays 0.0 and is never checked."""
    out: list[bool] = []
    for role, kind in PACKED_ROLES:
        for owner in (joints if kind == "joint" else links):
            out.append(desc.ref(role, owner) is not None)  # type: ignore[attr-defined]
    return out
