"""Stalls mid-walk (issue 14 item 3): the daemon, then the emulator, stopped (SIGSTOP) for 20, 100
and 500 ms and continued (SIGCONT), real processes in one namespace (tests/failsafe_rig.py).

The emulator follows SYNC through a stall for up to 200 periods before it steps on its own
clock (the bench's lockstep: a plant that waits for the controller, a co-simulation; on this
loaded VM a plant that free-runs after 3 periods, configs/plant-bench.toml, faulted its drives in
ready on the natural stalls of the daemon, 15-100 ms several times a second, and more under
another bench), and its drive watchdog is 50 ms, a real drive's. So a 20 or 100 ms daemon stall
moves no plant step and engages no watchdog here, a 500 ms one does (300 steps on the own clock);
with the emulator on the wall clock (issue 11) the 100 ms one engages it too, and the checks
below hold in either mode, because they compare the plant steps the truth shows against the
watchdog, not the stall's length.

The daemon's stated policy for a stall, checked here:
* a stall is no fault by itself. The loop resumes at the next deadline (cycle numbers jump over
  the deadlines it slept through), its heartbeats count executed cycles, and every command is
  rate-limited against the previous command sent (exo_rt.control.limits: |u - u_prev| <=
  rate_limit x rate_fraction x dt per command), so nothing jumps on resume, however long the
  stall. Checked on every command the independent listener decoded (all of them: their E2E
  counters are consecutive), within one DBC quantum.
* what the stall caused is a fault: drives whose watchdog expired during a daemon stall report
  fault, and the daemon goes through the safe state to FAULT on the first feedback that says so
  (it needs the operator's reset and enable); a stalled emulator's nodes go silent, and the daemon
  faults (bus_timeout) once they stay silent for more than ``heartbeat_timeout_cycles`` executed
  cycles, holding their last values (zero-order hold) until then.
Whether a stall engaged the drives' watchdogs is read from the emulator's truth (steps without a
command, against ``watchdog_steps``), whether a silence exceeded the heartbeat from the executed
cycles between the listener's feedback records; the daemon's reaction must match either way
(both sides: fault when over the bound, no fault when under it, an ambiguity band of a few
cycles for the frame in flight). No timing asserts.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from failsafe_rig import (ROOT, Rig, _wait_log, check_commands, daemon_config, drive_codes,  # noqa: E402
                          JsonlTail, rig_session, start_daemon, wait_listener)

pytestmark = [pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(600)]
STALLS_MS = (20, 100, 500)
WATCHDOG_MS = 50.0
FREE_RUN_AFTER = 200.0
EMULATOR_HEARTBEAT = 100  # executed cycles; a 500 ms emulator stall is ~125-170 lockstep cycles
AMBIGUOUS = 3  # cycles either side of a bound where the frame in flight decides
AFTER_CYCLES = 200  # executed cycles watched after each stall


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    yield from rig_session(tmp_path_factory.mktemp("stall"), WATCHDOG_MS, free_run_after=FREE_RUN_AFTER,
                           peer_args=("--feedback-records",))


# The emulator on the wall clock (issue 11's real time): the plant walks on through a daemon
# stall with the drives holding their last command. Its drive watchdog is the bench's 250 ms:
# with 50 ms the natural stalls of this loaded VM (15-100 ms several times a second, more under
# another bench) faulted the drives before any stall was injected.
FREE_WATCHDOG_MS = 250.0


@pytest.fixture(scope="module")
def free_rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    yield from rig_session(tmp_path_factory.mktemp("stall-free"), FREE_WATCHDOG_MS, clock="free",
                           peer_args=("--feedback-records",))


def _report(name: str, **values: Any) -> None:
    print(f"\n[{name}] " + json.dumps(values, default=float))


def _state(pid: int) -> str:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat[stat.rindex(")") + 2]


def stall(pid: int, ms: float) -> tuple[int, int]:
    """SIGSTOP, at least ``ms`` stopped (from the moment the kernel says so), SIGCONT."""
    os.kill(pid, signal.SIGSTOP)
    end = time.monotonic() + 10
    while _state(pid) != "T":
        assert time.monotonic() < end
        time.sleep(0.001)
    t_stop = time.monotonic_ns()
    time.sleep(ms / 1e3)
    t_cont = time.monotonic_ns()
    os.kill(pid, signal.SIGCONT)
    return t_stop, t_cont


def wait_cycles_after(rig: Rig, offset: int, cycles: int, timeout: float = 60.0) -> None:
    """Until the listener wrote ``cycles`` executed cycles of commands after byte ``offset``."""
    end = time.monotonic() + timeout
    tail = JsonlTail(rig.listen, offset)
    while True:
        recs = tail.read()
        if len({r["sync"] for r in recs if r.get("j") == "torso"}) >= cycles:
            return
        assert time.monotonic() < end, ("cycles after", offset, cycles)
        time.sleep(0.2)


def rate_steps(cfg_path: Path) -> tuple[dict[str, float], dict[str, float]]:
    """Per joint: the largest command step the limiter allows (rate_limit x [limits]
    rate_fraction x dt of the daemon config) and one quantum of the DBC's Setpoint."""
    import tomllib

    from exo_rt.can.dbcload import load_dbc
    from exo_rt.model import load_exo7

    doc = tomllib.loads(cfg_path.read_text())
    dt = 1.0 / float(doc["loop"]["rate_hz"])
    frac = float(doc.get("limits", {}).get("rate_fraction", 1.0))
    steps = {a.joint: a.rate_limit * frac * dt for a in load_exo7().actuators}
    db = load_dbc(ROOT / "exo_rt" / "data" / "dbc" / "exo7_fd.dbc")
    lsb = {j: next(s.scale for s in db.get_message_by_name(f"DriveCmd_{j}").signals if s.name == "Setpoint")
           for j in steps}
    return steps, lsb


