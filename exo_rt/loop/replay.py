"""Offline replay of a recorded daemon session through the daemon's own code, bit for bit.

A daemon run with ``[recording] can_log = "run.blf"`` writes one python-can log per bus
(``run-left.blf``, ``run-right.blf``; Tx and Rx frames in the order the loop sent and read them);
any other recording of the buses replays as well (the bench's CAN tap, a lab's logger: frames in
the order they crossed the bus). The daemon's frames are found by their ids (the bus
description's SYNC, state frame and drive commands, ``daemon_tx_ids``), never by the direction
flag, which a separate recorder sets to "received" for every frame.
Replay builds the same ``Daemon`` from the same config, with its own ``CanHardware`` on python-can
``virtual`` buses private to the replay, and calls the loop's own ``Daemon.step`` offline:

    for each recorded cycle k (delimited by the daemon's SYNC k on every bus):
        Daemon.step(k, now) with the hardware's read fed from the log (``_ReplayHardware``):
            the frames the daemon read before sending SYNC k (late answers), per bus
            SYNC k                        the daemon's SYNC encode path
            the frames the daemon read after it in cycle k, in order, per bus
            collect                       the daemon's decode path, E2E checks, freshness
        then fault monitor, lifecycle, ControlPipeline, gate, commands and CtrlState, as live
        compare every frame it sent in cycle k with the recorded Tx frames of cycle k

The daemon's control math takes its time from the cycle number (t = k dt), not from a clock, so
given the same frames per cycle it must produce the same bytes. Frames the daemon read after its
collect deadline are recorded in the next cycle, which is where they were used.

The only input that is not on the bus is the stop request (SIGTERM, ``--max-cycles``). It is
inferred (``Daemon.step``'s ``stop_request`` hook, after the cycle's fault is known): (1) in
RUNNING, the first cycle whose recorded DriveCmd frames start the safe ramp while no fault and no
operator disable explains it; (2) outside RUNNING/SAFE_STOP, STOP_DISABLED_CYCLES before the end
of the log (the loop exits that many cycles after reaching STOPPED; with cycles
skipped by overruns the earliest cycle that fits is taken, ``_quiet_stop_cycle``).
"""

from __future__ import annotations

import dataclasses
import logging
import time
import uuid
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from exo_rt.can.bus import BusConfig
from exo_rt.can.codec import Codec
from exo_rt.can.recording import RecordingError, read_log
from exo_rt.loop.config import DaemonConfig

__all__ = ["CycleFrames", "Mismatch", "ReplayError", "ReplayResult", "ReplayUnsupported", "daemon_tx_ids",
           "load_cycles", "offline_config", "recorded_by_daemon", "regroup_as_read", "replay", "resolve_logs",
           "split_as_read"]

log = logging.getLogger("exo_rt.replay")
SYNC_MESSAGE = "SYNC"


class ReplayError(ValueError):
    """A log that cannot be replayed (missing file, no SYNC, buses that do not match the config)."""


class ReplayUnsupported(ReplayError):
    """The recording is of a bus layout replay cannot follow yet (a bus without SYNC)."""


@dataclass
class CycleFrames:
    """What one bus carried in one cycle: frames the daemon read before sending SYNC k (late
    answers to earlier cycles), frames it read after, and the frames it sent (SYNC first)."""

    early: list[can.Message] = field(default_factory=list)
    rx: list[can.Message] = field(default_factory=list)
    tx: list[can.Message] = field(default_factory=list)


@dataclass(frozen=True)
class Mismatch:
    cycle: int
    bus: str
    index: int  # position among the cycle's sent frames on that bus
    expected_id: int | None
    expected: bytes | None  # None: the replay sent a frame the log does not have
    got_id: int | None
    got: bytes | None  # None: the log has a frame the replay did not send

    def __str__(self) -> str:
        def f(i: int | None, d: bytes | None) -> str:
            return "(none)" if d is None else f"0x{i:03x} {d.hex()}"
        return f"cycle {self.cycle} bus {self.bus} frame #{self.index}: expected {f(self.expected_id, self.expected)}, got {f(self.got_id, self.got)}"


