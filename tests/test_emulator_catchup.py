"""The free-running emulator catches up the deadlines a stall made it miss (bounded): the physics
keeps the wall clock's pace, the catch-up steps send nothing, the step at the current deadline
sends its frames and those whose turn fell in the catch-up; beyond ``[emulator]
max_catchup_periods`` the rest is skipped (0: all of them, the behaviour before catch-up).

In process over a python-can ``virtual`` bus, no controller on it (so every step that sends
sends every node's frames); the stall is the ``on_step`` hook sleeping once, as a descheduled
emulator would. The last test: a controller on the bench's transport (exo_mcast, in a private
namespace) keeps its cycle through the stall (tests/catchup_peer.py)."""

from __future__ import annotations

import json
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from plant_emulator.clock import CatchUp
from plant_emulator.config import ConfigError, parse_config
from plant_emulator.runner import build_emulator

DT = 0.004  # the bench's 250 Hz
STALL_AT = 96  # the hook sleeps after the step that made k = 96: DriveDiag's k = 100 falls in the catch-up
STALL_S = 0.030  # 7.5 periods: the deadlines of k = 96 .. 102 pass during it
STEPS = 140
FEEDBACK = 11  # FD layout: 7 DriveFb + CuffL/CuffR + MotionL/MotionR per step
DIAG = 7  # DriveDiag: one per drive every 100th step
ROOT = Path(__file__).resolve().parents[1]


def _cfg(tmp: Path, **emu: object) -> dict:
    return {"emulator": {"dbc": "fd", "clock": "free", "dt_ms": DT * 1e3, **emu},
            "bus": [{"name": "bench", "interface": "virtual", "channel": f"cu-{uuid.uuid4().hex}", "fd": True}],
            "truth": {"path": str(tmp / "truth.npz")}}


def _stalled_run(tmp: Path, **emu: object):
    """A free run of STEPS steps stalled once for STALL_S; per step (k, frames sent so far)."""
    cfg = parse_config(_cfg(tmp, max_steps=STEPS, **emu), "test.toml", tmp)
    e = build_emulator(cfg)
    sent: list[tuple[int, int]] = []

    def on_step() -> None:
        sent.append((e.k, e.stats.frames_sent))
        if e.k == STALL_AT:
            time.sleep(STALL_S)

    try:
        e.run(on_step)
    finally:
        for p in e.ports:
            p.shutdown()
    tr = e.truth.arrays()
    # each step's start after the first's, against the physics time it added: the lag of the
    # physics behind the wall clock (0 .. 1 period on time; n periods when n deadlines were lost)
    lag = (tr["wall"] - tr["wall"][0]) - (tr["t"] - tr["t"][0])
    # deadlines passed at each step's start (the first step is at the clock's t0) vs steps made
    passed = np.floor((tr["wall"] - tr["wall"][0]) / DT + 1e-9).astype(int) + 1
    made = np.arange(1, len(passed) + 1)
    frames = dict(sent)
    per_step = {k: frames[k] - frames.get(k - 1, 0) for k in frames}
    return e, lag, passed - made, per_step


def test_a_stall_is_caught_up_and_the_physics_keeps_the_wall_clocks_pace(tmp_path: Path) -> None:
    """Default bound (100 ms of periods): every deadline gets its step (none skipped), the steps
    after the stall are back on the wall clock within a period; the caught-up steps sent nothing
    and the step at the current deadline sent its frames plus DriveDiag, whose step k = 100 was
    one of the silent ones."""
    e, lag, extra, per_step = _stalled_run(tmp_path)
    st = e.stats
    assert st.catchup_limit_periods == 25 == e.max_catchup_periods
    assert st.deadlines_skipped == 0 and st.deadlines_caught_up >= 6 and st.catchups >= 1
    assert st.catchup_max_periods >= 6 and st.clock_overruns >= 1
    assert e.k == st.steps == STEPS
    tail = slice(-20, None)  # well after the stall
    assert np.median(extra[tail]) == 0  # steps made == deadlines passed
    assert 0.0 <= np.median(lag[tail]) < DT  # physics within a period of the wall clock
    # the stall's steps: a run of silent catch-up steps, then one with the step's frames and the diag
    after = [per_step[k] for k in range(STALL_AT + 1, STALL_AT + 12)]
    n_silent = next(i for i, n in enumerate(after) if n)
    assert n_silent >= 6 and STALL_AT + n_silent >= 100, after
    assert after[n_silent] == FEEDBACK + DIAG, after
    assert per_step[STALL_AT] == FEEDBACK and per_step[STALL_AT - 1] == FEEDBACK
    assert 0.97 < st.plant_wall_ratio <= 1.0 + 1e-9


