"""A deterministic daemon session on python-can ``virtual`` buses, in one process: every frame the
daemon sends, as text. tests/test_daemon_frames.py compares it with the transcript that the daemon
of an earlier commit produced for the same session (tests/data/daemon_frames_*.txt.gz), so a
change of the daemon's structure cannot change a byte on the bus.

The nodes are scripted, not a plant: after each SYNC every drive, cuff sensor and IMU answers with
a smooth trajectory of the cycle number (E2E protected), each drive reports "enabled" while its
last command enabled it; the panel sends its heartbeat every 10 ms and presses enable, e-stop,
reset, enable, disable at fixed cycles; one drive reports a fault for a few cycles, and one
feedback frame arrives with a broken CRC. Run as a script (``python tests/frame_pin.py LAYOUT
OUT``) with ``PYTHONPATH`` at the code to pin: it supports the daemon before and after
``Daemon.step`` existed.
"""

from __future__ import annotations

import gzip
import math
import sys
import time
import tomllib
import uuid
from pathlib import Path
from typing import Any

import can

CYCLES = 720
PRESSES = {40: "Enable", 200: "EStop", 230: "EStop-release", 260: "Reset", 300: "Enable", 520: "Reset",
           560: "Enable", 650: "Disable"}
DRIVE_FAULT = range(450, 455)  # cycles in which drive 2 reports Status = fault
BAD_CRC_CYCLE = 150
CONFIGS = {"fd": "exo7-bench-fd.toml", "classic": "exo7-classic.toml"}
POSTURE = (0.1, -0.2, 0.4, 0.1, -0.2, 0.4, 0.1)  # rad, inside every exo7 joint's range


def _config(root: Path, layout: str, recording: Path | None = None) -> Any:
    from exo_rt.loop.config import parse_config

    cfg_dir = root / "exo_rt" / "data" / "configs"
    doc = tomllib.loads((cfg_dir / CONFIGS[layout]).read_text())
    tag = uuid.uuid4().hex[:8]
    for b in doc["bus"]:
        b["interface"] = "virtual"
        b["channel"] = f"pin-{b['name']}-{tag}"
        b.pop("options", None)
    doc.pop("rt", None)
    doc.setdefault("telemetry", {})["enabled"] = False
    doc.setdefault("lifecycle", {})["panel_required"] = True
    doc["lifecycle"]["heartbeat_timeout_cycles"] = 40
    if recording is not None:
        doc["recording"] = {"can_log": str(recording)}
    return parse_config(doc, cfg_dir)


class Nodes:
    """The scripted nodes: answer SYNC k with cycle k's feedback, press the panel's buttons."""

    def __init__(self, cfg: Any, db_messages: dict[str, Any], joints: tuple[str, ...],
                 presses: dict[int, str] | None = None) -> None:
        from exo_rt.can.codec import Codec, Policy
        from exo_rt.can.e2e import E2EProfile, E2EProtector

        self.buses = {e.bus.name: can.Bus(interface="virtual", channel=e.bus.channel, fd=e.bus.fd)
                      for e in cfg.buses}
        self.dbc_bus = {e.bus.name: e.dbc_bus for e in cfg.buses}
        self.joints = joints
        self.period_ms = 1000.0 / cfg.loop.rate_hz
        self.dt = self.period_ms / 1000.0
        self.tx: list[tuple[str, Any, Any, Any, int]] = []  # (name, codec, protector, msg, every)
        for name, m in db_messages.items():
            if name.startswith(("DriveFb_", "Cuff", "Motion", "Panel")):
                codec = Codec(m, default_policy=Policy.CLAMP)
                every = max(1, round((m.cycle_time or self.period_ms) / self.period_ms))
                self.tx.append((name, codec, E2EProtector(E2EProfile.from_codec(codec)), m, every))
        self.cmd = {m.frame_id: (name[len("DriveCmd_"):], Codec(m)) for name, m in db_messages.items()
                    if name.startswith("DriveCmd_")}
        self.enabled = {j: False for j in joints}
        self.lines: list[str] = []
        self.buttons = {"Enable": 0.0, "Disable": 0.0, "Reset": 0.0, "EStop": 0.0}
        self.presses = PRESSES if presses is None else presses
        self._press_left = 0

    def _bus_for(self, m: Any) -> list[str]:
        attr = (m.dbc.attributes if m.dbc else {}).get("Bus")
        carried = attr.value if attr is not None else "both"
        return [n for n, d in self.dbc_bus.items() if d is None or carried in ("both", d)]

    def drain(self, k: int) -> None:
        """Record what the daemon sent since the last call (its frames of cycle k - 1 and SYNC k)."""
        for name, bus in self.buses.items():
            while (msg := bus.recv(0.0)) is not None:
                self.lines.append(f"{k} {name} {msg.arbitration_id:03x} {bytes(msg.data).hex()}")
                c = self.cmd.get(msg.arbitration_id)
                if c is not None:
                    vals = c[1].decode(bytes(msg.data))
                    self.enabled[c[0]] = vals["Enable"] > 0.5 and vals["Mode"] > 0.5

    def _joint(self, name: str, tail: str) -> int:
        for cand in (tail, name.partition("_")[2]):
            if cand in self.joints:
                return self.joints.index(cand)
        return sum(map(ord, tail or name)) % len(self.joints)  # a cuff link: a phase of its own

    def _values(self, name: str, codec: Any, k: int) -> list[float]:
        t = k * self.dt
        vals = [0.0] * len(codec.names)
        w = 2 * math.pi * 0.5
        for i, sig in enumerate(codec.names):
            head, _, tail = sig.partition("_")
            j = self._joint(name, tail if head != sig else "")
            ph, q_mid = 0.7 * j, POSTURE[j]
            if sig == "Position" or head == "Angle":
                vals[i] = q_mid + 0.2 * math.sin(w * t + ph) + (0.01 if head == "Angle" else 0.0)
            elif sig == "Velocity" or head == "Rate":
                vals[i] = 0.2 * w * math.cos(w * t + ph)
            elif head == "Accel":
                vals[i] = -0.2 * w * w * math.sin(w * t + ph)
            elif head == "Moment":
                vals[i] = 4.0 * math.sin(w * t + 2 * ph)
            elif sig == "Status":
                jn = name[len("DriveFb_"):]
                vals[i] = 4.0 if (k in DRIVE_FAULT and jn == self.joints[2]) else (3.0 if self.enabled[jn] else 1.0)
            elif sig in self.buttons:
                vals[i] = self.buttons[sig]
        return vals

    def answer(self, k: int) -> None:
        """Cycle k's feedback (panel included), after the daemon's SYNC k."""
        press = self.presses.get(k)
        if press == "EStop":
            self.buttons["EStop"] = 1.0
        elif press == "EStop-release":
            self.buttons["EStop"] = 0.0
        elif press is not None:
            self.buttons[press] = 1.0
            self._press_left = 30  # three panel frames at 10 ms
        for name, codec, prot, m, every in self.tx:
            if k % every:
                continue
            data = prot.protect(codec.encode_seq(self._values(name, codec, k)))
            if k == BAD_CRC_CYCLE and name.startswith("DriveFb_"):
                data = data[:-1] + bytes([data[-1] ^ 0x5A])
            for b in self._bus_for(m):
                self.buses[b].send(can.Message(arbitration_id=m.frame_id, is_extended_id=False, data=data, is_fd=codec.is_fd,
                                               bitrate_switch=codec.is_fd))
        if self._press_left:
            self._press_left -= 1
            if self._press_left == 0:
                for b in ("Enable", "Disable", "Reset"):
                    self.buttons[b] = 0.0

    def close(self) -> None:
        for b in self.buses.values():
            b.shutdown()