def check_rates(recs: list[dict], cfg_path: Path) -> dict[str, float]:
    """Every pair of consecutive controller commands (mode force, enabled) of a joint steps at
    most by the rate limit; a safe ramp only goes down; disabled commands are zero. Returns per
    joint the largest step as a fraction of its limit."""
    steps, lsb = rate_steps(cfg_path)
    worst: dict[str, float] = {}
    for j, step in steps.items():
        mine = [r for r in recs if r.get("j") == j]
        assert mine, j
        w = 0.0
        for a, b in zip(mine, mine[1:]):
            if a["mode"] == 1 and b["mode"] == 1 and a["en"] == 1 and b["en"] == 1:
                d = abs(b["u"] - a["u"])
                assert d <= step + lsb[j] + 1e-9, (j, a, b, step)
                w = max(w, d / step)
            if a["mode"] == 3 and b["mode"] == 3:
                assert abs(b["u"]) <= abs(a["u"]) + lsb[j] + 1e-9 and b["u"] * a["u"] >= 0, (j, a, b)
        assert all(r["u"] == 0.0 for r in mine if r["en"] == 0), j
        worst[j] = round(w, 3)
    return worst


def _k_before_after(recs: list[dict], t_stop: int, t_cont: int) -> tuple[int, int]:
    cmds = [r for r in recs if r.get("j") == "torso"]
    before = max(r["sync"] for r in cmds if r["t"] < t_stop)
    after = min(r["sync"] for r in cmds if r["t"] > t_cont)
    return before, after


def _window_end(recs: list[dict], k_after: int) -> int:
    """The cycle number AFTER_CYCLES executed cycles after ``k_after``: the window in which a
    stall's consequence must show (a later fault is another event: a natural stall of this
    loaded VM beyond the drives' watchdog faults them too)."""
    ks = sorted({r["sync"] for r in recs if r.get("j") == "torso" and r["sync"] >= k_after})
    return ks[min(AFTER_CYCLES, len(ks) - 1)]


def _transitions_between(trans: list, k0: int, k1: float) -> list:
    return [t for t in trans if k0 <= t[0] < k1 and t[3] != "shutdown" and t[2] != "stopped"]


def plant_gap(truth: dict, t_stop: int, t_cont: int) -> tuple[int, int]:
    """(first row, count) of the longest run of plant steps without a fresh command around a
    stall (truth ``cmds_fresh``, rows picked by their wall-clock start, the monotonic clock this
    process also reads). A drive latches its watchdog in that run iff it is >= watchdog_steps
    long: its last command came just before the run's first step (plant_emulator/nodes/drive.py
    counts steps since the step the command arrived before)."""
    wall, fresh = truth["wall"], truth["cmds_fresh"]
    rows = np.flatnonzero((wall >= t_stop * 1e-9 - 0.05) & (wall <= t_cont * 1e-9 + 0.5))
    best, start, run, run0 = 0, int(rows[0]) if rows.size else 0, 0, 0
    for i in rows.tolist():
        if fresh[i] == 0:
            if run == 0:
                run0 = i
            run += 1
            if run > best:
                best, start = run, run0
        else:
            run = 0
    return start, best


def _recover(rig: Rig, d: Any, pos: int) -> int:
    pos = _wait_log(d, "safe_stop -> fault", 10, pos)
    rig.wait_faults_over()
    time.sleep(0.3)
    pos = rig.reset_enable(d, pos)
    time.sleep(0.5)
    return pos


