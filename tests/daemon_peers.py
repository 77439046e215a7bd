"""Test peer for the daemon tests: operator panel + independent command listener, one process.

Run inside a private namespace only (``NetnsSession``): ``python tests/daemon_peers.py CONFIG
--commands FILE --out FILE``. It opens the daemon config's buses and

* sends the Panel frame every 10 ms (its heartbeat, E2E protected) on the bus carrying it; a line
  appended to ``--commands`` ("enable", "disable", "reset", "estop", "release") presses that
  button for three panel frames, 30 ms (estop/release set the level);
* decodes EVERY DriveCmd/SYNC/CtrlState frame it sees, independently of the daemon: E2E check,
  and whether |Setpoint| exceeds the actuator's limit. It writes JSON lines to ``--out`` (one per
  command frame: monotonic ns, last SYNC cycle, joint, mode, enable, setpoint, e2e status) and a
  final summary line at SIGTERM/SIGINT. Record times are the kernel's receive stamps (monotonic
  clock): under load this peer may lag the bus by seconds, and its processing time would misdate
  the frames.
"""

from __future__ import annotations

import argparse
import json
import re
import select
import signal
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


PLANT_BENCH = Path(__file__).resolve().parents[1] / "configs" / "plant-bench.toml"


def bench_plant_toml(watchdog_ms: float | None = None, free_run_after_periods: float | None = None,
                     decimation: int | None = None) -> str:
    """The two-bus bench emulator (configs/plant-bench.toml, start = "on_enable") as TOML text,
    with the keys the daemon tests change; tests/test_daemon_bench.py and tests/test_replay.py
    write it into their temporary folders."""
    text = PLANT_BENCH.read_text()
    for key, value in (("watchdog_ms", watchdog_ms), ("free_run_after_periods", free_run_after_periods),
                       ("decimation", decimation)):
        if value is None:
            continue
        text, n = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value}", text)
        if n != 1:
            raise ValueError(f"{PLANT_BENCH}: expected one '{key} = ' line, found {n}")
    return text


def rx_ns(msg: can.Message, off: int) -> int:
    """The frame's receive time on the monotonic clock (``off`` = monotonic - realtime, ns)."""
    return int(msg.timestamp * 1e9) + off if msg.timestamp else time.monotonic_ns()


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("--commands", required=True)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    cfg = load_config(a.config)
    robot = load_exo7()
    limit = {act.joint: act.limit for act in robot.actuators}
    msgs = {m.name: m for p in cfg.dbc_paths for m in load_dbc(p).messages}
    ports = [open_bus(e.bus) for e in cfg.buses]
    panel_port = next(p for p, e in zip(ports, cfg.buses) if e.dbc_bus in (None, "left"))
    panel = Codec(msgs["Panel"])
    prot = E2EProtector(E2EProfile.from_codec(panel))
    watched = {m.frame_id: Codec(m) for n, m in msgs.items()
               if n.startswith("DriveCmd_") or n in ("SYNC", "CtrlState")}
    for p in ports:
        p.accept_only(watched)  # the drives' feedback is not ours to check: keep it in the kernel
    checker = E2EChecker([E2EProfile.from_codec(c) for c in watched.values()], 1000)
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
                    continue
                st = checker.check(msg.arbitration_id, msg.data, max(last_sync[pi], 0))
                try:
                    v = codec.decode(msg.data)
                except Exception as exc:  # a frame the daemon sent that does not decode is a failure
                    out.write(json.dumps({"undecodable": codec.name, "error": str(exc)}) + "\n")
                    continue
                if codec.name == "SYNC":
                    last_sync[pi] = int(v["Cycle"])
                    continue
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
                out.write(json.dumps({"t": rx_ns(msg, off), "sync": last_sync[pi], "j": joint,
                                      "mode": int(v["Mode"]), "en": int(v["Enable"]),
                                      "u": v["Setpoint"], "e2e": st.name}) + "\n")

    print("READY", flush=True)
    fds = [p.bus.fileno() for p in ports]
    pressed: list[str] = []
    while not stop:
        now = time.monotonic()
        line = cmd_file.readline()
        if line.strip():
            word = line.strip()
            pressed.append(word)
            next_panel = now  # the frame carrying the press goes out now, not up to 10 ms later
            if word in ("enable", "disable", "reset"):
                buttons[word.capitalize()] = 1
                held = 3  # panel frames that carry the press (a stall must not swallow it)
            elif word == "estop":
                buttons["EStop"] = 1
            elif word == "release":
                buttons["EStop"] = 0
        if held == 0:
            buttons.update(Enable=0, Disable=0, Reset=0)
            held = -1
        if now >= next_flush:  # tests read the file while we run: at most 0.1 s behind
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
                          "bad_e2e": bad_e2e}) + "\n")
    out.close()
    for p in ports:
        p.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