def test_catch_up_off_skips_the_missed_deadlines_as_before(tmp_path: Path) -> None:
    """Positive control, ``max_catchup_periods = 0``: the same stall skips its deadlines (fewer
    steps than deadlines from then on), the physics stays behind the wall clock by them, and
    every step still sends its frames (none is a catch-up step)."""
    e, lag, extra, per_step = _stalled_run(tmp_path, max_catchup_periods=0)
    st = e.stats
    assert st.catchup_limit_periods == 0 and st.deadlines_caught_up == 0 and st.catchups == 0
    assert st.deadlines_skipped >= 6 and st.clock_overruns >= 1
    tail = slice(-20, None)  # (a loaded machine may skip more deadlines elsewhere: bounds below, not equalities)
    assert np.min(extra[tail]) >= 6  # steps made < deadlines passed
    assert np.min(lag[tail]) >= 5.5 * DT  # the physics stays behind by what was skipped
    assert all(per_step[k] >= FEEDBACK for k in range(STALL_AT + 1, STALL_AT + 8))
    assert st.plant_wall_ratio < 0.97


def test_a_stall_longer_than_the_bound_catches_up_the_bound_and_skips_the_rest(tmp_path: Path) -> None:
    e, lag, extra, per_step = _stalled_run(tmp_path, max_catchup_periods=3)
    st = e.stats
    assert st.catchup_limit_periods == 3 and st.catchup_max_periods == 3
    assert st.deadlines_caught_up >= 3 and st.deadlines_skipped >= 3
    tail = slice(-20, None)
    # the physics lost the skipped deadlines (3 or more of the stall's 6-7), not the caught-up ones
    assert 3 <= np.min(extra[tail]) <= st.deadlines_skipped
    assert 2.5 * DT <= np.min(lag[tail]) < (st.deadlines_skipped + 1) * DT


def test_the_catch_up_bookkeeping_steps_the_bound_and_skips_the_rest() -> None:
    """``CatchUp`` on a woken-late clock, 7 deadlines after the one at hand passed: with bound 3
    the late step and 3 missed deadlines are stepped (all but the last one silent), the other 4
    skipped; with bound 25 all 8 stepped, only the last sending; with 0 the old skip."""

    def wake(limit: int, later: int) -> tuple[list[bool], CatchUp]:
        cu = CatchUp(limit)
        sends = []
        while True:
            if cu.skip_now():
                cu.skip(later + 1)
                break
            sends.append(not cu.silent(later))
            cu.stepped()
            later -= 1
            cu.after_step(later >= 0)
            if later < 0:
                break
        return sends, cu

    sends, cu = wake(3, 7)
    assert sends == [False, False, False, True] and (cu.caught_up, cu.skipped, cu.largest) == (3, 4, 3)
    sends, cu = wake(25, 7)
    assert sends == [False] * 7 + [True] and (cu.caught_up, cu.skipped, cu.largest, cu.catchups) == (7, 0, 7, 1)
    sends, cu = wake(0, 7)
    assert sends == [True] and (cu.caught_up, cu.skipped, cu.overruns) == (0, 7, 1)
    # a step that ran 0.1 period past the next deadline: that deadline is stepped late (caught up)
    cu = CatchUp(25)
    cu.after_step(True)
    assert not cu.skip_now() and not cu.silent(0)
    cu.stepped()
    cu.after_step(False)
    assert (cu.caught_up, cu.overruns, cu.skipped, cu.behind) == (1, 1, 0, False)
    with pytest.raises(ValueError, match="limit must be >= 0"):
        CatchUp(-1)


