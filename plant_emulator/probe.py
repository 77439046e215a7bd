"""A bus listener for the bench: what a separate process sees of the emulator.

    python -m plant_emulator.probe --config configs/plant-bench.toml --seconds 2 [--out FILE]

Listens for ``--seconds`` from the first frame it receives (60 s at most for that frame).

Prints ``READY`` once subscribed, then at the end one JSON summary: per DBC message the frame
count and E2E classification counts, per drive the Status/Fault sequence (run-length encoded) and
how many of its status frames came before the first fault (the map's drive_status and
drive_fault entries: Status = its "fault" entry, or ODrive's Axis_Error != 0), error frames, frames with unknown
ids or wrong lengths, and frames whose data signals carry the invalid raw pattern.
"""

from __future__ import annotations

import argparse
import json
import select
import sys
import time
from collections import Counter, defaultdict
from typing import Any

from exo_rt.can.bus import open_bus
from exo_rt.can.codec import Codec, DecodeStatus
from exo_rt.can.e2e import E2EChecker, E2EProfile, find_e2e_signals
from exo_rt.can.signalmap import SignalMap

from .config import load_config


def _drive_status(smap: SignalMap) -> dict[int, tuple[str, int, int, int | None]]:
    """Per frame id carrying a drive's state: (drive node, Status index, Fault index, the Status
    value meaning fault; None: Fault != 0 means fault, as on ODrive)."""
    out = {}
    for jn in smap.joints:
        st, fa = smap.get("drive_status", jn), smap.get("drive_fault", jn)
        if st.frame_id != fa.frame_id:
            continue
        c = smap.codec(st)
        table = {str(v): int(k) for k, v in (st.message.get_signal_by_name(st.signal).choices or {}).items()}
        fault = table.get("fault") if smap.profiles.get(jn, "exo_rt") == "exo_rt" else None
        out[st.frame_id] = (f"drive_{jn}", c.index[st.signal], c.index[fa.signal], fault)
    return out


FIRST_FRAME_WAIT_S = 60.0


def listen(config: str, seconds: float) -> dict[str, Any]:
    cfg = load_config(config)
    smap = SignalMap.from_toml(cfg.signal_map)
    db = smap.db
    codecs = {m.frame_id: Codec(m) for m in db.messages}
    # templated ids (ODrive) travel under their own id with the layout's codec
    for ref in smap.refs.values():
        codecs.setdefault(ref.frame_id, smap.codec(ref))
    status_of = _drive_status(smap)
    profiles = {}
    for fid, c in codecs.items():
        try:
            find_e2e_signals(c)
            profiles[fid] = E2EProfile.from_codec(c)
        except ValueError:
            pass
    # one checker per frame id: the cycle argument is our own frame count of that id
    checkers = {fid: E2EChecker([p], age_budget=1_000_000) for fid, p in profiles.items()}
    seen: Counter[int] = Counter()
    e2e: dict[str, Counter[str]] = defaultdict(Counter)
    drives: dict[str, list[list[Any]]] = defaultdict(list)
    fb_before_fault: dict[str, int] = {}
    invalid: Counter[str] = Counter()
    unknown = bad_len = errors = 0
    ports = [open_bus(b) for b in cfg.buses]
    try:
        print("READY", flush=True)
        # the window starts with the first frame: an emulator started after READY may take
        # seconds to import and build under load (FIRST_FRAME_WAIT_S at most)
        end = time.monotonic() + FIRST_FRAME_WAIT_S
        started = False
        fds = [p.bus.fileno() for p in ports]
        while time.monotonic() < end:
            # one frame per port per turn would fall behind two 1 kHz buses: drain what is queued
            select.select(fds, [], [], 0.01)
            for msg in (m for p in ports for m in p.drain()):
                if not started:
                    started, end = True, time.monotonic() + seconds
                fid = msg.arbitration_id
                c = codecs.get(fid)
                if c is None:
                    unknown += 1
                    continue
                seen[fid] += 1
                if fid in checkers:
                    st = checkers[fid].check(fid, msg.data, seen[fid])
                    e2e[c.name][st.name] += 1
                vals: list[Any] = [None] * len(c.names)
                if c.decode_into(msg.data, vals) != DecodeStatus.OK:
                    bad_len += 1
                    continue
                for s in c.signals:
                    raw_min = -(1 << (s.length - 1))
                    v = vals[s.index]
                    if s.signed and v is not None and abs(v - raw_min * s.scale) < 1e-9 and v < s.lo:
                        invalid[c.name] += 1
                        break
                if fid in status_of:
                    name, i_st, i_fa, fault_status = status_of[fid]
                    sv = (int(vals[i_st]), int(vals[i_fa]))
                    runs = drives[name]
                    if runs and runs[-1][0] == list(sv):
                        runs[-1][1] += 1
                    else:
                        runs.append([list(sv), 1])
                    faulted = sv[0] == fault_status if fault_status is not None else sv[1] != 0
                    if faulted and name not in fb_before_fault:
                        fb_before_fault[name] = seen[fid] - 1
        for p in ports:
            errors += p.stats.error_frames
    finally:
        for p in ports:
            p.shutdown()
    return {"frames": {codecs[f].name: n for f, n in seen.items()}, "e2e": {k: dict(v) for k, v in e2e.items()},
            "drives": dict(drives), "fb_before_fault": fb_before_fault, "invalid": dict(invalid),
            "unknown_ids": unknown, "bad_length": bad_len, "error_frames": errors}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m plant_emulator.probe")
    ap.add_argument("--config", required=True)
    ap.add_argument("--seconds", type=float, default=2.0)
    a = ap.parse_args(argv)
    print(json.dumps(listen(a.config, a.seconds)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
