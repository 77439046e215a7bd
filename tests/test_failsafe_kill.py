"""A killed daemon leaves the drives safe, and a restarted one needs the operator (issue 14 item 1).

Daemon (bench config, lockstep), emulator (drive watchdog ``WATCHDOG_MS``, truth recorded) and the
independent listener/panel peer in one namespace (tests/failsafe_rig.py). With every drive
enabled mid-walk the daemon is SIGKILLed: no goodbye, the drives keep the last command they got.
What the emulator's truth must show, drive by drive, counted in physics steps (rows; ms = steps x
dt): the output held at the last command until the watchdog (not stopped earlier: the watchdog is
what stops it, and the last command was torque), zero from the step the watchdog expired, which
is ``watchdog_steps`` or one more after the step of the last SYNC (the commands of that cycle came
after it, or the daemon died before sending them), the drive reporting status fault with fault
code watchdog from then on, and the actuator's delivered torque decaying to 1 % within its lag
and slew (first-order lag at its bandwidth, rate-limited: limit / rate + ln(100) / omega).

Then a new daemon starts on the same bus, as systemd's Restart= would start it: it must come up
in ready or fault (the drives report their latched watchdog), never running; enable alone does
nothing (observed: the daemon's CtrlState frames say fault for 50 executed cycles after the
press, every command disabled), and only the operator's reset and enable make it run again.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from failsafe_rig import (Rig, _wait_log, check_commands, daemon_config, drive_codes,  # noqa: E402
                          press_and_wait, rig_session, start_daemon, wait_listener)

pytestmark = [pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(400)]
WATCHDOG_MS = 50.0  # a real drive's command watchdog: tens of milliseconds
CTRL_FAULT, CTRL_RUNNING = 4, 3  # CtrlState.State (the DBC's value table)


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    yield from rig_session(tmp_path_factory.mktemp("kill"), WATCHDOG_MS)


def _report(name: str, **values: Any) -> None:
    print(f"\n[{name}] " + json.dumps(values, default=float))


def _wait(pred, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, what
        time.sleep(0.05)


def _settle_rows(dt: float) -> np.ndarray:
    """Per actuator, the steps its delivered output needs from its largest value to 1 % of it
    once its setpoint is zero: the slew at its rate limit, then the first-order lag."""
    from exo_rt.model import load_exo7

    return np.array([math.ceil((a.limit / a.rate_limit + math.log(100.0) / (2 * math.pi * a.bandwidth_hz)) / dt) + 2
                     for a in load_exo7().actuators])


def check_watchdog_in_truth(tr: dict[str, np.ndarray], step_before_kill: int, wd: int,
                            dt: float) -> dict[str, Any]:
    """The module docstring's truth checks after a daemon died at ``step_before_kill`` or later."""
    st_fault, f_watchdog = drive_codes()
    sync = tr["sync"]
    free = np.flatnonzero((sync < 0) & (np.arange(len(sync)) >= step_before_kill))
    assert free.size, "the emulator never free-ran after the kill"
    r_k = int(free[0]) - 1  # the last step made on the dead daemon's SYNC
    assert sync[r_k] >= 0 and r_k >= step_before_kill - 1, (r_k, sync[r_k - 2:r_k + 3])
    back = np.flatnonzero((sync >= 0) & (np.arange(len(sync)) > r_k))
    end = int(back[0]) if back.size else len(sync)  # a new controller's first SYNC step
    out, status, fault = tr["drive_out"], tr["drive_status"], tr["drive_fault"]
    settle = _settle_rows(dt)
    res: dict[str, Any] = {"last_sync_cycle": int(sync[r_k]), "watchdog_steps": wd, "held_ms": [],
                           "last_command": [], "tau_at_timeout": [], "tau_to_1pct_ms": []}
    for j in range(out.shape[1]):
        latched = np.flatnonzero(status[r_k:end, j] == st_fault)
        assert latched.size, f"drive {j} never faulted after the kill"
        L = r_k + int(latched[0])
        # zero output from the watchdog on, exactly watchdog_steps (or one more) after the last SYNC
        assert wd <= L - r_k <= wd + 1, (j, L - r_k, wd)
        assert np.all(status[L:end, j] == st_fault) and np.all(fault[L:end, j] == f_watchdog), j
        assert np.all(out[L:end, j] == 0.0) and np.all(tr["u_applied"][L:end, j] == 0.0), j
        # until then the drive held the last command it got: the watchdog is what stopped it
        held = out[r_k + 1:L, j]
        assert held.size >= wd - 1 and np.all(held == held[0]), (j, held[:3], held[-3:])
        res["held_ms"].append(round((L - r_k) * dt * 1e3, 3))
        res["last_command"].append(float(held[0]))
        tau = np.abs(tr["tau_act"][:, j])
        res["tau_at_timeout"].append(float(tau[L - 1]))
        small = np.flatnonzero(tau[L:end] <= 0.01 * tau[L - 1] + 1e-6)
        assert small.size and small[0] <= settle[j], (j, small[:1], settle[j])
        assert np.all(tau[L + settle[j]:end] <= 0.01 * tau[L - 1] + 1e-6), j
        res["tau_to_1pct_ms"].append(round(float(small[0]) * dt * 1e3, 3))
    # torque was applied up to the timeout: the check above is not about drives already at zero
    assert max(abs(x) for x in res["last_command"]) > 10.0, res["last_command"]
    return res


