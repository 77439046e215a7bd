"""Drive profiles on the daemon side, in one process on python-can ``virtual`` buses: exo7 with
its two ankle motors on ODrive CAN Simple drives (ODrive's published DBC, node ids 9 and 10,
templated ids), the other joints on the project's drives. Scripted nodes answer as ODrive does:
Heartbeat every 100 ms (Axis_Error, Axis_State = the state last requested), encoder estimates in
turns every cycle, no SYNC needed, no counter or CRC. Checked: enable requests CLOSED_LOOP_CONTROL
once, the torque frame carries the daemon's command every cycle, positions arrive in rad, an
Axis_Error is a drive fault, reset sends Clear_Errors, and encoder frames that stop while the
heartbeat goes on are stale feedback (bus_timeout) within the configured age."""

from __future__ import annotations

import math
import sys
import time
import tomllib
import uuid
from pathlib import Path

import can
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import frame_pin  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "exo_rt" / "data"
VENDOR = ROOT.parent / "shared" / "dbc-vendor" / "odrive-cansimple-0.5.6.dbc"
pytestmark = pytest.mark.skipif(not VENDOR.is_file(), reason=f"no ODrive DBC at {VENDOR} (../shared missing)")
NODES = {"ankle_l": (9, "left"), "ankle_r": (10, "right")}
TWO_PI = 2 * math.pi
STALE_FROM = 420  # cycle from which node 9 sends no encoder estimates (its heartbeat goes on)
FEEDBACK_TIMEOUT = 12


def _odrive_entries(node: int, bus: str) -> str:
    # the vendor DBC lists axes 0..7 under ids the exo7 DBC also uses: name the layout (axis 0's)
    # and give this node's id
    def e(cmd: int, msg: str, sig: str | None, extra: str = "") -> str:
        s = f', signal = "{sig}"' if sig else ""
        return f'{{ message = "Axis0_{msg}", id = "node_id << 5 | 0x{cmd:02X}"{s}{extra} }}'
    return (f'node_id = {node}\nbus = "{bus}"\nprofile = "odrive_cansimple"\n'
            f'command = {e(0x0E, "Set_Input_Torque", "Input_Torque", ", clamp = true")}\n'
            f'drive_request = {e(0x07, "Set_Axis_State", "Axis_Requested_State")}\n'
            f'drive_reset = {e(0x18, "Clear_Errors", None)}\n'
            f'position = {e(0x09, "Get_Encoder_Estimates", "Pos_Estimate", f", scale = {TWO_PI!r}")}\n'
            f'velocity = {e(0x09, "Get_Encoder_Estimates", "Vel_Estimate", f", scale = {TWO_PI!r}")}\n'
            f'drive_status = {e(0x01, "Heartbeat", "Axis_State")}\n'
            f'drive_fault = {e(0x01, "Heartbeat", "Axis_Error")}\n')


def _description(tmp: Path) -> Path:
    """exo7_fd.map.toml with the ankles on ODrives, and a virtual-bus config using it."""
    text = (DATA / "dbc" / "exo7_fd.map.toml").read_text()
    text = text.replace('dbc = ["exo7_fd.dbc"]', f'dbc = ["{DATA / "dbc" / "exo7_fd.dbc"}", "{VENDOR}"]')
    for j, (node, bus) in NODES.items():
        i = text.index(f"[joints.{j}]\n")
        end = text.index("\n[", i + 1)
        block = text[i:end]
        motion = "".join(ln + "\n" for ln in block.splitlines() if ln.startswith("user_"))
        text = text[:i] + f"[joints.{j}]\n" + _odrive_entries(node, bus) + motion + text[end:]
    text += ('\n[messages.Axis0_Get_Encoder_Estimates]\ncycle_ms = 1\n'
             '\n[messages.Axis0_Heartbeat]\ncycle_ms = 100\n')
    (tmp / "odrive.map.toml").write_text(text)
    doc = (DATA / "configs" / "exo7-virtual.toml").read_text()
    doc = doc.replace('map = "../dbc/exo7_fd.map.toml"', f'map = "{tmp / "odrive.map.toml"}"')
    tag = uuid.uuid4().hex[:8]
    doc = doc.replace('channel = "exo7_left"', f'channel = "odrv-l-{tag}"').replace(
        'channel = "exo7_right"', f'channel = "odrv-r-{tag}"')
    # ODrive's classic 8-byte frames at 1 kHz cost 135 us each: more than the reference bus
    doc = doc.replace("data_bitrate = 5000000\n", "data_bitrate = 5000000\nlimit = 0.9\n")
    doc += f"\n[lifecycle]\nheartbeat_timeout_cycles = 40\nfeedback_timeout_cycles = {FEEDBACK_TIMEOUT}\n"
    (tmp / "daemon.toml").write_text(doc)
    return tmp / "daemon.toml"


