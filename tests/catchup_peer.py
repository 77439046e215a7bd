"""The free emulator stalled once while a controller thread keeps its cycle: run as ``python
tests/catchup_peer.py OUT.json`` inside a private namespace only (``NetnsSession``; tests/
test_emulator_catchup.py). Once on ``exo_mcast`` (descriptor ports: the emulator reads frames in
their arrival order around each deadline) and once on ``virtual`` (no descriptor: frames wait for
the emulator's next receive), each a real emulator in a thread and a real controller bus.

The controller sends, every period on its own absolute clock, SYNC then a command to each drive
whose setpoint is the cycle number / 10 (the signal's resolution; enable on), and records its SYNCs' send times and every
DriveFb_knee_l answer it receives (monotonic receive time, payload past CRC / counter / status). The emulator's ``on_step``
hook sleeps once for STALL_S; the truth gives each step's wall time and applied output.
"""

from __future__ import annotations

import json
import sys
import threading
import time
import uuid
from pathlib import Path

import can

from exo_rt.can.bus import BusConfig, open_bus
from exo_rt.can.codec import Codec
from exo_rt.can.dbcload import reference_dbc
from exo_rt.can.e2e import E2EProfile, E2EProtector
from plant_emulator.config import parse_config
from plant_emulator.runner import build_emulator

JOINTS = ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r")
DT = 0.004
STALL_AT, STALL_S, CYCLES = 40, 0.030, 90


def run(interface: str, tmp: Path) -> dict:
    channel = "239.74.163.9" if interface == "exo_mcast" else f"cu-{uuid.uuid4().hex}"
    bus = {"name": "bench", "interface": interface, "channel": channel, "fd": True}
    cfg = parse_config({"emulator": {"dbc": "fd", "clock": "free", "dt_ms": DT * 1e3, "free_run_after_periods": 1000},
                        "drives": {"watchdog_ms": 250.0}, "bus": [bus], "truth": {"path": str(tmp / f"truth-{interface}.npz")}}, "catchup.toml", tmp)
    peer = open_bus(BusConfig(name="ctl", interface=interface, channel=channel, fd=True))
    emu = build_emulator(cfg)
    db = reference_dbc("fd")
    sync = Codec(db.get_message_by_name("SYNC"))
    sync_p = E2EProtector(E2EProfile.from_codec(sync))
    cmds = [Codec(db.get_message_by_name(f"DriveCmd_{j}")) for j in JOINTS]
    cmd_p = [E2EProtector(E2EProfile.from_codec(c)) for c in cmds]
    fb_id = db.get_message_by_name("DriveFb_knee_l").frame_id
    stall: list[float] = []

    def on_step() -> None:
        if emu.k == STALL_AT and not stall:
            stall.append(time.monotonic())
            time.sleep(STALL_S)
            stall.append(time.monotonic())

    th = threading.Thread(target=emu.run, args=(on_step,), daemon=True)
    th.start()
    answers: list[tuple[float, str]] = []  # (receive time, payload)
    syncs: list[float] = []  # send times
    try:
        t0 = time.monotonic() + 0.1
        for i in range(CYCLES):
            while (wait := t0 + i * DT - time.monotonic()) > 0:
                m = peer.recv(wait)
                if m is not None and m.arbitration_id == fb_id:
                    answers.append((time.monotonic(), bytes(m.data[3:]).hex()))
            syncs.append(time.monotonic())
            peer.send(can.Message(arbitration_id=sync.frame_id, is_extended_id=False, is_fd=True,
                                  data=sync_p.protect(sync.encode({"E2E_CRC": 0, "Cycle": i % 65536}))))
            for c, p in zip(cmds, cmd_p):
                peer.send(can.Message(arbitration_id=c.frame_id, is_extended_id=False, is_fd=True, data=p.protect(
                    c.encode({"E2E_CRC": 0, "E2E_Counter": 0, "Mode": 1, "Enable": 1, "Setpoint": i / 10}))))
    finally:
        emu.stop_requested = True
        th.join(timeout=10)
        peer.shutdown()
        for p in emu.ports:
            p.shutdown()
    tr = emu.truth.arrays()
    return {"stall": stall, "answers": answers, "syncs": syncs, "wall": tr["wall"].tolist(), "u_knee_l": tr["u_applied"][:, 2].tolist(),
            "stats": {k: v for k, v in emu.stats.__dict__.items() if isinstance(v, (int, float))}}


def main() -> int:
    out = Path(sys.argv[1])
    res = {iface: run(iface, out.parent) for iface in ("exo_mcast", "virtual")}
    out.write_text(json.dumps(res))
    print("DONE", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
