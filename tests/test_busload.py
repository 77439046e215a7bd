"""Bus-load arithmetic against hand-computed frame times, config errors, the budget check, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from exo_rt.can.busload import (BusLoadError, check_budget, classic_frame_bits, compute_load,
                                fd_frame_bits, fd_payload_length, load_budget_config)

from vendor_dbc import vendor_path


def test_classic_frame_bits_by_hand() -> None:
    # 11-bit, 8 bytes: g=34, 34 + 64 + 13 = 111 fixed bits, stuff floor((34+64-1)/4) = 24 -> 135
    assert classic_frame_bits(8) == 135
    # 11-bit, 0 bytes: 34 + 0 + 13 = 47, stuff floor(33/4) = 8 -> 55
    assert classic_frame_bits(0) == 55
    # 29-bit, 8 bytes: g=54, 54 + 64 + 13 = 131, stuff floor(117/4) = 29 -> 160
    assert classic_frame_bits(8, extended=True) == 160
    # 11-bit, 4 bytes: 34 + 32 + 13 = 79, stuff floor(65/4) = 16 -> 95
    assert classic_frame_bits(4) == 95


def test_fd_frame_bits_by_hand() -> None:
    # arbitration 17 bits + floor(16/4)=4 stuff + 13 tail = 34 nominal bits (11-bit id).
    # 64 bytes: D = 5 + 512 = 517, stuff ceil(517/4) = 130, stuff count 4, CRC-21, FSB ceil(25/4)=7
    # -> 517 + 130 + 4 + 21 + 7 = 679 data bits
    assert fd_frame_bits(64) == (34, 679)
    # 8 bytes: D = 5 + 64 = 69, stuff ceil(69/4) = 18, count 4, CRC-17, FSB ceil(21/4) = 6 -> 114
    assert fd_frame_bits(8) == (34, 114)
    # 29-bit id: 36 + floor(35/4)=8 + 13 = 57 nominal bits
    assert fd_frame_bits(8, extended=True) == (57, 114)
    # 9 bytes occupy a 12-byte FD payload: D = 5 + 96 = 101, stuff 26, 4 + 17 + 6 -> 154
    assert fd_payload_length(9) == 12 and fd_frame_bits(9) == (34, 154)
    with pytest.raises(BusLoadError, match="at most 64"):
        fd_payload_length(65)


def _write(tmp_path: Path, text: str, name: str = "bus.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_load_of_a_mixed_config_matches_hand_sum(tmp_path: Path) -> None:
    cfg = _write(tmp_path, """
[[bus]]
name = "classic"
interface = "virtual"
bitrate = 1000000
rate_hz = 1000
[[bus.frame]]
name = "cmd"
id = 0x10
length = 8
every_cycle = true
count = 2
[[bus.frame]]
name = "status"
id = 0x18FF0001
length = 4
period_ms = 10

[[bus]]
name = "fd"
interface = "virtual"
fd = true
bitrate = 1000000
data_bitrate = 5000000
[[bus.frame]]
name = "feedback"
id = 0x20
length = 64
hz = 1000
[[bus.frame]]
name = "slow_fd"
id = 0x21
length = 64
brs = false
hz = 100
""")
    classic, fd = [compute_load(b) for b in load_budget_config(cfg)]
    # classic: 2 x 1000/s x 135 us = 0.270; 29-bit 4 bytes: 54+32+13=99 + floor(85/4)=21 -> 120
    # bits, x 100/s = 12000 us/s = 0.012  -> 0.282
    assert classic.load == pytest.approx(0.270 + 0.012)
    assert [f.name for f in classic.frames] == ["cmd", "status"]
    assert classic.frames[1].bits == 120
    # fd: 34/1e6 + 679/5e6 = 34 + 135.8 = 169.8 us x 1000 = 0.1698; without BRS (34+679) us
    # x 100 = 0.0713 -> 0.2411
    assert fd.frames[0].time_us == pytest.approx(169.8)
    assert fd.load == pytest.approx(0.1698 + 0.0713)
    assert sum(f.share for f in fd.frames) == pytest.approx(fd.load)
    assert fd.limit == 0.70


def test_check_budget_refuses_and_names_costliest(tmp_path: Path) -> None:
    cfg = _write(tmp_path, """
