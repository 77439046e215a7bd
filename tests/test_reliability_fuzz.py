"""Reliability: the daemon under random bus input (issue 7 item 3), real processes, one namespace.

Daemon (``exo-rt run``, lockstep bench config) + emulator (``exo-plant``) + panel/listener peer
(tests/daemon_peers.py) as in tests/test_daemon_bench.py, plus an injector: this file run as a
script (``python tests/test_reliability_fuzz.py inject CONFIG --phase ...``) inside the same
namespace, a separate process with its own sockets on both bench buses.

Phases
  mixed    100,000 frames while the daemon is RUNNING: random 11-bit ids (never the daemon's own
           transmit ids SYNC/CtrlState/DriveCmd_*: a second sender of those would be read by the
           independent listener as the daemon's commands), random legal CAN FD lengths and
           payloads, non-bus-off error frames, 29-bit ids, illegal lengths (> 8 classic, > 64 FD),
           and the daemon's feedback ids with a wrong length or a wrong CRC, at most
           ``KNOWN_PER_100`` per node per 100 SYNCs the injector saw (the daemon faults at more
           than 10 E2E errors per node in 100 executed cycles: this phase must not fault).
           Paced (STACK.md: an unpaced burst loses 40-50 % on udp_multicast).
  safety   the safety-relevant feedback ids (drives, cuffs, IMUs, panel) flooded with random
           payloads, half of them with a forged valid CRC: the daemon must fault into the safe
           state, never crash, never command outside the limits.
  busoff / restarted   one error frame of class 0x40 (bus-off) / 0x100 (restarted).

Accounting (from --stats-json; ``rx_accounting`` is a one-line addition to
exo_rt/loop/hardware.py ``cycle_report``): per bus, frames that reached the daemon's Python =
received + error frames + receive failures, and received = E2E-classified frames of the bus's
nodes (ok + skipped + repeated + stale + corrupted) + unknown ids; the daemon keeps no counter of
its own for unknown ids that pass the kernel filter (29-bit ids, fail-open), nor one that tells a
wrong length from a wrong CRC (both CORRUPTED), so those come from the injector's own counts.
The daemon starts with the emulator's drives silent until its kernel filter is attached
(``start_daemon_quiet``): frames queued before that reach its Python whatever their id.

The listener (tests/daemon_peers.py) must have decoded every command the daemon sent
(``check_commands`` with the daemon's stats), so its records are the full command stream.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

KNOWN_PER_100 = 3  # injected feedback-id frames per node per block of 100 SYNCs: at most 6 in
# any 100 executed cycles (daemon threshold: > 10); a cumulative budget faulted (credit burst)
MIXED_FRAMES = 100_000
MIXED_RATE = 6000.0  # frames/s, sent 12 every 2 ms (3000/s took 33 s of the suite)
ILLEGAL_FD = (65, 66, 70, 80)
ILLEGAL_CLASSIC = (9, 10, 12, 15)
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


# ---- the injector (runs inside the namespace) ---------------------------------------------------

def _tables(cfg_path: str) -> dict[str, Any]:
    from exo_rt.can.codec import Codec
    from exo_rt.can.dbcload import load_dbc
    from exo_rt.loop.config import load_config

    cfg = load_config(cfg_path)
    msgs: dict[str, Any] = {}
    for p in cfg.dbc_paths:
        for m in load_dbc(p).messages:
            msgs.setdefault(m.name, m)
    buses = [e.dbc_bus for e in cfg.buses]
    tx = {m.frame_id for n, m in msgs.items() if n.startswith("DriveCmd_") or n in ("SYNC", "CtrlState")}
    known: dict[int, Any] = {}  # the daemon's feedback ids -> codec
    bus_of: dict[int, int] = {}
    for n, m in msgs.items():
        if n.startswith(("DriveFb_", "Cuff", "Motion")) or n == "Panel":
            known[m.frame_id] = Codec(m)
            attr = m.dbc.attributes.get("Bus").value if m.dbc and m.dbc.attributes.get("Bus") else "left"
            bus_of[m.frame_id] = buses.index(attr) if attr in buses else 0
    return {"cfg": cfg, "msgs": msgs, "tx": tx, "known": known, "bus_of": bus_of}


def _inject(a: argparse.Namespace) -> int:
    import can
    import numpy as np

    from exo_rt.can.bus import open_bus
    from exo_rt.can.e2e import E2EProfile

    tb = _tables(a.config)
    cfg, known, bus_of = tb["cfg"], tb["known"], tb["bus_of"]
    profiles = {fid: E2EProfile.from_codec(c) for fid, c in known.items()}
    ports = [open_bus(e.bus) for e in cfg.buses]
    sync_id = tb["msgs"]["SYNC"].frame_id
    for p in ports:
        p.accept_only([sync_id])  # SYNCs paced by the daemon's executed cycles
    rng = np.random.default_rng(a.seed)
    unknown11 = np.array([i for i in range(0x800) if i not in known and i not in tb["tx"]])
    known_ids = sorted(known)
    syncs = [0] * len(ports)
    used = {fid >> 5: 0 for fid in known}
    counts = [{k: 0 for k in ("unknown11", "ext29", "error", "illegal_len_known", "illegal_len_other",
                              "known_bad_crc", "known_wrong_len", "forged_valid", "send_failed")}
              for _ in ports]
    per_node: dict[int, int] = {n: 0 for n in used}
    print("READY", flush=True)

    def send(pi: int, msg: can.Message, kind: str) -> None:
        if ports[pi].send(msg):
            counts[pi][kind] += 1
        else:
            counts[pi]["send_failed"] += 1

    def drain() -> None:
        for pi, p in enumerate(ports):
            syncs[pi] += len(p.drain(4096))

    def known_frame(fid: int, forge: bool) -> tuple[can.Message, str]:
        prof = profiles[fid]
        n = prof.length
        if not forge and rng.random() < 0.5:  # a legal CAN FD length that is not this frame's
            n = int(rng.choice([x for x in FD_LENGTHS if x != prof.length]))
            data = bytearray(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
            kind = "known_wrong_len"
        else:
            data = bytearray(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
            crc = prof.compute_crc(data)
            good = crc
            if forge:
                prof.crc.set(data, good)
                kind = "forged_valid"
            else:
                prof.crc.set(data, (good ^ int(rng.integers(1, 256))) & 0xFF)  # never the right CRC
                kind = "known_bad_crc"
        return can.Message(arbitration_id=fid, is_extended_id=False, data=bytes(data), is_fd=True,
                           bitrate_switch=True), kind

    plan = _plan(a, rng, len(ports), known_ids, bus_of, unknown11) if a.phase == "mixed" else []
    take_rt(a.rt_priority)
    t0 = time.monotonic()
    sent = 0
    tick = 0
    per_tick = max(1, int(round(a.rate * 0.002)))
    if a.phase in ("busoff", "restarted"):
        cls = 0x040 if a.phase == "busoff" else 0x100
        send(0, can.Message(arbitration_id=cls, is_error_frame=True, is_extended_id=False,
                            data=bytes(8)), "error")
        sent = 1
    while sent < a.frames and a.phase in ("mixed", "safety"):
        deadline = t0 + tick * 0.002
        tick += 1
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        drain()
        for _ in range(per_tick):
            if sent >= a.frames:
                break
            if a.phase == "safety":
                sent += 1
                fid = int(rng.choice(known_ids))
                msg, kind = known_frame(fid, forge=rng.random() < 0.5)
                per_node[fid >> 5] += 1
                send(bus_of[fid], msg, kind)
                continue
            pi, msg, kind = plan[sent]
            sent += 1
            if kind == "known":  # the daemon's own feedback ids, E2E-invalid, within the budget
                fid = msg
                node = fid >> 5
                block = syncs[bus_of[fid]] // 100  # a budget per block, no credit carried over
                if used[node] // 1000 != block:
                    used[node] = block * 1000
                if used[node] % 1000 < KNOWN_PER_100:
                    used[node] += 1
                    per_node[node] += 1
                    msg, kind = known_frame(fid, forge=False)
                    send(bus_of[fid], msg, kind)
                    continue
                msg, kind = can.Message(arbitration_id=int(unknown11[fid % len(unknown11)]),
                                        is_extended_id=False, is_fd=True, data=bytes(8)), "unknown11"
            send(pi, msg, kind)
        if tick % 2500 == 0:
            print(f"sent {sent} in {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)
    time.sleep(0.2)
    drain()
    out = {"phase": a.phase, "sent": sent, "elapsed_s": time.monotonic() - t0, "per_bus": counts,
           "per_node_known": {str(k): v for k, v in per_node.items()}, "syncs_seen": syncs}
    Path(a.out).write_text(json.dumps(out))
    print("DONE " + json.dumps(out), flush=True)
    for p in ports:
        p.shutdown()
    return 0


def _plan(a: argparse.Namespace, rng: Any, n_ports: int, known_ids: list[int], bus_of: dict,
          unknown11: Any) -> list[tuple[int, Any, str]]:
    """The mixed phase's frames, built before READY so that sending is cheap (and paced)."""
    import can
    import numpy as np

    out: list[tuple[int, Any, str]] = []
    r = rng.random(a.frames)
    pis = rng.integers(0, n_ports, a.frames)
    lens = rng.choice(np.array(FD_LENGTHS), a.frames)
    payload = rng.integers(0, 256, (a.frames, 80), dtype=np.uint8)
    for i in range(a.frames):
        pi = int(pis[i])
        ri = r[i]
        if ri < 0.03:  # error frames of every class but bus-off
            cls = int(payload[i, 0]) << 1 | int(payload[i, 1] & 1)
            cls = (cls & ~0x040) or 0x004
            out.append((pi, can.Message(arbitration_id=cls, is_error_frame=True, is_extended_id=False,
                                        data=bytes(8)), "error"))
        elif ri < 0.05:  # 29-bit ids: the kernel filter lets them through (fail-open)
            fid = 0x10000 + int.from_bytes(payload[i, :4].tobytes(), "little") % (0x20000000 - 0x10000)
            out.append((pi, can.Message(arbitration_id=fid, is_extended_id=True, is_fd=True,
                                        data=payload[i, 4:4 + int(lens[i])].tobytes()), "ext29"))
        elif ri < 0.07:  # lengths no CAN controller can carry
            fd = bool(payload[i, 0] & 1)
            n = (ILLEGAL_FD if fd else ILLEGAL_CLASSIC)[int(payload[i, 1]) % 4]
            if payload[i, 2] & 1:
                fid = known_ids[int(payload[i, 3]) % len(known_ids)]
                kind, pi = "illegal_len_known", bus_of[fid]
            else:
                fid, kind = int(unknown11[int(payload[i, 3]) * 7 % len(unknown11)]), "illegal_len_other"
            out.append((pi, can.Message(arbitration_id=fid, is_extended_id=False, is_fd=fd,
                                        data=bytes(payload[i, :n].tobytes()) + bytes(max(0, n - 80))), kind))
        elif ri < 0.12:
            out.append((pi, known_ids[int(payload[i, 0]) % len(known_ids)], "known"))
        else:
            fid = int(unknown11[int.from_bytes(payload[i, :2].tobytes(), "little") % len(unknown11)])
            n = int(lens[i])
            fd = n > 8 or bool(payload[i, 2] & 1)
            out.append((pi, can.Message(arbitration_id=fid, is_extended_id=False, is_fd=fd,
                                        bitrate_switch=fd, data=payload[i, 3:3 + n].tobytes()),
                        "unknown11"))
    return out


