"""Generate the exo7 reference-bus DBC files (CAN FD layout and classic-CAN layout).

The DBC files in this folder are the source of truth for the codec; this script only keeps the
two layouts consistent (same node ids, units and value tables). Run it after editing and commit
both the script and the regenerated files:

    .venv/bin/python scripts/gen_exo7_dbc.py          # rewrites dbc/exo7_fd.dbc and dbc/exo7_classic.dbc

Ids follow the node-id template ``id = node_id << 5 | cmd`` (11-bit ids: node 0..63, cmd 0..31).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

JOINTS = ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r")
LINKS = ("torso", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")

NODE_CONTROLLER = 0
NODE_PANEL = 1
NODE_DRIVE = {j: 2 + i for i, j in enumerate(JOINTS)}  # 2..8
NODE_CUFF = {"left": 16, "right": 17}
NODE_IMU_GROUP = {"left": 20, "right": 21}  # FD: one motion frame per leg
NODE_IMU_JOINT = {j: 24 + i for i, j in enumerate(JOINTS)}  # classic: one node per joint, 24..30

CMD_SYNC = 0x01
CMD_CTRL_STATE = 0x02
CMD_PANEL = 0x03
CMD_DRIVE_CMD = 0x08
CMD_DRIVE_FB = 0x09
CMD_CUFF = 0x0A
CMD_CUFF_B = 0x0C
CMD_MOTION = 0x0B
CMD_DRIVE_DIAG = 0x0F

# Actuator setpoint per joint: (unit, limit, resolution). Hydraulic cylinders take force in N.
SETPOINT = {
    "torso": ("Nm", 300.0, 0.01),
    "hip_l": ("N", 3000.0, 0.1),
    "knee_l": ("N", 3000.0, 0.1),
    "ankle_l": ("Nm", 150.0, 0.01),
    "hip_r": ("N", 3000.0, 0.1),
    "knee_r": ("N", 3000.0, 0.1),
    "ankle_r": ("Nm", 150.0, 0.01),
}

DRIVE_MODE = {0: "off", 1: "force_torque", 2: "hold", 3: "safe_stop"}
DRIVE_STATUS = {0: "not_ready", 1: "disabled", 2: "ready", 3: "enabled", 4: "fault", 5: "quick_stop"}
DRIVE_FAULT = {
    0: "none", 1: "watchdog", 2: "overforce", 3: "over_temp", 4: "encoder", 5: "e2e",
    6: "limit", 7: "undervoltage", 8: "overcurrent", 9: "hydraulic_pressure", 10: "internal",
}
CTRL_STATE = {0: "configuring", 1: "waiting", 2: "ready", 3: "running", 4: "fault", 5: "safe_stop"}
CTRL_FAULT = {
    0: "none", 1: "bus_timeout", 2: "e2e", 3: "limit", 4: "overrun", 5: "estop", 6: "config",
    7: "drive_fault", 8: "sensor_fault",
}
DIAG_MUX = {0: "thermal_power", 1: "e2e_errors"}


@dataclass(frozen=True)
class Sig:
    name: str
    pos: int  # little endian: LSB bit; big endian: sequential MSB position (0 = MSB of byte 0)
    length: int
    signed: bool = False
    scale: float = 1
    offset: float = 0
    lo: float = 0
    hi: float = 0
    unit: str = ""
    big: bool = False
    mux: str = ""  # "M" for the multiplexer, "m<k>" for a multiplexed signal
    comment: str = ""
    values: dict[int, str] | None = None

    def start(self) -> int:
        if not self.big:
            return self.pos
        # DBC Motorola start bit is the MSB in "sawtooth" numbering
        return 8 * (self.pos // 8) + 7 - self.pos % 8


@dataclass
class Msg:
    name: str
    node: int
    cmd: int
    dlc: int
    sender: str
    receivers: tuple[str, ...]
    cycle_ms: int
    bus: str
    comment: str
    sigs: list[Sig] = field(default_factory=list)

    @property
    def frame_id(self) -> int:
        return self.node << 5 | self.cmd


def _fmt(x: float) -> str:
    return repr(int(x)) if float(x).is_integer() else repr(float(x))


def _e2e(counter_bits: int, big: bool = False) -> list[Sig]:
    crc = Sig("E2E_CRC", 0, 8, big=big, hi=255,
              comment="CRC-8 poly 0x2F (AUTOSAR CRC8H2F) over frame id (2 bytes LE) + payload with this byte zeroed")
    if big:
        ctr = Sig("E2E_Counter", 8, counter_bits, big=True, hi=2**counter_bits - 1,
                  comment="rolling counter, +1 per transmission")
    else:
        ctr = Sig("E2E_Counter", 8, counter_bits, hi=2**counter_bits - 1,
                  comment="rolling counter, +1 per transmission")
    return [crc, ctr]


def _signed_range(bits: int, scale: float) -> tuple[float, float]:
    return -(2 ** (bits - 1)) * scale, (2 ** (bits - 1) - 1) * scale


def _motion_sigs(joint: str, pos: int, suffix: bool) -> list[Sig]:
    # 20/18/14 bits: angle +-5.24 rad @1e-5, rate +-13.1 rad/s @1e-4, accel +-409 rad/s^2 @0.05
    sfx = f"_{joint}" if suffix else ""
    a_lo, a_hi = _signed_range(20, 1e-5)
    r_lo, r_hi = _signed_range(18, 1e-4)
    c_lo, c_hi = _signed_range(14, 0.05)
    return [
        Sig(f"Angle{sfx}", pos, 20, True, 1e-5, 0, round(a_lo, 5), round(a_hi, 5), "rad",
            comment=f"user q0 of joint {joint} (joint coordinates, flexion positive)"),
        Sig(f"Rate{sfx}", pos + 20, 18, True, 1e-4, 0, round(r_lo, 4), round(r_hi, 4), "rad/s",
            comment=f"user dq0 of joint {joint}"),
        Sig(f"Accel{sfx}", pos + 38, 14, True, 0.05, 0, round(c_lo, 2), round(c_hi, 2), "rad/s^2",
            comment=f"user ddq0 of joint {joint}"),
    ]


def _bus_of_joint(j: str, classic: bool) -> str:
    if j == "torso":
        return "left"
    return "left" if j.endswith("_l") else "right"


def build(classic: bool) -> list[Msg]:
    cb = 4 if classic else 8  # rolling-counter width
    # Two classic buses cannot carry the 1 kHz set under 70 % worst-case load (README arithmetic):
    # drives and SYNC run at 2 ms there, cuff and motion sensors at 4 ms.
    period = 2 if classic else 1
    sensor_period = 4 if classic else 1
    o = 8 + cb  # first data bit after CRC + counter
    msgs: list[Msg] = []
    all_rx = ("Panel",) + tuple(f"Drive_{j}" for j in JOINTS) + ("CuffSensor_L", "CuffSensor_R")
    msgs.append(Msg("SYNC", NODE_CONTROLLER, CMD_SYNC, 3, "Controller", all_rx, period, "both",
                    "Cycle start; the controller sends it first in every cycle on both buses",
                    [Sig("E2E_CRC", 0, 8, hi=255, comment="CRC-8 0x2F, see E2E_CRC of other frames"),
                     Sig("Cycle", 8, 16, hi=65535, unit="",
                         comment="cycle counter, +1 per control cycle; also the E2E counter")]))
    msgs.append(Msg("CtrlState", NODE_CONTROLLER, CMD_CTRL_STATE, 4, "Controller", all_rx, 10, "both",
                    "Controller lifecycle state and fault; the controller's heartbeat",
                    _e2e(cb) + [
                        Sig("State", o, 3, hi=5, values=CTRL_STATE, comment="lifecycle state"),
                        Sig("Fault", o + 3, 5, hi=31, values=CTRL_FAULT, comment="first fault latched"),
                        Sig("JointsEnabled", o + 8, 7, hi=127,
                            comment="bit i set: joint i (exo7 joint order) is commanded enabled"),
                    ]))
    msgs.append(Msg("Panel", NODE_PANEL, CMD_PANEL, 3, "Panel", ("Controller",), 10, "left",
                    "Operator panel buttons; also the panel's heartbeat (missing > 50 ms = e-stop)",
                    _e2e(cb) + [
                        Sig("Enable", o, 1, hi=1, comment="request enable (edge)"),
                        Sig("Disable", o + 1, 1, hi=1, comment="request disable (edge)"),
                        Sig("Reset", o + 2, 1, hi=1, comment="request fault reset (edge)"),
                        Sig("EStop", o + 3, 1, hi=1, comment="1 = emergency stop pressed (level)"),
                    ]))
    for j in JOINTS:
        unit, lim, res = SETPOINT[j]
        node = NODE_DRIVE[j]
        bus = _bus_of_joint(j, classic)
        msgs.append(Msg(f"DriveCmd_{j}", node, CMD_DRIVE_CMD, 4 if classic else 5, "Controller",
                        (f"Drive_{j}",), period, bus,
                        f"Command to the {j} drive; drive faults (watchdog) if missing 3 cycles",
                        _e2e(cb) + [
                            Sig("Mode", o, 3, hi=3, values=DRIVE_MODE, comment="operating mode"),
                            Sig("Enable", o + 3, 1, hi=1, comment="1 = power stage enabled"),
                            Sig("Setpoint", o + 4, 16, True, res, 0, -lim, lim, unit,
                                comment=f"actuator setpoint ({'force' if unit == 'N' else 'torque'})"),
                        ]))
        p_lo, p_hi = _signed_range(20, 1e-5)
        v_lo, v_hi = _signed_range(18, 1e-4)
        fb = _e2e(cb) + [
            Sig("Status", o, 3, hi=5, values=DRIVE_STATUS, comment="CiA 402-like drive state"),
            Sig("Fault", o + 3, 5, hi=31, values=DRIVE_FAULT, comment="active fault code"),
            Sig("Position", o + 8, 20, True, 1e-5, 0, round(p_lo, 5), round(p_hi, 5), "rad",
                comment="joint angle q (relative, flexion positive)"),
            Sig("Velocity", o + 28, 18, True, 1e-4, 0, round(v_lo, 4), round(v_hi, 4), "rad/s",
                comment="joint velocity dq"),
        ]
        if not classic:
            a_lo, a_hi = _signed_range(16, res * 2)
            fb.append(Sig("Output", o + 46, 16, True, res * 2, 0, round(a_lo, 2), round(a_hi, 2), unit,
                          comment="measured actuator output (force or torque)"))
        msgs.append(Msg(f"DriveFb_{j}", node, CMD_DRIVE_FB, 8 if classic else 12, f"Drive_{j}",
                        ("Controller",), period, bus,
                        f"Feedback of the {j} drive; also its heartbeat", fb))
        msgs.append(Msg(f"DriveDiag_{j}", node, CMD_DRIVE_DIAG, 8, f"Drive_{j}", ("Controller",), 100, bus,
                        f"Multiplexed diagnostics of the {j} drive (not safety relevant: no E2E)", [
                            Sig("Page", 0, 8, hi=1, mux="M", values=DIAG_MUX, comment="diagnostic page"),
                            Sig("Temperature", 8, 8, False, 1, -40, -40, 215, "degC", mux="m0"),
                            Sig("SupplyVoltage", 16, 16, False, 0.01, 0, 0, 655.35, "V", mux="m0"),
                            Sig("RxCrcErrors", 8, 16, hi=65535, mux="m1", comment="since power-up"),
                            Sig("RxCounterErrors", 24, 16, hi=65535, mux="m1", comment="since power-up"),
                        ]))
    # Cuff moment sensors: third-party strain-gauge amplifiers, big-endian (Motorola) signals.
    c_lo, c_hi = -200.0, 200.0
    if classic:
        groups = [("CuffL", "left", NODE_CUFF["left"], CMD_CUFF, ("thigh_l", "shank_l", "foot_l"), "left"),
                  ("CuffR", "right", NODE_CUFF["right"], CMD_CUFF, ("thigh_r", "shank_r", "foot_r"), "right"),
                  ("CuffT", "right", NODE_CUFF["right"], CMD_CUFF_B, ("torso",), "right")]
    else:
        groups = [("CuffL", "left", NODE_CUFF["left"], CMD_CUFF, ("torso", "thigh_l", "shank_l", "foot_l"), "left"),
                  ("CuffR", "right", NODE_CUFF["right"], CMD_CUFF, ("thigh_r", "shank_r", "foot_r"), "right")]
    for name, side, node, cmd, links, bus in groups:
        sigs = _e2e(cb, big=True)
        for k, link in enumerate(links):
            sigs.append(Sig(f"Moment_{link}", o + 16 * k, 16, True, 0.01, 0, c_lo, c_hi, "Nm", big=True,
                            comment=f"moment the user applies to robot link {link} (pitch)"))
        nbytes = (o + 16 * len(links) + 7) // 8
        dlc = nbytes if classic else _fd_len(nbytes)
        msgs.append(Msg(name, node, cmd, dlc, f"CuffSensor_{side[0].upper()}", ("Controller",), sensor_period, bus,
                        f"Cuff interface moments ({', '.join(links)}); also the sensor's heartbeat", sigs))
    # User motion sensors (IMU per segment, fused to joint coordinates by the sensor node).
    if classic:
        for j in JOINTS:
            bus = "right" if j == "torso" else _bus_of_joint(j, True)
            msgs.append(Msg(f"Motion_{j}", NODE_IMU_JOINT[j], CMD_MOTION, 8, f"Imu_{j}", ("Controller",),
                            sensor_period, bus, f"User motion at joint {j}; also the IMU's heartbeat",
                            _e2e(cb) + _motion_sigs(j, o, suffix=False)))
    else:
        for side, joints in (("left", JOINTS[:4]), ("right", JOINTS[4:])):
            sigs = _e2e(cb)
            for k, j in enumerate(joints):
                sigs += _motion_sigs(j, o + 52 * k, suffix=True)
            nbytes = (o + 52 * len(joints) + 7) // 8
            msgs.append(Msg(f"Motion{side[0].upper()}", NODE_IMU_GROUP[side], CMD_MOTION, _fd_len(nbytes),
                            f"Imu_{side[0].upper()}", ("Controller",), period, side,
                            f"User motion of the {side} joints; also the IMU node's heartbeat", sigs))
    return msgs


def _fd_len(n: int) -> int:
    for size in (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64):
        if size >= n:
            return size
    raise ValueError(f"{n} bytes do not fit a CAN FD frame")


def render(msgs: list[Msg], classic: bool) -> str:
    nodes = ["Controller", "Panel"] + [f"Drive_{j}" for j in JOINTS] + ["CuffSensor_L", "CuffSensor_R"]
    nodes += [f"Imu_{j}" for j in JOINTS] if classic else ["Imu_L", "Imu_R"]
    out = ['VERSION "exo7-' + ("classic" if classic else "fd") + '-1"', "", "", "NS_ :", "", "BS_:", "",
           "BU_: " + " ".join(nodes), "", ""]
    for m in msgs:
        out.append(f"BO_ {m.frame_id} {m.name}: {m.dlc} {m.sender}")
        for s in m.sigs:
            mux = f" {s.mux}" if s.mux else ""
            order = "0" if s.big else "1"
            sign = "-" if s.signed else "+"
            out.append(f' SG_ {s.name}{mux} : {s.start()}|{s.length}@{order}{sign} ({_fmt(s.scale)},{_fmt(s.offset)})'
                       f' [{_fmt(s.lo)}|{_fmt(s.hi)}] "{s.unit}" {",".join(m.receivers)}')
        out.append("")
    out.append("")
    for m in msgs:
        out.append(f'CM_ BO_ {m.frame_id} "{m.comment}";')
        for s in m.sigs:
            if s.comment:
                out.append(f'CM_ SG_ {m.frame_id} {s.name} "{s.comment}";')
    out += [
        'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;',
        'BA_DEF_ BO_ "Bus" STRING ;',
        'BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","J1939PG","reserved",'
        '"reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved",'
        '"StandardCAN_FD","ExtendedCAN_FD";',
        'BA_DEF_ "BusType" STRING ;',
        'BA_DEF_DEF_ "GenMsgCycleTime" 0;',
        'BA_DEF_DEF_ "Bus" "";',
        'BA_DEF_DEF_ "VFrameFormat" "StandardCAN";',
        'BA_DEF_DEF_ "BusType" "CAN";',
        f'BA_ "BusType" "{"CAN" if classic else "CAN FD"}";',
    ]
    for m in msgs:
        out.append(f'BA_ "GenMsgCycleTime" BO_ {m.frame_id} {m.cycle_ms};')
        out.append(f'BA_ "Bus" BO_ {m.frame_id} "{m.bus}";')
        if not classic:
            out.append(f'BA_ "VFrameFormat" BO_ {m.frame_id} 14;')
    for m in msgs:
        for s in m.sigs:
            if s.values:
                vals = " ".join(f'{k} "{v}"' for k, v in s.values.items())
                out.append(f"VAL_ {m.frame_id} {s.name} {vals} ;")
    return "\n".join(out) + "\n"


def render_map(msgs: list[Msg], classic: bool, dbc_name: str) -> str:
    """The signal map (exo_rt.can.signalmap) of the layout, every entry explicit."""
    by_sig = {(m.name, s.name): m for m in msgs for s in m.sigs}

    def entry(msg: str, sig: str, extra: str = "") -> str:
        assert (msg, sig) in by_sig, (msg, sig)
        return f'{{ message = "{msg}", signal = "{sig}"{extra} }}'

    out = [f"# exo7 reference bus, {'classic CAN (2 buses)' if classic else 'CAN FD'} layout. Generated by",
           "# scripts/gen_exo7_dbc.py; see dbc/README.md. Values are SI already (scale 1).",
           "# Format: docs/daemon.md, \"Signal map\". Buses: each message's DBC Bus attribute.",
           f'dbc = ["{dbc_name}"]', 'node_of = "id >> 5"', "", "[system]",
           f'sync = {entry("SYNC", "Cycle")}', f'ctrl_state = {entry("CtrlState", "State")}',
           f'ctrl_fault = {entry("CtrlState", "Fault")}',
           f'ctrl_enabled = {entry("CtrlState", "JointsEnabled")}']
    out += [f'panel_{b.lower()} = {entry("Panel", b)}' for b in ("Enable", "Disable", "Reset", "EStop")]
    for j in JOINTS:
        bus = _bus_of_joint(j, classic)
        out += ["", f"[joints.{j}]", f"node_id = {NODE_DRIVE[j]}", f'bus = "{bus}"', 'profile = "exo_rt"',
                f'position = {entry(f"DriveFb_{j}", "Position")}',
                f'velocity = {entry(f"DriveFb_{j}", "Velocity")}',
                f'command = {entry(f"DriveCmd_{j}", "Setpoint", ", clamp = true")}',
                f'drive_mode = {entry(f"DriveCmd_{j}", "Mode")}',
                f'drive_enable = {entry(f"DriveCmd_{j}", "Enable")}',
                f'drive_status = {entry(f"DriveFb_{j}", "Status")}',
                f'drive_fault = {entry(f"DriveFb_{j}", "Fault")}']
        if not classic:
            out.append(f'output = {entry(f"DriveFb_{j}", "Output")}')
        for role, sig in (("user_angle", "Angle"), ("user_rate", "Rate"), ("user_accel", "Accel")):
            if classic:
                out.append(f'{role} = {entry(f"Motion_{j}", sig)}')
            else:
                side = "L" if bus == "left" else "R"
                out.append(f'{role} = {entry(f"Motion{side}", f"{sig}_{j}")}')
    for link in LINKS:
        msg = next(m for m in msgs if (m.name, f"Moment_{link}") in by_sig)
        out += ["", f"[links.{link}]", f'cuff = {entry(msg.name, f"Moment_{link}")}']
    # the drives' diagnostics: on the bus (its load counts), read by no role, without E2E
    for m in msgs:
        if m.name.startswith("DriveDiag_"):
            out += ["", f"[messages.{m.name}]", 'e2e = "none"']
    return "\n".join(out) + "\n"


def main() -> None:
    here = Path(__file__).resolve().parents[1] / "exo_rt" / "data" / "dbc"
    for classic, stem in ((False, "exo7_fd"), (True, "exo7_classic")):
        msgs = build(classic)
        (here / f"{stem}.dbc").write_text(render(msgs, classic))
        (here / f"{stem}.map.toml").write_text(render_map(msgs, classic, f"{stem}.dbc"))


if __name__ == "__main__":
    main()