def _cmds(recs: list[dict], t0: int, t1: float = math.inf) -> list[dict]:
    return [r for r in recs if "j" in r and t0 <= r["t"] < t1]


def test_sigkill_mid_walk_stops_every_drive_within_its_watchdog_and_a_restart_needs_the_operator(rig: Rig) -> None:
    cfg = daemon_config(rig.tmp, "kill", "proposed")
    d, stats_path = start_daemon(rig, cfg, "kill")
    try:
        rig.arm(d)
        _wait(lambda: not rig.control({"cmd": "status"})["held"], 10, "the gait never started")
        time.sleep(1.0)  # walking, every drive applying the controller's torque
        before = rig.control({"cmd": "status"})
        assert all(v["status"] == "enabled" for v in before["drives"].values()), before["drives"]
        os.kill(d.pid, signal.SIGKILL)
        assert d.wait(timeout=10) == -signal.SIGKILL
    finally:
        if d.poll() is None:
            d.kill()
    # every drive latches its watchdog (the emulator free-runs without SYNC): an event, not a time
    _wait(lambda: all(v["status"] == "fault" and v["fault"] == "watchdog"
                      for v in rig.control({"cmd": "status"})["drives"].values()), 20,
          "the drives did not all latch their watchdog")

    # (c) a restarted daemon: ready, then fault on the drives' latched watchdog; never running
    d2, stats2 = start_daemon(rig, cfg, "restarted")
    t2 = rig.t_start
    try:
        pos = _wait_log(d2, "waiting -> ready", 300)
        pos = _wait_log(d2, "ready -> fault (fault drive_fault)", 10, pos)
        t_enable = press_and_wait(rig, "enable")  # 50 executed cycles after the press left
        assert " -> " not in d2.errors()[pos:], d2.errors()[pos:]
        t_reset = time.monotonic_ns()
        pos = rig.reset_enable(d2, pos)
        time.sleep(0.3)
    finally:
        st2 = rig.stop_daemon(d2, stats2)
    truth = rig.stop_plant()
    rig.spawn_plant("plant-after-kill")
    recs = wait_listener(rig, st2)
    check_commands(recs, st2)
    trans = st2["transitions"]
    assert [t[1:3] for t in trans[:5]] == [["configuring", "waiting"], ["waiting", "ready"], ["ready", "fault"],
                                           ["fault", "ready"], ["ready", "running"]], trans
    assert trans[3][3] == "operator reset" and trans[4][3] == "operator enable", trans
    k_run = trans[4][0]
    # on the bus: nothing enabled before the reset, nothing but off/zero before running ...
    before_reset = _cmds(recs, t2, t_reset)
    assert before_reset and all(r["en"] == 0 and r["u"] == 0.0 for r in before_reset), before_reset[:3]
    assert all(r["mode"] == 0 and r["u"] == 0.0 for r in _cmds(recs, t2) if r["sync"] < k_run)
    # ... the enable press seen and refused: CtrlState said fault for the 50 cycles after it
    states = [r["ctrl"] for r in recs if "ctrl" in r and t_enable <= r["t"] < t_reset]
    assert states and set(states) == {CTRL_FAULT}, states[:10]
    # positive control: reset + enable did make it run
    assert any(r["mode"] == 1 and r["en"] == 1 for r in _cmds(recs, t2) if r["sync"] >= k_run)
    res = check_watchdog_in_truth(truth, int(before["step"]), round(WATCHDOG_MS * 1e-3 / rig.dt), rig.dt)
    _report("sigkill", watchdog_ms=WATCHDOG_MS, **res, restart_transitions=trans[:5],
            ctrl_states_after_enable_press=len(states), load_avg=os.getloadavg())


# ---- (b) an exception inside the loop -------------------------------------------------------------

