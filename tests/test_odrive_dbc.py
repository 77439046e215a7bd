"""The project's own ODrive CAN Simple DBC (exo_rt/data/dbc/odrive_cansimple.dbc, written from
ODrive's published protocol table) equals ODrive's own 0.5.6 file for every message it has:
ids, lengths, and per signal the bit position, length, byte order, type, signedness (integers),
scale, offset and the value tables, so a lab can point its map at the vendor file instead."""

from __future__ import annotations

import math

import pytest

from exo_rt.can.dbcload import load_dbc
from exo_rt.resources import dbc_dir
from vendor_dbc import load_vendor

VENDOR = "odrive-cansimple-0.5.6.dbc"
OURS = dbc_dir() / "odrive_cansimple.dbc"
# the commands the project uses (ODrive's CAN Simple numbers), for each of the 8 axes
COMMANDS = {0x01: "Heartbeat", 0x07: "Set_Axis_State", 0x09: "Get_Encoder_Estimates",
            0x0E: "Set_Input_Torque", 0x18: "Clear_Errors"}


def _ours():
    return load_dbc(OURS)


def test_our_file_has_every_used_command_for_eight_axes() -> None:
    db = _ours()
    ids = sorted(m.frame_id for m in db.messages)
    assert ids == sorted(node << 5 | cmd for node in range(8) for cmd in COMMANDS)
    for m in db.messages:
        assert m.name == f"Axis{m.frame_id >> 5}_{COMMANDS[m.frame_id & 0x1F]}"
        assert not m.is_extended_frame and not m.is_fd
    hb = db.get_message_by_name("Axis3_Heartbeat")
    assert hb.senders == ["ODrive_Axis3"] and hb.cycle_time == 100  # ODrive's default rates
    assert db.get_message_by_name("Axis3_Get_Encoder_Estimates").cycle_time == 10
    assert db.get_message_by_name("Axis3_Set_Input_Torque").senders == ["Master"]


def test_equal_to_the_vendor_file_for_every_message_we_have() -> None:
    vendor = load_vendor(VENDOR)
    compared = 0
    for ours in _ours().messages:
        theirs = vendor.get_message_by_frame_id(ours.frame_id)
        assert (ours.name, ours.length) == (theirs.name, theirs.length), ours.name
        assert sorted(s.name for s in ours.signals) == sorted(s.name for s in theirs.signals), ours.name
        for s in ours.signals:
            t = theirs.get_signal_by_name(s.name)
            where = f"{ours.name}.{s.name}"
            assert (s.start, s.length, s.byte_order, s.is_float) == (t.start, t.length, t.byte_order, t.is_float), where
            if not s.is_float:
                assert s.is_signed == t.is_signed, where
            assert (s.scale, s.offset) == (t.scale, t.offset), where
            assert {int(k): str(v) for k, v in (s.choices or {}).items()} == \
                {int(k): str(v) for k, v in (t.choices or {}).items()}, where
            compared += 1
    assert compared == 8 * (6 + 1 + 2 + 1)  # Heartbeat 6 signals, Set_Axis_State 1, estimates 2, torque 1


def test_the_two_files_encode_the_same_bytes() -> None:
    """Positive control of the field comparison: the same values make the same frames."""
    vendor = load_vendor(VENDOR)
    values = {"Axis_Error": 2048, "Axis_State": 8, "Motor_Error_Flag": 0, "Encoder_Error_Flag": 0,
              "Controller_Error_Flag": 0, "Trajectory_Done_Flag": 1}
    for name, vals in (("Axis2_Heartbeat", values),
                       ("Axis2_Get_Encoder_Estimates", {"Pos_Estimate": -1.25, "Vel_Estimate": math.pi}),
                       ("Axis2_Set_Input_Torque", {"Input_Torque": 2.5}),
                       ("Axis2_Set_Axis_State", {"Axis_Requested_State": 8})):
        a = _ours().get_message_by_name(name).encode(vals)
        b = vendor.get_message_by_name(name).encode(vals)
        assert a == b and len(a) == 8, name
    with pytest.raises(KeyError):
        _ours().get_message_by_name("Axis2_Set_Input_Vel")  # only what the project uses
