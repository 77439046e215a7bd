"""``exo-rt bench --robot hk4``: the second robot walked on its own bus description (two classic
leg buses with ODrive axes speaking CAN Simple, one FD sensor bus), end to end: emulator, daemon,
CAN tap and telemetry as separate processes inside a private network namespace; the bench's own
verdict (complete, within 10 % of the offline run, no frame lost) and the drive frames on the
leg buses as ODrive publishes its protocol (id = node_id << 5 | cmd_id, classic 8-byte frames,
no counter, no CRC, values at the motor)."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from exo_rt.can.dbcload import load_dbc
from exo_rt.can.recording import read_log
from exo_rt.model import load_robot
from exo_rt.resources import dbc_dir

pytestmark = [pytest.mark.netns, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[1]
# ODrive CAN Simple command ids (ODrive's published protocol, firmware 0.5.x)
HEARTBEAT, SET_AXIS_STATE, GET_ENCODER_ESTIMATES, SET_INPUT_TORQUE, CLEAR_ERRORS = 0x01, 0x07, 0x09, 0x0E, 0x18
CLOSED_LOOP_CONTROL = 8
AXES = {"left": {1: "hip_l", 2: "knee_l"}, "right": {3: "hip_r", 4: "knee_r"}}  # hk4.map.toml node ids


@pytest.mark.timeout(300)
def test_hk4_bench_walks_on_odrive_cansimple_drives(tmp_path: Path) -> None:
    out = tmp_path / "bench"
    res = subprocess.run([sys.executable, "-m", "exo_rt.cli", "bench", "--robot", "hk4", "--seconds", "6",
                          "--lockstep", "--no-figures", "--out", str(out)], capture_output=True, text=True, timeout=280, cwd=ROOT)
    rep = json.loads((out / "report.json").read_text())
    assert rep["success"] is True and rep["success_problems"] == [], (rep["success_problems"], rep.get("failures"),
                                                                      res.stderr[-3000:])
    assert res.returncode == 0
    assert rep["scenario"] == "hk4-adaptive" and rep["faults"] == []
    assert len(rep["metrics"]["interface_moment_rms"]) == len(rep["offline"]["interface_moment_rms"]) == 4
    bus = rep["bus"]
    assert set(bus["per_bus"]) == {"left", "right", "sensors"} and bus["frames_lost"] == 0
    assert bus["commands_to_emulator"]["on_bus"] > 1000  # the ODrive commands were counted

    odrive = load_dbc(dbc_dir() / "odrive_cansimple.dbc")  # equal to ODrive's file: test_odrive_dbc
    gear = {a.joint: a.gear_ratio for a in load_robot("hk4").actuators}
    limit = {a.joint: a.limit for a in load_robot("hk4").actuators}
    logs = {p.stem.split("-", 1)[1]: p for p in (out / "can").glob("bus-*.blf")}
    for name, axes in AXES.items():
        seen: Counter[tuple[int, int]] = Counter()
        peak = dict.fromkeys(axes.values(), 0.0)
        closed_loop = set()
        for msg in read_log(logs[name]):
            if msg.is_error_frame:
                continue
            node, cmd = msg.arbitration_id >> 5, msg.arbitration_id & 0x1F
            assert not msg.is_fd and not msg.is_extended_id and node in axes, (name, hex(msg.arbitration_id))
            seen[node, cmd] += 1
            m = odrive.get_message_by_frame_id(msg.arbitration_id)
            assert len(msg.data) == m.length, (m.name, msg.data)
            values = m.decode(bytes(msg.data), decode_choices=False) if m.length else {}
            if cmd == SET_INPUT_TORQUE:  # motor Nm: the joint's setpoint over its gear ratio
                j = axes[node]
                assert abs(values["Input_Torque"]) <= limit[j] / gear[j] * (1 + 1e-6), (j, values)
                peak[j] = max(peak[j], abs(values["Input_Torque"]))
            elif cmd == SET_AXIS_STATE and values["Axis_Requested_State"] == CLOSED_LOOP_CONTROL:
                closed_loop.add(node)
        for node, j in axes.items():
            # every cycle a torque and an estimate; heartbeats at the drive's own 100 ms rate; the
            # operator reset as Clear_Errors (the axes' watchdog latched before the daemon came)
            assert seen[node, SET_INPUT_TORQUE] > 1000 and seen[node, GET_ENCODER_ESTIMATES] > 1000, (j, seen)
            assert 0 < seen[node, HEARTBEAT] < seen[node, GET_ENCODER_ESTIMATES] / 20, (j, seen)
            assert seen[node, CLEAR_ERRORS] >= 1 and node in closed_loop, (j, seen, closed_loop)
            assert peak[j] > 0.01, (j, peak)  # the walk commanded torque
        assert set(cmd for _n, cmd in seen) == {HEARTBEAT, SET_AXIS_STATE, GET_ENCODER_ESTIMATES, SET_INPUT_TORQUE,
                                                CLEAR_ERRORS}
    # the ODrive ids (0x000-0x0FF) never travel on the sensor bus
    assert all(m.arbitration_id > 0xFF for m in read_log(logs["sensors"]) if not m.is_error_frame)


def test_unknown_robot_is_named(tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "exo_rt.cli", "bench", "--robot", "exo9", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 2 and "--robot 'exo9'" in res.stderr and "['exo7', 'hk4']" in res.stderr, res.stderr


def test_hk4_run_configs_carry_its_three_buses(tmp_path: Path) -> None:
    """The bench's transport carries the daemon config's buses (names, classic/FD, bit rates), the
    same to the daemon and the emulator; exo7's stay its two FD leg buses."""
    import tomllib

    from exo_rt.bench.configs import bench_bases, bus_tables, write_run_configs
    from exo_rt.bench.transport import choose

    for robot, want in (("hk4", {"left": False, "right": False, "sensors": True}), ("exo7", {"left": True, "right": True})):
        daemon, plant = bench_bases(robot)
        t = choose("netns", bus_tables(daemon))
        rc = write_run_configs(tmp_path / robot, t, seed=0, state_hz=100, daemon_base=daemon, plant_base=plant)
        d, p = (tomllib.loads(f.read_text()) for f in (rc.daemon, rc.plant))
        assert d["model"]["robot"] == p["model"]["robot"] == robot
        assert {b["name"]: b["fd"] for b in d["bus"]} == {b["name"]: b["fd"] for b in p["bus"]} == want
        assert len({(b["channel"], b["options"]["port"]) for b in d["bus"]}) == len(want)  # a group per bus
        assert all(b["interface"] == "exo_mcast" for b in d["bus"] + p["bus"])


