"""The daemon's late/incomplete feedback policy (exo_rt.loop.feedback), one test per branch: fresh
cycles untouched, positions predicted from their own velocity over the slot's age (bounded),
everything else held, ``hold`` policy, persistence bound (both sides), never-heard slots, elapsed
periods over skipped deadlines (or one per step for a lockstep plant), a lockstep answer taken in
before the collection, config errors."""

from __future__ import annotations

import numpy as np
import pytest

from exo_rt.loop.feedback import (NEVER, FeedbackPolicy, FeedbackSettings, FeedbackSettingsError)

DT = 1e-3
N, M = 3, 2


class Meas:
    def __init__(self) -> None:
        self.q = np.array([0.1, 0.2, 0.3])
        self.v = np.array([1.0, -2.0, 0.5])
        self.f = np.array([3.0, -4.0])
        self.q0 = np.array([0.01, 0.02, 0.03])
        self.v0 = np.array([0.5, 0.25, -1.0])
        self.a0 = np.array([7.0, 8.0, 9.0])


# slots: one drive per joint (q, v), one cuff sensor (f of both links), one IMU (q0, v0, a0 of all)
SLOTS = [[("q", j), ("v", j)] for j in range(N)] + [[("f", 0), ("f", 1)]] + [
    [(kind, j) for j in range(N) for kind in ("q0", "v0", "a0")]]
DRIVE0, DRIVE2, CUFF, IMU = 0, 2, 3, 4


def _policy(**kw) -> FeedbackPolicy:
    return FeedbackPolicy(FeedbackSettings(**kw), DT, SLOTS)


def _cycles(k: int, old: dict[int, int] | None = None) -> np.ndarray:
    c = np.full(len(SLOTS), k, dtype=np.int64)
    for s, age in (old or {}).items():
        c[s] = k - age
    return c


def test_fresh_cycle_changes_nothing() -> None:
    pol, m, ref = _policy(), Meas(), Meas()
    v = pol.apply(100, _cycles(100), m)
    assert v.fresh and v.missing == 0 and not v.persisted
    for name in ("q", "v", "f", "q0", "v0", "a0"):
        assert np.array_equal(getattr(m, name), getattr(ref, name))
    assert pol.stats.incomplete == 0 and pol.stats.cycles == 1


@pytest.mark.parametrize("age, h", [(1, 1), (3, 3), (5, 5), (9, 5)])  # max_predict_periods = 5
def test_old_drive_position_predicted_from_its_velocity_bounded(age: int, h: int) -> None:
    pol, m, ref = _policy(max_predict_periods=5), Meas(), Meas()
    v = pol.apply(100, _cycles(100, {DRIVE0: age}), m)
    assert not v.fresh and v.missing == 1 and v.max_age == age
    assert m.q[0] == ref.q[0] + ref.v[0] * h * DT
    assert np.array_equal(m.q[1:], ref.q[1:])  # other joints' fresh samples untouched
    assert np.array_equal(m.v, ref.v)  # the velocity itself is held
    assert pol.stats.predicted == 1 and pol.stats.held == 1 and pol.stats.incomplete == 1
    assert pol.stats.missing_per_slot[DRIVE0] == 1


def test_imu_angle_predicted_from_its_rate_moments_and_accelerations_held() -> None:
    pol, m, ref = _policy(), Meas(), Meas()
    pol.apply(50, _cycles(50, {IMU: 2, CUFF: 2}), m)
    assert np.array_equal(m.q0, ref.q0 + ref.v0 * 2 * DT)
    assert np.array_equal(m.v0, ref.v0) and np.array_equal(m.a0, ref.a0)
    assert np.array_equal(m.f, ref.f)  # no rate for a moment: held
    assert pol.stats.predicted == N and pol.stats.held == 2 * N + M


def test_hold_policy_holds_positions_too() -> None:
    pol, m, ref = _policy(policy="hold"), Meas(), Meas()
    v = pol.apply(10, _cycles(10, {DRIVE2: 2, IMU: 1}), m)
    assert not v.fresh
    assert np.array_equal(m.q, ref.q) and np.array_equal(m.q0, ref.q0)
    assert pol.stats.predicted == 0 and pol.stats.held == 2 + 3 * N