@dataclass
class ReplayResult:
    cycles: int = 0
    frames_compared: int = 0
    mismatches: list[Mismatch] = field(default_factory=list)
    mismatch_cycles: int = 0
    frames_mismatched: int = 0  # every one, not only the reported
    regrouped: int = 0  # frames a separate recorder showed before the loop read them (regroup_as_read)
    split_by_reads: bool = False  # a separate recorder's frames placed by the daemon's read counts
    shutdown_cycle: int | None = None
    transitions: list[tuple[int, str, str, str]] = field(default_factory=list)


# ---- reading the log --------------------------------------------------------------------------

def resolve_logs(logs: Sequence[Path], bus_names: Sequence[str]) -> dict[str, Path]:
    """Map each bus to its log file.

    Accepts the config's ``can_log`` path itself (the daemon writes ``<stem>-<bus><suffix>``),
    the per-bus files, or one file for a one-bus config.
    """
    out: dict[str, Path] = {}
    for p in logs:
        if p.is_file():
            bus = next((b for b in bus_names if p.stem.endswith(f"-{b}")), None)
            if bus is None:
                if len(bus_names) == 1 and len(logs) == 1:
                    bus = bus_names[0]
                else:
                    raise ReplayError(f"{p}: cannot tell which bus it is (expected a name ending in "
                                      f"{['-' + b for b in bus_names]}, as the daemon writes them)")
            if bus in out:
                raise ReplayError(f"{p}: bus {bus!r} given twice ({out[bus]})")
            out[bus] = p
            continue
        siblings = {b: p.with_name(f"{p.stem}-{b}{p.suffix}") for b in bus_names}
        found = {b: s for b, s in siblings.items() if s.is_file()}
        if not found:
            raise ReplayError(f"{p}: no such log, nor the per-bus files {[str(s) for s in siblings.values()]}")
        out.update(found)
    missing = [b for b in bus_names if b not in out]
    if missing:
        raise ReplayError(f"no log for bus(es) {missing} (config buses {list(bus_names)}; got {[str(p) for p in logs]})")
    return out


def daemon_tx_ids(desc: Any) -> frozenset[int]:
    """The ids the daemon sends (SYNC, its state frame, every drive command of every profile),
    from the bus description. A recording's direction flag is no guide: the daemon's own log
    marks them sent, a separate recorder (the bench's CAN tap, a lab's logger) received."""
    return frozenset(int(r["id"]) for r in desc.protections(0) if r["dir"] == "tx")


def _sync_cycles(frames: Iterator[can.Message], sync_id: int, sync_codec: Codec, where: str,
                 cycle_signal: str = "Cycle", tx_ids: frozenset[int] | None = None
                 ) -> Iterator[tuple[int, CycleFrames]]:
    """Split one bus's log at the daemon's SYNC frames; the 16-bit cycle is unwrapped. The
    daemon's frames are told by their ids (``tx_ids``; default SYNC alone), whoever recorded them.

    Frames read after a cycle's last sent frame were read before the next SYNC was sent (the
    loop reads nothing between its commands and the next cycle), so they open the next cycle.
    """
    tx_ids = frozenset({sync_id}) if tx_ids is None else tx_ids
    cur: CycleFrames | None = None
    after_tx: list[can.Message] = []
    k = -1
    full = 0
    for msg in frames:
        sent = (not msg.is_error_frame and not msg.is_extended_id and msg.arbitration_id in tx_ids)
        if sent and msg.arbitration_id == sync_id:
            raw = int(sync_codec.decode(bytes(msg.data))[cycle_signal])
            full = raw if k < 0 else full + ((raw - full) & 0xFFFF)
            if cur is not None:
                yield k, cur
            if k >= 0 and full <= k:
                raise ReplayError(f"{where}: SYNC cycle went back from {k} to {full}")
            k, cur = full, CycleFrames(early=after_tx)
            after_tx = []
            cur.tx.append(msg)
        elif cur is None:
            if not sent:
                after_tx.append(msg)  # read before the first SYNC: taken in by start_cycle(0)
        elif sent:
            cur.rx.extend(after_tx)  # read between two sent frames of the same cycle
            after_tx = []
            cur.tx.append(msg)
        else:
            after_tx.append(msg)
    if cur is not None:
        cur.rx.extend(after_tx)
        yield k, cur


