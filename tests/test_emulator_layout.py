"""The emulator's nodes come from the bus description (DBC files + signal map), not from names:
the shipped exo7 maps give the reference layout, a bus with every message renamed plays the
same robot bit for bit, a joint can speak ODrive's CAN Simple beside the project's drives, and a
description the emulator cannot play is refused naming the entry."""

from __future__ import annotations

import math
import re
import threading
import time
import uuid
from pathlib import Path
from typing import Iterator

import can
import numpy as np
import pytest

from exo_rt.can.codec import Codec
from exo_rt.can.dbcload import load_dbc, reference_dbc
from exo_rt.can.e2e import E2EProfile, E2EProtector
from exo_rt.can.signalmap import SignalMap
from exo_rt.model import load_exo7
from exo_rt.resources import dbc_dir
from plant_emulator.config import parse_config
from plant_emulator.nodes.layout import LayoutError, build_layout
from plant_emulator.runner import build_emulator

JOINTS = ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r")


def _layout(name: str):
    r = load_exo7()
    return build_layout(SignalMap.from_toml(dbc_dir() / f"{name}.map.toml"), r.joint_names, r.link_names)


def test_the_shipped_exo7_maps_give_the_reference_layout() -> None:
    fd, classic = _layout("exo7_fd"), _layout("exo7_classic")
    drives = [f"drive_{j}" for j in JOINTS]
    assert [n.name for n in fd.nodes] == drives + ["cuffsensor_l", "cuffsensor_r", "imu_l", "imu_r"]
    assert [n.name for n in classic.nodes][:7] == drives and len(classic.nodes) == 7 + 2 + 7
    for lay, period in ((fd, 1.0), (classic, 2.0)):
        assert lay.sync_ms == period and lay.sync.frame_id == 0x001
        for j, ds in enumerate(lay.drives):
            node = 2 + j  # the reference node ids (dbc/README.md)
            assert (ds.joint, ds.profile, ds.node.node_id, ds.node.trigger) == (j, "exo_rt", node, "sync")
            (cmd,) = ds.commands
            assert cmd.kind == "exo_cmd" and cmd.frame_id == node << 5 | 0x08 and cmd.e2e is not None
            fb, diag = ds.node.frames
            assert fb.frame_id == node << 5 | 0x09 and fb.protector is not None and fb.every == 1
            assert diag.frame_id == node << 5 | 0x0F and diag.diag and diag.protector is None
            assert diag.every == round(100 / period) and diag.mux_pages == (0, 1)
            assert {s for _, s, e, *_ in fb.fill if e == j} >= {"q", "v", "status", "fault"}
            assert fb.bus_attr == ("right" if j >= 4 else "left")
    sensors = [n for n in classic.nodes if n.kind != "drive"]
    assert all(f.every == 2 for n in sensors for f in n.frames)  # 4 ms on the 2 ms classic cycle
    cuff_l = fd.by_name["cuffsensor_l"].frames[0]
    assert [(s, e) for _, s, e, *_ in cuff_l.fill] == [("f", 0), ("f", 1), ("f", 2), ("f", 3)]


# ---- a renamed bus ---------------------------------------------------------------------------

RENAMES = (("DriveFb_", "Feedback"), ("DriveCmd_", "Command"), ("DriveDiag_", "Diagnosis"),
           ("CuffL", "StrapsLeft"), ("CuffR", "StrapsRight"), ("MotionL", "KinematicsLeft"),
           ("MotionR", "KinematicsRight"), ("Moment_", "Torque_"), ("Position", "Angle_measured"),
           ("Setpoint", "Demand"))


def _renamed_bus(tmp: Path) -> Path:
    """exo7_fd.dbc and its map with every drive, cuff and motion message and some signals renamed."""
    dbc = (dbc_dir() / "exo7_fd.dbc").read_text()
    smap = (dbc_dir() / "exo7_fd.map.toml").read_text()
    for a, b in RENAMES:
        dbc, smap = re.sub(rf"\b{a}", b, dbc), re.sub(rf"\b{a}", b, smap)
    smap = smap.replace('dbc = ["exo7_fd.dbc"]', 'dbc = ["renamed.dbc"]')
    (tmp / "renamed.dbc").write_text(dbc)
    (tmp / "renamed.map.toml").write_text(smap)
    assert "DriveFb" not in dbc + smap and "Moment_" not in dbc
    return tmp / "renamed.map.toml"


