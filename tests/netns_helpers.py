"""Peers for the cross-process udp_multicast tests, run as ``python tests/netns_helpers.py ROLE``.

Only ever started inside a private namespace (``NetnsSession``); ``open_bus`` refuses otherwise.
Each frame carries a global sequence number (uint32 LE in bytes 0-3) so the receiver can count
losses and reordering instead of trusting the transport.
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import time

import can

from exo_rt.can.bus import BusConfig, open_bus

END_ID = 0x7FF
FIRST_ID = 0x100


def _bus(name: str):
    return open_bus(BusConfig(name=name, interface="udp_multicast", fd=False))


def receiver(expected: int, idle_s: float) -> int:
    with _bus("rx") as port:
        print("READY", flush=True)  # frames sent before the group join would be lost
        received = out_of_order = 0
        last_seq = -1
        last_rx = time.monotonic()
        ended = False
        while not ended and time.monotonic() - last_rx < idle_s:
            msg = port.recv(0.2)
            if msg is None:
                continue
            last_rx = time.monotonic()
            if msg.arbitration_id == END_ID:
                ended = True
                continue
            (seq,) = struct.unpack_from("<I", msg.data)
            if seq != last_seq + 1:
                out_of_order += 1
            last_seq = seq
            received += 1
        print(json.dumps({"received": received, "expected": expected, "lost": expected - received,
                          "out_of_order": out_of_order, "last_seq": last_seq, "ended": ended,
                          "recv_failed": port.stats.recv_failed}), flush=True)
    return 0


def sender(cycles: int, per_cycle: int, period_s: float) -> int:
    msgs = [can.Message(arbitration_id=FIRST_ID + i, is_extended_id=False, data=bytearray(8))
            for i in range(per_cycle)]
    seq = 0
    late = 0
    with _bus("tx") as port:
        t0 = time.monotonic()
        for k in range(cycles):
            deadline = t0 + k * period_s  # absolute deadlines: lateness does not accumulate
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                late += 1
            for m in msgs:
                struct.pack_into("<I", m.data, 0, seq)
                port.send(m)
                seq += 1
        time.sleep(0.05)
        for _ in range(3):
            port.send(can.Message(arbitration_id=END_ID, is_extended_id=False, data=b""))
        print(json.dumps({"sent": port.stats.sent, "send_failed": port.stats.send_failed,
                          "late_cycles": late, "elapsed_s": time.monotonic() - t0}), flush=True)
    return 0


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=["receiver", "sender"])
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--per-cycle", type=int, default=22)
    ap.add_argument("--period", type=float, default=0.001)
    ap.add_argument("--idle", type=float, default=5.0)
    a = ap.parse_args(argv)
    if a.role == "receiver":
        return receiver(a.cycles * a.per_cycle, a.idle)
    return sender(a.cycles, a.per_cycle, a.period)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
