"""The emulator's step logic in-process over python-can `virtual` buses, against a test-side
controller: equivalence with the offline ordering, drive state machine, watchdog, limits,
E2E rejection, sensor faults, delay, config errors."""

from __future__ import annotations

import dataclasses
import threading
import uuid
from pathlib import Path
from typing import Iterator

import can
import numpy as np
import pytest

from exo_rt.can.bus import BusConfig
from exo_rt.can.codec import Codec
from exo_rt.can.dbcload import reference_dbc
from exo_rt.can.e2e import E2EProfile, E2EProtector
from exo_rt.model import load_exo7
from plant_emulator.config import ConfigError, parse_config
from plant_emulator.physics import Plant
from plant_emulator.runner import build_emulator
from plant_emulator.scenario import plant_config

JOINTS = ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r")
FEEDBACK = 11  # FD layout: 7 DriveFb + CuffL/CuffR + MotionL/MotionR per cycle


def _cfg(tmp: Path, **emu: object) -> dict:
    return {"emulator": {"signal_map": "exo7_fd", "clock": "lockstep", "free_run_after_periods": 1e6, **emu},
            "bus": [{"name": "bench", "interface": "virtual", "channel": f"emu-{uuid.uuid4().hex}", "fd": True}],
            "truth": {"path": str(tmp / "truth.npz")}}


