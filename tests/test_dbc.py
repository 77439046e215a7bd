"""Reference DBCs: generated files are current, ids follow node-id templating, loader errors name the file."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from exo_rt.can.dbcload import REFERENCE_DBC, DbcError, load_dbc, message_bus, reference_dbc, validate

from vendor_dbc import load_vendor

ROOT = Path(__file__).resolve().parents[1]


def _gen():
    spec = importlib.util.spec_from_file_location("gen_exo7", ROOT / "scripts" / "gen_exo7_dbc.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["gen_exo7"] = mod  # dataclasses look their module up while the class is built
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("layout", ["fd", "classic"])
def test_committed_files_match_the_generator(layout: str) -> None:
    gen = _gen()
    msgs = gen.build(layout == "classic")
    assert REFERENCE_DBC[layout].read_text() == gen.render(msgs, layout == "classic")
    stem = f"exo7_{layout}"
    assert (ROOT / "exo_rt" / "data" / "dbc" / f"{stem}.map.toml").read_text() == gen.render_map(msgs, layout == "classic", f"{stem}.dbc")


@pytest.mark.parametrize("layout", ["fd", "classic"])
def test_layout_rules(layout: str) -> None:
    db = reference_dbc(layout)
    assert validate(db, fd_allowed=layout == "fd") == []
    sync = db.get_message_by_name("SYNC")
    assert sync.frame_id == 0x001 and message_bus(sync) == "both"
    for m in db.messages:
        assert m.cycle_time and m.cycle_time >= sync.cycle_time, m.name
        assert message_bus(m) in ("left", "right", "both"), m.name
        assert m.frame_id < 0x800 and not m.is_extended_frame
        assert m.is_fd == (layout == "fd")
        assert m.length <= (64 if layout == "fd" else 8)
        if m.name.startswith(("DriveCmd_", "DriveFb_")):
            joint = m.name.split("_", 1)[1]
            drive_node = 2 + ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r").index(joint)
            assert m.frame_id >> 5 == drive_node
            assert m.frame_id & 0x1F == (0x08 if m.name.startswith("DriveCmd") else 0x09)
            assert message_bus(m) == ("right" if joint.endswith("_r") else "left")
    assert {m.name for m in db.messages if m.is_multiplexed()} == {f"DriveDiag_{j}" for j in
                                                                 ("torso", "hip_l", "knee_l", "ankle_l",
                                                                  "hip_r", "knee_r", "ankle_r")}


def test_setpoint_ranges_per_actuator_kind() -> None:
    db = reference_dbc("fd")
    for joint, lim, unit, res in (("hip_l", 3000, "N", 0.1), ("knee_r", 3000, "N", 0.1),
                                  ("ankle_l", 150, "Nm", 0.01), ("torso", 300, "Nm", 0.01)):
        s = db.get_message_by_name(f"DriveCmd_{joint}").get_signal_by_name("Setpoint")
        assert (s.minimum, s.maximum, s.unit, s.scale) == (-lim, lim, unit, res)


def test_loader_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(DbcError, match="nope.dbc: DBC file not found"):
        load_dbc(tmp_path / "nope.dbc")
    bad = tmp_path / "bad.dbc"
    bad.write_text('VERSION ""\nBO_ 1 X: 8 A\n SG_ S : 60|16@1+ (1,0) [0|1] "" B\n')
    with pytest.raises(DbcError, match="bad.dbc: cannot load DBC"):
        load_dbc(bad)
    with pytest.raises(DbcError, match="unknown layout 'can2'"):
        reference_dbc("can2")


def test_validate_flags_vendor_value_table_outside_range() -> None:
    problems = validate(load_vendor("open_actuator.dbc"))
    assert problems == ["message ControlCmd (0xfa) signal TargetMode: value table entries [4] outside [0|3]"]
