"""Test peer for the daemon tests: operator panel + independent command listener, one process.

Run inside a private namespace only (``NetnsSession``): ``python tests/daemon_peers.py CONFIG
--commands FILE --out FILE``. It opens the daemon config's buses and

* sends the Panel frame every 10 ms (its heartbeat, E2E protected) on the bus carrying it; a line
  appended to ``--commands`` ("enable", "disable", "reset", "estop", "release") presses that
  button for three panel frames, 30 ms (estop/release set the level);
* decodes EVERY DriveCmd/SYNC/CtrlState frame it sees, independently of the daemon: E2E check,
  and whether |Setpoint| exceeds the actuator's limit. It writes JSON lines to ``--out`` (one per
  command frame: monotonic ns, last SYNC cycle (unwrapped past 16 bits), joint, mode, enable,
  setpoint, e2e status and the frame's E2E counter ``c``; a ``udp_losses`` line whenever the
  namespace's UDP receive losses change; an ``fb_gap`` line when one drive's feedback per bus
  resumes after a silence, with the stamp of its last frame before it) and a final summary line
  at SIGTERM/SIGINT. Record times are the kernel's receive stamps (monotonic clock): under load
  this peer may lag the bus by seconds, and its processing time would misdate the frames. The
  daemon's counter ``c`` advances once per command it sent, so consecutive counters prove that
  no command between two records went unchecked, while the cycle numbers alone cannot tell a
  cycle this peer missed from one the daemon skipped.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import select
import signal
import socket
import sys
import time
from pathlib import Path

import can

from exo_rt.can.bus import open_bus
from exo_rt.can.codec import Codec
from exo_rt.can.dbcload import load_dbc
from exo_rt.can.e2e import E2EChecker, E2EProfile, E2EProtector
from exo_rt.loop.config import load_config
from exo_rt.model import load_exo7


# A peer starved for seconds (seen: 2 s behind the bus while another bench ran at SCHED_FIFO on
# the same 2 cores; 4 MiB, which the kernel doubles, holds about 10,000 datagrams of 832 bytes of
# kernel memory each, 2 s of the left bus, and the namespace lost 3,000 to 13,000) must still
# decode every command afterwards: 64 MiB holds about 160,000 (measured), 30 s of the left bus.
# The memory is only taken while a backlog exists.
LISTENER_RCVBUF = 64 * 1024 * 1024
# a silence of the feedback longer than this gets an ``fb_gap`` record (written when it ends):
# more than any stall of a running bench (the emulator free-runs after 200 ms without SYNC)
FEEDBACK_WATCHED = ("DriveFb_torso", "DriveFb_hip_r")
FEEDBACK_GAP_NS = 250_000_000
# SYNC cycles are 16-bit on the bus and unwrapped here, as the daemon's own cycle numbers: a
# SYNC below the last one within this time is the wrap, later a new daemon (which needs seconds
# to start)
NEW_DAEMON_GAP_NS = 500_000_000
PLANT_BENCH = Path(__file__).resolve().parents[1] / "exo_rt" / "data" / "configs" / "plant-bench.toml"


def bench_plant_toml(watchdog_ms: float | None = None, free_run_after_periods: float | None = None,
                     decimation: int | None = None, clock: str | None = "lockstep") -> str:
    """The two-bus bench emulator (configs/plant-bench.toml, start = "on_enable") as TOML text,
    with the keys the daemon tests change; tests/test_daemon_bench.py and tests/test_replay.py
    write it into their temporary folders. ``clock`` defaults to lockstep: those tests compare
    the daemon with the offline ordering step by step (None: the shipped file's clock)."""
    text = PLANT_BENCH.read_text()
    for key, value in (("watchdog_ms", watchdog_ms), ("free_run_after_periods", free_run_after_periods),
                       ("decimation", decimation), ("clock", None if clock is None else f'"{clock}"')):
        if value is None:
            continue
        text, n = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value}", text)
        if n != 1:
            raise ValueError(f"{PLANT_BENCH}: expected one '{key} = ' line, found {n}")
    return text


def rx_ns(msg: can.Message, off: int) -> int:
    """The frame's receive time on the monotonic clock (``off`` = monotonic - realtime, ns)."""
    return int(msg.timestamp * 1e9) + off if msg.timestamp else time.monotonic_ns()


def rcvbuf(port: object) -> int | None:
    sock = getattr(getattr(getattr(port, "bus", None), "_multicast", None), "_socket", None)
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) if sock is not None else None