def run(root: Path, layout: str, recording: Path | None = None, cfg: Any = None,
        late: frozenset[int] = frozenset(), tap: Path | None = None, stats: dict | None = None) -> list[str]:
    """``late``: cycles whose feedback comes after the daemon's collection (it takes it in at
    the next cycle's start, as late answers); ``tap``: a separate recorder's log of every bus
    (``<stem>-<bus><suffix>``, frames in bus order, all marked received); ``stats``: filled with
    the daemon's --stats-json document (tests/test_replay_ids.py)."""
    from exo_rt.loop.daemon import Daemon

    cfg = cfg if cfg is not None else _config(root, layout, recording)
    d = Daemon(cfg)
    new = hasattr(d, "step")
    hw = d.hw
    messages = {}
    from exo_rt.can.dbcload import load_dbc
    for p in getattr(cfg, "dbc_paths", ()):
        for m in load_dbc(p).messages:
            messages.setdefault(m.name, m)
    nodes = Nodes(cfg, messages, tuple(d.robot.joint_names))
    taps = []
    if tap is not None:
        from exo_rt.can.recording import CanRecorder

        for e in cfg.buses:
            bus = can.Bus(interface="virtual", channel=e.bus.channel)
            rec = CanRecorder(tap.with_name(f"{tap.stem}-{e.bus.name}{tap.suffix}"), channel=e.bus.name)
            taps.append((can.Notifier(bus, [lambda m, r=rec: r.put(m, is_rx=True)]), bus, rec))
    if new:
        inner = hw

        class Scripted:
            def __getattr__(self, name: str) -> Any:
                return getattr(inner, name)

            def read(self, k: int, deadline_ns: int) -> Any:
                inner.start_cycle(k)
                nodes.drain(k)
                if k in late:
                    meas = inner.collect(k, time.monotonic_ns())
                    nodes.answer(k)
                    return meas
                nodes.answer(k)
                return inner.collect(k, time.monotonic_ns())

        d.hw = Scripted()
        d.open()
    else:
        from exo_rt.loop.systemd import Notifier

        d._open_telemetry()
        hw.open()
        notifier = Notifier()
    try:
        for k in range(CYCLES):
            if new:
                d.step(k, time.monotonic_ns())
            else:
                hw.write_sync(k)
                nodes.drain(k)
                nodes.answer(k)
                meas = hw.collect(k, time.monotonic_ns())
                act = d._cycle(k, meas)
                if act.transition is not None:
                    d._on_transition(k, act, notifier, d.telemetry)
                if k % hw.state_every == 0:
                    hw.write_state(int(act.state), d.lifecycle.fault.bus_code, 0x7F if act.drive_enable else 0)
        nodes.drain(CYCLES)
        if stats is not None:
            stats.update(d.stats_json())
    finally:
        (d.close() if new else hw.close())
        nodes.close()
        for notifier, bus, rec in taps:
            notifier.stop()
            bus.shutdown()
            rec.close()
    trans = d.stats.transitions if new else d.transitions
    return nodes.lines + [f"transition {k} {a} {b} {r}" for k, a, b, r in trans]


if __name__ == "__main__":
    lines = run(Path(sys.path[0]).parent if len(sys.argv) < 4 else Path(sys.argv[3]), sys.argv[1])
    with gzip.open(sys.argv[2], "wt") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"{len(lines)} lines; transitions: {[ln for ln in lines if ln.startswith('transition')]}")