@pytest.mark.parametrize("value", [-1, 2.5, True, "25"])
def test_max_catchup_periods_is_checked(tmp_path: Path, value: object) -> None:
    with pytest.raises(ConfigError, match=r"bad.toml \[emulator\]: key 'max_catchup_periods' must be an integer >= 0"):
        parse_config(_cfg(tmp_path, max_catchup_periods=value), "bad.toml", tmp_path)


def test_max_catchup_periods_defaults_to_100_ms_of_periods(tmp_path: Path) -> None:
    assert parse_config(_cfg(tmp_path), "ok.toml", tmp_path).max_catchup_periods is None
    assert parse_config(_cfg(tmp_path, max_catchup_periods=0), "ok.toml", tmp_path).max_catchup_periods == 0
    for dt_ms, periods in ((4.0, 25), (1.0, 100), (2.0, 50), (3.0, 34)):
        cfg = parse_config(_cfg(tmp_path, dt_ms=dt_ms), "ok.toml", tmp_path)
        e = build_emulator(cfg)
        try:
            assert e.max_catchup_periods == periods
        finally:
            for p in e.ports:
                p.shutdown()


@pytest.mark.netns
def test_a_stalls_commands_act_in_their_steps_and_its_syncs_get_the_newest_sample(netns_session, tmp_path: Path) -> None:
    """A controller keeps its cycle (SYNC, then commands whose setpoint is the cycle number) through
    a 30 ms stall of the emulator (tests/catchup_peer.py, in a private namespace). On exo_mcast
    (descriptor ports, the bench's) the caught-up steps apply the commands in their arrival order:
    a new setpoint in step after step; on ``virtual`` (positive control: no receive stamps to order
    by, its frames wait for the end of the catch-up) they all hold the one from before the stall.
    The SYNCs sent during the stall are answered after the catch-up, on exo_mcast all with one
    sample, the newest, where the answers before the stall change from cycle to cycle (the robot
    moves)."""
    out = tmp_path / "catchup.json"
    child = netns_session.spawn([sys.executable, str(ROOT / "tests" / "catchup_peer.py"), str(out)],
                                name="catchup", cwd=str(ROOT))
    assert child.wait(timeout=90) == 0, child.errors()
    res = json.loads(out.read_text())
    for iface, r in res.items():
        st = r["stats"]
        assert st["deadlines_skipped"] == 0 and st["deadlines_caught_up"] >= 6, (iface, st)
        assert st["cmds_ok"] > 0 and st["cmds_bad_e2e"] == 0, (iface, st)
        s0, s1 = r["stall"]
        wall = np.array(r["wall"])
        first = last = int(np.searchsorted(wall, s1))  # the late step after the stall, then the caught-up ones
        while last + 1 < len(wall) and wall[last + 1] - wall[last] < DT / 2:  # back to back
            last += 1
        assert last - first >= 6, (iface, np.diff(wall[first - 2:first + 10]))
        rows = slice(first, last + 1)
        u = np.array(r["u_knee_l"])[rows]
        assert np.all(np.diff(u) >= 0), (iface, u)
        if iface == "exo_mcast":
            assert len(set(u.tolist())) >= 4, (iface, u)
        else:  # (the last back-to-back row may be the step after, once the queue was read)
            assert set(u[:-1].tolist()) == {r["u_knee_l"][first - 1]}, (iface, u)
        stalled = sum(s0 <= t <= s1 for t in r["syncs"])
        assert stalled >= 6, (iface, stalled)
        after = [a for a in r["answers"] if a[0] > s1][:stalled]
        assert len(after) == stalled and all(t > wall[rows][-1] for t, _ in after), (iface, after)
        if iface == "exo_mcast":  # answered at once after the catch-up's last step (virtual: its
            # queue is read between deadlines, so the next steps may come in the middle of the backlog)
            assert len({p for _, p in after}) == 1, (iface, after)
        before = [p for t, p in r["answers"] if t < s0][-10:]
        assert len(set(before)) >= 5, (iface, before)
