"""The emulator as a real process on udp_multicast in a private namespace, seen by a separate
listener process: controller-less watchdog faults, every fault class injected at run time
through the control channel, heartbeats without a controller, truth saved on SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from plant_emulator.faults.control import send_control
from plant_emulator.truth import load_truth

pytestmark = pytest.mark.netns
ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / "exo_rt" / "data" / "configs" / "plant-bench.toml")
WATCHDOG_STEPS = 20  # plant-bench.toml: watchdog_ms 20 at the 1 ms SYNC period


def power_on_config(tmp: Path, interface: str = "udp_multicast") -> str:
    """plant-bench.toml with the free-running start: physics and gait from power-on, drives never
    enabled (the shipped bench file holds the robot until every drive is enabled); on
    ``interface``."""
    text = Path(CONFIG).read_text()
    assert 'start = "on_enable"' in text and text.count('interface = "udp_multicast"') == 2
    path = tmp / "plant-power-on.toml"
    path.write_text(text.replace('start = "on_enable"', 'start = "power_on"')
                    .replace('interface = "udp_multicast"', f'interface = "{interface}"'))
    return str(path)

FAULTS = [
    {"fault": "silent", "node": "drive_knee_r", "duration_ms": 300},
    {"fault": "crc_corrupt", "node": "cuffsensor_l", "duration_ms": 200},
    {"fault": "counter_stuck", "node": "imu_l", "duration_ms": 200},
    {"fault": "counter_skip", "node": "imu_r", "duration_ms": 200, "skip": 2},
    {"fault": "sensor_nan", "node": "cuffsensor_r", "duration_ms": 200},
    {"fault": "error_frame_burst", "node": "drive_torso", "count": 5},
    {"fault": "garbage_burst", "node": "drive_hip_l", "count": 10},
    {"fault": "drive_fault", "node": "drive_ankle_l", "code": "overcurrent", "start_ms": 100},
]


def _wait_file(path: Path, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if time.monotonic() > deadline:
            raise AssertionError(f"{path} did not appear within {timeout} s")
        time.sleep(0.05)


@pytest.mark.parametrize("interface", ["udp_multicast", "exo_mcast"])
def test_controller_less_run_and_every_fault_class_seen_from_another_process(netns_session, tmp_path,
                                                                               interface: str) -> None:
    ctl = tmp_path / "plant.sock"
    truth = tmp_path / "truth.npz"
    cfg = power_on_config(tmp_path, interface)
    rx = netns_session.spawn([sys.executable, "-m", "plant_emulator.probe", "--config", cfg,
                              "--seconds", "4"], name="probe", cwd=str(ROOT))
    rx.wait_for_output("READY", timeout=30)
    emu = netns_session.spawn([sys.executable, "-m", "plant_emulator.cli", "--config", cfg,
                               "--control", str(ctl), "--truth", str(truth)], name="emu", cwd=str(ROOT))
    try:
        emu.wait_for_output("READY", timeout=60)
        _wait_file(ctl, 10)
        bad = send_control(ctl, {"fault": "melt", "node": "drive_knee_r"})
        assert not bad["ok"] and "unknown fault kind 'melt'" in bad["error"]
        bad = send_control(ctl, {"fault": "silent", "node": "drive_elbow"})
        assert not bad["ok"] and "unknown node 'drive_elbow'" in bad["error"]
        for f in FAULTS:
            reply = send_control(ctl, f)
            assert reply["ok"], reply
        time.sleep(1.0)  # let the faults play out on the emulator's own clock
        status = send_control(ctl, {"cmd": "status"})
        assert status["ok"] and status["free_running"]
        assert all(d["status"] == "fault" for d in status["drives"].values()), status["drives"]
    finally:
        os.kill(emu.pid, signal.SIGTERM)  # same pid namespace: the test can signal the child
    assert emu.wait(timeout=20) == 0, emu.errors()
    done = json.loads(emu.output().split("DONE ", 1)[1].splitlines()[0])
    assert rx.wait(timeout=30) == 0, rx.errors()
    seen = json.loads(rx.output().splitlines()[-1])

    # controller-less: every drive reported disabled, then latched WATCHDOG within its timeout
    assert len(seen["fb_before_fault"]) == 7, seen["drives"]
    for name, n_before in seen["fb_before_fault"].items():
        assert n_before <= WATCHDOG_STEPS, (name, n_before)
        first_fault = next(r for r in seen["drives"][name] if r[0][0] == 4)
        assert first_fault[0] == [4, 1], (name, seen["drives"][name])  # status fault, fault watchdog
    assert [8] == [r[0][1] for r in seen["drives"]["drive_ankle_l"] if r[0][1] == 8][:1]  # overcurrent latched

    # heartbeats go on without a controller; the silent drive missed ~300 of its frames
    fb = seen["frames"]
    assert fb["DriveFb_knee_l"] > 500
    assert fb["DriveFb_knee_l"] - fb["DriveFb_knee_r"] > 200
    assert seen["e2e"]["CuffL"].get("CORRUPTED", 0) > 100
    assert seen["e2e"]["MotionL"].get("REPEATED", 0) > 100
    assert seen["e2e"]["MotionR"].get("SKIPPED", 0) > 100
    assert seen["invalid"].get("CuffR", 0) > 100 and "CuffL" not in seen["invalid"]
    assert seen["error_frames"] >= 5  # error frames do carry over udp_multicast
    assert seen["unknown_ids"] + seen["bad_length"] > 0
    assert done["error_frames_sent"] == 5 and done["garbage_sent"] == 10
    assert done["mode"] == "free" and done["sync_steps"] == 0 and done["free_steps"] == done["steps"]
    ports = done["ports"]
    if interface == "exo_mcast":  # a step's frames of a bus leave as one datagram
        for p in ports.values():
            assert 0 < p["datagrams_sent"] < p["sent"] / 3, ports
    else:
        assert all(p["datagrams_sent"] == 0 and p["sent"] > 500 for p in ports.values()), ports

    # truth survived SIGTERM and agrees with what the bus said
    tr = load_truth(truth)
    assert tr["t"].size == done["steps"] > 500
    assert np.all(tr["sync"] == -1)  # never a SYNC: free-running throughout
    assert np.all(np.diff(tr["t"]) > 0)
    assert np.all(tr["drive_status"][-1] == 4)
    first = np.argmax(tr["drive_status"] == 4, axis=0)
    assert np.all(first == WATCHDOG_STEPS), first  # drives tick before stepping: fault at step 21
    assert np.all(tr["u_applied"] == 0.0)
    assert np.ptp(tr["q"][:, 2]) > 0.05  # the robot kept moving with its user
