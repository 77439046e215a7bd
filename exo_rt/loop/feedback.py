"""The daemon's policy for a cycle whose feedback is incomplete or late: pure, no I/O, no clock.

On a real-time bench (the plant on the wall clock, not waiting for the controller) a cycle can
start before some node's frame of that period arrived, or the daemon can wake up late and skip
deadlines. The stated policy, per cycle ``k``:

1. **Age.** Every per-cycle feedback slot (one message: a drive's feedback, a cuff sensor, an IMU)
   has the cycle of the sample it holds; its age is ``k - that cycle`` (0: fresh this cycle).
   Frames that come after their cycle's window are still used, with their own cycle (age 1 in the
   next cycle, not 0).
2. **Hold or predict.** A position whose slot is older than 0 is predicted from its last sample
   and the velocity measured with it: ``q = q_last + v_last · h · dt`` (joint encoders ``q``
   with the drive's ``v``; the user's IMU angle ``q0`` with its rate ``v0``), with ``h = min(age,
   max_predict_periods)`` so that a long gap never extrapolates far. Velocities, accelerations
   and cuff moments are held (their last sample). ``policy = "hold"`` holds positions too.
3. **Elapsed time.** The control step integrates over the periods since the previous control step
   (``elapsed_periods`` of ``ControlPipeline.step``: deadlines skipped by an overrun count), so
   the impedance model and the estimators advance with the wall clock, not with the cycle count.
   ``elapsed = "steps"`` integrates one period per control step instead: for a co-simulated plant
   that steps once per SYNC (the bench's ``--lockstep``), whose physics time is the step count;
   a slot's age (items 1, 2, 5) is then counted in control steps too, not in deadlines.
   Such a plant answers every SYNC once, so in steps mode a slot that had this step's answer
   at the previous control step and got a frame since, before this cycle's collection (the
   hardware takes those in as late, ``slot_late``), holds the answer to this cycle's SYNC: age 0.
   (The daemon's start of a cycle sends SYNC, then takes in what is queued: a daemon delayed
   between the two finds the cycle's own answers there; measured on the lockstep bench, all
   slots of a bus at once in 0.04-0.7 % of the cycles.)
4. **No adaptation on stale data.** ``fresh`` is False whenever any slot is older than 0; the
   pipeline then computes the command with the held parameter estimate and does not step the
   adaptation (``ControlPipeline.step(..., fresh=False)``).
5. **Fault when it persists.** A slot older than ``max_missing_cycles`` (consecutive cycles
   without a new sample) sets ``persisted``: the daemon faults (its feedback is no longer a
   measurement of the robot). Slots never heard are reported but do not predict. In a daemon
   config without ``[loop.feedback] max_missing_cycles`` the bound is the lifecycle's
   ``heartbeat_timeout_cycles`` (exo_rt.loop.config), so both detectors agree on a silent node.

Everything is counted (``FeedbackStats``): cycles, incomplete cycles, predicted and held values,
cycles run with elapsed > 1, the largest age, the trips of the persistence bound.

Settings come from the daemon config's ``[loop.feedback]`` table (``FeedbackSettings.from_dict``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from bisect import bisect_right

import numpy as np

__all__ = ["FeedbackPolicy", "FeedbackSettings", "FeedbackStats", "FeedbackVerdict", "SLOT_KINDS"]

# what a slot's frame carries: (kind, index) per value; positions and their rates
SLOT_KINDS = ("q", "v", "f", "q0", "v0", "a0")
_PAIRS = (("q", "v"), ("q0", "v0"))  # position predicted from the rate measured with it
POLICIES = ("predict", "hold")
ELAPSED = ("deadlines", "steps")  # wall-clock periods since the previous step | one per step
NEVER = -(1 << 62)


class FeedbackSettingsError(ValueError):
    """[loop.feedback] is malformed (the message names the key)."""


@dataclass(frozen=True)
class FeedbackSettings:
    policy: str = "predict"
    max_predict_periods: int = 5
    max_missing_cycles: int = 50
    elapsed: str = "deadlines"

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, where: str = "loop.feedback") -> "FeedbackSettings":
        d = dict(d or {})
        known = ("policy", "max_predict_periods", "max_missing_cycles", "elapsed")
        unknown = sorted(set(d) - set(known))
        if unknown:
            raise FeedbackSettingsError(f"[{where}]: unknown key(s) {unknown}; known: {list(known)}")
        policy = d.get("policy", cls.policy)
        if policy not in POLICIES:
            raise FeedbackSettingsError(f"[{where}] policy: must be one of {list(POLICIES)}, got {policy!r}")
        elapsed = d.get("elapsed", cls.elapsed)
        if elapsed not in ELAPSED:
            raise FeedbackSettingsError(f"[{where}] elapsed: must be one of {list(ELAPSED)}, got {elapsed!r}")
        out = {"policy": policy, "elapsed": elapsed}
        for key, lo in (("max_predict_periods", 0), ("max_missing_cycles", 1)):
            v = d.get(key, getattr(cls, key))
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise FeedbackSettingsError(f"[{where}] {key}: must be an integer >= {lo}, got {v!r}")
            out[key] = v
        return cls(**out)


@dataclass
class FeedbackStats:
    cycles: int = 0
    incomplete: int = 0  # cycles with at least one slot older than 0 (adaptation not stepped)
    elapsed_over_one: int = 0  # control steps over more than one period (skipped deadlines)
    predicted: int = 0  # position values extrapolated
    held: int = 0  # other values of old slots (velocities, moments, accelerations) held
    never_heard: int = 0  # slot-cycles of slots without any sample yet
    answered_early: int = 0  # steps mode: slot-cycles whose answer came before the collection
    persisted: int = 0  # cycles with a slot older than max_missing_cycles
    max_age: int = 0
    missing_per_slot: list[int] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return dict(vars(self))


@dataclass
class FeedbackVerdict:
    """One cycle's decision; preallocated and overwritten by ``apply``."""

    fresh: bool = True
    missing: int = 0  # slots older than 0
    max_age: int = 0
    persisted: bool = False
    elapsed_periods: int = 1


