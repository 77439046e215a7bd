"""Stuck sensors through the processes (issue 14 item 4): the emulator freezes one node's data
(``sensor_stuck``: the values of its last frame, counters and CRCs still live) mid-walk, the
daemon detects it (exo_rt.loop.stuck, wired into the fault monitor) and goes to the safe state.

One daemon session walks (a module fixture; one test per kind asserts on it); per kind, a stuck encoder (the knee drive's feedback), a stuck cuff
sensor (the left cuffs) and a stuck IMU (the left segments' motion node) are injected in turn,
each followed by the safe stop, fault, and the operator's reset and enable. Detection is counted
in executed cycles (the listener's command cycles, complete by their E2E counters), with both
bounds from the detector's rule applied to what the plant really did (its truth):
* never earlier than ``window`` samples of the frozen run, nor before the reference truly moved
  by the threshold (less the reference sensor's noise, ``margin``) for ``confirm`` cycles;
* no later than the first cycle where the truth's reference moved by the threshold plus that
  margin for ``confirm`` cycles, plus the sensors' latency.
The negative control is in the same session: the bench holds the robot at the user's initial
posture until the enable, every frame carrying one frozen sample for thousands of cycles, and
the daemon ran through it (ready, fault on the drives' latched watchdog, reset, enable) without
calling any sensor stuck, then walked without it until the first injection.
"""

from __future__ import annotations

import json
import os
import re
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from failsafe_rig import (Rig, _wait_log, check_commands, daemon_config, rig_session,  # noqa: E402
                          start_daemon, wait_listener)

pytestmark = [pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(600)]
WATCHDOG_MS = 250.0
STUCK = {"window": 50, "confirm": 5, "angle_rad": 0.05, "rate_rad_s": 0.5, "moment_nm": 10.0}
# (emulator node, the channel whose reference bounds the detection from above, reference truth
# field and joint, reference latency in samples, reference noise sigma)
KINDS = [
    ("drive_knee_l", "encoder", "q_user", "knee_l", 2, 5e-3),  # position knee_l <- IMU angle
    ("cuffsensor_l", "cuff", "q", "knee_l", 1, 0.0),  # moment shank_l <- knee_l encoder
    ("imu_l", "imu", "q", "knee_l", 1, 0.0),  # user angle knee_l <- knee_l encoder
]
JOINTS = ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r")


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    yield from rig_session(tmp_path_factory.mktemp("stuck"), WATCHDOG_MS)


def stuck_config(rig: Rig) -> Path:
    cfg = daemon_config(rig.tmp, "stuck", "proposed")
    names = {"window": "stuck_window_cycles", "confirm": "stuck_confirm_cycles"}
    keys = "".join(f"{names.get(k, 'stuck_' + k)} = {v}\n" for k, v in STUCK.items())
    text = cfg.read_text().replace("[lifecycle]\n", "[lifecycle]\n" + keys)
    cfg.write_text(text)
    return cfg


def _first_moved(x: np.ndarray, start: int, window: int, confirm: int, thr: float) -> int:
    """The first index i >= start at which |x[j] - x[j - window + 1]| >= thr for the ``confirm``
    indices j ending at i; -1 if none."""
    run = 0
    for i in range(max(start, window - 1), len(x)):
        run = run + 1 if abs(x[i] - x[i - window + 1]) >= thr else 0
        if run >= confirm:
            return i
    return -1


def detection_bounds(executed: list[int], truth: dict, c0: int, field: str, joint: str,
                     latency: int, sigma: float) -> tuple[int, int]:
    """(fewest, most) executed cycles from the first frozen cycle ``c0`` to the detection.

    Fewest: a full window of the frozen run, which starts at the last live sample (whichever of
    the node's channels is called stuck first). Most: the rule on this kind's reference channel
    as the truth moved it, with the threshold raised by the reference sensor's noise."""
    W, M = STUCK["window"], STUCK["confirm"]
    sync = truth["sync"]
    rows = {}
    for i, s in enumerate(sync.tolist()):  # the last step of each cycle number (16 bits)
        if s >= 0:
            rows[s] = i
    j = JOINTS.index(joint)
    ex = [k for k in executed if (k & 0xFFFF) in rows]
    i0 = ex.index(min(k for k in ex if k >= c0))
    ref = np.array([truth[field][max(0, rows[k & 0xFFFF] - latency), j] for k in ex])
    margin = 4.0 * np.sqrt(2.0) * sigma + 1e-4  # two noisy samples, and the DBC's quantum
    run0 = i0 - 1  # the last live sample: the first of the frozen run
    hi = _first_moved(ref, run0 + W - 1, W, M, STUCK["angle_rad"] + margin)
    assert hi >= 0, "the reference never moved by the threshold"
    return run0 + W - 1 - i0 - 2, hi - i0 + 3  # +-: a sample of latency either side


def _report(name: str, **values: Any) -> None:
    print(f"\n[{name}] " + json.dumps(values, default=float))