def _posture(a: argparse.Namespace) -> int:
    """One DriveFb frame with a valid counter and CRC that reports ``--position`` for ``--joint``
    (an encoder reading beyond the joint limit), sent right after the drive's own frame."""
    import can

    from exo_rt.can.bus import open_bus
    from exo_rt.can.e2e import E2EProfile, E2EProtector

    tb = _tables(a.config)
    msgs = tb["msgs"]
    fb = msgs[f"DriveFb_{a.joint}"]
    codec = tb["known"][fb.frame_id]
    prof = E2EProfile.from_codec(codec)
    pi = tb["bus_of"][fb.frame_id]
    port = open_bus(tb["cfg"].buses[pi].bus)
    sync_id = msgs["SYNC"].frame_id
    port.accept_only([sync_id, fb.frame_id])
    take_rt(a.rt_priority)
    print("READY", flush=True)
    last_sync = -1
    sync_codec = type(codec)(msgs["SYNC"])
    end = time.monotonic() + 10.0
    out: dict[str, Any] = {"sent": False, "attempts": []}
    real: dict[str, Any] | None = None
    # Right after each of the drive's own frames (counter c), ours with c + 1: the daemon uses
    # ours and then takes the drive's next frame (c + 1) as a REPEATED counter, so the posture
    # stands in that cycle's measurement. On 2 busy cores ours can still lose a race (land before
    # the drive's frame c), so 5 in a row; the first affected cycle is the first attempt's.
    while time.monotonic() < end and len(out["attempts"]) < 5:
        first = port.recv(0.1)
        if first is None:
            continue
        # the newest of the drive's frames queued: one forged from an older one (this process was
        # descheduled meanwhile) carries a counter the drive has sent already, and is dropped
        msg, msg_sync = None, -1
        for m in [first, *port.drain(4096)]:
            if m.arbitration_id == sync_id:
                last_sync = int(sync_codec.decode(m.data)["Cycle"])
            elif (len(m.data) == prof.length and last_sync >= 0 and prof.crc.get(m.data) == prof.compute_crc(m.data)
                  and not any(x["counter"] == prof.counter.get(m.data) for x in out["attempts"])):
                msg, msg_sync = m, last_sync  # (not our own frame, looped back)
        if msg is None:
            continue
        c = prof.counter.get(msg.data)
        try:
            vals = codec.decode(msg.data)
            vals["Position"] = a.position
            data = E2EProtector(prof, first_counter=c + 1).protect(codec.encode(vals))
        except Exception:  # not a frame this drive would send: skip it
            continue
        ok = port.send(can.Message(arbitration_id=fb.frame_id, is_extended_id=False, data=data,
                                   is_fd=True, bitrate_switch=True))
        out["sent"] = out["sent"] or ok
        # its SYNC label: SYNCs queued after the drive's frame belong to later cycles
        out["attempts"].append({"sync": msg_sync, "counter": (c + 1) & prof.counter.mask, "ok": ok})
        out.setdefault("sync_first", msg_sync + 1)  # the next cycle is the first that can use it
        out["status"] = vals.get("Status")
    Path(a.out).write_text(json.dumps(out))
    print("DONE " + json.dumps(out), flush=True)
    port.shutdown()
    return 0


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=["inject", "posture"])
    ap.add_argument("config")
    ap.add_argument("--phase", default="mixed", choices=["mixed", "safety", "busoff", "restarted"])
    ap.add_argument("--frames", type=int, default=MIXED_FRAMES)
    ap.add_argument("--rate", type=float, default=MIXED_RATE)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--joint", default="knee_l")
    ap.add_argument("--position", type=float, default=2.5)
    ap.add_argument("--out", required=True)
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="SCHED_FIFO priority taken once set up (0: keep the inherited policy)")
    a = ap.parse_args(argv)
    return _inject(a) if a.role == "inject" else _posture(a)


