"""Broken bus descriptions (DBC files + signal map + daemon config) that the daemon must refuse
before it opens a bus, each with the key its error must name. A data module: tests import
``CASES`` and ``write_case`` (tests/test_bus_description.py; tests/test_config_errors.py may).

Every case edits one file of a copy of the shipped CAN FD bench description: the daemon config
(``exo7-bench-fd.toml``), its signal map (``exo7_fd.map.toml``) or the DBC (``exo7_fd.dbc``).
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "exo_rt" / "data"
CONFIG = "exo7-bench-fd.toml"
MAP = "exo7_fd.map.toml"
DBC = "exo7_fd.dbc"


@dataclass(frozen=True)
class Case:
    name: str
    file: str  # "config", "map" or "dbc": the file the edit changes
    edit: Callable[[str], str]
    expect: str  # text the error must contain (the key and what is wrong)
    names: str  # "config" or "map": the file the error must name


def _drop_line(table: str, key: str) -> Callable[[str], str]:
    """Remove ``key = ...`` from ``[table]`` of a TOML text."""
    def edit(s: str) -> str:
        head = f"[{table}]\n"
        i = s.index(head)
        j = s.find("\n[", i + len(head))
        body = s[i:j if j >= 0 else len(s)]
        new = re.sub(rf"(?m)^{re.escape(key)} = .*\n", "", body, count=1)
        return s[:i] + new + s[i + len(body):]
    return edit


def _in_table(table: str, old: str, new: str) -> Callable[[str], str]:
    def edit(s: str) -> str:
        head = f"[{table}]\n"
        i = s.index(head)
        j = s.find("\n[", i + len(head))
        end = j if j >= 0 else len(s)
        return s[:i] + s[i:end].replace(old, new, 1) + s[end:]
    return edit


def _drop_table(table: str) -> Callable[[str], str]:
    def edit(s: str) -> str:
        i = s.index(f"[{table}]\n")
        j = s.find("\n[", i + 1)
        return s[:i] + (s[j + 1:] if j >= 0 else "")
    return edit


def _in_message(name: str, old: str, new: str) -> Callable[[str], str]:
    """Replace the first ``old`` after the DBC's ``BO_ <id> <name>:`` line."""
    def edit(s: str) -> str:
        i = s.index(f" {name}:")
        return s[:i] + s[i:].replace(old, new, 1)
    return edit


def _append(text: str) -> Callable[[str], str]:
    return lambda s: s + text


