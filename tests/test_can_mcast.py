"""The ``exo_mcast`` python-can interface (exo_rt.can.mcast): Cannelloni v2 framing checked against
the published layout byte for byte, real processes exchanging frames inside a private namespace
(batches as one datagram, own frames dropped in the kernel, sequence-gap loss accounting,
malformed datagrams counted, acceptance ids), the refusal outside a namespace through python-can's
own entry point, and ``CanPort.queue``/``flush`` being plain sends on a bus without batching."""

from __future__ import annotations

import json
import socket
import struct
import sys
import time

import can
import pytest

from exo_rt.can.bus import BusConfig, BusConfigError, open_bus
from exo_rt.can.mcast import (CAN_EFF_FLAG, CAN_ERR_FLAG, McastError, McastStats, decode_datagram,
                              encode_datagram)
from exo_rt.can.netns import in_private_netns, run_in_netns

GROUP = "239.74.163.5"
PORT = 43150


def _fd(fid: int, data: bytes, brs: bool = True, esi: bool = False) -> can.Message:
    return can.Message(arbitration_id=fid, is_extended_id=False, is_fd=True, bitrate_switch=brs,
                       error_state_indicator=esi, data=data)


# ---- the wire format (pure) ------------------------------------------------------------------

def test_datagram_bytes_follow_the_published_cannelloni_v2_layout() -> None:
    msgs = [_fd(0x49, bytes(range(12)), brs=True, esi=True),
            can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x01\x02\x03"),
            can.Message(arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=0)]
    raw = encode_datagram(msgs, seq=0x17)
    expect = (bytes([2, 0, 0x17]) + struct.pack(">H", 3)
              + struct.pack(">IBB", 0x49, 12 | 0x80, 0x03) + bytes(range(12))
              + struct.pack(">IB", 0x1ABCDE | 0x80000000, 3) + b"\x01\x02\x03"
              + struct.pack(">IB", 0x123 | 0x40000000, 0))
    assert raw == expect
    got = decode_datagram(raw, 5.0)
    assert [(m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_fd, m.bitrate_switch,
             m.error_state_indicator, bytes(m.data), m.timestamp) for m in got] == [
        (0x49, False, False, True, True, True, bytes(range(12)), 5.0),
        (0x1ABCDE, True, False, False, False, False, b"\x01\x02\x03", 5.0),
        (0x123, False, True, False, False, False, b"", 5.0)]
    assert all(isinstance(m, can.Message) and m.is_rx and m.dlc == len(m.data) for m in got)


def test_error_frames_keep_their_class_and_pass_every_filter() -> None:
    err = can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=False, data=bytes(8))
    raw = encode_datagram([err, _fd(0x100, bytes(8))])
    assert struct.unpack_from(">I", raw, 5)[0] == 0x40 | CAN_ERR_FLAG
    got = decode_datagram(raw, 1.0, accept=frozenset({0x200}))
    assert [(m.is_error_frame, m.arbitration_id) for m in got] == [(True, 0x40)]


@pytest.mark.parametrize("raw, bad, frames", [
    (b"", ("datagrams_bad", 1), 0),
    (bytes([1, 0, 0, 0, 1]) + struct.pack(">IB", 0x10, 1) + b"x", ("datagrams_bad", 1), 0),  # version 1
    (bytes([2, 1, 0, 0, 0]), ("datagrams_bad", 1), 0),  # an ACK, not DATA
    (bytes([2, 0, 0, 0, 2]) + struct.pack(">IB", 0x10, 1) + b"x" + struct.pack(">IB", 0x11, 9) + bytes(9),
     ("frames_bad", 1), 1),  # a classic frame of 9 bytes: the first frame is kept
    (bytes([2, 0, 0, 0, 1]) + struct.pack(">IBB", 0x10, 65 | 0x80, 0) + bytes(65), ("frames_bad", 1), 0),
    (bytes([2, 0, 0, 0, 2]) + struct.pack(">IB", 0x10, 8) + bytes(3), ("frames_bad", 1), 0),  # truncated
    (bytes([2, 0, 0, 0, 3]) + struct.pack(">IB", 0x10, 0), ("frames_bad", 1), 1),  # count says 3
])
def test_malformed_datagrams_are_counted_never_raised(raw: bytes, bad: tuple[str, int], frames: int) -> None:
    st = McastStats()
    got = decode_datagram(raw, 1.0, stats=st)
    assert len(got) == frames
    assert getattr(st, bad[0]) == bad[1]
    other = "frames_bad" if bad[0] == "datagrams_bad" else "datagrams_bad"
    assert getattr(st, other) == 0


# ---- refusal outside a namespace -------------------------------------------------------------

def test_refused_outside_a_private_namespace_by_config_and_by_python_can() -> None:
    assert not in_private_netns()
    with pytest.raises(BusConfigError, match="refusing exo_mcast outside a private network"):
        open_bus(BusConfig(name="bench", interface="exo_mcast", channel=GROUP))
    # python-can finds the interface through the package's entry point and the bus refuses too
    with pytest.raises(McastError, match="outside a private network namespace"):
        can.Bus(interface="exo_mcast", channel=GROUP, port=PORT)
    with pytest.raises(BusConfigError, match="receive_own_messages"):
        open_bus(BusConfig(name="b", interface="exo_mcast", options={"receive_own_messages": True}))


# ---- between processes, inside a namespace ---------------------------------------------------