@pytest.fixture(scope="module")
def walk(rig: Rig) -> dict[str, Any]:
    """One daemon session: held still, armed, then each kind of KINDS injected in turn mid-walk,
    each followed by its safe stop, fault, and the operator's reset and enable."""
    cfg = stuck_config(rig)
    d, stats_path = start_daemon(rig, cfg, "stuck")
    injected: list[tuple[str, int, str]] = []
    try:
        held_before = rig.control({"cmd": "status"})["held"]
        _wait_log(d, "-> ready", 300)
        time.sleep(2.0)  # held still: every channel frozen, the detector running (ready, fault)
        pos = rig.arm(d)
        time.sleep(1.0)
        for node, kind, *_ in KINDS:
            n_log = len(rig.control({"cmd": "status"})["fault_log"])
            p_inj = len(d.errors())
            rig.control({"fault": "sensor_stuck", "node": node, "duration_ms": 3000})
            pos = _wait_log(d, "fault sensor_stuck", 20, pos)
            line = re.search(r"stuck sensor: (.*)", d.errors()[p_inj:])
            pos = _wait_log(d, "safe_stop -> fault", 10, pos)
            log = rig.control({"cmd": "status"})["fault_log"]
            injected.append((kind, int(log[n_log]["cycle"]), line.group(1) if line else ""))
            rig.control({"cmd": "clear"})
            time.sleep(0.3)
            pos = rig.reset_enable(d, pos)
            time.sleep(1.0)
            # the plant walked on while the robot was stopped: the re-enabled walk can drive a
            # cuff into its signal's range limit (seen once: torso -200 Nm 450 cycles after the
            # enable), which is a fault of its own (sensor_stuck, saturated); the operator resets
            # and enables again before the next injection
            if "running -> safe_stop" in d.errors()[pos:]:
                pos = _wait_log(d, "safe_stop -> fault", 10, pos)
                pos = rig.reset_enable(d, pos)
                time.sleep(1.0)
                assert "running -> safe_stop" not in d.errors()[pos:], d.errors()[pos:]
    finally:
        st = rig.stop_daemon(d, stats_path)
        (rig.tmp / "stuck-injected.json").write_text(json.dumps(
            {"injected": injected, "log": [ln for ln in d.errors().splitlines() if "stuck" in ln or " -> " in ln]}))
    truth = rig.stop_plant()
    rig.spawn_plant("plant-after-stuck")
    recs = wait_listener(rig, st)
    check_commands(recs, st)
    executed = sorted({r["sync"] for r in recs if r.get("j") == "torso"})
    return {"held_before": held_before, "injected": {k: (c0, line) for k, c0, line in injected},
            "order": [k for k, _, _ in injected], "trans": st["transitions"], "executed": executed,
            "truth": truth}


def test_nothing_is_called_stuck_while_held_still_or_walking_before_an_injection(walk: dict[str, Any]) -> None:
    """The negative control: held still for a long frozen stretch (ready, fault on the drives'
    latched watchdog, reset, enable), then walking, nothing stuck until the first injection."""
    trans, executed = walk["trans"], walk["executed"]
    first_stuck = [t[3] for t in trans].index("fault sensor_stuck")
    c_first = walk["injected"][walk["order"][0]][0]
    assert walk["held_before"] and trans[first_stuck][0] > c_first - 1, (trans, walk["injected"])
    k_ready = next(t[0] for t in trans if t[2] == "ready")
    k_run = next(t[0] for t in trans if t[2] == "running")
    held = len([k for k in executed if k_ready <= k < k_run])  # detection runs in ready and fault
    assert held > 4 * STUCK["window"], ("the held stretch was short", held)
    # positive control: every injection was called stuck (one safe stop each, and the rare
    # saturated cuff between injections, also a sensor_stuck, logged as such)
    assert [t[3] for t in trans if t[2] == "safe_stop"].count("fault sensor_stuck") >= len(KINDS), trans


@pytest.mark.parametrize("kind", [k[1] for k in KINDS])
def test_a_stuck_sensor_reaches_the_safe_state_within_its_bounds(walk: dict[str, Any], kind: str) -> None:
    node, _, field, joint, lat, sigma = next(k for k in KINDS if k[1] == kind)
    trans, executed = walk["trans"], walk["executed"]
    c0, line = walk["injected"][kind]
    k_safe = next(t[0] for t in trans if t[0] >= c0 and t[2] == "safe_stop")
    reason = next(t[3] for t in trans if t[0] == k_safe and t[2] == "safe_stop")
    assert reason == "fault sensor_stuck", (kind, reason)
    ran = len([k for k in executed if c0 <= k <= k_safe])
    lo, hi = detection_bounds(executed, walk["truth"], c0, field, joint, lat, sigma)
    assert lo <= ran <= hi, (kind, lo, ran, hi, line)
    _report("stuck sensor", kind=kind, node=node, executed_cycles_to_safe_stop=ran, bounds=[lo, hi],
            log=line, settings=STUCK, load_avg=os.getloadavg())
