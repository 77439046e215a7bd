"""Per-frame cost of the bench's CAN transports, send and receive, inside a private namespace.

    .venv/bin/python benchmarks/bench_transport.py [--rounds 2000] [--receivers 3] [--paths ...]

One sender process and ``--receivers`` receiver processes join one multicast group inside a
private network namespace (``exo_rt.can.netns``; nothing leaves the machine). The sender sends
``--rounds`` rounds of ``--frames`` CAN FD frames with a 24-byte payload (the bench's feedback
frame size), one round every few milliseconds; each receiver waits until a round is queued and
then times taking it in. Per path: median (and p90) over the rounds of the time per frame, for the
send and for the receive (receivers pooled), as wall time and as the thread's CPU time (less
sensitive to other load on the machine: preemption is not counted). Paths:

* ``pycan_udp_multicast``: python-can's ``udp_multicast`` interface (msgpack, one datagram a
  frame, every process also reads back its own frames); send through ``bus.send``, receive through
  ``bus.recv`` (a ``can.Message`` each).
* ``struct_batch``: the issue's sketch: the round packed into one datagram with ``struct``,
  received and unpacked into (id, data) tuples; no python-can at all (the floor).
* ``exo_mcast_single``, ``exo_mcast_batch``, ``exo_mcast_bus_batch``: this project's
  ``exo_mcast`` python-can interface (``exo_rt.can.mcast``: Cannelloni framing, the sender's own
  datagrams dropped in the kernel): one frame per ``CanPort.send``, received through
  ``CanPort.recv`` (one ``can.Message`` a call, as the daemon and the emulator take them); the
  round through ``CanPort.queue`` + ``flush`` (one datagram), received the same way; the same
  datagram received through ``McastBus.recv_batch`` (the whole datagram in one call).

Results: benchmarks/results/transport.json (with the load average before and after: this is a
shared 2-core machine, so absolute figures move with the load; compare paths within one run).
"""

from __future__ import annotations

import argparse
import json
import os
import select
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "transport.json"
GROUP, PORT = "239.74.163.9", 43199
PAYLOAD = bytes(range(24))
END_ID = 0x7FF
ROUND_GAP_S = 0.004  # receivers take a round in well under this: no backlog between rounds
ALL_PATHS = ("pycan_udp_multicast", "struct_batch", "exo_mcast_single", "exo_mcast_batch",
             "exo_mcast_bus_batch")


# ---- the paths: open, send a round, receive a round ------------------------------------------

class _Pycan:
    interface = "udp_multicast"

    def __init__(self) -> None:
        import can

        from exo_rt.can.bus import BusConfig, open_bus

        self.can = can
        cfg = BusConfig("bench", self.interface, GROUP, fd=True, options={"port": PORT})
        self.port = open_bus(cfg)
        self.fd = self.port.bus.fileno()

    def msgs(self, n: int, end: bool = False) -> list[Any]:
        return [self.can.Message(arbitration_id=END_ID if end else 0x100 + i, data=PAYLOAD, is_fd=True,
                                 bitrate_switch=True, is_extended_id=False) for i in range(n)]

    def send_round(self, msgs: list[Any]) -> None:
        for m in msgs:
            self.port.send(m)

    def recv_round(self, n: int) -> int:
        """Frames taken (stops at n); -1 if the end frame came."""
        got = 0
        while got < n:
            m = self.port.recv(0.05)
            if m is None:
                break
            if m.arbitration_id == END_ID:
                return -1
            got += 1
        return got

    def drain_own(self) -> None:
        self.port.drain(4096)  # udp_multicast hands a process its own frames back

    def close(self) -> None:
        self.port.shutdown()


class _ExoSingle(_Pycan):
    interface = "exo_mcast"


class _ExoBatch(_Pycan):
    interface = "exo_mcast"

    def send_round(self, msgs: list[Any]) -> None:
        for m in msgs:
            self.port.queue(m)
        self.port.flush()