class ODrives:
    """Two ODrive axes as ODrive's firmware answers on CAN Simple (the parts the daemon uses)."""

    def __init__(self, buses: dict[str, can.BusABC], db: object) -> None:
        self.buses = buses
        self.hb = db.get_message_by_frame_id(0x01)  # type: ignore[attr-defined]
        self.enc = db.get_message_by_frame_id(0x09)  # type: ignore[attr-defined]
        self.req = db.get_message_by_frame_id(0x07)  # type: ignore[attr-defined]
        self.tq = db.get_message_by_frame_id(0x0E)  # type: ignore[attr-defined]
        self.state = {n: 1 for n, _ in NODES.values()}  # IDLE
        self.error = {n: 0 for n, _ in NODES.values()}
        self.rx: list[tuple[int, int, int, float]] = []  # (cycle, node, cmd id, value)

    def take(self, k: int, msg: can.Message) -> None:
        node, cmd = msg.arbitration_id >> 5, msg.arbitration_id & 0x1F
        if node not in self.state:
            return
        if cmd == 0x07:
            want = int(self.req.decode(bytes(msg.data), decode_choices=False)["Axis_Requested_State"])
            if self.error[node] == 0 or want == 1:
                self.state[node] = want
            self.rx.append((k, node, cmd, float(want)))
        elif cmd == 0x0E:
            self.rx.append((k, node, cmd, float(self.tq.decode(bytes(msg.data))["Input_Torque"])))
        elif cmd == 0x18:
            self.error[node] = 0
            self.rx.append((k, node, cmd, 0.0))

    def answer(self, k: int) -> None:
        for j, (node, bus) in NODES.items():
            turns = (0.1 + 0.05 * math.sin(0.002 * k * TWO_PI)) / TWO_PI
            frames = []
            if not (node == 9 and k >= STALE_FROM):
                frames.append((node << 5 | 0x09, self.enc.encode({"Pos_Estimate": turns, "Vel_Estimate": 0.0})))
            if k % 100 == 0:
                frames.append((node << 5 | 0x01, self.hb.encode({
                    "Axis_Error": self.error[node], "Axis_State": 1 if self.error[node] else self.state[node],
                    "Motor_Error_Flag": 0, "Encoder_Error_Flag": 0, "Controller_Error_Flag": 0,
                    "Trajectory_Done_Flag": 0})))
            for fid, data in frames:
                self.buses[bus].send(can.Message(arbitration_id=fid, is_extended_id=False, data=data))


