"""The daemon's hardware interface on python-can's in-process ``virtual`` bus: what a received
frame may change. A 29-bit frame whose number equals a feedback id is another frame on CAN and
must not be taken as the drive's feedback. Rejected frames are counted by the hardware and
weighed by the fault monitor's window."""

from __future__ import annotations

import time
import tomllib
import uuid
from pathlib import Path

import can
import pytest

from exo_rt.can.codec import Codec
from exo_rt.can.dbcload import load_dbc
from exo_rt.can.e2e import E2EProfile, E2EProtector
from exo_rt.loop.config import parse_config
from exo_rt.loop.faults import FaultMonitor
from exo_rt.loop.hardware import CanHardware
from exo_rt.model import load_exo7

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "exo_rt" / "data"


@pytest.fixture()
def hw_and_peer():
    doc = tomllib.loads((DATA / "configs/exo7-virtual.toml").read_text())
    tag = uuid.uuid4().hex[:8]
    for b in doc["bus"]:
        b["channel"] = f"{b['channel']}-{tag}"  # a bus of this test only
    cfg = parse_config(doc, DATA / "configs")
    hw = CanHardware(cfg, load_exo7())
    hw.open()
    peer = {b.bus.name: can.Bus(interface="virtual", channel=b.bus.channel, fd=True) for b in cfg.buses}
    try:
        yield hw, peer
    finally:
        hw.close()
        for p in peer.values():
            p.shutdown()


def _drive_fb(position: float, counter: int, extended: bool) -> can.Message:
    msg = next(m for m in load_dbc(DATA / "dbc/exo7_fd.dbc").messages if m.name == "DriveFb_torso")
    codec = Codec(msg)
    prot = E2EProtector(E2EProfile.from_codec(codec), first_counter=counter)
    vals = [0.0] * len(codec.names)
    vals[codec.index["Position"]] = position
    return can.Message(arbitration_id=msg.frame_id, is_extended_id=extended, is_fd=codec.is_fd,
                       bitrate_switch=codec.is_fd, data=prot.protect(codec.encode_seq(vals)))


def _collect(hw: CanHardware, k: int, mon: FaultMonitor | None = None) -> None:
    hw.read(k, time.monotonic_ns() + 20_000_000)
    if mon is not None:
        mon.observe(hw.health)


def test_a_29_bit_frame_with_a_feedback_number_is_not_feedback(hw_and_peer) -> None:
    hw, peer = hw_and_peer
    bus = peer["left"]
    bus.send(_drive_fb(0.25, 0, extended=False))
    _collect(hw, 0)
    assert hw.meas.q[0] == pytest.approx(0.25, abs=1e-3)
    bus.send(_drive_fb(-0.3, 1, extended=True))  # valid CRC and the next counter, but 29-bit
    _collect(hw, 1)
    assert hw.meas.q[0] == pytest.approx(0.25, abs=1e-3)
    bus.send(_drive_fb(-0.3, 1, extended=False))  # the same frame as 11-bit is the drive's
    _collect(hw, 2)
    assert hw.meas.q[0] == pytest.approx(-0.3, abs=1e-3)


def test_e2e_errors_count_in_the_window_then_leave_it(hw_and_peer) -> None:
    hw, peer = hw_and_peer
    win = hw.cfg.lifecycle.e2e_window_cycles
    mon = FaultMonitor(hw.cfg.lifecycle, len(hw.health.node_ids), hw.cfg.bus.measurement_ranges(),
                       lambda q: False, 3)
    bad = _drive_fb(0.1, 0, extended=False)
    bad.data = bytes(bad.data[:-1]) + bytes([bad.data[-1] ^ 0xFF])  # CRC no longer matches
    for k in range(3):
        peer["left"].send(bad)
        _collect(hw, k, mon)
        assert int(hw.health.e2e_errors.sum()) == 1  # this cycle's count
    assert mon.e2e_errors_in_window() == 3
    for k in range(3, win + 3):  # cycle k is the (k+1)-th: the three leave at k = win..win+2
        _collect(hw, k, mon)
        assert int(hw.health.e2e_errors.sum()) == 0
        assert mon.e2e_errors_in_window() == 3 - min(3, max(0, k - win + 1)), k
    assert mon.e2e_errors_in_window() == 0 and int(hw.health.e2e_total.sum()) == 3