class Controller:
    """Test-side controller: SYNC, then waits for the cycle's feedback, then commands."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        db = reference_dbc("fd")
        self.sync = Codec(db.get_message_by_name("SYNC"))
        self.sync_p = E2EProtector(E2EProfile.from_codec(self.sync))
        self.cmd = [Codec(db.get_message_by_name(f"DriveCmd_{j}")) for j in JOINTS]
        self.cmd_p = [E2EProtector(E2EProfile.from_codec(c)) for c in self.cmd]
        self.fb = {db.get_message_by_name(f"DriveFb_{j}").frame_id: (i, Codec(db.get_message_by_name(f"DriveFb_{j}")))
                   for i, j in enumerate(JOINTS)}
        self.scale = [c.signals[c.index["Setpoint"]].scale for c in self.cmd]
        self.frames: list[can.Message] = []

    def cycle(self, timeout: float = 5.0) -> list[can.Message]:
        """SYNC and the feedback frames it triggered."""
        self.bus.send(can.Message(arbitration_id=self.sync.frame_id, is_extended_id=False, is_fd=True,
                                  data=self.sync_p.protect(self.sync.encode({"E2E_CRC": 0, "Cycle": 0}))))
        got: list[can.Message] = []
        while sum(1 for m in got if m.arbitration_id & 0x1F in (0x09, 0x0A, 0x0B)) < FEEDBACK:
            m = self.bus.recv(timeout)
            assert m is not None, f"no feedback within {timeout} s (got {len(got)})"
            got.append(m)
        self.frames += got
        return got

    def status(self, frames: list[can.Message]) -> dict[str, tuple[int, int, float]]:
        out = {}
        for m in frames:
            if m.arbitration_id in self.fb:
                i, c = self.fb[m.arbitration_id]
                v = c.decode(m.data)
                out[JOINTS[i]] = (int(v["Status"]), int(v["Fault"]), float(v["Position"]))
        return out

    def command(self, j: int, enable: int, setpoint: float, mode: int = 1, corrupt: bool = False) -> None:
        c = self.cmd[j]
        data = bytearray(self.cmd_p[j].protect(c.encode(
            {"E2E_CRC": 0, "E2E_Counter": 0, "Mode": mode, "Enable": enable, "Setpoint": setpoint})))
        if corrupt:
            data[0] ^= 0x5A
        self.bus.send(can.Message(arbitration_id=c.frame_id, is_extended_id=False, is_fd=True, data=data))

    def close(self) -> None:
        self.bus.shutdown()


@pytest.fixture
def bench(tmp_path: Path) -> Iterator[tuple[object, Controller, threading.Thread]]:
    yield from _bench(tmp_path, {})


def _bench(tmp_path: Path, extra: dict) -> Iterator[tuple[object, Controller, threading.Thread]]:
    d = _cfg(tmp_path)
    for k, v in extra.items():
        d.setdefault(k, {}).update(v)
    cfg = parse_config(d, "test.toml", tmp_path)
    ctl = Controller(cfg.buses[0].channel)  # join before the emulator sends anything
    emu = build_emulator(cfg)
    th = threading.Thread(target=emu.run, daemon=True)
    th.start()
    try:
        yield emu, ctl, th
    finally:
        emu.stop_requested = True
        th.join(timeout=10)
        ctl.close()
        for p in emu.ports:
            p.shutdown()


def test_trajectory_equals_offline_ordering(bench) -> None:
    """Same physics, same held setpoints: the emulator's q equals plant.step(u_{k-1}) exactly.

    Setpoints are whole multiples of the DBC resolution computed as raw * scale, the same float
    operation as the decoder, so the bus adds no rounding and the tolerance is 1e-12 (measured 0).
    The encoder feedback may differ from the offline sensor sample only by the DBC's Position
    resolution (1e-5 rad, half of it after rounding)."""
    emu, ctl, _ = bench
    K = 300
    rng = np.random.default_rng(3)
    limits = np.array([300, 3000, 3000, 150, 3000, 3000, 150.0])
    raw = np.round(rng.uniform(-0.1, 0.1, (K, 7)) * limits / np.array(ctl.scale)).astype(int)
    U = raw * np.array(ctl.scale) + 0.0
    pos_fb = np.zeros((K, 7))
    for k in range(K):
        st = ctl.status(ctl.cycle())
        pos_fb[k] = [st[j][2] for j in JOINTS]
        if k > 0:
            assert all(st[j][0] == 3 for j in JOINTS), st  # enabled
        for j in range(7):
            ctl.command(j, 1, float(U[k, j]))
    emu.stop_requested = True
    tr = emu.truth.arrays()
    assert tr["t"].size == K and np.array_equal(tr["sync"], np.arange(K) % 65536)

    robot = load_exo7()
    plant = Plant(robot, plant_config(robot, emu.cfg.scenario), seed=emu.cfg.seed)
    plant.reset(0.0)
    q_off = np.zeros((K, 7))
    sense_off = np.zeros((K, 7))
    u_prev = np.zeros(7)
    for k in range(K):
        plant.step(u_prev, emu.dt)
        q_off[k] = plant.truth.q
        sense_off[k] = plant.sense().q
        u_prev = U[k]
    assert np.max(np.abs(tr["q"] - q_off)) <= 1e-12
    assert np.array_equal(tr["u_applied"][1:], U[:-1])
    assert np.max(np.abs(pos_fb - sense_off)) <= 0.5e-5 + 1e-12
    assert np.ptp(q_off[:, 2]) > 0.01  # the trajectory is not trivially constant


def test_drive_state_machine_watchdog_reset_and_limit(tmp_path: Path) -> None:
    for emu, ctl, _ in _bench(tmp_path, {"drives": {"watchdog_ms": 5.0, "limits": {"knee_l": 2000.0}}}):
        assert ctl.status(ctl.cycle())["knee_l"][:2] == (1, 0)  # disabled after power-on
        for j in range(7):
            ctl.command(j, 1, 0.0)
        assert ctl.status(ctl.cycle())["knee_l"][:2] == (3, 0)  # enabled on command
        ctl.command(2, 1, 2500.0)  # beyond the drive's own 2000 N
        for j in (0, 1, 3, 4, 5, 6):
            ctl.command(j, 0, 0.0)
        st = ctl.status(ctl.cycle())
        assert st["knee_l"][:2] == (3, 6) and st["hip_l"][:2] == (1, 0)  # clamped: limit warning
        ctl.command(2, 1, 2500.0)
        ctl.cycle()
        assert emu.truth.arrays()["u_applied"][-1, 2] == 2000.0
        # corrupted commands do not feed the watchdog: fault after 5 steps, output zero
        seen = []
        for _ in range(8):
            ctl.command(2, 1, 100.0, corrupt=True)
            seen.append(ctl.status(ctl.cycle())["knee_l"][:2])
        assert (4, 1) in seen and seen[-1] == (4, 1)
        assert seen.index((4, 1)) <= 5
        assert emu.drives[2].rx_crc_errors == 8
        ctl.command(2, 1, 100.0)  # enable while faulted: stays latched
        assert ctl.status(ctl.cycle())["knee_l"][:2] == (4, 1)
        ctl.command(2, 0, 0.0)  # a plain disable does not clear the latch
        assert ctl.status(ctl.cycle())["knee_l"][:2] == (4, 1)
        ctl.command(2, 1, 0.0, mode=0)  # the reset (daemon's encoding): Mode off + Enable 1
        assert ctl.status(ctl.cycle())["knee_l"][:2] == (1, 0)
        ctl.command(2, 1, 50.0)
        assert ctl.status(ctl.cycle())["knee_l"][:2] == (3, 0)
        ctl.command(2, 1, 50.0, mode=3)  # safe_stop
        assert ctl.status(ctl.cycle())["knee_l"][:2] == (5, 0)
        ctl.command(2, 1, 50.0, mode=3)
        ctl.cycle()
        assert emu.truth.arrays()["u_applied"][-1, 2] == 0.0


def test_sensor_stuck_nan_delay_and_drive_fault_in_process(bench) -> None:
    emu, ctl, _ = bench
    db = reference_dbc("fd")
    motion = Codec(db.get_message_by_name("MotionL"))
    for f in ({"fault": "sensor_stuck", "node": "imu_l", "duration_ms": 20},
              {"fault": "delay", "node": "imu_r", "delay_ms": 200, "duration_ms": 3},
              {"fault": "drive_fault", "node": "drive_hip_r", "code": "encoder"}):
        assert emu.submit(f)["ok"]
    frames = []
    for _ in range(10):
        frames += ctl.cycle()
        for j in range(7):
            ctl.command(j, 1, 0.0)
    angles = [motion.decode(m.data)["Angle_knee_l"] for m in frames if m.arbitration_id == motion.frame_id]
    assert len(set(angles)) == 1  # frozen while the user kept walking
    assert np.ptp(emu.truth.arrays()["q_user"][:, 2]) > 1e-4
    assert emu.stats.frames_delayed == 3
    assert ctl.status(frames[-FEEDBACK:])["hip_r"][:2] == (4, 4)
    # invalid request names the problem
    with pytest.raises(ValueError, match="'skip' must be >= 1"):
        emu.submit({"fault": "counter_skip", "node": "imu_l", "skip": 0})
    with pytest.raises(ValueError, match="not a drive"):
        emu.submit({"fault": "drive_fault", "node": "imu_l"})


def test_bus_garbage_never_crashes_the_emulator(bench) -> None:
    emu, ctl, _ = bench
    rng = np.random.default_rng(0)
    for fid in list(emu._cmd) + [1, 0x7FF, 0x123]:
        for n in (0, 1, 3, 5, 64):
            ctl.bus.send(can.Message(arbitration_id=fid, is_extended_id=False, is_fd=True,
                                     data=bytes(rng.integers(0, 256, n, dtype=np.uint8))))
    ctl.bus.send(can.Message(arbitration_id=0x040, is_error_frame=True, is_extended_id=False))
    ctl.cycle()  # still serving
    assert emu.stats.rx_exceptions == 0
    assert emu.stats.cmds_bad_e2e + emu.stats.syncs_bad > 0 and emu.stats.cmds_ok == 0


def test_on_enable_holds_the_user_posture_until_every_drive_is_enabled(tmp_path: Path) -> None:
    """start = "on_enable": while any drive is disabled the physics time, the gait and the sensors
    stand still (feedback keeps coming, watchdogs run); the first step with every drive enabled
    starts the gait at t = 0 with the actuators at the drives' outputs: from there the truth is
    the offline simulator's warm-started run with the same setpoints, exactly."""
    gen = _bench(tmp_path, {"scenario": {"start": "on_enable"}})
    emu, ctl, _ = next(gen)
    try:
        rng = np.random.default_rng(5)
        limits = np.array([300, 3000, 3000, 150, 3000, 3000, 150.0])
        K_HOLD, K = 40, 200
        U = np.round(rng.uniform(-0.1, 0.1, (K, 7)) * limits / np.array(ctl.scale)) * np.array(ctl.scale) + 0.0
        held_pos = []
        for k in range(K_HOLD):
            st = ctl.status(ctl.cycle())
            held_pos.append([st[j][2] for j in JOINTS])
            for j in range(7):  # six drives enabled, the ankle_r stays disabled: still held
                ctl.command(j, 0 if j == 6 else 1, float(U[0, j]))
        assert emu.held and emu.plant.t == 0.0 and emu.gait_start is None
        st = ctl.status(ctl.cycle())
        assert [st[j][0] for j in JOINTS] == [3] * 6 + [1], st  # enabled x6, disabled: no watchdog fault
        held_pos.append([st[j][2] for j in JOINTS])
        assert np.ptp(np.array(held_pos), axis=0).max() == 0.0  # the sensors report one still state
        for k in range(K):
            for j in range(7):
                ctl.command(j, 1, float(U[k, j]))
            ctl.cycle()
        emu.stop_requested = True
        assert not emu.held and emu.gait_start == {"step": K_HOLD + 1, "cycle": K_HOLD + 1}
        tr = emu.truth.arrays()
    finally:
        next(gen, None)
    rel = K_HOLD + 1
    assert np.all(tr["t"][:rel] == 0.0) and np.ptp(tr["q"][:rel], axis=0).max() == 0.0
    robot = load_exo7()
    plant = Plant(robot, plant_config(robot, emu.cfg.scenario), seed=emu.cfg.seed)
    plant.reset(0.0)
    assert np.array_equal(tr["q"][0], plant.truth.q)  # held at the user's initial posture
    plant.actuators.reset(U[0])  # run_law's warm start
    q_off = np.zeros((K, 7))
    for k in range(K):
        plant.step(U[k], emu.dt)
        q_off[k] = plant.truth.q
    assert np.allclose(tr["t"][rel:], emu.dt * np.arange(1, K + 1), rtol=0, atol=1e-12)
    assert np.max(np.abs(tr["q"][rel:] - q_off)) <= 1e-12
    assert np.ptp(q_off[:, 2]) > 0.01