def take_rt(prio: int) -> None:
    """SCHED_FIFO ``prio`` for this process from now on (after its imports and set-up)."""
    if prio:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except OSError as exc:
            print(f"rt priority {prio} not applied: {exc}", file=sys.stderr, flush=True)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))


# ---- the tests ----------------------------------------------------------------------------------

from test_daemon_bench import (DAEMON_CFG, ROOT, Bench, JsonlTail, _rt_prefix, _wait_log,  # noqa: E402
                               daemon_config, plant_config)

pytestmark = [pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(400)]
HERE = Path(__file__).resolve()


# Every process a test starts here starts up (imports, set-up) at SCHED_FIFO STARTUP_PRIO: below
# the bench, whose running processes it must not take a core from for the second or two of a
# Python start-up (the restarted emulator did, at 20), and above SCHED_OTHER, which gets only
# the 5 % real-time throttling leaves when the bench's real-time tasks fill both cores (seen:
# 14 s to start an injector with another bench running). Once set up each takes its own
# priority. The listener is the observer: above the daemon's [rt] priority (20) and the
# emulator's, so that neither they nor another bench at SCHED_FIFO on the same 2 cores starve it
# (seen at priority 10: 2 s behind the bus, its buffer overflowed, > 100 cycles of commands never
# checked, presses and panel heartbeats late).
STARTUP_PRIO = 5
PLANT_PRIO = 20
LISTENER_PRIO = 30
# the injectors: above the bench too, so that the mixed phase keeps its pace (seen at 5 under
# load: 52 s for its 33 s of frames) and a forged posture frame follows the drive frame it
# answers before the drive's next one (seen at 5 under load: none of a run's 15 took effect)
INJECTOR_PRIO = 25