def load_cycles(files: Mapping[str, Path], sync_message: Any, cycle_signal: str = "Cycle",
                tx_ids: frozenset[int] | None = None, sync_buses: Sequence[str] | None = None
                ) -> dict[int, dict[str, CycleFrames]]:
    """cycle -> bus -> frames, for every cycle some bus has a SYNC for; the daemon's frames are
    those with ``tx_ids`` (default: SYNC alone, which only suits a log of SYNCs). ``sync_buses``:
    the buses that carry SYNC (default: all); a log of another bus is ``ReplayUnsupported``."""
    tx_ids = frozenset({sync_message.frame_id}) if tx_ids is None else tx_ids | {sync_message.frame_id}
    sync_codec = Codec(sync_message)
    out: dict[int, dict[str, CycleFrames]] = {}
    without = [b for b in files if sync_buses is not None and b not in sync_buses]
    if without:
        raise ReplayUnsupported(f"bus(es) {without} carry no SYNC (the bus description sends it on "
                                f"{list(sync_buses or ())}): replay tells cycles by the SYNC on every bus")
    for bus, path in files.items():
        n = 0
        try:
            for k, frames in _sync_cycles(read_log(path), sync_message.frame_id, sync_codec, str(path),
                                          cycle_signal, tx_ids):
                out.setdefault(k, {})[bus] = frames
                n += 1
        except RecordingError as exc:
            raise ReplayError(str(exc)) from None
        except Exception as exc:  # python-can's readers raise various types on a damaged file
            raise ReplayError(f"{path}: cannot read CAN log: {type(exc).__name__}: {exc}") from None
        if n == 0:
            raise ReplayError(f"{path}: no SYNC frame sent by the daemon (id 0x{sync_message.frame_id:x}); "
                              "is this a daemon recording?")
    return dict(sorted(out.items()))


def recorded_by_daemon(path: Path, tx_ids: frozenset[int], look: int = 5000) -> bool:
    """Whether the daemon itself wrote this log: it marks its own frames sent (a separate
    recorder marks every frame received). Its order is then the order the loop read them."""
    try:
        for i, msg in enumerate(read_log(path)):
            if i >= look:
                break
            if msg.arbitration_id in tx_ids and not msg.is_error_frame and msg.is_rx is False:
                return True
    except Exception:  # a damaged file is load_cycles' to report
        return False
    return False


def regroup_as_read(cycles: Mapping[int, dict[str, CycleFrames]], per_cycle: frozenset[int],
                    period_s: float, collect_s: float) -> int:
    """A recording from outside the daemon holds the frames in bus order, not in the order the
    loop read them: between SYNC k and its commands it shows frames that came after the loop had
    stopped reading for cycle k (while it computed), which the loop read in the next cycle. The
    loop stops when every per-cycle frame of cycle k has come (``CanHardware.collect``), or at
    its deadline (the cycle's start + ``collect_s``, the start estimated from the SYNC stamps:
    the loop sends SYNC k as it wakes, at or after its deadline k x period); the frames after
    that moment (across all buses, by the recorder's stamps) move to the next cycle, before what
    is already there. Returns how many frames moved."""
    ks = list(cycles)
    syncs = [(cf.tx[0].timestamp, k) for k in ks for cf in cycles[k].values() if cf.tx]
    t0 = min(t - k * period_s for t, k in syncs) if syncs else 0.0
    moved = 0
    for i, k in enumerate(ks):
        per_bus = cycles[k]
        merged = sorted(((m.timestamp, b, j) for b, cf in per_bus.items() for j, m in enumerate(cf.rx)),
                        key=lambda x: x[0])
        seen: set[int] = set()
        stop = t0 + k * period_s + collect_s  # the deadline, unless complete before it
        for t, b, j in merged:
            fid = per_bus[b].rx[j].arbitration_id
            if fid in per_cycle and fid not in seen:
                seen.add(fid)
                if len(seen) == len(per_cycle):
                    stop = min(stop, t)
                    break
        nxt = cycles[ks[i + 1]] if i + 1 < len(ks) else None
        for b, cf in per_bus.items():
            keep = [m for m in cf.rx if m.timestamp <= stop]
            late = [m for m in cf.rx if m.timestamp > stop]
            if not late:
                continue
            cf.rx = keep
            if nxt is not None and b in nxt:
                nxt[b].early[:0] = late
            moved += len(late)
    return moved


