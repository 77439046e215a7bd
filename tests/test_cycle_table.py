"""The compiled cycle tables (exo_rt.can.cycletable, exo_rt.can.cycle_kernels) pinned bit for bit to
the generic path: decode against cantools and ``Codec``, encode + E2E against ``Codec.encode_seq`` +
``E2EProtector``, and the daemon's ``CanHardware`` with and without them on the same random frame
stream on python-can's ``virtual`` bus (valid frames, bad CRCs, wrong lengths, repeated and skipped
counters, 29-bit ids, unknown ids, frames arriving late): every measurement value, count and
report the same, every frame sent the same bytes."""

from __future__ import annotations

import time
import tomllib
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from exo_rt.can.codec import Codec, SignalRangeError
from exo_rt.can.cycletable import CRC_TABLE, MAX_DLC, RxEntry, RxTable, TxTable, Unsupported, kernels
from exo_rt.can.dbcload import load_dbc
from exo_rt.can.e2e import E2EProfile, E2EProtector
from exo_rt.loop.config import parse_config
from exo_rt.loop.hardware import CanHardware, Command, DriveMode
from exo_rt.model import load_robot
from exo_rt.resources import dbc_dir, resolve_config

K = kernels()
DBCS = sorted(dbc_dir().glob("*.dbc"))
MESSAGES = [(p.stem, m) for p in DBCS for m in load_dbc(p).messages]


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def _decode_table(codec: Codec) -> RxTable:
    targets = [(i, 0, i) for i in range(len(codec.names))]
    e = RxEntry(codec, targets, (), 0, -1, -1, None, 1, -1, [0.0])
    return RxTable([e], 1, lambda code, idx: (False, idx))


def _kernel_decode(t: RxTable, datas: list[bytes], n_signals: int) -> tuple[np.ndarray, int]:
    """Each payload through rx_batch alone; the values (NaN where the frame was rejected)."""
    out = np.full((len(datas), n_signals), np.nan)
    rejected = 0
    for r, d in enumerate(datas):
        raw = np.zeros(MAX_DLC, dtype=np.uint8)
        raw[:min(len(d), MAX_DLC)] = np.frombuffer(d[:MAX_DLC], dtype=np.uint8)
        st = np.zeros(16, dtype=np.int64)
        off = np.array([0, 1, 2, 8, 9, 10, 11, 12, 13, 14, 15], dtype=np.int64)
        dest = np.full(n_signals, np.nan)
        one = np.zeros(1, dtype=np.int64)
        rejected += K.rx_batch(1, one, np.array([len(d)]), one, raw, 0, 0, 1, t.mt, t.sig_i, t.sig_f,
                               t.tgt_i, t.tgt_f, t.keep, t.wire, st, off, dest, np.zeros(1, dtype=np.int64),
                               np.zeros(1), CRC_TABLE, np.zeros(2, dtype=np.int64))
        out[r] = dest
    return out, rejected


@pytest.mark.parametrize(("dbc", "msg"), MESSAGES, ids=lambda x: getattr(x, "name", x))
def test_decode_table_equals_cantools_and_codec_bit_for_bit(dbc: str, msg) -> None:
    codec = Codec(msg)
    try:
        t = _decode_table(codec)
    except Unsupported:
        assert msg.is_multiplexed() or any(s.length > 52 for s in msg.signals)
        pytest.skip("not carried by the tables (the generic path decodes it)")
    rng = np.random.default_rng(msg.frame_id)
    datas = [bytes(rng.integers(0, 256, msg.length, dtype=np.uint8)) for _ in range(60)]
    datas += [bytes(msg.length), b"\xff" * msg.length]
    got, rejected = _kernel_decode(t, datas, len(codec.names))
    assert rejected == 0
    for r, d in enumerate(datas):
        ref = msg.decode(d, decode_choices=False, scaling=True)
        want = np.array([float(ref[n]) for n in codec.names])
        assert np.array_equal(_bits(got[r]), _bits(want)), (msg.name, d.hex())
        vals = [0.0] * len(codec.names)
        codec.decode_into(d, vals)
        assert np.array_equal(_bits(got[r]), _bits(np.array(vals, dtype=np.float64)))
    # a payload of the wrong length is rejected, never decoded (nothing stored)
    wrong = [d[:-1] for d in datas[:3] if d] + [datas[0] + b"\x00"]
    bad, rejected = _kernel_decode(t, wrong, len(codec.names))
    assert rejected == len(wrong) and np.isnan(bad).all()