def injector_rt() -> list[str]:
    return ["--rt-priority", str(INJECTOR_PRIO)] if _rt_prefix() else []


def set_rt(pid: int, prio: int) -> bool:
    """SCHED_FIFO ``prio`` for every thread of ``pid`` (threads made later inherit it); False
    where this machine does not allow it (then as _rt_prefix: the default policy)."""
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(prio))
    except (PermissionError, FileNotFoundError, ProcessLookupError, OSError):
        return False
    return True


def start_daemon(b: Bench, cfg: Path, name: str) -> tuple[Any, Path]:
    """Bench.start_daemon with the start-up at STARTUP_PRIO; the daemon takes its [rt] priority
    itself. The listener's records of this daemon start at ``b.t_start``."""
    stats = b.tmp / f"{name}.json"
    b.t_start = time.monotonic_ns()
    d = b.ns.spawn([*_rt_prefix(STARTUP_PRIO), sys.executable, "-m", "exo_rt.cli", "run", "--config", str(cfg),
                    "--stats-json", str(stats)], name=name, cwd=str(ROOT))
    return d, stats


def spawn_plant(ns: Any, tmp: Path, sock: Path, name: str = "plant") -> Any:
    """The bench emulator, at real-time priority once READY and its control socket answers."""
    from plant_emulator.faults.control import send_control

    plant = ns.spawn([*_rt_prefix(STARTUP_PRIO), sys.executable, "-m", "plant_emulator.cli", "--config",
                      str(plant_config(tmp)), "--control", str(sock)], name=name, cwd=str(ROOT))
    plant.wait_for_output("READY", timeout=60)
    deadline = time.monotonic() + 10  # the control socket is bound after READY is printed
    while True:
        try:
            if send_control(sock, {"cmd": "status"})["ok"]:
                break
        except Exception:
            assert time.monotonic() < deadline and plant.poll() is None, plant.errors()[-2000:]
            time.sleep(0.05)
    set_rt(plant.pid, PLANT_PRIO)
    return plant