def split_as_read(cycles: Mapping[int, dict[str, CycleFrames]], reads: Mapping[str, Any],
                  accepted: frozenset[int], tx_ids: frozenset[int]) -> bool:
    """Put every frame of a recording made outside the daemon where the loop read it, exactly:
    by the daemon's own read counts (``CanHardware.read_record``, its ``--stats-json``
    ``bus.reads``). Per port the frames its receive filter passes (ids in ``accepted``) arrive
    in the order a recorder of that bus saw them (a port without a receive filter: every frame
    but the daemon's own, ``tx_ids``); the count starts at the first frame the port read, found
    by its id and bytes; then per executed cycle the frames its start took in (late, fed before
    SYNC k) and those its collect took in. Frames of no recorded cycle are dropped. False
    (nothing changed) if the counts do not fit the recording: the first frame not in it, fewer
    frames than the daemon read (a recorder that lost frames)."""
    ports = reads.get("ports") or []
    rc, counts, start = reads.get("cycles") or [], reads.get("counts") or [], reads.get("start") or []
    if not rc or not ports or len(counts) != len(rc):
        return False
    plans: list[tuple[str, list[can.Message], int]] = []
    for pi, port in enumerate(ports):
        bus, first = port.get("bus"), port.get("first")
        if first is None:
            return False
        filtered = bool(port.get("filtered"))
        def takes(m: can.Message) -> bool:
            return not m.is_error_frame and ((m.arbitration_id in accepted) if filtered
                                             else (m.arbitration_id not in tx_ids))

        stream: list[can.Message] = []
        at_sync = None  # where the first counted cycle's SYNC falls in the stream
        for k, per in cycles.items():
            if bus in per:
                stream.extend(m for m in per[bus].early if takes(m))
                if at_sync is None and k >= rc[0]:
                    at_sync = len(stream)
                stream.extend(m for m in per[bus].rx if takes(m))
        if at_sync is None:
            return False
        # The first frame the port read starts the count. A held plant repeats its frames (same
        # values, the E2E counter wrapping), so it is taken where the counts put it: the first
        # counted cycle's start read its late frames right after sending SYNC, which the recorder
        # shows after (nearly) all of them.
        fid, data = int(first[0]), str(first[1])
        target = at_sync - counts[0][pi][0] - start[pi]
        found = [i for i, m in enumerate(stream) if m.arbitration_id == fid and bytes(m.data).hex() == data]
        if not found:
            return False
        i0 = min(found, key=lambda i: abs(i - target))
        if i0 + start[pi] + sum(c[pi][0] + c[pi][1] for c in counts) > len(stream):
            return False
        plans.append((bus, stream, i0 + start[pi]))
    for pi, (bus, stream, pos) in enumerate(plans):
        for per in cycles.values():
            if bus in per:
                per[bus].early, per[bus].rx = [], []
        for k, c in zip(rc, counts):
            n_late, n_collect = c[pi]
            cf = cycles.get(k, {}).get(bus)
            if cf is not None:
                cf.early = stream[pos:pos + n_late]
                cf.rx = stream[pos + n_late:pos + n_late + n_collect]
            pos += n_late + n_collect
    return True


# ---- running the daemon offline ---------------------------------------------------------------

