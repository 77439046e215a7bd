"""Recording through python-can's writers: files read back identical and python-can's own
tools (can.player, can.logconvert) accept them."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from exo_rt.can.bus import BusConfig, open_bus
from exo_rt.can.recording import CanRecorder, RecordingError, read_log

# resolution of the formats' timestamps: ASC prints 6 decimals, BLF stores nanoseconds
RESOLUTION = {".asc": 1.5e-6, ".blf": 1e-6}


def _frames(t0: float) -> list[can.Message]:
    out = []
    for i in range(200):
        fd = i % 3 == 0
        n = 12 if fd else i % 9
        out.append(can.Message(timestamp=t0 + i * 0.000731, arbitration_id=(0x100 + i) if i % 5 else 0x18FF0000 + i,
                               is_extended_id=i % 5 == 0, data=bytes((i + k) % 256 for k in range(n)),
                               is_fd=fd, bitrate_switch=fd, channel=1))
    return out


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_recorded_file_reads_back_identical(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"rec{suffix}"
    sent = _frames(time.time())
    with CanRecorder(path, channel=1) as rec:
        for m in sent:
            assert rec.put(m, is_rx=True)
    assert (rec.recorded, rec.dropped) == (len(sent), 0)
    back = list(read_log(path))
    assert len(back) == len(sent)
    for a, b in zip(sent, back):
        assert (b.arbitration_id, b.is_extended_id, bytes(b.data), b.is_fd) == \
            (a.arbitration_id, a.is_extended_id, bytes(a.data), a.is_fd)
        # ASC stores times relative to the first frame; BLF absolute
        assert (b.timestamp - back[0].timestamp) == pytest.approx(a.timestamp - sent[0].timestamp,
                                                                  abs=RESOLUTION[suffix])
    if suffix == ".blf":
        assert back[0].timestamp == pytest.approx(sent[0].timestamp, abs=1e-3)


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_can_player_plays_a_port_recording(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"port{suffix}"
    rec = CanRecorder(path)
    with open_bus(BusConfig(name="a", interface="virtual", channel="rec"), recorder=rec) as a, \
         open_bus(BusConfig(name="b", interface="virtual", channel="rec"), recorder=rec) as b:
        for i in range(50):
            assert a.send(can.Message(arbitration_id=0x200 + i, is_extended_id=False, data=bytes([i] * 8)))
        assert len(b.drain(100)) == 50
    rec.close()
    assert rec.recorded == 100  # 50 Tx on a, 50 Rx on b
    back = list(read_log(path))
    assert sum(not m.is_rx for m in back) == 50 and sum(m.is_rx for m in back) == 50
    # python-can's player parses the whole file and sends every frame onto a bus; -v prints each
    out = subprocess.run([sys.executable, "-m", "can.player", "-i", "virtual", "-c", "replay",
                          "--ignore-timestamps", "-v", str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    played = re.findall(r"ID:\s+([0-9a-fA-F]+)", out.stdout)
    assert sorted(int(x, 16) for x in played) == sorted([0x200 + i for i in range(50)] * 2)


def test_logconvert_accepts_the_recording(tmp_path: Path) -> None:
    blf = tmp_path / "x.blf"
    with CanRecorder(blf) as rec:
        for m in _frames(time.time())[:20]:
            rec.put(m)
    asc = tmp_path / "x.asc"
    out = subprocess.run([sys.executable, "-m", "can.logconvert", str(blf), str(asc)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert [m.arbitration_id for m in read_log(asc)] == [m.arbitration_id for m in read_log(blf)]


def test_full_queue_counts_drops_and_close_loses_nothing_accepted(tmp_path: Path) -> None:
    rec = CanRecorder(tmp_path / "small.asc", queue_size=8)
    msg = can.Message(arbitration_id=1, data=b"\x00" * 8, timestamp=1.0)
    accepted = sum(rec.put(msg) for _ in range(20_000))  # a burst faster than the writer
    rec.close()
    assert accepted + rec.dropped == 20_000
    assert rec.recorded == accepted
    assert len(list(read_log(tmp_path / "small.asc"))) == accepted
    assert rec.put(msg) is False  # after close: counted, never raised


def test_bad_paths_are_named(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"rec\.txt.*suffix '\.txt'"):
        CanRecorder(tmp_path / "rec.txt")
    with pytest.raises(RecordingError, match="no such file"):
        list(read_log(tmp_path / "missing.blf"))