@pytest.fixture(scope="module")
def rbench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Bench]:
    """Emulator + peer for the module (as tests/test_daemon_bench.py's ``bench``)."""
    from exo_rt.can.netns import NetnsSession

    if shutil.which("unshare") is None:
        pytest.fail("unshare (util-linux) is missing; run scripts/bootstrap")
    tmp = tmp_path_factory.mktemp("rel")
    cmd = tmp / "panel.cmd"
    cmd.write_text("")
    sock, listen, truth = tmp / "plant.sock", tmp / "listen.jsonl", tmp / "truth.npz"
    ns = NetnsSession()
    try:
        plant = spawn_plant(ns, tmp, sock)
        prio = ["--rt-priority", str(LISTENER_PRIO)] if _rt_prefix() else []
        peer = ns.spawn([*_rt_prefix(STARTUP_PRIO), sys.executable, str(ROOT / "tests" / "daemon_peers.py"),
                         str(DAEMON_CFG), "--commands", str(cmd), "--out", str(listen), *prio], name="peer",
                        cwd=str(ROOT))
        peer.wait_for_output("READY", timeout=60)
        yield Bench(ns, tmp, plant, peer, sock, cmd, listen, truth)
    finally:
        stop_all(ns)


def stop_all(ns: Any) -> None:
    for h in getattr(ns, "_children", []):
        try:
            if h.poll() is None:
                os.kill(h.pid, signal.SIGTERM)
                try:
                    h.wait(timeout=15)
                except Exception:
                    h.kill()
        except Exception:
            pass
    ns.close()


def run_injector(b: Bench, cfg: Path, name: str, *args: str, timeout: float = 120) -> dict:
    out = b.tmp / f"{name}.json"
    h = b.ns.spawn([*_rt_prefix(STARTUP_PRIO), sys.executable, str(HERE), "inject", str(cfg), "--out", str(out),
                    *injector_rt(), *args], name=name, cwd=str(ROOT))
    h.wait_for_output("READY", timeout=60)
    assert h.wait(timeout=timeout) == 0, h.errors()[-3000:]
    return json.loads(out.read_text())


def _limits() -> dict[str, float]:
    from exo_rt.model import load_exo7

    return {a.joint: a.limit for a in load_exo7().actuators}