class _ExoBusBatch(_ExoBatch):
    def recv_round(self, n: int) -> int:
        got = 0
        while got < n:
            msgs = self.port.bus.recv_batch(0.05)
            if not msgs:
                break
            for m in msgs:
                if m.arbitration_id == END_ID:
                    return -1
                got += 1
        return got


class _Struct:
    """One datagram per round: count, then (id, len, 64-byte data) per frame."""

    FR = struct.Struct("!IB64s")

    def __init__(self) -> None:
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.rx.bind((GROUP, PORT))
        mreq = struct.pack("4s4s", socket.inet_aton(GROUP), socket.inet_aton("127.0.0.1"))
        self.rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        self.fd = self.rx.fileno()
        self.buf = bytearray(70000)

    def msgs(self, n: int, end: bool = False) -> list[tuple[int, bytes]]:
        return [(END_ID if end else 0x100 + i, PAYLOAD) for i in range(n)]

    def send_round(self, msgs: list[tuple[int, bytes]]) -> None:
        fr = self.FR
        out = bytearray(struct.pack("!H", len(msgs)))
        for fid, data in msgs:
            out += fr.pack(fid, len(data), data)
        self.tx.sendto(out, (GROUP, PORT))

    def recv_round(self, n: int) -> int:
        try:
            k = self.rx.recv_into(self.buf, 0, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return 0
        mv = memoryview(self.buf)[:k]
        count = struct.unpack_from("!H", mv)[0]
        got = 0
        for fid, ln, data in self.FR.iter_unpack(mv[2:2 + count * self.FR.size]):
            if fid == END_ID:
                return -1
            _frame = (fid, data[:ln])
            got += 1
        return got

    def drain_own(self) -> None:
        while True:
            try:
                self.rx.recv(70000, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return

    def close(self) -> None:
        self.rx.close()
        self.tx.close()


PATHS: dict[str, Callable[[], Any]] = {
    "pycan_udp_multicast": _Pycan, "struct_batch": _Struct, "exo_mcast_single": _ExoSingle,
    "exo_mcast_batch": _ExoBatch, "exo_mcast_bus_batch": _ExoBusBatch}


# ---- roles (inside the namespace) -------------------------------------------------------------

def receiver(path: str, frames: int) -> int:
    t = PATHS[path]()
    per_frame: list[float] = []
    cpu: list[float] = []
    print("READY", flush=True)
    while True:
        select.select([t.fd], [], [], 10.0)
        time.sleep(0.001)  # the whole round is queued: time the taking, not the waiting
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        got = t.recv_round(frames)
        t1, c1 = time.perf_counter_ns(), time.thread_time_ns()
        if got < 0:
            break
        if got == frames:
            per_frame.append((t1 - t0) / 1e3 / frames)
            cpu.append((c1 - c0) / 1e3 / frames)
    t.close()
    print("RESULT " + json.dumps([per_frame, cpu]), flush=True)
    return 0


def sender(path: str, frames: int, rounds: int) -> int:
    t = PATHS[path]()
    per_frame, cpu = [], []
    msgs = t.msgs(frames)
    time.sleep(0.2)
    for _ in range(rounds):
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        t.send_round(msgs)
        t1, c1 = time.perf_counter_ns(), time.thread_time_ns()
        per_frame.append((t1 - t0) / 1e3 / frames)
        cpu.append((c1 - c0) / 1e3 / frames)
        time.sleep(ROUND_GAP_S)
        t.drain_own()
    for _ in range(3):
        t.send_round(t.msgs(1, end=True))
        time.sleep(0.05)
    t.close()
    print("RESULT " + json.dumps([per_frame, cpu]), flush=True)
    return 0


def _stats(x: list[float]) -> dict[str, float]:
    a = np.asarray(x)
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50_us": round(float(np.median(a)), 3),
            "p90_us": round(float(np.percentile(a, 90)), 3)}


def measure(path: str, receivers: int, frames: int, rounds: int) -> dict[str, Any]:
    """Inside the namespace: receivers first (frames before a join are lost), then the sender."""
    py = sys.executable
    me = str(Path(__file__).resolve())
    rx = [subprocess.Popen([py, me, "--role", "receiver", "--path", path, "--frames", str(frames)],
                           stdout=subprocess.PIPE, text=True) for _ in range(receivers)]
    try:
        for p in rx:
            assert p.stdout is not None
            line = p.stdout.readline()
            if "READY" not in line:
                raise RuntimeError(f"{path}: receiver did not start: {line!r}")
        tx = subprocess.run([py, me, "--role", "sender", "--path", path, "--frames", str(frames),
                             "--rounds", str(rounds)], capture_output=True, text=True, timeout=600)
        if tx.returncode:
            raise RuntimeError(f"{path}: sender failed: {tx.stderr[-2000:]}")
        send, send_cpu = json.loads(tx.stdout.split("RESULT ", 1)[1])
        recv: list[float] = []
        recv_cpu: list[float] = []
        for p in rx:
            out, _ = p.communicate(timeout=30)
            w, c = json.loads(out.split("RESULT ", 1)[1])
            recv += w
            recv_cpu += c
    finally:
        for p in rx:
            if p.poll() is None:
                p.kill()
                p.wait()
    return {"send_per_frame": _stats(send), "recv_per_frame": _stats(recv),
            "send_cpu_per_frame": _stats(send_cpu), "recv_cpu_per_frame": _stats(recv_cpu),
            "rounds_received": len(recv), "rounds_expected": rounds * receivers}


def inside(args: argparse.Namespace) -> int:
    out = {p: measure(p, args.receivers, args.frames, args.rounds) for p in args.paths.split(",")}
    print("ALL " + json.dumps(out), flush=True)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--role", choices=("main", "inside", "receiver", "sender"), default="main")
    ap.add_argument("--path", default="pycan_udp_multicast")
    ap.add_argument("--paths", default=",".join(ALL_PATHS))
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=2000)
    ap.add_argument("--receivers", type=int, default=3)
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args()
    if a.role == "receiver":
        return receiver(a.path, a.frames)
    if a.role == "sender":
        return sender(a.path, a.frames, a.rounds)
    if a.role == "inside":
        return inside(a)
    bad = [p for p in a.paths.split(",") if p not in PATHS]
    if bad:
        print(f"bench_transport: unknown path(s) {bad}; known: {list(PATHS)}", file=sys.stderr)
        return 2
    from exo_rt.can.netns import run_in_netns

    load0 = os.getloadavg()
    res = run_in_netns([sys.executable, str(Path(__file__).resolve()), "--role", "inside",
                        "--paths", a.paths, "--frames", str(a.frames), "--rounds", str(a.rounds),
                        "--receivers", str(a.receivers)], timeout=3600, cwd=str(ROOT))
    if res.returncode or "ALL " not in res.stdout:
        print(res.stdout[-3000:], res.stderr[-3000:], file=sys.stderr)
        return 1
    paths = json.loads(res.stdout.split("ALL ", 1)[1])
    doc = {"command": " ".join(["python", "benchmarks/bench_transport.py", *sys.argv[1:]]),
           "python": sys.version.split()[0], "cpus": os.cpu_count(), "frames_per_round": a.frames,
           "rounds": a.rounds, "receivers": a.receivers, "payload_bytes": len(PAYLOAD),
           "loadavg_start": load0, "loadavg_end": os.getloadavg(), "paths": paths}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(doc, indent=1) + "\n")
    for p, r in paths.items():
        print(f"{p:22s} send {r['send_per_frame'].get('p50_us')} us/frame (CPU {r['send_cpu_per_frame'].get('p50_us')})  "
              f"recv {r['recv_per_frame'].get('p50_us')} us/frame (CPU {r['recv_cpu_per_frame'].get('p50_us')})  "
              f"({r['rounds_received']}/{r['rounds_expected']} rounds)")
    print(f"load average {load0} -> {os.getloadavg()}; wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