[[bus]]
name = "legs"
interface = "virtual"
limit = 0.5
[[bus.frame]]
name = "torque_cmd"
id = 0x1
length = 8
every_cycle = true
count = 4
[[bus.frame]]
name = "heartbeat"
id = 0x2
length = 1
hz = 10
""")
    budgets = load_budget_config(cfg)
    # 4 x 1000/s x 135 us = 54.0 %; heartbeat 34+8+13 = 55 + floor(41/4) = 10 -> 65 bits x 10/s
    # = 0.065 % -> 54.065 % > 50 %
    assert compute_load(budgets[0]).load == pytest.approx(0.54 + 0.00065)
    with pytest.raises(BusLoadError) as err:
        check_budget(budgets)
    msg = str(err.value)
    assert "'legs' load 54.1% > limit 50%" in msg
    assert "torque_cmd (0x1) 54.0% [4000/s x 135.0 us]" in msg
    assert msg.index("torque_cmd") < msg.index("heartbeat")
    ok = _write(tmp_path, (tmp_path / "bus.toml").read_text().replace("count = 4", "count = 3"), "ok.toml")
    assert [round(bl.load, 5) for bl in check_budget(load_budget_config(ok))] == [0.40565]


@pytest.mark.parametrize("frame, words", [
    ('name = "x"\nid = 1\nlength = 8', ["#1 'x'", "no rate"]),
    ('name = "x"\nid = 1\nlength = 8\nhz = 1\nperiod_ms = 5', ["only one of"]),
    ('name = "x"\nid = 1\nlength = 12\nhz = 1', ["12 bytes need a CAN FD bus"]),
    ('name = "x"\nid = 0x800\nextended = false\nlength = 8\nhz = 1', ["out of range", "11-bit"]),
    ('name = "x"\nid = 1\nlength = 8\nhz = -3', ["'hz'", "positive"]),
    ('name = "nosuch"\nhz = 1', ["'nosuch'", "not a message"]),
    ('name = "x"\nid = 1\nlength = 8\nhz = 1\nrat = 2', ["unknown key", "rat"]),
])
def test_frame_config_errors_name_file_bus_and_key(tmp_path: Path, frame: str, words: list[str]) -> None:
    cfg = _write(tmp_path, f'[[bus]]\nname = "b"\ninterface = "virtual"\n[[bus.frame]]\n{frame}\n')
    with pytest.raises(BusLoadError) as err:
        load_budget_config(cfg)
    for w in [str(cfg), "'b'", *words]:
        assert w in str(err.value)


def test_bus_config_errors(tmp_path: Path) -> None:
    bad = _write(tmp_path, '[[bus]]\nname = "b"\ninterface = "virtual"\nlimit = 70\n')
    with pytest.raises(BusLoadError, match="'limit' is a fraction"):
        load_budget_config(bad)
    missing = _write(tmp_path, '[[bus]]\nname = "b"\ninterface = "virtual"\ndbc = ["no.dbc"]\n', "m.toml")
    with pytest.raises(BusLoadError, match="dbc file not found: .*no.dbc"):
        load_budget_config(missing)
    with pytest.raises(BusLoadError, match="invalid TOML"):
        load_budget_config(_write(tmp_path, "[[bus]\n", "t.toml"))


def test_vendor_dbc_messages_by_name_and_cycle_time(tmp_path: Path) -> None:
    cfg = _write(tmp_path, f"""
[[bus]]
name = "odrive"
interface = "socketcan"
channel = "can0"
bitrate = 1000000
dbc = ["{vendor_path('odrive-cansimple-0.5.6.dbc')}"]
use_dbc_cycle_times = false
[[bus.frame]]
name = "Axis0_Set_Input_Torque"
every_cycle = true
[[bus.frame]]
name = "Axis0_Get_Encoder_Estimates"
every_cycle = true
[[bus.frame]]
name = "Axis0_Heartbeat"
hz = 10
[[bus.frame]]
name = "Axis1_Heartbeat"
hz = 10
""")
    (bl,) = [compute_load(b) for b in load_budget_config(cfg)]
    # all are 8-byte 11-bit frames: 2 x 1000/s x 135 us = 27 %, plus 2 heartbeats x 10/s x 135 us
    assert {(f.id, f.bits) for f in bl.frames} == {(0x00E, 135), (0x009, 135), (0x001, 135), (0x021, 135)}
    assert bl.load == pytest.approx(0.27 + 2 * 0.00135)


def test_cli_json_and_exit_codes(tmp_path: Path) -> None:
    cfg = _write(tmp_path, '[[bus]]\nname = "b"\ninterface = "virtual"\nlimit = 0.1\n'
                 '[[bus.frame]]\nname = "f"\nid = 5\nlength = 8\nevery_cycle = true\n')
    out = subprocess.run([sys.executable, "-m", "exo_rt.cli", "busload", "--config", str(cfg), "--json"],
                         capture_output=True, text=True)
    assert out.returncode == 1, out.stderr  # 13.5 % > 10 %
    doc = json.loads(out.stdout)
    (bus,) = doc["buses"]
    assert set(bus) >= {"name", "fd", "bitrate", "data_bitrate", "rate_hz", "load", "limit", "frames"}
    assert bus["load"] == pytest.approx(0.135) and bus["limit"] == 0.1
    (f,) = bus["frames"]
    assert (f["name"], f["id"], f["bits"], f["per_second"]) == ("f", 5, 135, 1000.0)
    assert f["share"] == pytest.approx(0.135)
    text = subprocess.run([sys.executable, "-m", "exo_rt.cli", "busload", "--config", str(cfg)],
                          capture_output=True, text=True)
    assert "OVER LIMIT" in text.stdout and "13.5%" in text.stdout
    bad = subprocess.run([sys.executable, "-m", "exo_rt.cli", "busload", "--config", str(tmp_path / "none.toml")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "none.toml" in bad.stderr


def test_example_config_reference_layouts_fit_their_budget() -> None:
    cfg = Path(__file__).resolve().parents[1] / "exo_rt" / "data" / "configs" / "busload-example.toml"
    loads = {bl.name: bl for bl in check_budget(load_budget_config(cfg))}
    assert set(loads) == {"fd_left", "fd_right", "classic_left", "classic_right", "odrive"}
    assert all(0.0 < bl.load <= bl.limit for bl in loads.values())
    # the project's ODrive DBC: 4 classic 8-byte frames a 1 kHz cycle (135 bits worst case) and
    # two heartbeats at 10 Hz on 1 Mbit/s
    assert loads["odrive"].load == pytest.approx((4 * 1000 + 2 * 10) * 135e-6)