def _peer() -> None:
    """Inside the namespace: every check's observations as one JSON line."""
    from exo_rt.can.bus import BusConfig, open_bus

    cfg = BusConfig("t", "exo_mcast", GROUP, fd=True, options={"port": PORT})
    a, b, tap = open_bus(cfg), open_bus(cfg), open_bus(cfg)
    quiet = open_bus(BusConfig("q", "exo_mcast", GROUP, fd=True, options={"port": PORT, "receive": False}))
    out: dict = {"opened_in_netns": in_private_netns()}
    # python-can's own constructor path works in here (positive control of the refusal test)
    bus = can.Bus(interface="exo_mcast", channel=GROUP, port=PORT)
    out["python_can_opened"] = type(bus).__name__
    bus.shutdown()
    sockets = [line.split()[1] for line in open("/proc/net/udp").read().splitlines()[1:]]
    group_hex = f"{struct.unpack('<I', socket.inet_aton(GROUP))[0]:08X}:{PORT:04X}"
    out["rx_sockets_on_group"] = sockets.count(group_hex)  # a, b, tap; quiet has none
    # a cycle: 7 frames queued, one datagram at flush; a's own frames never come back to a
    for i in range(7):
        a.queue(_fd(0x48 + 0x20 * i, bytes([i]) * 12))
    out["sent_before_flush"] = len(b.drain())
    out["flush_failed"] = a.flush()
    a.send(can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=False, data=bytes(8)))
    quiet.send(_fd(0x23, b"\x01\x02\x03"))
    time.sleep(0.1)
    got = b.drain()
    out["b_got"] = [(m.arbitration_id, bytes(m.data).hex()) for m in got]
    out["b_error_frames"], out["b_bus_off"] = b.stats.error_frames, b.bus_off
    out["b_datagrams"] = b.stats.datagrams_received
    out["a_own"] = len(a.drain())  # the quiet bus's frame only: a never reads its own
    out["a_sent"], out["a_datagrams_sent"] = a.stats.sent, a.stats.datagrams_sent
    out["tap_got"] = len(tap.drain())
    # acceptance ids: kept ids and error frames only; queued frames of other ids thrown away
    a.send(_fd(0x300, bytes(4)))
    time.sleep(0.05)
    b.accept_only([0x48, 0x68])
    out["b_prefilter_dropped"] = b.stats.prefilter_dropped
    for fid in (0x48, 0x49, 0x68, 0x300):
        a.queue(_fd(fid, bytes(4)))
    a.flush()
    time.sleep(0.05)
    out["b_filtered"] = [m.arbitration_id for m in b.drain()]
    # sequence gaps: a raw Cannelloni sender skips numbers 2 and 4..6
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    lost0 = tap.stats.datagrams_lost
    for seq in (0, 1, 3, 7, 8):
        raw.sendto(encode_datagram([_fd(0x400 + seq, bytes(2))], seq), (GROUP, PORT))
    raw.sendto(b"\x02\x00\x09\x00\x01\xff", (GROUP, PORT))  # seq 9 but truncated: counted bad
    time.sleep(0.1)
    out["tap_seq_frames"] = [m.arbitration_id - 0x400 for m in tap.drain() if m.arbitration_id >= 0x400]
    out["tap_lost"] = tap.stats.datagrams_lost - lost0
    out["tap_bad_frames"] = tap.bus.stats.frames_bad
    raw.close()
    for p in (a, b, tap, quiet):
        p.shutdown()
    print(json.dumps(out))


@pytest.mark.netns
def test_processes_exchange_batched_frames_never_reading_their_own() -> None:
    res = run_in_netns([sys.executable, __file__], timeout=60)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.splitlines()[-1])
    assert out["opened_in_netns"] and out["python_can_opened"] == "McastBus"
    assert out["rx_sockets_on_group"] == 3
    assert out["sent_before_flush"] == 0  # queued frames wait for the flush
    assert out["flush_failed"] == 0
    data = [(fid, d) for fid, d in out["b_got"]]
    assert data == [(0x48 + 0x20 * i, (bytes([i]) * 12).hex()) for i in range(7)] + [(0x23, "010203")]
    assert out["b_error_frames"] == 1 and out["b_bus_off"]  # 0x40 is bus-off: an event, not data
    assert out["b_datagrams"] == 3  # one for the 7 queued frames, the error frame, the quiet bus
    assert out["a_own"] == 1 and out["a_sent"] == 8 and out["a_datagrams_sent"] == 2
    assert out["tap_got"] == 8  # a third receiver gets everything b got
    assert out["b_prefilter_dropped"] == 1
    assert out["b_filtered"] == [0x48, 0x68]
    assert out["tap_seq_frames"] == [0, 1, 3, 7, 8]
    assert out["tap_lost"] == 1 + 3  # seq 2, then 4, 5, 6
    assert out["tap_bad_frames"] == 1


def test_queue_is_a_send_and_flush_a_no_op_without_batching() -> None:
    cfg = lambda n: BusConfig.from_dict({"name": n, "interface": "virtual", "channel": "mcq"})  # noqa: E731
    with open_bus(cfg("tx")) as tx, open_bus(cfg("rx")) as rx:
        assert tx.queue(_fd(0x10, bytes(8)))
        got = rx.recv(1.0)  # arrived before any flush
        assert got is not None and got.arbitration_id == 0x10
        assert tx.flush() == 0 and rx.recv(0.05) is None
        assert tx.stats.sent == 1 and tx.stats.datagrams_sent == 0


if __name__ == "__main__":
    _peer()