def udp_losses() -> dict[str, int]:
    """This namespace's UDP receive losses (/proc/self/net/snmp): datagrams dropped at a full
    receive buffer (RcvbufErrors) or for want of memory (MemErrors), on any socket of the
    namespace. Not the socket's own drop count: that also counts what its BPF filter drops."""
    try:
        rows = [line.split() for line in Path("/proc/self/net/snmp").read_text().splitlines()
                if line.startswith("Udp:")]
        table = dict(zip(rows[0][1:], rows[1][1:]))
        return {k: int(table[k]) for k in ("RcvbufErrors", "MemErrors")}
    except (OSError, ValueError, KeyError, IndexError):
        return {}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("--commands", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--rcvbuf", type=int, default=LISTENER_RCVBUF,
                    help="receive buffer per bus socket, bytes (SO_RCVBUFFORCE where allowed)")
    ap.add_argument("--hold-frames", type=int, default=3,
                    help="panel frames (10 ms each) that carry a press: the daemon sees a press only "
                         "if one of its cycles falls inside it")
    ap.add_argument("--feedback-records", action="store_true",
                    help="an 'fb' record for every watched feedback frame, not only for its gaps")
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="SCHED_FIFO priority taken once set up (0: keep the inherited policy)")
    a = ap.parse_args(argv)
    cfg = load_config(a.config)
    robot = load_exo7()
    limit = {act.joint: act.limit for act in robot.actuators}
    msgs = {m.name: m for p in cfg.dbc_paths for m in load_dbc(p).messages}
    ports = [open_bus(dataclasses.replace(e.bus, options={**e.bus.options, "receive_buffer_bytes": a.rcvbuf}))
             for e in cfg.buses]
    panel_port = next(p for p, e in zip(ports, cfg.buses) if e.dbc_bus in (None, "left"))
    panel = Codec(msgs["Panel"])
    prot = E2EProtector(E2EProfile.from_codec(panel))
    watched = {m.frame_id: Codec(m) for n, m in msgs.items()
               if n.startswith("DriveCmd_") or n in ("SYNC", "CtrlState")}
    # one drive's feedback per bus, not decoded: the start and end of each silence of the nodes
    # (the emulator killed, restarted), dated by the kernel, however late this peer reads them
    feedback = {m.frame_id for n, m in msgs.items() if n in FEEDBACK_WATCHED}
    for p in ports:
        p.accept_only([*watched, *feedback])  # the rest of the feedback: dropped in the kernel
    profiles = {fid: E2EProfile.from_codec(c) for fid, c in watched.items()}
    # per bus, and fresh when its SYNC cycle goes back (a new daemon, or the 16-bit wrap): a new
    # daemon's first counter can equal the last one's, which one checker would call REPEATED
    checkers = [E2EChecker(list(profiles.values()), 1000) for _ in ports]
    stop = False

    def on_signal(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    out = open(a.out, "w", buffering=1 << 16)
    cmd_file = open(a.commands, "a+")
    cmd_file.seek(0)
    buttons = {"Enable": 0, "Disable": 0, "Reset": 0, "EStop": 0}
    held = -1
    next_panel = time.monotonic()
    next_flush = next_panel
    last_sync = [-1] * len(ports)  # per bus: a lagging drain must not label one bus's commands
    sync_t = [0] * len(ports)  # per bus: receive stamp of the last SYNC
    last_fb = [(0, -1)] * len(ports)  # per bus: (receive stamp, SYNC label) of the last feedback
    n_cmd = over = bad_e2e = 0
    def drain() -> None:
        """Every queued frame; each record's t is the kernel's receive stamp (SO_TIMESTAMPNS) on
        the monotonic clock, so a peer that lags the bus still dates the frames right."""
        nonlocal n_cmd, over, bad_e2e
        off = time.monotonic_ns() - time.time_ns()
        for pi, p in enumerate(ports):
            # in chunks: a backlog must not hold up the panel frame (its heartbeat) or a press
            for msg in p.drain(256):
                codec = watched.get(msg.arbitration_id)
                if codec is None:
                    if msg.arbitration_id in feedback:
                        t = rx_ns(msg, off)
                        t_last, sync_last = last_fb[pi]
                        if t_last and t - t_last > FEEDBACK_GAP_NS:
                            out.write(json.dumps({"t": t, "sync": last_sync[pi], "fb_gap": pi,
                                                  "last_t": t_last, "last_sync": sync_last}) + "\n")
                        last_fb[pi] = (t, last_sync[pi])
                        if a.feedback_records:
                            out.write(json.dumps({"t": t, "sync": last_sync[pi], "fb": pi}) + "\n")
                    continue
                try:
                    v = codec.decode(msg.data)
                except Exception as exc:  # a frame the daemon sent that does not decode is a failure
                    out.write(json.dumps({"undecodable": codec.name, "error": str(exc)}) + "\n")
                    continue
                if codec.name == "SYNC":
                    t = rx_ns(msg, off)
                    prev = last_sync[pi]
                    cycle = max(prev, 0) - (max(prev, 0) & 0xFFFF) + int(v["Cycle"])
                    if cycle < prev:
                        if t - sync_t[pi] < NEW_DAEMON_GAP_NS and prev - cycle > 0x8000:
                            cycle += 0x10000  # the 16-bit Cycle wrapped: a run past 65.5 s
                        else:  # a new daemon: its cycles start again, and so do its counters
                            cycle = int(v["Cycle"])
                            checkers[pi] = E2EChecker(list(profiles.values()), 1000)
                    last_sync[pi], sync_t[pi] = cycle, t
                    continue
                st = checkers[pi].check(msg.arbitration_id, msg.data, max(last_sync[pi], 0))
                if codec.name == "CtrlState":
                    out.write(json.dumps({"t": rx_ns(msg, off), "sync": last_sync[pi], "ctrl": int(v["State"]),
                                          "fault": int(v["Fault"])}) + "\n")
                    continue
                joint = codec.name[len("DriveCmd_"):]
                n_cmd += 1
                if abs(v["Setpoint"]) > limit[joint] + 1e-9:
                    over += 1
                if st.name not in ("OK",):
                    bad_e2e += 1
                # c: the daemon's E2E counter, +1 per command it sent: tells a cycle this peer
                # missed from one the daemon never ran (both skip cycle numbers)
                out.write(json.dumps({"t": rx_ns(msg, off), "sync": last_sync[pi], "j": joint,
                                      "mode": int(v["Mode"]), "en": int(v["Enable"]),
                                      "u": v["Setpoint"], "e2e": st.name,
                                      "c": profiles[msg.arbitration_id].counter.get(msg.data)}) + "\n")

    if a.rt_priority:  # after the imports: a start-up at real-time priority would starve the bench
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.rt_priority))
        except (PermissionError, OSError) as exc:
            print(f"rt priority {a.rt_priority} not applied: {exc}", file=sys.stderr, flush=True)
    print("READY", json.dumps({"rcvbuf": [rcvbuf(p) for p in ports],
                               "policy": os.sched_getscheduler(0)}), flush=True)
    fds = [p.bus.fileno() for p in ports]
    pressed: list[str] = []
    drops: dict[str, int] | None = None  # the first check writes a record
    while not stop:
        now = time.monotonic()
        line = cmd_file.readline()
        if line.strip():
            word = line.strip()
            pressed.append(word)
            next_panel = now  # the frame carrying the press goes out now, not up to 10 ms later
            if word in ("enable", "disable", "reset"):
                buttons[word.capitalize()] = 1
                held = a.hold_frames  # panel frames that carry the press (a stall must not swallow it)
            elif word == "estop":
                buttons["EStop"] = 1
            elif word == "release":
                buttons["EStop"] = 0
        if held == 0:
            buttons.update(Enable=0, Disable=0, Reset=0)
            held = -1
        if now >= next_flush:  # tests read the file while we run: at most 0.1 s behind
            d = udp_losses()
            if d != drops:  # a loss in the kernel: records around it are missing, not late
                drops = d
                out.write(json.dumps({"t": time.monotonic_ns(), "udp_losses": d}) + "\n")
            out.flush()
            next_flush = now + 0.1
        if now >= next_panel:
            vals = {"E2E_CRC": 0, "E2E_Counter": 0, **buttons}
            data = prot.protect(panel.encode(vals))
            panel_port.send(can.Message(arbitration_id=panel.frame_id, is_extended_id=False,
                                        data=data, is_fd=panel.is_fd, bitrate_switch=panel.is_fd))
            for word in pressed:
                # when the frame carrying the press left (tests count the daemon's reaction in the
                # cycles received after this t); sync: the last SYNC this peer had read by then
                out.write(json.dumps({"t": time.monotonic_ns(), "sync": max(last_sync), "press": word}) + "\n")
            pressed.clear()
            next_panel += 0.01
            if held > 0:
                held -= 1
        select.select(fds, [], [], max(0.0, min(next_panel - time.monotonic(), 0.005)))
        drain()
    out.write(json.dumps({"summary": True, "commands": n_cmd, "over_limit": over,
                          "bad_e2e": bad_e2e, "udp_losses": udp_losses()}) + "\n")
    out.close()
    for p in ports:
        p.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