def analyse_daemon_stalls(recs: list[dict], st: dict, truth: dict, stalls: list, cfg: Path,
                          wd: int, dt_ms: float = 1.0) -> tuple[list[dict], dict[str, float]]:
    """The module docstring's checks for the daemon's stalls; returns what was measured."""
    st_fault, _ = drive_codes()
    check_commands(recs, st)
    worst = check_rates(recs, cfg)
    trans = st["transitions"]
    out = []
    for ms, t_stop, t_cont in stalls:
        k_before, k_after = _k_before_after(recs, t_stop, t_cont)
        # the plant during the stall: the longest run of its steps without a fresh command
        r0, g = plant_gap(truth, t_stop, t_cont)
        engaged = bool(np.any(truth["drive_status"][max(r0 - 1, 0):r0 + g + 1] == st_fault))
        if g >= wd + 1:
            assert engaged, (ms, g, wd)
        if g <= wd - 2:
            assert not engaged, (ms, g, wd)
        if ms < wd * dt_ms / 2:
            assert g <= wd - 1, (ms, g)  # shorter than the watchdog by far: cannot engage it
        end = _window_end(recs, k_after)
        after = _transitions_between(trans, k_before + 1, end)
        if engaged:
            # the drives' fault is seen in the first cycles after the resume: safe stop, then fault
            assert after and after[0][1:] == ["running", "safe_stop", "fault drive_fault"], after
            ran = len({r["sync"] for r in recs if r.get("j") == "torso" and k_after <= r["sync"] < after[0][0]})
            assert 0 <= ran <= 3, (ms, ran)
            assert len(after) > 1 and after[1][1:3] == ["safe_stop", "fault"], after
        else:
            # resumed: running on, the controller's commands continue (within the rate limit)
            assert not [t for t in after if t[2] == "safe_stop"], after
            cmds = [r for r in recs if r.get("j") == "torso" and k_after <= r["sync"] < end]
            assert cmds and all(r["mode"] == 1 and r["en"] == 1 for r in cmds), cmds[:3]
        ts = sorted(r["t"] for r in recs if r.get("j") == "torso" and t_stop - 5e8 < r["t"] < t_cont + 5e8)
        ks = sorted({r["sync"] for r in recs if r.get("j") == "torso" and k_before <= r["sync"] <= end})
        out.append({"stall_ms": ms, "commands_gap_ms": round(max(b - a for a, b in zip(ts, ts[1:])) / 1e6, 1),
                    "cycle_number_jump": max(b - a for a, b in zip(ks, ks[1:])), "plant_steps_without_command": g, "watchdog_steps": wd,
                    "watchdog_engaged": engaged, "daemon": [t[1:] for t in after[:2]] or "running on"})
    return out, worst


def run_daemon_stalls(rig: Rig, name: str) -> tuple[list[dict], dict[str, float]]:
    cfg = daemon_config(rig.tmp, name, "proposed")
    d, stats_path = start_daemon(rig, cfg, name)
    stalls: list[tuple[float, int, int]] = []
    try:
        pos = rig.arm(d)
        time.sleep(1.0)
        for ms in STALLS_MS:
            n_err = len(d.errors())
            t_stop, t_cont = stall(d.pid, ms)
            stalls.append((ms, t_stop, t_cont))
            wait_cycles_after(rig, rig.listen.stat().st_size, AFTER_CYCLES)
            if "fault drive_fault" in d.errors()[n_err:]:
                pos = _recover(rig, d, max(pos, n_err))
            else:
                time.sleep(0.3)
    finally:
        st = rig.stop_daemon(d, stats_path)
        (rig.tmp / f"{name}-stalls.json").write_text(json.dumps(stalls))  # for a post-mortem
        (rig.tmp / f"{name}-daemon.log").write_text(d.errors())
    truth = rig.stop_plant()
    rig.spawn_plant(f"plant-after-{name}")
    recs = wait_listener(rig, st)
    return analyse_daemon_stalls(recs, st, truth, stalls, cfg, round(rig.watchdog_ms * 1e-3 / rig.dt))


def test_daemon_stalls(rig: Rig) -> None:
    out, worst = run_daemon_stalls(rig, "dstall")
    _report("daemon stalls, lockstep plant", stalls=out, worst_step_over_rate_limit=worst,
            load_avg=os.getloadavg())