def test_position_without_a_rate_in_its_own_frame_is_held() -> None:
    slots = [[("q", 0)], [("v", 0)]]  # velocity in another frame: not a sample of the same instant
    pol = FeedbackPolicy(FeedbackSettings(), DT, slots)
    m, ref = Meas(), Meas()
    pol.apply(5, np.array([4, 5]), m)
    assert m.q[0] == ref.q[0] and pol.stats.predicted == 0 and pol.stats.held == 1


def test_persistence_bound_faults_only_past_it() -> None:
    pol = _policy(max_missing_cycles=20)
    assert not pol.apply(1000, _cycles(1000, {CUFF: 20}), Meas()).persisted  # at the bound: not yet
    v = pol.apply(1001, _cycles(1001, {CUFF: 21}), Meas())
    assert v.persisted and v.max_age == 21 and pol.stats.persisted == 1 and pol.stats.max_age == 21


def test_never_heard_slot_is_not_predicted_and_persists() -> None:
    pol, m, ref = _policy(), Meas(), Meas()
    c = _cycles(7)
    c[DRIVE0] = NEVER
    v = pol.apply(7, c, m)
    assert v.persisted and not v.fresh and v.max_age == 0
    assert np.array_equal(m.q, ref.q)  # nothing to predict from
    assert pol.stats.never_heard == 1 and pol.stats.predicted == 0


def test_elapsed_periods_count_skipped_deadlines() -> None:
    pol = _policy()
    got = [pol.apply(k, _cycles(k), Meas()).elapsed_periods for k in (10, 11, 14, 15)]
    assert got == [1, 1, 3, 1] and pol.stats.elapsed_over_one == 1
    pol.reset()  # a re-arm: the next step is one period
    assert pol.apply(40, _cycles(40), Meas()).elapsed_periods == 1


def test_elapsed_steps_integrates_one_period_per_control_step() -> None:
    """A co-simulated plant (lockstep) steps once per SYNC: skipped deadlines are no physics time."""
    pol = _policy(elapsed="steps")
    got = [pol.apply(k, _cycles(k), Meas()).elapsed_periods for k in (10, 11, 14, 15)]
    assert got == [1, 1, 1, 1] and pol.stats.elapsed_over_one == 0


def test_steps_mode_counts_a_slot_age_in_control_steps() -> None:
    """Lockstep: a sample from cycle 11 is 2 control steps old at cycle 20 when the steps ran at
    11, 14, 20 (a stall skipped deadlines, not physics); the deadline count would say 9."""
    pol, wall = _policy(elapsed="steps", max_missing_cycles=3), _policy(max_missing_cycles=3)
    for k in (11, 14):
        pol.apply(k, _cycles(k), Meas())
        wall.apply(k, _cycles(k), Meas())
    m = Meas()
    v = pol.apply(20, _cycles(20, {DRIVE0: 9}), m)
    assert v.max_age == 2 and not v.persisted and not v.fresh
    assert m.q[0] == pytest.approx(0.1 + 1.0 * 2 * DT)  # predicted over 2 periods
    w = wall.apply(20, _cycles(20, {DRIVE0: 9}), Meas())
    assert w.max_age == 9 and w.persisted
    for k in (21, 22):  # no new sample: 4 steps old at 22 > 3: persisted
        v = pol.apply(k, _cycles(k, {DRIVE0: k - 11}), Meas())
    assert v.max_age == 4 and v.persisted


