"""The emulator's clock modes in-process over python-can ``virtual`` buses: free mode (the
physics on the wall clock, SYNC answered with the newest sample, commands latched for the next
step and counted fresh / missed / late) beside lockstep (a step per SYNC). Missed deadlines
(caught up, bounded, or skipped): tests/test_emulator_catchup.py."""

from __future__ import annotations

import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from exo_rt.can.codec import Codec
from exo_rt.can.dbcload import reference_dbc
from exo_rt.can.e2e import E2EProfile, E2EProtector
from plant_emulator.config import ConfigError, parse_config
from plant_emulator.runner import build_emulator
from plant_emulator.truth import load_truth

JOINTS = ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r")
FEEDBACK = 11  # FD layout: 7 DriveFb + CuffL/CuffR + MotionL/MotionR per cycle


def _cfg(tmp: Path, clock: str, **emu: object) -> dict:
    return {"emulator": {"dbc": "fd", "clock": clock, **emu},
            "bus": [{"name": "bench", "interface": "virtual", "channel": f"clk-{uuid.uuid4().hex}", "fd": True}],
            "truth": {"path": str(tmp / "truth.npz")}}


class Peer:
    """Test-side controller on the same virtual channel: SYNC, commands, feedback."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        db = reference_dbc("fd")
        self.sync = Codec(db.get_message_by_name("SYNC"))
        self.sync_p = E2EProtector(E2EProfile.from_codec(self.sync))
        self.cmd = [Codec(db.get_message_by_name(f"DriveCmd_{j}")) for j in JOINTS]
        self.cmd_p = [E2EProtector(E2EProfile.from_codec(c)) for c in self.cmd]
        self.fb_ids = {db.get_message_by_name(f"DriveFb_{j}").frame_id for j in JOINTS}

    def sync_msg(self) -> can.Message:
        return can.Message(arbitration_id=self.sync.frame_id, is_extended_id=False, is_fd=True,
                           data=self.sync_p.protect(self.sync.encode({"E2E_CRC": 0, "Cycle": 0})))

    def cmd_msg(self, j: int, setpoint: float, enable: int = 1) -> can.Message:
        c = self.cmd[j]
        return can.Message(arbitration_id=c.frame_id, is_extended_id=False, is_fd=True, data=self.cmd_p[j].protect(
            c.encode({"E2E_CRC": 0, "E2E_Counter": 0, "Mode": 1, "Enable": enable, "Setpoint": setpoint})))

    def drain(self) -> list[can.Message]:
        out = []
        while (m := self.bus.recv(0.0)) is not None:
            out.append(m)
        return out

    def close(self) -> None:
        self.bus.shutdown()


def _build(tmp: Path, clock: str, **emu: object):
    cfg = parse_config(_cfg(tmp, clock, **emu), "test.toml", tmp)
    peer = Peer(cfg.buses[0].channel)
    return build_emulator(cfg), peer


def _close(emu, peer) -> None:
    peer.close()
    for p in emu.ports:
        p.shutdown()


def test_free_mode_answers_sync_without_stepping_and_latches_commands_for_the_next_step(tmp_path: Path) -> None:
    """The same SYNC frame: lockstep steps once on it (positive control); free mode sends the
    cycle's feedback at once from the newest sample and leaves the physics alone. The own-clock
    step applies what the drives latched and counts the commands per step."""
    lock, lpeer = _build(tmp_path, "lockstep")
    try:
        assert lock.on_frame(lpeer.sync_msg()) and lock.k == 1
        assert sum(m.arbitration_id in lpeer.fb_ids for m in lpeer.drain()) == 7
    finally:
        _close(lock, lpeer)
    emu, peer = _build(tmp_path, "free", free_run_after_periods=1000)
    try:
        assert emu.mode == "free" and emu.stats.mode == "free"
        now = time.monotonic()
        for _ in range(3):  # three SYNCs, no step: each answered with the same (newest) sample
            assert not emu.on_frame(peer.sync_msg())
        assert emu.k == 0 and emu.stats.steps == 0 and emu.stats.syncs_answered == 3
        frames = peer.drain()
        fb = [m for m in frames if m.arbitration_id in peer.fb_ids]
        assert len(frames) == 3 * FEEDBACK and len(fb) == 3 * 7
        pos = {m.arbitration_id: [] for m in fb}
        for m in fb:
            pos[m.arbitration_id].append(bytes(m.data[3:]))  # past CRC/counter/status bits
        assert all(len(set(v)) == 1 for v in pos.values())  # the sample did not change
        # commands: two for the knee before the step (the first is late), one for each other drive
        emu.on_frame(peer.cmd_msg(2, 10.0))
        for j in range(7):
            emu.on_frame(peer.cmd_msg(j, 20.0 + j))
        emu.clock_step(time.monotonic(), 0.0)
        assert emu.k == 1 and emu.stats.free_steps == 1 and emu.stats.sync_steps == 0
        assert peer.drain() == []  # a controller is on the bus: frames go out on its SYNC only
        assert emu.stats.fresh_cmds_hist[7] == 1 and emu.stats.cmds_late == 1 and emu.stats.cmds_missed == 0
        # the commands answered the state of step 0 and act in step 1: the offline ordering
        assert emu.stats.cmd_age_hist == [1, 0, 0, 0]
        emu.clock_step(time.monotonic(), 0.0)  # nothing new: every drive missed this step
        assert emu.stats.cmds_missed == 7 and emu.stats.fresh_cmds_hist[0] == 1
        assert emu.stats.cmd_age_hist == [1, 1, 0, 0]  # held: one period older
        tr = emu.truth.arrays()
        assert np.array_equal(tr["u_applied"], [20.0 + np.arange(7)] * 2)  # latched, used from the next step on
        assert list(tr["cmds_fresh"]) == [7, 0] and list(tr["cmds_late"]) == [1, 0]
        assert list(tr["sync"]) == [2, 2] and np.all(np.diff(tr["wall"]) >= 0) and tr["wall"][0] >= now
        # no SYNC for free_run_after_periods: the controller is gone, nodes send after each step
        gone = emu._last_sync_t + emu._absent_after + 1e-3
        emu.clock_step(gone, 0.0)
        assert emu.free_running and len(peer.drain()) == FEEDBACK
        assert emu.truth.arrays()["sync"][-1] == -1
        path = emu.save_truth()
        assert str(load_truth(path)["mode"]) == "free"
    finally:
        _close(emu, peer)


def test_free_mode_runs_on_the_wall_clock_and_every_sync_gets_its_answer(tmp_path: Path) -> None:
    """A controller thread walks 300 cycles (SYNC, the feedback, commands) while the emulator
    steps on its own clock: every SYNC is answered with the whole feedback, no SYNC makes a step,
    the drives take the commands. (Catch-up off: a step late by a period under load would add
    physics-only steps that send nothing; tests/test_emulator_catchup.py covers them.)"""
    emu, peer = _build(tmp_path, "free", free_run_after_periods=1000, max_catchup_periods=0)
    th = threading.Thread(target=emu.run, daemon=True)
    th.start()
    answered = 0
    try:
        for _ in range(300):
            peer.bus.send(peer.sync_msg())
            got = 0
            deadline = time.monotonic() + 5.0
            while got < FEEDBACK:
                m = peer.bus.recv(max(0.0, deadline - time.monotonic()))
                assert m is not None, "no answer to SYNC within 5 s"
                got += 1
            answered += 1
            for j in range(7):
                peer.bus.send(peer.cmd_msg(j, 5.0))
            time.sleep(0.001)
        deadline = time.monotonic() + 5.0
        while emu.stats.cmds_ok < 7 * 300 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        emu.stop_requested = True
        th.join(timeout=10)
    try:
        st = emu.stats
        # before the first SYNC no controller is there: heartbeats after each step (sync -1)
        tr = emu.truth.arrays()
        absent = int(np.sum(tr["sync"] == -1))
        assert answered == 300 and st.syncs_answered == 300 and st.sync_cycles == 300, st
        diag = 7 * (300 // 100 + absent // 100)  # DriveDiag: every 100th SYNC or step
        assert st.frames_sent == FEEDBACK * (300 + absent) + diag
        assert st.sync_steps == 0 and st.free_steps == st.steps > 0
        assert all(d.enabled for d in emu.drives)
        assert st.cmds_ok == 7 * 300
        assert np.any(np.all(tr["u_applied"] == 5.0, axis=1))
        assert sum(st.step_late_hist) == st.steps
        assert st.plant_wall_ratio is not None and 0.0 < st.plant_wall_ratio <= 1.0 + 1e-9
    finally:
        _close(emu, peer)


def test_the_clock_key_is_checked(tmp_path: Path) -> None:
    d = _cfg(tmp_path, "sometimes")
    with pytest.raises(ConfigError, match=r"bad.toml \[emulator\]: key 'clock' must be one of \['free', 'lockstep'\]"):
        parse_config(d, "bad.toml", tmp_path)
    assert parse_config(_cfg(tmp_path, "lockstep"), "ok.toml", tmp_path).clock == "lockstep"
    d = _cfg(tmp_path, "free")
    del d["emulator"]["clock"]
    assert parse_config(d, "default.toml", tmp_path).clock == "free"