def test_daemon_stalls_with_the_plant_on_the_wall_clock(free_rig: Rig) -> None:
    out, worst = run_daemon_stalls(free_rig, "dstall-free")
    # the plant moved on during every stall: steps without a command grew with the stall
    steps = [o["plant_steps_without_command"] for o in out]
    assert steps == sorted(steps) and steps[-1] > steps[0], out
    _report("daemon stalls, plant on the wall clock", stalls=out, worst_step_over_rate_limit=worst,
            load_avg=os.getloadavg())


def analyse_emulator_stalls(recs: list[dict], st: dict, truth: dict, stalls: list,
                            cfg: Path) -> tuple[list[dict], dict[str, float]]:
    """The module docstring's checks for the emulator's stalls; returns what was measured."""
    st_fault, _ = drive_codes()
    check_commands(recs, st)
    worst = check_rates(recs, cfg)
    trans = st["transitions"]
    out = []
    cmd_t = [(r["t"], r["sync"]) for r in recs if r.get("j") == "torso"]
    fb = [r for r in recs if "fb" in r]
    for ms, t_stop, t_cont in stalls:
        last_before = [max(r["t"] for r in fb if r["fb"] == b and r["t"] < t_cont) for b in (0, 1)]
        first_after = [min(r["t"] for r in fb if r["fb"] == b and r["t"] > t_cont) for b in (0, 1)]
        # executed cycles the watched nodes were silent for (their frames come out of one step)
        longest = len({k for t, k in cmd_t if min(last_before) < t < max(first_after)})
        shortest = len({k for t, k in cmd_t if max(last_before) < t < min(first_after)})
        k_before, k_after = _k_before_after(recs, t_stop, t_cont)
        end = _window_end(recs, k_after)
        after = _transitions_between(trans, k_before + 1, end)
        timed_out = bool(after) and after[0][1:] == ["running", "safe_stop", "fault bus_timeout"]
        if shortest > EMULATOR_HEARTBEAT + AMBIGUOUS:
            assert timed_out, (ms, shortest, after)
            assert len(after) > 1 and after[1][1:3] == ["safe_stop", "fault"], after
        if longest < EMULATOR_HEARTBEAT - AMBIGUOUS:
            assert not [t for t in after if t[2] == "safe_stop"], (ms, longest, after)
            cmds = [r for r in recs if r.get("j") == "torso" and k_after <= r["sync"] < end]
            assert cmds and all(r["mode"] == 1 and r["en"] == 1 for r in cmds), cmds[:3]
        if ms <= 100:
            assert longest < EMULATOR_HEARTBEAT - AMBIGUOUS, (ms, longest)
        out.append({"stall_ms": ms, "silent_executed_cycles": [shortest, longest],
                    "heartbeat_cycles": EMULATOR_HEARTBEAT, "daemon": [t[1:] for t in after[:2]] or "running on"})
    # the emulator's own drives: stopped with it, so no watchdog from its stalls (and the
    # daemon's safe stop disables them, it never leaves them without commands)
    gait = np.flatnonzero(truth["t"] > 0)
    last_sync = int(np.flatnonzero(truth["sync"] >= 0)[-1])  # the daemon stopped after this step
    assert gait.size and not np.any(truth["drive_status"][gait[0]:last_sync + 1] == st_fault)
    return out, worst


def test_emulator_stalls(rig: Rig) -> None:
    cfg = daemon_config(rig.tmp, "estall", "proposed")
    cfg.write_text(re.sub(r"(?m)^heartbeat_timeout_cycles = .*$",
                          f"heartbeat_timeout_cycles = {EMULATOR_HEARTBEAT}", cfg.read_text()))
    d, stats_path = start_daemon(rig, cfg, "estall")
    stalls: list[tuple[float, int, int]] = []
    try:
        pos = rig.arm(d)
        time.sleep(1.0)
        for ms in STALLS_MS:
            n_err = len(d.errors())
            t_stop, t_cont = stall(rig.plant.pid, ms)
            stalls.append((ms, t_stop, t_cont))
            wait_cycles_after(rig, rig.listen.stat().st_size, AFTER_CYCLES)
            if "fault bus_timeout" in d.errors()[n_err:]:
                pos = _recover(rig, d, max(pos, n_err))
            else:
                time.sleep(0.3)
    finally:
        st = rig.stop_daemon(d, stats_path)
        (rig.tmp / "estall-stalls.json").write_text(json.dumps(stalls))
    truth = rig.stop_plant()
    rig.spawn_plant("plant-after-estall")
    recs = wait_listener(rig, st)
    out, worst = analyse_emulator_stalls(recs, st, truth, stalls, cfg)
    _report("emulator stalls", stalls=out, worst_step_over_rate_limit=worst, load_avg=os.getloadavg())