def wait_listener(b: Bench, st: dict, timeout: float = 60.0) -> list[dict]:
    """The listener's records of this daemon, once it decoded the daemon's last cycle on every
    joint and, per joint, as many commands as the daemon executed cycles. It may lag the bus by
    seconds (its file then stops growing for a while: a quiet file is no sign of the end); its
    receive buffer holds far more than that. Returns what it has at the timeout (check_commands
    then names what is missing)."""
    k_end = st["transitions"][-1][0]  # safe_stop -> stopped; commands follow it
    cycles = int(st["timing"]["cycles"])
    cycles -= sum(p["send_failed"] for p in st["bus"]["ports"].values())  # never on the bus
    joints = set(_limits())
    end = time.monotonic() + timeout
    while True:  # the file is parsed incrementally (Bench.records): a poll costs what was added
        recs = b.records(b.t_start)
        n = {j: 0 for j in joints}
        ended: set[str] = set()
        for r in recs:
            if "j" in r:
                n[r["j"]] += 1
                if r["sync"] >= k_end:
                    ended.add(r["j"])
        if (ended >= joints and min(n.values()) >= cycles) or time.monotonic() >= end:
            return recs
        time.sleep(0.1)


def check_commands(recs: list[dict], st: dict | None = None) -> int:
    """Every command frame the independent listener decoded: E2E intact, within the limits; with
    the daemon's stats, also that the listener decoded EVERY command the daemon sent (one per
    joint per executed cycle, the counters consecutive from the first), so no command went
    unchecked however long the listener was starved."""
    lim = _limits()
    cmds = [r for r in recs if "j" in r]
    assert not [r for r in recs if "undecodable" in r]
    bad = [r for r in cmds if not (abs(r["u"]) <= lim[r["j"]] + 1e-9)]
    assert not bad, bad[:5]
    assert all(r["e2e"] in ("OK", "SKIPPED") for r in cmds), [r for r in cmds if r["e2e"] not in ("OK", "SKIPPED")][:5]
    if st is not None:
        cycles = int(st["timing"]["cycles"])
        failed = sum(p["send_failed"] for p in st["bus"]["ports"].values())
        for j in lim:
            mine = [r for r in cmds if r["j"] == j]
            steps = [(b["c"] - a["c"]) & 0xFF for a, b in zip(mine, mine[1:])]
            missed = [(a["sync"], b["sync"], s) for a, b, s in zip(mine, mine[1:], steps) if s != 1]
            first = mine[0]["c"] if mine else None
            assert cycles - failed <= len(mine) <= cycles and first == 0 and (failed or not missed), (
                j, "commands decoded", len(mine), "cycles executed", cycles, "send failures", failed,
                "first counter", first, "counter gaps (sync, sync, step)", missed[:5],
                "udp losses", [r for r in recs if "udp_losses" in r][-1:])
    return len(cmds)


def _report(name: str, **values: Any) -> None:
    print(f"\n[{name}] " + json.dumps(values, default=float))


DRIVES = ("drive_torso", "drive_hip_l", "drive_knee_l", "drive_ankle_l", "drive_hip_r", "drive_knee_r",
          "drive_ankle_r")


def start_daemon_quiet(b: Bench, cfg: Path, name: str) -> tuple[Any, Path]:
    """The daemon started while the drives send nothing, until its kernel filter is attached.

    The daemon joins the bus groups (open_bus) before it attaches its acceptance filter
    (HardwareInterface._build), and a datagram queued in that window reaches its Python whatever
    its id. Between daemons the emulator free-runs and its drives send DriveDiag (no target for
    the daemon) every 100 ms, one per drive: measured, 1 start in 10 received them, 4 on the left
    bus (4 drives) and 3 on the right, counted as unknown ids (the 989 vs 985 seen once).
    "buses open" is logged after the filter is attached."""
    for node in DRIVES:
        b.control({"fault": "silent", "node": node})
    try:
        d, stats_path = start_daemon(b, cfg, name)
        _wait_log(d, "buses open", 60)
    finally:
        b.control({"cmd": "clear"})
    return d, stats_path