def _cfg(tmp: Path, bus: dict, **emu: object) -> dict:
    return {"emulator": {"clock": "lockstep", "free_run_after_periods": 1e6, **bus, **emu},
            "bus": [{"name": "bench", "interface": "virtual", "channel": f"lay-{uuid.uuid4().hex}", "fd": True}],
            "truth": {"path": str(tmp / f"truth-{uuid.uuid4().hex}.npz")}}


def _walk(tmp: Path, bus: dict, steps: int) -> tuple[dict, list[bytes]]:
    """Lockstep walk with fixed setpoints from a test controller that knows only frame ids (the
    reference codecs encode the same bytes under any names); the truth and the feedback bytes."""
    cfg = parse_config(_cfg(tmp, bus), "test.toml", tmp)
    ctl = can.Bus(interface="virtual", channel=cfg.buses[0].channel)
    emu = build_emulator(cfg)
    th = threading.Thread(target=emu.run, daemon=True)
    th.start()
    db = reference_dbc("fd")
    sync = Codec(db.get_message_by_name("SYNC"))
    sp = E2EProtector(E2EProfile.from_codec(sync))
    cmds = [Codec(db.get_message_by_name(f"DriveCmd_{j}")) for j in JOINTS]
    cps = [E2EProtector(E2EProfile.from_codec(c)) for c in cmds]
    fb_bytes: list[bytes] = []
    try:
        for k in range(steps):
            ctl.send(can.Message(arbitration_id=1, is_extended_id=False, is_fd=True,
                                 data=sp.protect(sync.encode({"E2E_CRC": 0, "Cycle": 0}))))
            got = 0
            while got < 11:
                m = ctl.recv(5.0)
                assert m is not None
                got += m.arbitration_id & 0x1F in (0x09, 0x0A, 0x0B)
                fb_bytes.append(bytes(m.data))
            for j, (c, p) in enumerate(zip(cmds, cps)):
                ctl.send(can.Message(arbitration_id=c.frame_id, is_extended_id=False, is_fd=True, data=p.protect(
                    c.encode({"E2E_CRC": 0, "E2E_Counter": 0, "Mode": 1, "Enable": 1, "Setpoint": 0.5 * (j + 1)}))))
    finally:
        emu.stop_requested = True
        th.join(timeout=10)
        ctl.shutdown()
        for p in emu.ports:
            p.shutdown()
    return emu.truth.arrays(), fb_bytes


def test_a_bus_with_other_names_plays_the_same_robot_bit_for_bit(tmp_path: Path) -> None:
    renamed = _renamed_bus(tmp_path)
    ref_truth, ref_bytes = _walk(tmp_path, {"signal_map": "exo7_fd"}, 120)
    new_truth, new_bytes = _walk(tmp_path, {"signal_map": str(renamed)}, 120)
    assert new_bytes == ref_bytes and len(ref_bytes) >= 120 * 11
    for key in ("q", "v", "f_true", "u_applied", "drive_status"):
        assert np.array_equal(new_truth[key], ref_truth[key]), key
    assert np.ptp(ref_truth["q"][:, 2]) > 1e-3 and np.all(ref_truth["drive_status"][-1] == 3)


# ---- a mixed bus: exo7 with its ankles on ODrive axes ---------------------------------------

# free ids on the reference bus: 0x120-0x15F; the layouts are axis 0's, named, under these ids
# (the ODrive file's own axis-0 ids 0x001... are the reference bus's SYNC...: never looked up by id)
ANKLE_NODES = {"ankle_l": 9, "ankle_r": 10}