def test_steps_mode_an_answer_taken_in_before_the_collection_is_this_cycles() -> None:
    """Lockstep (one answer per SYNC): the daemon's start of cycle k sends SYNC k, then takes in
    what is queued as late frames of k - 1; when the daemon was delayed in between, cycle k's
    own answers are among them (the bench's incomplete cycles: 0.04-0.7 %). A slot that had its
    answer at the previous step and got a late frame since is fresh; one that still owed the
    previous step's answer is not, nor is a slot without a new frame, nor any in wall mode."""
    pol, wall = _policy(elapsed="steps"), _policy()
    late = np.zeros(len(SLOTS), dtype=np.int64)
    for p in (pol, wall):
        p.apply(10, _cycles(10), Meas(), late.copy())
    late[[DRIVE0, IMU]] += 1  # cycle 13's answers of two slots came before its collection
    m, ref = Meas(), Meas()
    v = pol.apply(13, _cycles(13, {DRIVE0: 1, IMU: 1}), m, late)
    assert v.fresh and v.missing == 0 and not v.persisted
    assert np.array_equal(m.q, ref.q) and np.array_equal(m.q0, ref.q0)  # the sample is k's: as is
    assert pol.stats.answered_early == 2 and pol.stats.incomplete == 0 and pol.stats.predicted == 0
    w = wall.apply(13, _cycles(13, {DRIVE0: 1, IMU: 1}), Meas(), late)
    assert not w.fresh and w.missing == 2  # the rule is the lockstep plant's: not in wall mode
    # no new frame: the previous sample, one step old (predicted)
    m = Meas()
    v = pol.apply(14, _cycles(14, {DRIVE0: 1}), m, late)
    assert not v.fresh and v.max_age == 1 and m.q[0] == ref.q[0] + ref.v[0] * DT
    # a late frame now answers the step that owed it (14), not this one
    late[DRIVE0] += 1
    v = pol.apply(15, _cycles(15, {DRIVE0: 1}), Meas(), late)
    assert not v.fresh and v.max_age == 1 and pol.stats.answered_early == 2
    # back in step at 16; at 17 (consecutive: the label k - 1 is the previous step's) a late
    # frame is 17's answer, which the label alone cannot tell
    pol.apply(16, _cycles(16), Meas(), late)
    late[CUFF] += 1
    v = pol.apply(17, _cycles(17, {CUFF: 1}), Meas(), late)
    assert v.fresh and pol.stats.answered_early == 3
    # after a re-arm the previous step is unknown: the label decides
    pol.reset()
    late[CUFF] += 1
    v = pol.apply(30, _cycles(30, {CUFF: 1}), Meas(), late)
    assert not v.fresh and pol.stats.answered_early == 3


@pytest.mark.parametrize("table, words", [
    ({"policy": "guess"}, ["policy", "predict"]),
    ({"max_predict_periods": -1}, ["max_predict_periods", ">= 0"]),
    ({"max_missing_cycles": 0}, ["max_missing_cycles", ">= 1"]),
    ({"max_missing_cycles": True}, ["max_missing_cycles"]),
    ({"maxmissing": 3}, ["unknown key", "maxmissing"]),
    ({"elapsed": "wall"}, ["elapsed", "deadlines", "steps"]),
])
def test_settings_errors_name_the_key(table: dict, words: list[str]) -> None:
    with pytest.raises(FeedbackSettingsError) as err:
        FeedbackSettings.from_dict(table)
    for w in ["[loop.feedback]", *words]:
        assert w in str(err.value)
    assert FeedbackSettings.from_dict({"policy": "hold", "max_missing_cycles": 3}) == FeedbackSettings(
        policy="hold", max_missing_cycles=3)


def test_unset_bound_in_a_daemon_config_is_the_heartbeat_timeout(tmp_path) -> None:
    """Without [loop.feedback] max_missing_cycles the policy faults where the heartbeat does; a
    value given is kept."""
    from exo_rt.loop.config import load_config
    from exo_rt.resources import resolve_config

    src = resolve_config("exo7-bench-fd")
    cfg = load_config(src)
    assert cfg.loop.feedback.max_missing_cycles == cfg.lifecycle.heartbeat_timeout_cycles == 150
    own = tmp_path / "own.toml"
    text = src.read_text().replace('"../dbc/', f'"{src.parent.parent}/dbc/')
    own.write_text(text + "\n[loop.feedback]\nmax_missing_cycles = 7\n")
    assert load_config(own).loop.feedback.max_missing_cycles == 7