def _e2e_profile(codec: Codec) -> E2EProfile | None:
    try:
        return E2EProfile.from_codec(codec)
    except ValueError:  # no (usable) CRC and counter signals
        return None


@pytest.mark.parametrize(("dbc", "msg"), MESSAGES, ids=lambda x: getattr(x, "name", x))
def test_encode_table_equals_codec_and_protector_bit_for_bit(dbc: str, msg) -> None:
    codec = Codec(msg)
    prof = _e2e_profile(codec)
    try:
        t = TxTable([(codec, prof)])
    except Unsupported:
        assert msg.is_multiplexed() or any(s.length > 52 for s in msg.signals) or any(
            s.scale == int(s.scale) and s.offset == int(s.offset) and (s.scale, s.offset) != (1, 0)
            and not s.is_float for s in msg.signals)
        pytest.skip("not carried by the tables (the generic path encodes it)")
    prot = E2EProtector(prof) if prof is not None else None
    rng = np.random.default_rng(msg.frame_id + 1)
    rows = np.zeros(1, dtype=np.int64)
    for trial in range(60):
        vals = [float(rng.uniform(s.lo, s.hi)) if trial % 5 else (s.lo, s.hi)[trial % 2] for s in codec.signals]
        if trial % 7 == 3:  # values on the rounding edge: half an LSB
            vals = [s.lo + (np.floor((v - s.lo) / s.scale) + 0.5) * s.scale if not s.is_float else v
                    for s, v in zip(codec.signals, vals)]
            vals = [min(max(v, s.lo), s.hi) for s, v in zip(codec.signals, vals)]
        t.vals[:len(vals)] = vals
        assert K.tx_encode(rows, t.tm, t.sig_i, t.sig_f, t.vals, t.buf, t.counters, t.keep, CRC_TABLE,
                           t.status) == 0
        want = codec.encode_seq(vals)
        if prot is not None:
            want = prot.protect(want)
        assert bytes(t.buf[:msg.length]) == want, (msg.name, vals)
    if codec.signals:  # out of range or not finite: not encoded, the generic path decides
        last = codec.signals[-1]
        for bad in (last.hi + max(abs(last.hi), 1.0) + 10 * abs(last.scale), float("nan")):
            t.vals[len(codec.signals) - 1] = bad
            before = int(t.counters[0])
            assert K.tx_encode(rows, t.tm, t.sig_i, t.sig_f, t.vals, t.buf, t.counters, t.keep, CRC_TABLE,
                               t.status) == 1
            assert t.status[0] == 1 and int(t.counters[0]) == before


# ---- the daemon's hardware, fast and generic, on one random frame stream ------------------------

def _hardware(config: str, fast: bool) -> tuple[CanHardware, dict[str, can.BusABC]]:
    path = Path(resolve_config(config))
    doc = tomllib.loads(path.read_text())
    tag = uuid.uuid4().hex[:8]
    for b in doc["bus"]:
        b["interface"] = "virtual"
        b["channel"] = f"{b['name']}-{tag}"
        b.pop("options", None)
    cfg = parse_config(doc, path.parent)
    hw = CanHardware(cfg, load_robot(doc["model"]["robot"]), fast=fast)
    hw.open()
    peer = {e.dbc_bus or e.bus.name: can.Bus(interface="virtual", channel=e.bus.channel, fd=True)
            for e in cfg.buses}
    return hw, peer