def _mixed_map(tmp: Path) -> Path:
    text = (dbc_dir() / "exo7_fd.map.toml").read_text()
    text = text.replace('dbc = ["exo7_fd.dbc"]', f'dbc = ["{dbc_dir() / "exo7_fd.dbc"}", '
                                                 f'"{dbc_dir() / "odrive_cansimple.dbc"}"]')
    for j, node in ANKLE_NODES.items():
        side = "left" if j.endswith("_l") else "right"
        block = re.search(rf"(?ms)^\[joints\.{j}\]\n.*?(?=^\[)", text).group(0)
        motion = "\n".join(line for line in block.splitlines() if line.startswith("user_"))
        text = text.replace(block, f'''[joints.{j}]
node_id = {node}
bus = "{side}"
profile = "odrive_cansimple"
position = {{ message = "Axis0_Get_Encoder_Estimates", id = "node_id << 5 | 0x09", signal = "Pos_Estimate", scale = {2 * math.pi!r} }}
velocity = {{ message = "Axis0_Get_Encoder_Estimates", id = "node_id << 5 | 0x09", signal = "Vel_Estimate", scale = {2 * math.pi!r} }}
command = {{ message = "Axis0_Set_Input_Torque", id = "node_id << 5 | 0x0E", signal = "Input_Torque", clamp = true }}
drive_status = {{ message = "Axis0_Heartbeat", id = "node_id << 5 | 0x01", signal = "Axis_State" }}
drive_fault = {{ message = "Axis0_Heartbeat", id = "node_id << 5 | 0x01", signal = "Axis_Error" }}
drive_request = {{ message = "Axis0_Set_Axis_State", id = "node_id << 5 | 0x07", signal = "Axis_Requested_State" }}
drive_reset = {{ message = "Axis0_Clear_Errors", id = "node_id << 5 | 0x18" }}
{motion}

''')
    text += "\n[messages.Axis0_Get_Encoder_Estimates]\ne2e = \"none\"\ncycle_ms = 1\n"
    path = tmp / "mixed.map.toml"
    path.write_text(text)
    return path


@pytest.fixture
def mixed(tmp_path: Path) -> Iterator[tuple[object, can.BusABC]]:
    cfg = parse_config(_cfg(tmp_path, {"signal_map": str(_mixed_map(tmp_path))}, clock="free",
                            free_run_after_periods=1000), "mixed.toml", tmp_path)
    ctl = can.Bus(interface="virtual", channel=cfg.buses[0].channel)
    emu = build_emulator(cfg)
    try:
        yield emu, ctl
    finally:
        ctl.shutdown()
        for p in emu.ports:
            p.shutdown()


def _od(name: str, node: int, **values: float) -> can.Message:
    m = load_dbc(dbc_dir() / "odrive_cansimple.dbc").get_message_by_name(f"Axis0_{name}")
    return can.Message(arbitration_id=node << 5 | m.frame_id, is_extended_id=False,
                       data=m.encode(values) if m.signals else b"")


def _recv_all(ctl: can.BusABC) -> list[can.Message]:
    out = []
    while (m := ctl.recv(0.0)) is not None:
        out.append(m)
    return out