def test_mixed_fuzz_keeps_running_and_every_frame_is_accounted_for(rbench: Bench) -> None:
    b = rbench
    cfg = daemon_config(b.tmp, "fuzz-mixed", "proposed")
    # The only fault seen in this phase (1 of 3 runs) was a silent panel (estop) while another
    # bench ran on the same 2 cores and starved the SCHED_FIFO-10 peer for > 1500 SYNCs; the
    # accounting was exact in that run too. The heartbeat is not what this phase tests.
    cfg.write_text(re.sub(r"(?m)^heartbeat_timeout_cycles = .*$", "heartbeat_timeout_cycles = 600",
                          cfg.read_text()))
    d, stats_path = start_daemon_quiet(b, cfg, "fuzz-mixed")
    try:
        b.arm(d)
        time.sleep(0.5)
        inj = run_injector(b, cfg, "inject-mixed", "--phase", "mixed", "--seed", "7")
        time.sleep(0.3)
        assert d.poll() is None, d.errors()[-3000:]
    finally:
        st = b.stop_daemon(d, stats_path)
    trans = st["transitions"]
    k_run = max(k for k, _, new, _ in trans if new == "running")
    after = [t for t in trans if t[0] >= k_run]
    assert after[1][1:] == ["running", "safe_stop", "shutdown"], after  # never faulted
    n_cmds = check_commands(wait_listener(b, st), st)
    bus = st["bus"]
    acc = bus["rx_accounting"]
    nodes = acc["e2e_nodes"]
    tb = _tables(str(cfg))
    names = [e.bus.name for e in tb["cfg"].buses]
    node_bus = {fid >> 5: tb["bus_of"][fid] for fid in tb["known"]}
    report, problems = {}, []
    for pi, name in enumerate(names):
        port = bus["ports"][name]
        mine = [str(n) for n, bi in node_bus.items() if bi == pi]
        cls = {k: sum(nodes[n][k] for n in mine) for k in ("ok", "skipped", "repeated", "stale", "corrupted")}
        classified = sum(cls.values())
        unknown = port["received"] - classified
        sent = inj["per_bus"][pi]
        corrupted_injected = sum(inj["per_node_known"][n] for n in mine)
        report[name] = {"python_frames": port["received"] + port["error_frames"] + acc["recv_failed"][name],
                        "received": port["received"], **cls, "unknown_id": unknown,
                        "recv_failed": acc["recv_failed"][name], "error_frames": port["error_frames"],
                        "injected": sent}
        # every injected feedback-id frame was E2E-rejected (CORRUPTED: wrong length or CRC) ...
        if cls["corrupted"] != corrupted_injected:
            problems.append((name, "corrupted", cls["corrupted"], "injected", corrupted_injected))
        # ... every unknown id that passed the kernel filter (29-bit) is the difference ...
        if unknown != sent["ext29"]:
            problems.append((name, "unknown ids", unknown, "29-bit sent", sent["ext29"]))
        # ... every illegal length of a kernel-accepted id failed in python-can's unpack ...
        if acc["recv_failed"][name] != sent["illegal_len_known"]:
            problems.append((name, "recv_failed", acc["recv_failed"][name], "illegal lengths sent",
                             sent["illegal_len_known"]))
        # ... and every error frame was counted, none of them bus-off
        if port["error_frames"] != sent["error"]:
            problems.append((name, "error frames", port["error_frames"], "sent", sent["error"]))
        if sent["send_failed"]:
            problems.append((name, "injector send failures", sent["send_failed"]))
    assert not problems, (problems, report)  # both buses in the message: a shift shows as +n/-n
    assert inj["sent"] == MIXED_FRAMES
    _report("fuzz mixed", injector_s=round(inj["elapsed_s"], 1), frames=inj["sent"], per_bus=report,
            commands_checked=n_cmds, cycles=st["timing"]["cycles"], overruns=st["timing"]["overruns"],
            gate=st["gate"], e2e_errors=st["e2e_errors"])


# A forged frame with a valid CRC is indistinguishable from its node: a forged Panel frame can
# press Disable (seen: the ramp then ended in fault, the E2E errors arrived during it) or EStop.
ALLOWED_FUZZ_FAULTS = {"fault e2e", "fault sensor_fault", "fault drive_fault", "fault estop",
                       "fault limit", "operator disable"}


def press_and_wait(b: Bench, word: str, cycles: int = 50, timeout: float = 30.0) -> int:
    """Press ``word``, then wait until the listener sent the panel frames carrying it and the
    daemon ran ``cycles`` more cycles (commands received after those frames left): a reaction
    that did not come then is absent, not late. Returns when the press left (monotonic ns)."""
    tail = JsonlTail(b.listen, b.listen.stat().st_size)
    b.press(word)
    end = time.monotonic() + timeout
    while True:
        recs = tail.read()
        i = next((i for i, r in enumerate(recs) if r.get("press") == word), None)
        if i is not None:
            t = recs[i]["t"]
            if len({r["sync"] for r in recs[i + 1:] if "j" in r and r["t"] > t}) >= cycles:
                return t
        assert time.monotonic() < end, (word, "pressed" if i is not None else "never pressed", cycles)
        time.sleep(0.05)