class _Stream:
    """Each rx message's frames, valid or broken on purpose, the same for both hardwares."""

    def __init__(self, hw: CanHardware, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.msgs = []
        for fid, m in hw.desc.rx_messages().items():
            codec = Codec(m.layout)
            prot = E2EProtector(E2EProfile.from_codec(codec, frame_id=fid)) if m.e2e else None
            self.msgs.append((fid, m.bus, codec, prot))
        self.last: dict[int, bytes] = {}

    def cycle(self) -> list[tuple[str | None, can.Message, bool]]:
        """(bus, frame, before SYNC) for one cycle."""
        rng = self.rng
        out = []
        for fid, bus, codec, prot in self.msgs:
            if rng.random() < 0.1:
                continue  # missing this cycle
            vals = [float(rng.uniform(max(s.lo, -2.0), min(s.hi, 2.0))) for s in codec.signals]
            if rng.random() < 0.05:  # a big value near the range ends
                i = int(rng.integers(len(vals))) if vals else 0
                if vals:
                    vals[i] = codec.signals[i].hi
            data = codec.encode_seq(vals)
            u = rng.random()
            if prot is not None:
                if u < 0.04:
                    prot.counter = (prot.counter + int(rng.integers(1, 5))) & prot.profile.counter.mask
                data = prot.protect(data)
                if 0.04 <= u < 0.08 and fid in self.last:
                    data = self.last[fid]  # a repeat (or stale)
            fid_sent, ext = fid, False
            if 0.08 <= u < 0.12:
                b = bytearray(data)
                b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
                data = bytes(b)  # bad CRC (or garbled values without E2E)
            elif 0.12 <= u < 0.15:
                data = data[:-1] if rng.random() < 0.5 else data + b"\x00" * int(rng.integers(1, 60))
            elif 0.15 <= u < 0.17:
                ext = True
            elif 0.17 <= u < 0.19:
                fid_sent = 0x7F0  # unknown
            self.last[fid] = data
            msg = can.Message(arbitration_id=fid_sent, data=data, is_extended_id=ext, is_fd=True)
            out.append((bus, msg, rng.random() < 0.1))
        return out


def _state(hw: CanHardware) -> dict:
    ms, h = hw.meas, hw.health
    arrays = {n: getattr(ms, n).copy() for n in ("q", "v", "output", "f", "q0", "v0", "a0", "panel",
                                                 "drive_status", "drive_fault", "drive_faulted")}
    return {"bits": {n: a.view(np.int64) if a.dtype == np.float64 else a for n, a in arrays.items()},
            "scalars": (ms.complete, ms.frames, ms.enable_edge, ms.disable_edge, ms.reset_edge, hw.late_frames),
            "health": [a.copy() for a in (h.node_age, h.e2e_errors, h.e2e_total, h.unprotected_age)],
            "slots": [a.copy() for a in (hw.slot_cycle, hw.slot_late, hw.slot_missing)],
            "wire": np.asarray(hw._wire).copy()}


def _assert_same(a: dict, b: dict) -> None:
    for n in a["bits"]:
        assert np.array_equal(a["bits"][n], b["bits"][n]), n
    assert a["scalars"] == b["scalars"]
    for x, y in zip(a["health"] + a["slots"], b["health"] + b["slots"]):
        assert np.array_equal(x, y)
    assert np.array_equal(a["wire"], b["wire"])


def _sent(peer: dict[str, can.BusABC]) -> list[tuple[str, int, bytes]]:
    out = []
    for name, bus in peer.items():
        while (m := bus.recv(0.0)) is not None:
            out.append((name, m.arbitration_id, bytes(m.data)))
    return out


@pytest.mark.parametrize("config", ["exo7-virtual", "hk4-bench"])
def test_hardware_fast_path_equals_generic_on_a_random_stream(config: str) -> None:
    hws = [_hardware(config, fast) for fast in (True, False)]
    try:
        (fast, fpeer), (gen, gpeer) = hws
        assert fast.fast and not gen.fast, fast.fast_refused
        stream = _Stream(fast, seed=11)
        rng = np.random.default_rng(5)
        cmd = Command(fast.n)
        lim = np.array([a.limit for a in load_robot(fast.cfg.model).actuators])
        nodes_bus = {e.dbc_bus: e.dbc_bus or e.bus.name for e in fast.cfg.buses}
        default = next(iter(fpeer))
        pending: list = []
        for k in range(80):
            for hw, peer in ((fast, fpeer), (gen, gpeer)):
                for bus, msg in pending:  # sent before SYNC k: late answers to k - 1
                    peer[nodes_bus.get(bus, default)].send(msg)
                hw.wait_ns = 0
                hw.start_cycle(k)
            frames = stream.cycle()
            pending = [(b, m) for b, m, early in frames if early]
            deadline = time.monotonic_ns() + 3_000_000
            for hw, peer in ((fast, fpeer), (gen, gpeer)):
                for bus, msg, early in frames:
                    if not early:
                        peer[nodes_bus.get(bus, default)].send(msg)
                hw.collect(k, deadline)
            _assert_same(_state(fast), _state(gen))
            cmd.cycle = k
            cmd.mode = DriveMode(int(rng.integers(4)))
            cmd.enable, cmd.reset = bool(rng.random() < 0.8), bool(rng.random() < 0.05)
            cmd.state, cmd.fault = int(rng.integers(6)), int(rng.integers(3))
            cmd.u[:] = rng.uniform(-lim, lim)
            assert fast.write(cmd) == gen.write(cmd) == 0
            assert _sent(fpeer) == _sent(gpeer)
        assert fast.report() == gen.report()
        assert fast.late_frames > 0 and int(fast.health.e2e_total.sum()) > 10  # the stream broke frames
        # a setpoint outside the DBC's range (the gate never lets one through): the generic path
        # decides, so both refuse it with the same error (exo7's Setpoint) or send the same bytes
        cmd.u[:] = 1e9
        cmd.enable, cmd.reset = True, False

        def outcome(hw: CanHardware, peer: dict) -> tuple:
            try:
                return ("sent", hw.write(cmd), _sent(peer))
            except SignalRangeError as exc:
                return ("refused", str(exc))

        got = outcome(fast, fpeer)
        assert got == outcome(gen, gpeer)
        assert got[0] == ("refused" if config == "exo7-virtual" else "sent")
        cmd.u[:] = 0.0
        _sent(fpeer), _sent(gpeer)
        assert fast.write(cmd) == gen.write(cmd) == 0
        assert _sent(fpeer) == _sent(gpeer)
    finally:
        for hw, peer in hws:
            hw.close()
            for b in peer.values():
                b.shutdown()


# ---- the same on exo_mcast (datagrams parsed by the kernel), inside a private namespace -------

def _mcast_child() -> None:
    """Inside the namespace: fast (datagram kernels) and generic hardware on their own groups,
    one peer each sending the same datagrams, a listener each reading what they send; prints the
    comparison as one JSON line."""
    import json
    import socket

    from exo_rt.can.bus import BusConfig, open_bus
    from exo_rt.can.mcast import encode_datagram

    path = Path(resolve_config("exo7-virtual"))
    doc0 = tomllib.loads(path.read_text())
    sides = []
    for s, fast in enumerate((True, False)):
        doc = tomllib.loads(path.read_text())
        for i, b in enumerate(doc["bus"]):
            b.update(interface="exo_mcast", channel=f"239.74.170.{10 * s + i + 1}", options={"port": 43300})
        cfg = parse_config(doc, path.parent)
        hw = CanHardware(cfg, load_robot(doc0["model"]["robot"]), fast=fast)
        hw.open()
        peer = {e.dbc_bus: open_bus(BusConfig("p", "exo_mcast", e.bus.channel, fd=True,
                                              options={"port": 43300, "receive": False})) for e in cfg.buses}
        listen = [open_bus(BusConfig("l", "exo_mcast", e.bus.channel, fd=True, options={"port": 43300}))
                  for e in cfg.buses]
        sides.append((hw, peer, [e.bus.channel for e in cfg.buses], listen))
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    out = {"fast": sides[0][0].fast, "raw_ok": sides[0][0]._raw_ok, "cycles_equal": 0, "diff": None}
    stream = _Stream(sides[0][0], seed=23)
    rng = np.random.default_rng(3)
    cmd = Command(sides[0][0].n)
    lim = np.array([a.limit for a in load_robot(doc0["model"]["robot"]).actuators])
    pending: list = []
    try:
        for k in range(60):
            frames = stream.cycle()
            for hw, peer, groups, _ in sides:
                for bus, msg in pending:
                    peer[bus].queue(msg)
                for p in peer.values():
                    p.flush()
                time.sleep(0.0002)
                hw.start_cycle(k)
            pending = [(b, m) for b, m, early in frames if early]
            extra = []
            if k % 17 == 5:  # an error frame (bus-off) in the cycle's datagram
                extra.append(can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=False,
                                         data=bytes(8)))
            deadline = time.monotonic_ns() + 4_000_000
            for hw, peer, groups, _ in sides:
                for bus, msg, early in frames:
                    if not early:
                        peer[bus].queue(msg)
                for m in extra:
                    peer["left"].queue(m)
                for p in peer.values():
                    p.flush()
                if k % 23 == 7:  # a truncated datagram and one with a malformed frame
                    raw.sendto(b"\x02\x00\x09\x00\x01\xff", (groups[0], 43300))
                    good = encode_datagram([frames[0][1]] if frames else [], 0)
                    raw.sendto(good[:3] + b"\x00\x02" + good[5:] + b"\x00\x00\x00\x49\x4f", (groups[0], 43300))
                time.sleep(0.0003)
                hw.collect(k, deadline)
            a, b = _state(sides[0][0]), _state(sides[1][0])
            try:
                _assert_same(a, b)
            except AssertionError as exc:
                out["diff"] = f"cycle {k}: {exc!r}"
                break
            cmd.cycle, cmd.mode = k, DriveMode(int(rng.integers(4)))
            cmd.enable, cmd.reset = bool(rng.random() < 0.8), bool(rng.random() < 0.05)
            cmd.state, cmd.fault = int(rng.integers(6)), int(rng.integers(3))
            cmd.u[:] = rng.uniform(-lim, lim)
            sent = []
            for hw, _, _, listen in sides:
                fails = hw.write(cmd)
                time.sleep(0.0003)
                sent.append((fails, [[(m.arbitration_id, bytes(m.data), m.is_fd, m.bitrate_switch)
                                      for m in lb.drain()] for lb in listen]))
            if sent[0] != sent[1] or not any(sent[0][1]):
                out["diff"] = f"cycle {k}: sent {sent}"
                break
            out["cycles_equal"] += 1
        fast, gen = sides[0][0], sides[1][0]
        out["dg"] = [fast._dg_ready, fast._tx_dg_ok, gen._dg_ready]
        # a setpoint outside the DBC's range: the datagram kernel refuses the frame, the generic
        # path decides (exo7: refused, the same error), and the frames staged before it go out
        # with the next cycle's, the same on both
        outs = []
        for hw, _, _, listen in sides:
            cmd.u[:] = 1e9
            try:
                got = ("sent", hw.write(cmd))
            except SignalRangeError as exc:
                got = ("refused", str(exc))
            cmd.u[:] = 0.0
            hw.start_cycle(60)
            got += (hw.write(cmd),)
            time.sleep(0.0003)
            outs.append((got, [[(m.arbitration_id, bytes(m.data)) for m in lb.drain()] for lb in listen]))
        out["refused_equal"] = outs[0] == outs[1] and outs[0][0][0] == "refused" and any(outs[0][1])
        rf, rg = fast.report(), gen.report()
        out["report_equal"] = rf == rg
        if not out["report_equal"]:
            out["report_fast"], out["report_gen"] = rf, rg
        out["ports"] = [vars(p.stats) for p in fast.ports] == [vars(p.stats) for p in gen.ports]
        out["tx_records"] = sum(1 for r in fast._tx_raw if r)
        out["bus_stats"] = [p.bus.stats.as_dict() for p in fast.ports] == [p.bus.stats.as_dict() for p in gen.ports]
        out["error_frames"] = sum(p.stats.error_frames for p in fast.ports)
        out["frames_bad"] = sum(p.bus.stats.frames_bad for p in fast.ports)
        out["late"] = fast.late_frames
        out["e2e_total"] = int(fast.health.e2e_total.sum())
    finally:
        raw.close()
        for hw, peer, _, listen in sides:
            hw.close()
            for p in (*peer.values(), *listen):
                p.shutdown()
    print(json.dumps(out, default=str))


@pytest.mark.netns
def test_hardware_fast_path_equals_generic_on_exo_mcast_datagrams() -> None:
    import json
    import sys

    from exo_rt.can.netns import run_in_netns

    res = run_in_netns([sys.executable, __file__], timeout=120)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.splitlines()[-1])
    assert out["fast"] and all(out["raw_ok"])
    assert out["dg"] == [True, True, False]  # the fast side took the datagram path (hardware._dg_now)
    assert out["refused_equal"]
    assert out["diff"] is None and out["cycles_equal"] == 60
    assert out["report_equal"], (out.get("report_fast"), out.get("report_gen"))
    assert out["ports"] and out["bus_stats"] and out["tx_records"] > 0
    # the stream did exercise every branch: late frames, rejected frames, error and malformed frames
    assert out["late"] > 0 and out["e2e_total"] > 10 and out["error_frames"] > 0 and out["frames_bad"] > 0


if __name__ == "__main__":
    _mcast_child()