def test_odrive_axes_beside_the_projects_drives(mixed) -> None:
    emu, ctl = mixed
    lay = emu.layout
    od = [ds for ds in lay.drives if ds.profile == "odrive_cansimple"]
    assert [ds.node.name for ds in od] == ["drive_ankle_l", "drive_ankle_r"]
    assert all(ds.node.trigger == "periodic" and ds.node.node_id == ANKLE_NODES[ds.node.name[6:]] for ds in od)
    enc = {ds.node.name: ds.node.frames for ds in od}
    assert {f.frame_id for f in enc["drive_ankle_l"]} == {9 << 5 | 0x01, 9 << 5 | 0x09}
    assert all(f.protector is None for fs in enc.values() for f in fs)  # no counter, no CRC
    hb = next(f for f in enc["drive_ankle_l"] if f.frame_id & 0x1F == 0x01)
    assert hb.every == 100 and next(f for f in enc["drive_ankle_l"] if f.frame_id & 0x1F == 0x09).every == 1
    assert "drive_ankle_l" in lay.by_name and not any(f.frame_id == 0x0AF for n in lay.nodes for f in n.frames)

    # the ODrive axes' periodic frames go out on the own clock, without SYNC; the project's
    # drives answer SYNC only
    emu.on_frame(_od("Clear_Errors", 9))
    emu.on_frame(_od("Set_Axis_State", 9, Axis_Requested_State=8))
    emu.on_frame(_od("Set_Input_Torque", 9, Input_Torque=12.5))
    emu._last_sync_t = time.monotonic()  # a controller on the bus: the project's nodes stay quiet
    emu.clock_step(time.monotonic(), 0.0)
    frames = _recv_all(ctl)
    ids = sorted(m.arbitration_id for m in frames)
    assert ids == sorted([9 << 5 | 0x01, 9 << 5 | 0x09, 10 << 5 | 0x01, 10 << 5 | 0x09]) or \
        ids == sorted([9 << 5 | 0x09, 10 << 5 | 0x09]), [hex(i) for i in ids]
    tr = emu.truth.arrays()
    assert tr["u_applied"][0, 3] == 12.5 and tr["u_applied"][0, 6] == 0.0  # ankle_r still IDLE
    assert (tr["drive_status"][0, 3], tr["drive_fault"][0, 3]) == (8, 0)  # CLOSED_LOOP, no error
    est = load_dbc(dbc_dir() / "odrive_cansimple.dbc").get_message_by_name("Axis0_Get_Encoder_Estimates")
    m = next(m for m in frames if m.arbitration_id == 9 << 5 | 0x09)
    pos = est.decode(m.data)["Pos_Estimate"]
    sense_q = emu.src["q"][3]
    assert pos == pytest.approx(sense_q / (2 * math.pi), rel=1e-6, abs=1e-7)  # turns

    # ankle_r gets nothing: its watchdog (20 steps) expires; Clear_Errors + closed loop recover
    for _ in range(25):
        emu.on_frame(_od("Set_Input_Torque", 9, Input_Torque=12.5))
        emu.clock_step(time.monotonic(), 0.0)
    d = emu.drives[6]
    assert d.fault == 0x800 and d.status == 1 and emu.drives[3].fault == 0
    assert emu.injector.check is not None
    emu.on_frame(_od("Set_Axis_State", 10, Axis_Requested_State=8))
    assert d.status == 1 and d.refused == 1  # refused while the error is set
    emu.on_frame(_od("Clear_Errors", 10))
    emu.on_frame(_od("Set_Axis_State", 10, Axis_Requested_State=8))
    emu.on_frame(_od("Set_Input_Torque", 10, Input_Torque=-3.0))
    emu.clock_step(time.monotonic(), 0.0)
    assert emu.truth.arrays()["u_applied"][-1, 6] == -3.0 and d.enabled
    # a short frame, garbage: counted, never raised
    emu.on_frame(can.Message(arbitration_id=10 << 5 | 0x0E, is_extended_id=False, data=b"\x01"))
    assert emu.stats.cmds_invalid == 1 and emu.stats.rx_exceptions == 0
    # faults by the axis's own names
    assert emu.submit({"fault": "drive_fault", "node": "drive_ankle_r", "code": "motor_failed"})["ok"]
    emu.clock_step(time.monotonic(), 0.0)
    assert d.fault & 64 and not d.enabled
    with pytest.raises(ValueError, match="unknown fault 'overforce'"):
        emu.submit({"fault": "drive_fault", "node": "drive_ankle_r", "code": "overforce"})


# ---- descriptions the emulator cannot play ---------------------------------------------------

def _broken(tmp: Path, edit) -> Path:
    text = (dbc_dir() / "exo7_fd.map.toml").read_text().replace(
        'dbc = ["exo7_fd.dbc"]', f'dbc = ["{dbc_dir() / "exo7_fd.dbc"}"]')
    path = tmp / "broken.map.toml"
    path.write_text(edit(text))
    return path


@pytest.mark.parametrize("edit, needle", [
    (lambda t: re.sub(r"(?ms)^\[joints\.ankle_r\]\n.*?(?=^\[)", "", t),
     r"joints of the map .* are not the robot's .* \(missing \['ankle_r'\]"),
    (lambda t: t.replace('drive_status = { message = "DriveFb_knee_l", signal = "Status" }\n', ""),
     r"\[joints.knee_l\] has no 'drive_status' entry"),
    (lambda t: t.replace('drive_mode = { message = "DriveCmd_knee_l", signal = "Mode" }',
                         'drive_mode = { message = "DriveFb_knee_l", signal = "Status" }'),
     r"drive_mode: must be in the command's frame DriveCmd_knee_l"),
])
def test_a_description_the_emulator_cannot_play_is_refused_naming_the_entry(tmp_path: Path, edit, needle) -> None:
    path = _broken(tmp_path, edit)
    r = load_exo7()
    with pytest.raises(LayoutError, match=needle) as ei:
        build_layout(SignalMap.from_toml(path), r.joint_names, r.link_names)
    assert str(path) in str(ei.value)