def test_on_enable_is_refused_with_a_bad_value(tmp_path: Path) -> None:
    d = _cfg(tmp_path)
    d["scenario"] = {"start": "later"}
    with pytest.raises(ConfigError, match="key 'start' must be one of"):
        parse_config(d, "bad.toml", tmp_path)


@pytest.mark.parametrize("patch, message", [
    ({"emulator": {"sensor_mode": "sometimes"}}, "sensor_mode"),
    ({"emulator": {"bogus": 1}}, "unknown key(s) ['bogus']"),
    ({"scenario": {"name": ""}}, "key 'name' must be a scenario name"),
    ({"scenario": {"cuff_k": []}}, "'cuff_k' must be a list of one per link,"),
    ({"model": {"robot": ""}}, "[model]: key 'robot' must be a robot's name or path"),
    ({"emulator": {"signal_map": "no_such_map"}}, "key 'signal_map': signal map"),
    ({"drives": {"watchdog_ms": -1}}, "'watchdog_ms' must be > 0"),
    ({"fault": [{"kind": "silent"}]}, "[[fault]] #1: fault 'silent' needs 'node'"),
    ({"fault": [{"kind": "delay", "node": "imu_l"}]}, "needs 'delay_ms'"),
    ({"emulator": {"signal_map": None, "dbc": "nope.dbc"}}, "key 'dbc': file"),
    ({"emulator": {"dbc": "fd"}}, "give 'signal_map' or 'dbc', not both"),
])
def test_config_errors_name_the_key(tmp_path: Path, patch: dict, message: str) -> None:
    d = _cfg(tmp_path)
    for k, v in patch.items():
        if isinstance(v, list):
            d[k] = v
        else:
            d.setdefault(k, {}).update(v)
            for key in [key for key, x in v.items() if x is None]:
                del d[k][key]
    with pytest.raises(ConfigError, match=None) as ei:
        parse_config(d, "bad.toml", tmp_path)
    assert message in str(ei.value) and "bad.toml" in str(ei.value)