def offline_config(cfg: DaemonConfig, tag: str) -> DaemonConfig:
    """The same config on private ``virtual`` buses, no recording, no telemetry (its rates
    clamped to the control rate: the daemon checks them even when telemetry is off, and the
    defaults' 1 kHz state refused every replay of a loop below 1 kHz)."""
    from exo_rt.telemetry.config import TelemetryConfig

    buses = tuple(dataclasses.replace(
        e, bus=BusConfig(e.bus.name, "virtual", f"exo-rt-replay-{tag}-{e.bus.name}", e.bus.bitrate,
                         e.bus.data_bitrate, e.bus.fd, {})) for e in cfg.buses)
    rate = float(cfg.loop.rate_hz)
    rates = {key: min(float(hz), rate) for key, hz in TelemetryConfig().rates.items()}
    return dataclasses.replace(cfg, buses=buses, recording=None,
                               telemetry=TelemetryConfig(enabled=False, rates=rates))


def _to_bus(msg: can.Message) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       is_error_frame=msg.is_error_frame, is_remote_frame=msg.is_remote_frame,
                       data=bytes(msg.data), dlc=msg.dlc, is_fd=msg.is_fd,
                       bitrate_switch=msg.bitrate_switch, check=False)


class _Cmd:
    """Reads the drive mode from recorded command frames (to find the stop request): the
    ``drive_mode`` signal of every joint whose profile has one (the bus description)."""

    def __init__(self, desc: Any) -> None:
        self.codecs: dict[int, tuple[Codec, str]] = {}
        self.safe_mode = 3
        for j in desc.joints:
            r = desc.ref("drive_mode", j)
            if r is not None:
                self.codecs[r.frame_id] = (Codec(r.message), r.signal)
                sig = r.message.get_signal_by_name(r.signal)
                self.safe_mode = next((int(v) for v, label in (sig.choices or {}).items()
                                       if str(label) == "safe_stop"), self.safe_mode)

    def starts_safe_ramp(self, frames: Mapping[str, CycleFrames]) -> bool:
        for cf in frames.values():
            for m in cf.tx:
                c = self.codecs.get(m.arbitration_id)
                if c is not None:
                    try:
                        return int(c[0].decode(bytes(m.data))[c[1]]) == self.safe_mode  # numbers, no choices
                    except Exception:
                        return False
        return False


def _compare(k: int, bus: str, expected: Sequence[can.Message], got: Sequence[can.Message],
             result: ReplayResult, max_report: int) -> bool:
    bad = False
    for i in range(max(len(expected), len(got))):
        e = expected[i] if i < len(expected) else None
        g = got[i] if i < len(got) else None
        ed = bytes(e.data) if e is not None else None
        gd = bytes(g.data) if g is not None else None
        same = (e is not None and g is not None and e.arbitration_id == g.arbitration_id and ed == gd)
        result.frames_compared += 1
        if not same:
            bad = True
            result.frames_mismatched += 1
            if len(result.mismatches) < max_report:
                result.mismatches.append(Mismatch(k, bus, i, e.arbitration_id if e else None, ed,
                                                  g.arbitration_id if g else None, gd))
    return bad


def _quiet_stop_cycle(keys: Sequence[int], after: int) -> int | None:
    """The cycle a stop request outside RUNNING must have arrived in for the loop to end at the
    last recorded cycle: the loop leaves at the first cycle >= s + ``after``. Cycles skipped by
    overruns leave a range; the earliest candidate is taken (they differ only in a CtrlState)."""
    if len(keys) < 2:
        return None
    lo, hi = keys[-2] - (after - 1), keys[-1] - after
    return next((k for k in keys if lo <= k <= hi), None)


class _ReplayHardware:
    """The daemon's own ``CanHardware`` on private virtual buses, fed the recorded frames at the
    points the daemon read them: before SYNC k (late answers) and after it (cycle k's feedback).
    Everything else (write, health, counts) is the CAN hardware's, unchanged."""

    def __init__(self, hw: Any, peers: Mapping[str, Any]) -> None:
        self.hw = hw
        self.peers = peers
        self.frames: Mapping[str, CycleFrames] = {}

    def __getattr__(self, name: str) -> Any:
        return getattr(self.hw, name)

    def read(self, k: int, deadline_ns: int) -> Any:
        for bus, cf in self.frames.items():
            for m in cf.early:
                self.peers[bus].send(_to_bus(m))
        self.hw.start_cycle(k)  # the daemon takes in what is queued before it sends SYNC k
        for bus, cf in self.frames.items():
            for m in cf.rx:
                self.peers[bus].send(_to_bus(m))
        return self.hw.collect(k, time.monotonic_ns())  # everything is queued already: no waiting


