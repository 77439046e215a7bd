"""hk4's bus played by the emulator (configs/plant-hk4.toml, hk4.map.toml): four ODrive axes on two
classic leg buses speaking CAN Simple at their own rate, the project's cuff sensors and IMUs on
the FD sensor bus answering SYNC; over python-can virtual buses, one per bus of the config."""

from __future__ import annotations

import dataclasses
import math
import time
import uuid
from pathlib import Path
from typing import Iterator

import can
import numpy as np
import pytest

from exo_rt.can.codec import Codec
from exo_rt.can.dbcload import load_dbc
from exo_rt.can.e2e import E2EProfile, E2EProtector
from exo_rt.model import load_robot
from exo_rt.resources import dbc_dir
from plant_emulator.config import load_config
from plant_emulator.runner import build_emulator

NODES = {"hip_l": 1, "knee_l": 2, "hip_r": 3, "knee_r": 4}
BUS_OF = {"hip_l": "left", "knee_l": "left", "hip_r": "right", "knee_r": "right"}
ODRIVE = load_dbc(dbc_dir() / "odrive_cansimple.dbc")
HK4 = load_dbc(dbc_dir() / "hk4.dbc")


def _od(name: str, node: int, **values: float) -> can.Message:
    m = ODRIVE.get_message_by_name(f"Axis{node}_{name}")
    return can.Message(arbitration_id=m.frame_id, is_extended_id=False, data=m.encode(values) if m.signals else b"")


@pytest.fixture
def hk4(tmp_path: Path) -> Iterator[tuple[object, dict[str, can.BusABC]]]:
    cfg = load_config("plant-hk4")
    tag = uuid.uuid4().hex
    buses = tuple(dataclasses.replace(b, interface="virtual", channel=f"hk4-{b.name}-{tag}", options={})
                  for b in cfg.buses)
    cfg = dataclasses.replace(cfg, buses=buses, free_run_after_periods=1e6,
                              truth=dataclasses.replace(cfg.truth, path=tmp_path / "truth.npz"))
    peers = {b.name: can.Bus(interface="virtual", channel=b.channel) for b in buses}
    emu = build_emulator(cfg)
    try:
        yield emu, peers
    finally:
        for p in peers.values():
            p.shutdown()
        for p in emu.ports:
            p.shutdown()


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append(m)
    return out


def test_the_hk4_layout_from_its_bus_description(hk4) -> None:
    emu, _ = hk4
    assert emu.robot.name == "hk4" and emu.dt == 1e-3 and emu.mode == "free"
    lay = emu.layout
    assert [ds.node.name for ds in lay.drives] == [f"drive_{j}" for j in NODES]
    for ds in lay.drives:
        node = NODES[ds.node.name[6:]]
        assert ds.profile == "odrive_cansimple" and ds.node.trigger == "periodic"
        assert {f.frame_id: f.every for f in ds.node.frames} == {node << 5 | 0x01: 100, node << 5 | 0x09: 1}
        assert all(f.bus_attr == BUS_OF[ds.node.name[6:]] and f.protector is None for f in ds.node.frames)
        assert sorted(c.frame_id for c in ds.commands) == [node << 5 | 0x07, node << 5 | 0x0E, node << 5 | 0x18]
    sensors = {n.name: n for n in lay.nodes if n.kind != "drive"}
    assert sorted(sensors) == ["cuffsensor_l", "cuffsensor_r", "imu_l", "imu_r"]
    assert all(f.bus_attr == "sensors" and f.protector is not None for n in sensors.values() for f in n.frames)
    assert lay.sync_bus == "sensors" and lay.sync.frame_id == 0x101


def test_the_map_scales_are_the_robots_gear_ratios_and_hold_its_limits() -> None:
    """The ODrive works at the motor: the map gives motor rad and motor Nm, the robot's
    gear_ratio (robot.toml) the joint; float32 signals represent every actuator limit."""
    from exo_rt.can.signalmap import SignalMap

    robot = load_robot("hk4")
    smap = SignalMap.from_toml(dbc_dir() / "hk4.map.toml")
    assert smap.joints == robot.joint_names
    for j, act in zip(robot.joint_names, robot.actuators):
        n = act.gear_ratio
        assert n > 1.0 and act.kind == "motor"
        for role in ("position", "velocity"):  # motor turns -> motor rad; the gear is the robot's
            assert smap.get(role, j).scale == 2 * math.pi
        cmd = smap.get("command", j)
        assert cmd.scale == 1.0 and cmd.offset == 0.0  # motor Nm
        lo, hi = cmd.si_range()
        assert lo <= -act.limit / n and act.limit / n <= hi
        assert smap.node_of(cmd.frame_id) == NODES[j] and smap.bus_of(cmd) == BUS_OF[j]