def test_check_and_busload_compute_the_hk4_daemon_config() -> None:
    """The three buses at 1 kHz: two ODrive axes per classic 1 Mbit/s leg bus (a torque and an
    estimate each every cycle: 4 x 135 bits = 54 %, plus the heartbeats), the sensor bus on FD."""
    exo_rt = [sys.executable, "-m", "exo_rt.cli"]
    res = subprocess.run([*exo_rt, "busload", "--config", "hk4-bench", "--json"], capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    buses = {b["name"]: b for b in json.loads(res.stdout)["buses"]}
    assert set(buses) == {"left", "right", "sensors"}
    for leg in ("left", "right"):
        assert buses[leg]["fd"] is False and 0.54 < buses[leg]["load"] < 0.545, buses[leg]
        assert sorted(f["name"].split("_", 1)[1] for f in buses[leg]["frames"]) == sorted(
            ["Set_Input_Torque", "Get_Encoder_Estimates", "Heartbeat"] * 2)
    assert buses["sensors"]["fd"] is True and 0.1 < buses["sensors"]["load"] < buses["left"]["load"]
    res = subprocess.run([*exo_rt, "check", "--config", "hk4-bench"], capture_output=True, text=True, timeout=60,
                         cwd=ROOT)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert "hk4-bench: ok" in lines[0] and "robot hk4" in lines[0]
    odrive = [ln for ln in lines if "Axis" in ln]
    assert len(odrive) == 4 * 5 and all(" none: " in ln for ln in odrive)  # 2 rx + 3 tx messages per axis
    assert sum("crc8_counter" in ln for ln in lines) == 7  # Panel, 2 cuffs, 2 IMUs in; SYNC, CtrlState out