@pytest.mark.parametrize("scenario, message", [
    ({"name": "moonwalk"}, "[scenario]: key 'name': unknown scenario 'moonwalk' for robot 'exo7'"),
    ({"name": "hk4-adaptive"}, "[scenario]: key 'name': scenario 'hk4-adaptive' is for robot 'hk4'"),
    ({"cuff_k": [1.0, 2.0]}, "[scenario]: key 'cuff_k' must be a list of 7 finite numbers (one per link of exo7"),
])
def test_scenario_keys_the_robot_has_not_are_refused_at_build(tmp_path: Path, scenario: dict, message: str) -> None:
    d = _cfg(tmp_path)
    d["scenario"] = scenario
    cfg = parse_config(d, "bad.toml", tmp_path)
    with pytest.raises(ConfigError) as ei:
        build_emulator(cfg)
    assert message in str(ei.value) and "bad.toml" in str(ei.value)


def test_unknown_fault_node_in_config_is_refused(tmp_path: Path) -> None:
    d = _cfg(tmp_path)
    d["fault"] = [{"kind": "silent", "node": "drive_elbow"}]
    cfg = parse_config(d, "bad.toml", tmp_path)
    with pytest.raises(ValueError, match="unknown node 'drive_elbow'"):
        build_emulator(cfg)


def test_shipped_configs_parse() -> None:
    from plant_emulator.config import load_config
    root = Path(__file__).resolve().parents[1] / "exo_rt" / "data" / "configs"
    for name in ("plant-bench.toml", "plant-bench-classic.toml", "plant-virtual.toml"):
        cfg = load_config(root / name)
        assert cfg.buses and isinstance(cfg.buses[0], BusConfig)
    assert dataclasses.replace(load_config(root / "plant-bench-classic.toml")).dbc_bus == ("left", "right")