def check_disabled_after_fault(recs: list[dict], trans: list, k_fault: int) -> int:
    """Every command from the cycle after ``k_fault`` (a transition into fault) up to the next
    transition disables the drives; returns how many. To the next transition, not over a fixed
    count of cycle numbers: the daemon skips cycle numbers (lockstep waits, stalls of 40-110 at
    once, its commands' counters consecutive), and 'the next 5 cycle numbers' held no command at
    all after 2 of 64 faults measured (the next one 8 and 25 numbers later)."""
    k_next = next(k for k, *_ in trans if k > k_fault)
    cmds = [r for r in recs if "j" in r and k_fault < r["sync"]]
    window = [r for r in cmds if r["sync"] < k_next]
    assert all(r["en"] == 0 for r in window), [r for r in window if r["en"] != 0][:3]
    # none only if the daemon's next executed cycle after the fault was the next transition's
    assert window or min(r["sync"] for r in cmds) == k_next, (k_fault, k_next, cmds[:3])
    return len(window)


def test_safety_ids_fault_to_the_safe_state_then_bus_off(rbench: Bench) -> None:
    b = rbench
    cfg = daemon_config(b.tmp, "fuzz-safety", "proposed")
    d, stats_path = start_daemon(b, cfg, "fuzz-safety")
    try:
        pos = b.arm(d)
        time.sleep(0.5)
        inj = run_injector(b, cfg, "inject-safety", "--phase", "safety", "--frames", "3000",
                           "--rate", "1500", "--seed", "11")
        # into fault from the safe ramp, or from ready when a forged Panel disable came first
        # (seen in CI: running -> safe_stop (operator disable) -> ready -> fault sensor_fault)
        pos = _wait_log(d, " -> fault (", 10, pos)
        assert d.poll() is None
        time.sleep(1.0)  # fuzz over, the E2E window (100 executed cycles) empties
        pos = b.reset_enable(d, pos)
        time.sleep(0.5)
        # bus-off: latched; a reset is refused until the controller reports "restarted"
        run_injector(b, cfg, "inject-busoff", "--phase", "busoff", "--frames", "1")
        pos = _wait_log(d, "fault bus_off", 10, pos)
        pos = _wait_log(d, "safe_stop -> fault", 5, pos)
        b.press("reset")
        pos_refused = _wait_log(d, "reset refused", 20, pos)
        assert "fault -> ready" not in d.errors()[pos:pos_refused], d.errors()[pos:]
        pos = pos_refused
        run_injector(b, cfg, "inject-restarted", "--phase", "restarted", "--frames", "1")
        time.sleep(0.2)
        pos = b.reset_enable(d, pos)
        time.sleep(0.5)
    finally:
        st = b.stop_daemon(d, stats_path)
    trans = st["transitions"]
    reasons = [r for _, _, new, r in trans if new == "safe_stop"]
    assert reasons[0] in ALLOWED_FUZZ_FAULTS, reasons
    assert "fault bus_off" in reasons
    k_safe = [k for k, _, new, _ in trans if new == "safe_stop"]
    k_fault = [k for k, _, new, _ in trans if new == "fault"]
    recs = wait_listener(b, st)
    n_cmds = check_commands(recs, st)
    # the start-up one (the drives latched their watchdog), the fuzz's, bus-off
    disabled = [check_disabled_after_fault(recs, trans, kf) for kf in k_fault]
    assert [t[2] for t in trans].count("running") >= 3  # armed, re-armed after each fault
    assert trans[-1][2] == "stopped" and trans[-2][1:] == ["running", "safe_stop", "shutdown"], trans
    _report("fuzz safety", transitions=trans, injected=inj["per_bus"], first_fault=reasons[0], safe_stops=reasons,
            safe_stop_cycles=k_safe, fault_cycles=k_fault, commands_checked=n_cmds,
            disabled_commands_after_faults=disabled, e2e_errors=st["e2e_errors"], gate=st["gate"])