TEST_HOOK_ENV = {"EXO_RT_TEST_FAIL_ON_SIGUSR1": "1"}  # exo_rt.loop.daemon: the test-only hook


def test_exception_in_the_loop_disables_every_drive_before_the_daemon_exits(rig: Rig) -> None:
    """SIGUSR1 (with the test hook on) raises inside the loop while every drive is enabled
    mid-walk: the daemon must send a disabled command to every drive before it exits non-zero.
    On the bus (the independent listener): the daemon's last commands, per drive, are disabled
    ones that follow its enabled ones. In the plant: every drive disabled (not faulted: no
    watchdog needed) and its output zero within a step or two of the last enabled command, far
    sooner than the watchdog; a restarted daemon comes up in fault and an enable alone does not
    make it run, as after a kill (where reset and enable then do: the SIGKILL test)."""
    from failsafe_rig import ROOT, STARTUP_PRIO, _rt_prefix

    cfg = daemon_config(rig.tmp, "crash", "proposed")
    stats = rig.tmp / "crash.json"
    rig.t_start = t0 = time.monotonic_ns()
    d = rig.ns.spawn([*_rt_prefix(STARTUP_PRIO), sys.executable, "-m", "exo_rt.cli", "run", "--config", str(cfg),
                      "--stats-json", str(stats)], name="crash", env=TEST_HOOK_ENV, cwd=str(ROOT))
    try:
        rig.arm(d)
        _wait(lambda: not rig.control({"cmd": "status"})["held"], 10, "the gait never started")
        time.sleep(1.0)
        before = rig.control({"cmd": "status"})
        assert all(v["status"] == "enabled" for v in before["drives"].values()), before["drives"]
        os.kill(d.pid, signal.SIGUSR1)
        rc = d.wait(timeout=30)
    finally:
        if d.poll() is None:
            d.kill()
    err = d.errors()
    assert rc == 1, (rc, err[-3000:])
    assert "test hook" in err and "drives disabled" in err, err[-3000:]
    rig.settle_listener()
    _wait(lambda: all(v["status"] in ("disabled", "fault") for v in rig.control({"cmd": "status"})["drives"].values()),
          10, "drives still enabled")
    # (c) after the exception too: a restarted daemon comes up ready, then fault on the drives'
    # watchdog (latched meanwhile, no commands), and an enable alone does not make it run
    d2, stats2 = start_daemon(rig, cfg, "after-crash")
    try:
        pos = _wait_log(d2, "waiting -> ready", 300)
        pos = _wait_log(d2, "ready -> fault (fault drive_fault)", 10, pos)
        press_and_wait(rig, "enable")
        after_enable = d2.errors()[pos:]
    finally:
        st2 = rig.stop_daemon(d2, stats2)
    assert " -> running" not in after_enable, after_enable
    kinds2 = [t[1:3] for t in st2["transitions"]]
    assert ["ready", "fault"] in kinds2 and ["ready", "running"] not in kinds2, kinds2
    truth = rig.stop_plant()
    rig.spawn_plant("plant-after-crash")
    recs = [r for r in rig.records(t0) if "j" in r and r["t"] < rig.t_start]  # the crashed daemon's
    st_fault, _ = drive_codes()
    res: dict[str, Any] = {"disabled_commands": {}, "steps_to_zero": []}
    for j in ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r"):
        mine = [r for r in recs if r["j"] == j]
        last_on = max(i for i, r in enumerate(mine) if r["en"] == 1 and r["mode"] == 1)
        tail = mine[last_on + 1:]
        assert tail and all(r["en"] == 0 and r["u"] == 0.0 for r in tail), (j, tail[:3])
        res["disabled_commands"][j] = len(tail)
    # the plant: the first step after the last SYNC of the dead daemon has every output at zero,
    # the drives disabled (status disabled, not the watchdog's fault)
    sync = truth["sync"]
    free = np.flatnonzero((sync < 0) & (np.arange(len(sync)) >= int(before["step"])))
    r_k = int(free[0]) - 1
    out = truth["drive_out"]
    for j in range(out.shape[1]):
        zero = np.flatnonzero(out[r_k:, j] == 0.0)
        assert zero.size and zero[0] <= 2, (j, zero[:1])
        res["steps_to_zero"].append(int(zero[0]))
        first_fault = np.flatnonzero(truth["drive_status"][r_k:, j] == st_fault)
        # no watchdog needed: disabled at once; the watchdog latches only later, with no commands
        assert not first_fault.size or first_fault[0] >= round(WATCHDOG_MS * 1e-3 / rig.dt), (j, first_fault[:1])
    _report("exception in the loop", exit_code=rc, **res, load_avg=os.getloadavg())