def test_odrive_joints_beside_exo_rt_joints(tmp_path: Path) -> None:
    from exo_rt.can.dbcload import load_dbc
    from exo_rt.loop.config import load_config
    from exo_rt.loop.daemon import Daemon

    cfg = load_config(_description(tmp_path))
    rows = {r["name"]: r for r in cfg.bus.protections(cfg.lifecycle.stale_after) if r["dir"] == "rx"}
    assert rows["Axis0_Get_Encoder_Estimates"]["e2e"] == "none" and rows["DriveFb_torso"]["e2e"] == "crc8_counter"
    assert f"> {FEEDBACK_TIMEOUT} cycles" in rows["Axis0_Get_Encoder_Estimates"]["protection"]
    d = Daemon(cfg)
    messages = {m.name: m for p in cfg.dbc_paths for m in load_dbc(p).messages}
    # the reset is held until the next Heartbeat (every 100 ms) shows the error cleared: the second
    # enable comes after it
    presses = {30: "Enable", 300: "Reset", 410: "Enable"}
    nodes = frame_pin.Nodes(cfg, messages, tuple(d.robot.joint_names), presses)
    odrv = ODrives(nodes.buses, load_dbc(VENDOR))
    inner = d.hw
    ankles = [d.robot.joint_names.index(j) for j in NODES]
    sent: dict[int, list[float]] = {}

    class Scripted:
        def __getattr__(self, name: str):
            return getattr(inner, name)

        def read(self, k: int, deadline_ns: int):
            inner.start_cycle(k)
            for bus in nodes.buses.values():  # the ODrives see what the daemon sent last cycle
                pending = []
                while (m := bus.recv(0.0)) is not None:
                    pending.append(m)
                for m in pending:
                    odrv.take(k - 1, m)
                    nodes.lines.append(f"{k} x {m.arbitration_id:03x} {bytes(m.data).hex()}")
                    c = nodes.cmd.get(m.arbitration_id)
                    if c is not None:
                        vals = c[1].decode(bytes(m.data))
                        nodes.enabled[c[0]] = vals["Enable"] > 0.5 and vals["Mode"] > 0.5
            if k == 200:
                odrv.error[10] = 2048  # WATCHDOG_TIMER_EXPIRED
            nodes.answer(k)
            odrv.answer(k)
            return inner.collect(k, time.monotonic_ns())

    d.hw = Scripted()
    d.open()
    try:
        for k in range(600):
            r = d.step(k, time.monotonic_ns())
            sent[k] = [float(r.command.u[i]) if r.command.enable else 0.0 for i in ankles]
            if k == 100:
                q_ankle = [float(r.meas.q[i]) for i in ankles]
    finally:
        d.close()
        nodes.close()
    trans = [(k, a, b, why) for k, a, b, why in d.stats.transitions]
    kinds = [(a, b, why) for _, a, b, why in trans]
    assert ("ready", "running", "operator enable") in kinds
    # positions arrive in rad: turns × 2π (float32 on the bus)
    turns = (0.1 + 0.05 * math.sin(0.002 * 100 * TWO_PI)) / TWO_PI
    assert q_ankle == pytest.approx([TWO_PI * turns] * 2, rel=1e-6)
    req = [(k, n, v) for k, n, c, v in odrv.rx if c == 0x07]
    k_run = next(k for k, a, b, _ in trans if b == "running")
    # the enable asks each drive once for closed loop (the heartbeat then confirms it)
    first_run = [x for x in req if k_run <= x[0] < 200]
    assert sorted((n, v) for _, n, v in first_run) == [(9, 8.0), (10, 8.0)]
    # the torque frame carries the daemon's gated command, every cycle, as float32
    tq = {(k, n): v for k, n, c, v in odrv.rx if c == 0x0E}
    for k in range(k_run + 1, 199):
        for (node, _), u in zip(NODES.values(), sent[k]):
            assert tq[(k, node)] == pytest.approx(u, rel=1e-6, abs=1e-6)
    assert any(abs(tq[(k, 9)]) > 0.01 for k in range(k_run + 1, 199))
    # Axis_Error from cycle 200, seen with the heartbeat at 200: a drive fault, then reset clears it
    k_fault = next(k for k, a, b, why in trans if why == "fault drive_fault")
    assert 200 <= k_fault <= 202
    clears = [(k, n) for k, n, c, _ in odrv.rx if c == 0x18]
    assert any(300 <= k <= 302 for k, _ in clears) and {n for _, n in clears} == {9, 10}
    assert any(v == 1.0 for k, _, v in req if k_fault <= k)  # IDLE after the fault
    # node 9's encoder frames stop at STALE_FROM while its heartbeat goes on: stale feedback
    k_stale = next((k for k, a, b, why in trans if why == "fault bus_timeout"), trans)
    assert isinstance(k_stale, int) and STALE_FROM + FEEDBACK_TIMEOUT <= k_stale <= STALE_FROM + FEEDBACK_TIMEOUT + 2, k_stale[4:]