def replay(cfg: DaemonConfig, logs: Sequence[Path], max_report: int = 100,
           reads: Mapping[str, Any] | None = None) -> ReplayResult:
    """Replay the logs through ``Daemon.step`` built from ``cfg``; see the module docstring.
    ``reads``: the daemon's read counts of the run (its ``--stats-json`` ``bus.reads``), which
    place a separate recorder's frames exactly (``split_as_read``); without them, or if they do
    not fit, ``regroup_as_read`` estimates it from the recorder's stamps."""
    from exo_rt.loop.daemon import STOP_DISABLED_CYCLES, Daemon
    from exo_rt.loop.hardware import CanHardware
    from exo_rt.loop.lifecycle import Fault, State

    names = [e.bus.name for e in cfg.buses]
    files = resolve_logs(list(logs), names)
    offline = offline_config(cfg, uuid.uuid4().hex[:12])
    from exo_rt.loop.daemon import build_robot

    can_hw = CanHardware(offline, build_robot(offline))
    sync = cfg.bus.sync
    if sync is None:
        raise ReplayError(f"config {cfg.path}: the bus description has no sync frame to tell cycles by")
    sync_bus = cfg.bus.smap.bus_of(sync)
    sync_buses = [e.bus.name for e in cfg.buses if sync_bus is None or e.dbc_bus in (None, sync_bus)]
    cycles = load_cycles(files, sync.message, sync.signal or "Cycle", daemon_tx_ids(offline.bus), sync_buses)
    if not cycles:
        raise ReplayError(f"{[str(p) for p in files.values()]}: no cycles")
    cmd = _Cmd(cfg.bus)
    stop_k = _quiet_stop_cycle(list(cycles), STOP_DISABLED_CYCLES)
    result = ReplayResult()
    peers = {e.bus.name: can.Bus(interface="virtual", channel=e.bus.channel) for e in offline.buses}
    hw = _ReplayHardware(can_hw, peers)
    daemon = Daemon(offline, hardware=hw)
    frames: Mapping[str, CycleFrames] = {}

    def stop_request(k: int, meas: Any, fault: Fault) -> bool:
        # the one input not on the bus: SIGTERM / --max-cycles (module docstring)
        state = daemon.lifecycle.state
        if state is State.RUNNING:
            return (not meas.disable_edge and fault is Fault.NONE
                    and cmd.starts_safe_ramp(frames))
        return k == stop_k and state not in (State.SAFE_STOP, State.STOPPED)

    daemon.open()
    tx_ids = daemon_tx_ids(offline.bus)
    if not any(recorded_by_daemon(p, tx_ids) for p in files.values()):
        if reads is not None and split_as_read(cycles, reads, can_hw.accepted_ids(), tx_ids):
            result.split_by_reads = True
        else:
            result.regrouped = regroup_as_read(cycles, can_hw.per_cycle_ids(), 1.0 / cfg.loop.rate_hz,
                                               cfg.loop.collect_fraction / cfg.loop.rate_hz)
    try:
        for k, frames in cycles.items():
            hw.frames = frames
            stopped = daemon.stop_requested
            daemon.step(k, time.monotonic_ns(), stop_request)
            if daemon.stop_requested and not stopped:
                result.shutdown_cycle = k
            bad = False
            for bus in names:
                got = [m for m in iter(lambda b=bus: peers[b].recv(0.0), None)]
                expected = frames[bus].tx if bus in frames else []
                bad = _compare(k, bus, expected, got, result, max_report) or bad
            result.mismatch_cycles += bad
            result.cycles += 1
    finally:
        daemon.close()
        for p in peers.values():
            p.shutdown()
    result.transitions = list(daemon.stats.transitions)
    return result