def test_hk4_walks_on_odrive_axes_and_answers_sync_on_the_sensor_bus(hk4) -> None:
    emu, peers = hk4
    ratio = [a.gear_ratio for a in emu.robot.actuators]
    sync = Codec(HK4.get_message_by_name("SYNC"))
    sp = E2EProtector(E2EProfile.from_codec(sync))
    torque = {j: 0.05 * (i + 1) for i, j in enumerate(NODES)}  # motor Nm
    for j, node in NODES.items():
        emu.on_frame(_od("Clear_Errors", node))
        emu.on_frame(_od("Set_Axis_State", node, Axis_Requested_State=8))
    assert all(d.enabled for d in emu.drives)
    K = 120
    for k in range(K):
        emu.on_frame(can.Message(arbitration_id=0x101, is_extended_id=False, is_fd=True,
                                 data=sp.protect(sync.encode({"E2E_CRC": 0, "Cycle": 0}))), port=2)
        for j, node in NODES.items():
            emu.on_frame(_od("Set_Input_Torque", node, Input_Torque=torque[j]))
        emu.clock_step(time.monotonic(), 0.0)
    tr = emu.truth.arrays()
    assert not emu.held and emu.gait_start is not None
    expect = np.array([torque[j] * r for j, r in zip(NODES, ratio)])
    assert np.allclose(tr["u_applied"][-1], expect, rtol=1e-6)  # joint Nm = gear ratio x motor Nm
    assert np.all(tr["drive_status"][-1] == 8) and np.all(tr["drive_fault"][-1] == 0)
    assert np.ptp(tr["q"][:, 1]) > 1e-3  # the knee moves with the user

    frames = {name: _drain(bus) for name, bus in peers.items()}
    for leg in ("left", "right"):
        nodes = {n for j, n in NODES.items() if BUS_OF[j] == leg}
        ids = {m.arbitration_id >> 5 for m in frames[leg]}
        assert ids == nodes, (leg, ids)  # each leg bus carries its own axes only
        est = [m for m in frames[leg] if m.arbitration_id & 0x1F == 0x09]
        assert len(est) == 2 * K  # estimates every 1 ms step, SYNC or not
        hb = [m for m in frames[leg] if m.arbitration_id & 0x1F == 0x01]
        assert len(hb) == 2 * (K // 100)
    last = {m.arbitration_id: m for m in frames["left"] if m.arbitration_id & 0x1F == 0x09}
    pos = ODRIVE.get_message_by_name("Axis2_Get_Encoder_Estimates").decode(last[2 << 5 | 0x09].data)["Pos_Estimate"]
    assert pos == pytest.approx(emu.src["q"][1] * ratio[1] / (2 * math.pi), rel=1e-6)  # motor turns
    sensor_ids = sorted({m.arbitration_id for m in frames["sensors"]})
    assert sensor_ids == sorted(m.frame_id for m in HK4.messages if m.senders[0] not in ("Controller", "Panel"))
    assert len(frames["sensors"]) == 4 * K  # CuffL, CuffR, MotionL, MotionR per SYNC
    assert emu.stats.syncs_answered == K and emu.stats.cmds_ok == 4 * (K + 2)

    # the axis watchdog: hip_r hears nothing for 20 steps, drops to IDLE with the error bit
    for k in range(25):
        for j, node in NODES.items():
            if j != "hip_r":
                emu.on_frame(_od("Set_Input_Torque", node, Input_Torque=torque[j]))
        emu.clock_step(time.monotonic(), 0.0)
    assert emu.drives[2].fault == 0x800 and emu.drives[2].status == 1 and emu.drives[0].enabled


def test_lockstep_hk4_steps_on_the_one_sync_bus_without_waiting_for_the_others(hk4) -> None:
    emu, peers = hk4
    emu.mode = "lockstep"
    sync = Codec(HK4.get_message_by_name("SYNC"))
    sp = E2EProtector(E2EProfile.from_codec(sync))
    for k in range(50):
        stepped = emu.on_frame(can.Message(arbitration_id=0x101, is_extended_id=False, is_fd=True,
                                           data=sp.protect(sync.encode({"E2E_CRC": 0, "Cycle": 0}))), port=2)
        assert stepped
    assert emu.k == 50 and emu.stats.sync_steps == 50 and emu.stats.syncs_partial == 0
