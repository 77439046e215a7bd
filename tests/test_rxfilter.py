"""Kernel receive filter on udp_multicast (exo_rt.can.rxfilter) between two real python-can buses
inside a private namespace: listed ids and error frames pass, everything else is dropped before
Python sees it, and datagrams of an unexpected layout are kept (fail open)."""

from __future__ import annotations

import json
import sys
import time

import pytest

from exo_rt.can.netns import run_in_netns
from exo_rt.can.rxfilter import udp_multicast_filter

pytestmark = pytest.mark.netns
ACCEPTED = [0x001, 0x048, 0x088, 0x108, 0x20A]
SENT = [0x001, 0x002, 0x048, 0x049, 0x07F, 0x080, 0x088, 0x0FF, 0x100, 0x108, 0x109, 0x20A, 0x28B, 0x7FF]


def _peer() -> None:
    import can

    from exo_rt.can.bus import BusConfig, open_bus

    cfg = BusConfig(name="t", interface="udp_multicast", channel="239.74.163.2", fd=True)
    rx, everything, tx = open_bus(cfg), open_bus(cfg), open_bus(cfg)
    for fid in (0x002, 0x048):  # queued before the filter exists: thrown away, counted
        tx.send(can.Message(arbitration_id=fid, is_extended_id=False, is_fd=True, data=bytes(12)))
    time.sleep(0.1)
    everything.drain(1000)
    applied = rx.accept_only(ACCEPTED)
    prefilter = rx.stats.prefilter_dropped
    for fid in SENT * 3:
        tx.send(can.Message(arbitration_id=fid, is_extended_id=False, is_fd=True, data=bytes(12)))
    tx.send(can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=False, data=bytes(8)))
    tx.send(can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=bytes(8)))
    odd = can.Message(arbitration_id=0x049, is_extended_id=False, data=bytes(8))
    odd.timestamp = 5  # an int timestamp changes the msgpack layout: must be kept
    tx.send(odd)
    time.sleep(0.2)
    got = [(m.arbitration_id, m.is_error_frame) for m in rx.drain(1000)]
    n_all = len(everything.drain(1000))
    print(json.dumps({"applied": applied, "got": got, "all": n_all, "errors": rx.stats.error_frames,
                      "prefilter": prefilter}))
    for p in (rx, everything, tx):
        p.shutdown()


def test_filter_keeps_listed_ids_and_error_frames_only() -> None:
    res = run_in_netns([sys.executable, __file__], timeout=60)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.splitlines()[-1])
    assert out["applied"] and out["prefilter"] == 2
    data = [fid for fid, err in out["got"] if not err]
    assert data[:15] == [fid for fid in SENT * 3 if fid in ACCEPTED]
    assert data[15:] == [0x1ABCDE, 0x049]  # layouts the filter does not know: kept
    assert out["errors"] == 1  # the error frame passed (bus-off must be seen)
    assert out["all"] == len(SENT) * 3 + 2  # the unfiltered port still gets every data frame


def test_filter_rejects_what_it_cannot_express() -> None:
    with pytest.raises(ValueError, match="no ids"):
        udp_multicast_filter([])
    with pytest.raises(ValueError, match="only 11-bit"):
        udp_multicast_filter([0x800])


if __name__ == "__main__":
    _peer()