class FeedbackPolicy:
    """The module docstring's policy over ``slots``: per slot, the (kind, index) values its frame
    carries (``SLOT_KINDS``). ``apply`` edits a measurement whose arrays hold each value's last
    sample (``q, v, f, q0, v0, a0`` attributes) in place."""

    def __init__(self, settings: FeedbackSettings, dt: float,
                 slots: Sequence[Sequence[tuple[str, int]]]) -> None:
        if dt <= 0:
            raise ValueError(f"FeedbackPolicy: dt must be > 0, got {dt}")
        self.settings = settings
        self.dt = float(dt)
        self.n_slots = len(slots)
        self.stats = FeedbackStats(missing_per_slot=[0] * self.n_slots)
        self.verdict = FeedbackVerdict()
        self._k_prev: int | None = None
        self._per_step = settings.elapsed == "steps"
        self._steps: list[int] = []  # steps mode: the cycles of the latest control steps, ascending
        self._steps_kept = settings.max_missing_cycles + 2
        where: dict[tuple[str, int], int] = {}
        for s, values in enumerate(slots):
            for kind, idx in values:
                if kind not in SLOT_KINDS:
                    raise ValueError(f"FeedbackPolicy: slot {s}: unknown kind {kind!r}; kinds: {SLOT_KINDS}")
                where[(kind, int(idx))] = s
        # (position kind, rate kind, [(index, slot)]) for the predicted positions
        self._pred: list[tuple[str, str, list[tuple[int, int]]]] = []
        for pos, rate in _PAIRS:
            pairs = [(i, s) for (k, i), s in sorted(where.items()) if k == pos and where.get((rate, i)) == s]
            if pairs:
                self._pred.append((pos, rate, pairs))
        predicted = {(pos, i) for pos, _rate, pairs in self._pred for i, _s in pairs}
        self._held_per_slot = np.zeros(max(self.n_slots, 1), dtype=np.int64)
        self._pred_per_slot = np.zeros(max(self.n_slots, 1), dtype=np.int64)
        for value, s in where.items():
            if value in predicted:
                self._pred_per_slot[s] += 1
            else:
                self._held_per_slot[s] += 1
        self._old = [0] * self.n_slots  # per slot: its age if older than 0, else 0 (apply's scratch)
        self._held_list = self._held_per_slot.tolist()
        self._pred_list = self._pred_per_slot.tolist()
        # steps mode: each slot's late-frame count and freshness at the previous control step
        # (the hardware's slot arrays have one entry for no slots, too)
        self._late_prev = np.zeros(max(self.n_slots, 1), dtype=np.int64)
        self._fresh_prev = [False] * self.n_slots
        self._all_fresh_prev = False
        self._prev_valid = False

    def reset(self) -> None:
        """Forget the previous control step (a re-arm): the next one integrates one period."""
        self._k_prev = None
        self._steps.clear()
        self._prev_valid = False

    def elapsed(self, k: int) -> int:
        """Periods since the previous control step (1 on the first), and remember ``k``."""
        e = 1 if self._per_step or self._k_prev is None or k <= self._k_prev else k - self._k_prev
        self._k_prev = k
        return e

    def apply(self, k: int, slot_cycle: np.ndarray, meas: Any,
              slot_late: np.ndarray | None = None, all_fresh: bool | None = None) -> FeedbackVerdict:
        """Cycle ``k``: ``slot_cycle[s]`` is the cycle of slot s's held sample (<= NEVER // 2 if
        never heard). ``meas`` holds every value's last sample, refreshed each cycle (a copy: the
        prediction is written into it in place, so it must not accumulate over cycles).
        ``slot_late[s]``: frames of slot s taken in as late so far (a running count; steps mode
        uses it, module docstring item 3). ``all_fresh``: ``slot_cycle.min() >= k`` when the
        caller already knows it (the daemon's kernel, exo_rt.loop.glue_kernel), None: computed."""
        v = self._apply(k, slot_cycle, meas, slot_late, all_fresh)
        if self._per_step and slot_late is not None:
            np.copyto(self._late_prev, slot_late)
            self._prev_valid = True
        return v

    def _apply(self, k: int, slot_cycle: np.ndarray, meas: Any,
               slot_late: np.ndarray | None, all_fresh: bool | None = None) -> FeedbackVerdict:
        v = self.verdict
        st = self.stats
        st.cycles += 1
        v.elapsed_periods = self.elapsed(k)
        if v.elapsed_periods > 1:
            st.elapsed_over_one += 1
        steps = self._steps
        if self._per_step:
            if steps and k <= steps[-1]:
                steps.clear()
            steps.append(k)
            if len(steps) > self._steps_kept:
                del steps[0]
        if all_fresh is None:
            all_fresh = self.n_slots == 0 or int(slot_cycle.min()) >= k
        if self.n_slots == 0 or all_fresh:  # the usual cycle: all fresh
            v.fresh, v.missing, v.max_age, v.persisted = True, 0, 0, False
            self._all_fresh_prev = True
            return v
        # a few slots: plain Python over ints beats numpy's per-call overhead here
        cyc = slot_cycle.tolist()
        missing = max_age = 0
        never_any = False
        old = self._old
        fresh_prev = self._fresh_prev
        # steps mode: one answer per SYNC, so a frame since a step that had its answer is this
        # step's (module docstring item 3)
        early = self._per_step and slot_late is not None and self._prev_valid
        late = slot_late.tolist() if early else ()
        late_prev = self._late_prev.tolist() if early else ()
        all_prev = self._all_fresh_prev
        for s_, c in enumerate(cyc):
            if c <= NEVER // 2:
                never_any = True
                st.never_heard += 1
                missing += 1
                st.missing_per_slot[s_] += 1
                old[s_] = 0
                fresh_prev[s_] = False
                continue
            a = k - c
            if a > 0 and early and (all_prev or fresh_prev[s_]) and late[s_] > late_prev[s_]:
                a = 0
                st.answered_early += 1
            elif a > 0 and self._per_step:  # control steps since the sample (older than kept: all)
                a = len(steps) - bisect_right(steps, c) if c >= steps[0] else len(steps)
            fresh_prev[s_] = a <= 0
            if a > 0:
                missing += 1
                st.missing_per_slot[s_] += 1
                if a > max_age:
                    max_age = a
            old[s_] = a if a > 0 else 0
        self._all_fresh_prev = False
        v.missing, v.max_age = missing, max_age
        v.fresh = missing == 0
        if not missing:
            v.persisted = False
            return v
        st.incomplete += 1
        v.persisted = max_age > self.settings.max_missing_cycles or never_any
        if max_age > st.max_age:
            st.max_age = max_age
        if v.persisted:
            st.persisted += 1
        held, pred = self._held_list, self._pred_list
        predict = self.settings.policy == "predict" and self.settings.max_predict_periods > 0
        for s_, a in enumerate(old):
            if a:
                st.held += held[s_] if predict else held[s_] + pred[s_]
        if predict:
            hmax = self.settings.max_predict_periods
            dt = self.dt
            for pos, rate, pairs in self._pred:
                x, r = getattr(meas, pos), getattr(meas, rate)
                for i, s_ in pairs:
                    a = old[s_]
                    if a:
                        x[i] = x[i] + r[i] * ((a if a < hmax else hmax) * dt)
                        st.predicted += 1
        return v
