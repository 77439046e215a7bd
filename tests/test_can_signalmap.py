"""Signal map: shipped maps validate, ODrive's DBC driven through a map on python-can virtual buses."""

from __future__ import annotations

import math

import can
import pytest

from exo_rt.can.codec import SignalRangeError
from exo_rt.can.dbcload import REFERENCE_DBC, load_dbc
from exo_rt.can.signalmap import MapDecoder, SignalMap, SignalMapError, eval_id_template

from vendor_dbc import load_vendor

ODRIVE_DBC = "odrive-cansimple-0.5.6.dbc"  # read by the tests that use it (skip without ../shared)
JOINTS = ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r")
LINKS = ("torso", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")
TWO_PI = 2 * math.pi


def _odrive_map(node_ids: dict[str, int]) -> SignalMap:
    joints = {
        j: {
            "node_id": n,
            "position": {"id": "node_id << 5 | 0x09", "signal": "Pos_Estimate", "scale": TWO_PI},
            "velocity": {"id": "node_id << 5 | 0x09", "signal": "Vel_Estimate", "scale": TWO_PI},
            "command": {"id": "node_id << 5 | 0x0E", "signal": "Input_Torque"},
            "drive_status": {"id": "node_id << 5 | 0x01", "signal": "Axis_State"},
        }
        for j, n in node_ids.items()
    }
    return SignalMap.from_dict({"joints": joints}, load_vendor(ODRIVE_DBC))


@pytest.mark.parametrize("layout", ["fd", "classic"])
def test_shipped_maps_cover_every_joint_and_link(layout: str) -> None:
    smap = SignalMap.from_toml(REFERENCE_DBC[layout].with_suffix(".map.toml"))
    assert smap.joints == JOINTS and smap.links == LINKS
    for role in ("position", "velocity", "command", "drive_status", "drive_fault", "drive_enable",
                 "drive_mode", "user_angle", "user_rate", "user_accel"):
        refs = smap.role(role)
        assert [r.owner for r in refs] == list(JOINTS)
    assert [r.signal for r in smap.role("cuff")] == [f"Moment_{link}" for link in LINKS]
    # node-id templating holds on the reference bus: id = node_id << 5 | cmd
    for ref in smap.role("command") + smap.role("position"):
        assert ref.frame_id >> 5 == ref.node_id
    assert all(r.clamp for r in smap.role("command"))
    assert smap.get("sync", "system").signal == "Cycle"


@pytest.mark.parametrize("layout", ["fd", "classic"])
def test_reference_map_roundtrip_through_decoder(layout: str) -> None:
    smap = SignalMap.from_toml(REFERENCE_DBC[layout].with_suffix(".map.toml"))
    dec = MapDecoder(smap, ("position", "velocity", "cuff"))
    frames: dict[int, dict[str, float]] = {}
    for i, ref in enumerate(smap.role("position") + smap.role("velocity") + smap.role("cuff")):
        vals = frames.setdefault(ref.frame_id, {})
        vals[ref.signal] = ref.from_si(0.25 * (i % 7) - 0.5)
    for fid, vals in frames.items():
        ref = next(r for r in smap.refs.values() if r.frame_id == fid)
        assert dec.feed(fid, smap.encode(ref, vals[ref.signal], vals)) == 0
    assert dec.values["position"] == pytest.approx([0.25 * (i % 7) - 0.5 for i in range(7)], abs=1e-5)
    assert dec.values["cuff"] == pytest.approx([0.25 * ((i + 14) % 7) - 0.5 for i in range(7)], abs=0.01)
    assert dec.feed(0x7FF, b"") is None
    assert dec.feed(smap.get("position", "knee_r").frame_id, b"\x00") != 0  # bad length: status, no raise


def test_odrive_torque_via_map_on_virtual_bus_two_nodes() -> None:
    smap = _odrive_map({"knee_l": 3, "knee_r": 12})  # 12 is beyond the DBC's 8 axes: layout of cmd 0x0E
    cmd_l, cmd_r = smap.role("command")
    assert (cmd_l.frame_id, cmd_r.frame_id) == (3 << 5 | 0x0E, 12 << 5 | 0x0E)
    with can.Bus(interface="virtual", channel="odrive-map") as ctrl, \
            can.Bus(interface="virtual", channel="odrive-map") as drives:
        for ref, tau in ((cmd_l, 1.25), (cmd_r, -7.5)):
            ctrl.send(can.Message(arbitration_id=ref.frame_id, data=smap.encode(ref, tau), is_extended_id=False))
        got = {}
        for _ in range(2):
            msg = drives.recv(timeout=1.0)
            assert msg is not None
            node, cmd = msg.arbitration_id >> 5, msg.arbitration_id & 0x1F
            assert cmd == 0x0E
            # the drive side decodes with cantools itself, independent of our codec
            got[node] = load_vendor(ODRIVE_DBC).get_message_by_frame_id(0x0E).decode(msg.data)["Input_Torque"]
    assert got == {3: 1.25, 12: -7.5}


def test_odrive_encoder_estimates_decode_to_rad() -> None:
    smap = _odrive_map({"hip_l": 1, "hip_r": 5})
    dec = MapDecoder(smap, ("position", "velocity"))
    msg5 = load_vendor(ODRIVE_DBC).get_message_by_frame_id(5 << 5 | 0x09)
    with can.Bus(interface="virtual", channel="odrive-enc") as drive, \
            can.Bus(interface="virtual", channel="odrive-enc") as ctrl:
        drive.send(can.Message(arbitration_id=msg5.frame_id, is_extended_id=False,
                               data=msg5.encode({"Pos_Estimate": 0.25, "Vel_Estimate": -1.5})))
        rx = ctrl.recv(timeout=1.0)
        assert rx is not None
        assert dec.feed(rx.arbitration_id, rx.data) == 0
    assert math.isnan(dec.values["position"][0])  # hip_l never received
    assert dec.values["position"][1] == pytest.approx(TWO_PI * 0.25)
    assert dec.values["velocity"][1] == pytest.approx(-TWO_PI * 1.5)


def test_command_policy_refuses_non_finite_torque() -> None:
    smap = _odrive_map({"ankle_l": 2})
    with pytest.raises(SignalRangeError, match="Input_Torque"):
        smap.encode(smap.get("command", "ankle_l"), math.nan)


def test_id_templates() -> None:
    assert eval_id_template("node_id << 5 | 0x09", 3) == 0x69
    assert eval_id_template("(node_id + 1) << 5 | 9", 2) == 0x69
    for bad in ("__import__('os')", "node_id ** 2", "node", "1 <<"):
        with pytest.raises(SignalMapError, match="signalmap.x"):
            eval_id_template(bad, 1, "signalmap.x")


@pytest.mark.parametrize("cfg, match", [
    ({"joints": {"knee_l": {"position": {"message": "Nope", "signal": "Position"}}}},
     r"signalmap.joints.knee_l.position: message 'Nope' not in the DBC"),
    ({"joints": {"knee_l": {"position": {"message": "DriveFb_knee_l", "signal": "Pos"}}}},
     r"signalmap.joints.knee_l.position: signal 'Pos' not in message DriveFb_knee_l"),
    ({"joints": {"knee_l": {"speed": {"message": "DriveFb_knee_l", "signal": "Velocity"}}}},
     r"signalmap.joints.knee_l.speed: unknown role"),
    ({"joints": {"knee_l": {"position": {"id": "node_id << 5 | 9", "signal": "Position"}}}},
     r"knee_l.position: an id template needs node_id"),
    ({"joints": {"knee_l": {"node_id": 40, "position": {"id": "node_id << 5 | 0x1D", "signal": "Position"}}}},
     r"knee_l.position: no message with id 0x51d"),
    ({"joints": {"knee_l": {"position": {"message": "DriveFb_knee_l", "signal": "Position", "scale": 0}}}},
     r"knee_l.position.scale: must not be zero"),
    ({"joints": {"knee_l": {"position": {"message": "DriveFb_knee_l", "signal": "Position", "gain": 2}}}},
     r"knee_l.position: unknown key\(s\) \['gain'\]"),
    ({"jionts": {}}, r"signalmap: unknown key\(s\) \['jionts'\]"),
])
def test_bad_entries_name_the_key(cfg: dict, match: str) -> None:
    with pytest.raises(SignalMapError, match=match):
        SignalMap.from_dict(cfg, load_dbc(REFERENCE_DBC["fd"]))


def test_missing_role_for_a_joint_is_an_error() -> None:
    smap = _odrive_map({"knee_l": 3})
    with pytest.raises(SignalMapError, match="no 'cuff' for 'knee_l'|no 'user_angle' for 'knee_l'"):
        smap.role("user_angle")