CASES: list[Case] = [
    Case("joint_without_command", "map", _drop_line("joints.knee_l", "command"),
         "joints.knee_l.command: missing", "map"),
    Case("joint_without_position", "map", _drop_line("joints.hip_r", "position"),
         "joints.hip_r.position: missing", "map"),
    Case("joint_without_status", "map", _drop_line("joints.ankle_l", "drive_status"),
         "joints.ankle_l.drive_status: missing", "map"),
    Case("command_range_below_actuator_limit", "dbc",
         lambda s: s.replace('SG_ Setpoint : 20|16@1- (0.01,0) [-300|300] "Nm" Drive_torso',
                             'SG_ Setpoint : 20|16@1- (0.01,0) [-100|100] "Nm" Drive_torso'),
         "joints.torso.command: signal DriveCmd_torso.Setpoint reaches ±100", "map"),
    Case("command_scale_cannot_reach_limit", "map",
         _in_table("joints.ankle_r", 'signal = "Setpoint", clamp = true', 'signal = "Setpoint", clamp = true, scale = 0.5'),
         "joints.ankle_r.command", "map"),
    Case("command_unit_not_the_actuators", "dbc",
         lambda s: s.replace('[-300|300] "Nm" Drive_torso', '[-300|300] "N" Drive_torso'),
         "joints.torso.command: signal DriveCmd_torso.Setpoint is in 'N', which does not convert to 'Nm'", "map"),
    Case("position_in_degrees_with_scale_1", "dbc",
         _in_message("DriveFb_knee_l", '[-5.24288|5.24287] "rad"', '[-5.24288|5.24287] "deg"'),
         "joints.knee_l.position.scale: signal DriveFb_knee_l.Position is in 'deg'", "map"),
    Case("message_in_no_dbc", "map", _in_table("joints.torso", 'message = "DriveCmd_torso", signal = "Setpoint"',
                                                'message = "DriveCmd_tarso", signal = "Setpoint"'),
         "joints.torso.command: message 'DriveCmd_tarso' not in the DBC files of the map", "map"),
    Case("two_joints_on_one_signal", "map",
         _in_table("joints.knee_r", 'position = { message = "DriveFb_knee_r"', 'position = { message = "DriveFb_knee_l"'),
         "joints.knee_r.position: signal DriveFb_knee_l.Position (0x89) is already joints.knee_l.position", "map"),
    Case("bus_over_budget", "config", lambda s: s.replace("data_bitrate = 5000000", "data_bitrate = 2000000", 1),
         "bus load over budget: bus 'left'", "config"),
    Case("urdf_joint_missing", "map", lambda s: s.replace("[joints.ankle_r]", "[joints.ankle_x]"),
         "joints.ankle_x: not a joint of the robot", "map"),
    Case("interface_unknown_to_python_can", "config",
         lambda s: s.replace('interface = "udp_multicast"', 'interface = "no_such_interface"', 1),
         "bus[0].interface: python-can does not know 'no_such_interface'", "config"),
    Case("unknown_drive_profile", "map", _in_table("joints.hip_l", 'profile = "exo_rt"', 'profile = "canopen"'),
         "joints.hip_l.profile: must be one of", "map"),
    Case("unknown_e2e_kind", "map", _in_table("messages.DriveDiag_torso", 'e2e = "none"', 'e2e = "md5"'),
         "messages.DriveDiag_torso.e2e: must be one of", "map"),
    Case("messages_entry_for_no_message", "map", _append('\n[messages.DriveDiag_elbow]\ne2e = "none"\n'),
         "messages.DriveDiag_elbow: message 'DriveDiag_elbow' not in any DBC of the map", "map"),
    Case("frame_on_a_bus_nobody_carries", "map", _append('\n[messages.CuffR]\nbus = "middle"\n'),
         "messages.CuffR.bus", "map"),
    Case("user_motion_missing", "map", _drop_line("joints.hip_l", "user_angle"),
         "joints.hip_l.user_angle: missing", "map"),
    Case("cuff_link_missing", "map", _drop_table("links.foot_r"),
         "links.foot_r.cuff: missing", "map"),
    Case("panel_required_without_panel", "map",
         lambda s: re.sub(r"(?m)^panel_\w+ = .*\n", "", s),
         "system.panel_estop: missing, but lifecycle.panel_required = true", "map"),
    Case("map_names_a_missing_dbc", "map", lambda s: s.replace('dbc = ["exo7_fd.dbc"]', 'dbc = ["exo7_fdx.dbc"]'),
         "exo7_fdx.dbc: DBC file not found", "map"),
    Case("signal_not_in_message", "map",
         _in_table("joints.torso", 'message = "DriveFb_torso", signal = "Velocity"',
                   'message = "DriveFb_torso", signal = "Speed"'),
         "joints.torso.velocity: signal 'Speed' not in message DriveFb_torso", "map"),
]

def write_case(case: Case, tmp: Path) -> Path:
    """The case's description in ``tmp`` (configs/, dbc/ as shipped, one file edited); the config."""
    (tmp / "configs").mkdir(parents=True, exist_ok=True)
    (tmp / "dbc").mkdir(exist_ok=True)
    for f in (DATA / "dbc").iterdir():
        if f.is_file():
            shutil.copy(f, tmp / "dbc" / f.name)
    shutil.copy(DATA / "configs" / CONFIG, tmp / "configs" / CONFIG)
    target = {"config": tmp / "configs" / CONFIG, "map": tmp / "dbc" / MAP, "dbc": tmp / "dbc" / DBC}[case.file]
    text = target.read_text()
    new = case.edit(text)
    if new == text:
        raise AssertionError(f"case {case.name}: the edit did not change {target.name}")
    target.write_text(new)
    return tmp / "configs" / CONFIG


def named_file(case: Case, tmp: Path) -> Path:
    return tmp / "configs" / CONFIG if case.names == "config" else tmp / "dbc" / MAP
