"""Codec throughput against cantools on the same frames, in one run (goal: >= 10x).

    .venv/bin/python benchmarks/bench_codec.py [--repeat N]

For one cycle's frames of each reference layout (SYNC, drive commands and feedback, cuffs,
motion) plus ODrive's encoder estimates / torque frames, times per frame:
  decode: cantools ``Message.decode(data, decode_choices=False)`` vs ``Codec.decode_into``
  encode: cantools ``Message.encode(values)`` (strict, its default) vs ``Codec.encode_seq``
Prints JSON and writes benchmarks/results/codec.json. Ratios matter, absolute times are noisy.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import cantools

from exo_rt.can.codec import Codec
from exo_rt.can.dbcload import REFERENCE_DBC, load_dbc

ROOT = Path(__file__).resolve().parents[1]
VENDOR = ROOT.parent / "shared" / "dbc-vendor" / "odrive-cansimple-0.5.6.dbc"


def _cycle_messages(db: cantools.database.can.Database) -> list:
    fast = min(m.cycle_time for m in db.messages if m.cycle_time)
    return [m for m in db.messages if m.cycle_time and m.cycle_time <= 2 * fast and not m.is_multiplexed()]


def _frames(msgs: list) -> list[tuple]:
    out = []
    for m in msgs:
        codec = Codec(m)
        # mid-range values: a realistic mix of signs and magnitudes, in range for strict cantools
        values = {}
        for s in m.signals:
            lo = s.minimum if s.minimum is not None else -1.0
            hi = s.maximum if s.maximum is not None else 1.0
            if (lo, hi) == (0, 0):
                lo, hi = -1.0, 1.0
            v = lo + 0.37 * (hi - lo)
            values[s.name] = v if s.is_float else round((v - s.offset) / s.scale) * s.scale + s.offset
        data = m.encode(values)
        seq = [values[n] for n in codec.names]
        out.append((m, codec, data, values, seq))
    return out


def _time_pair(base, ours, repeat: int, rounds: int) -> tuple[float, float]:
    """Best-of-``rounds`` seconds per cycle of both, rounds interleaved.

    The machine is shared: alternating the two within each round makes a burst of foreign load
    hit both alike, so their ratio stays meaningful even when absolute times jump.
    """
    best_b = best_o = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        base(repeat)
        t1 = time.perf_counter()
        ours(repeat)
        t2 = time.perf_counter()
        best_b, best_o = min(best_b, t1 - t0), min(best_o, t2 - t1)
    return best_b / repeat, best_o / repeat


def bench(frames: list[tuple], repeat: int, rounds: int = 15) -> dict:
    outs = [[0.0] * len(f[1].names) for f in frames]

    def ct_decode(n: int) -> None:
        for _ in range(n):
            for m, _c, data, _v, _s in frames:
                m.decode(data, decode_choices=False)

    def our_decode(n: int) -> None:
        for _ in range(n):
            for (_m, c, data, _v, _s), out in zip(frames, outs):
                c.decode_into(data, out)

    def ct_encode(n: int) -> None:
        for _ in range(n):
            for m, _c, _d, values, _s in frames:
                m.encode(values)

    def our_encode(n: int) -> None:
        for _ in range(n):
            for _m, c, _d, _v, seq in frames:
                c.encode_seq(seq)

    for (m, c, data, values, seq), out in zip(frames, outs):  # same answers before timing
        assert c.encode_seq(seq) == data, m.name
        c.decode_into(data, out)
        ref = m.decode(data, decode_choices=False)
        assert all(out[c.index[k]] == v for k, v in ref.items()), m.name
    nf = len(frames)
    ct_dec, our_dec = _time_pair(ct_decode, our_decode, repeat, rounds)
    ct_enc, our_enc = _time_pair(ct_encode, our_encode, repeat, rounds)
    r = {
        "frames": nf,
        "cantools_decode_us": ct_dec / nf * 1e6,
        "codec_decode_us": our_dec / nf * 1e6,
        "cantools_encode_us": ct_enc / nf * 1e6,
        "codec_encode_us": our_enc / nf * 1e6,
    }
    r["decode_ratio"] = r["cantools_decode_us"] / r["codec_decode_us"]
    r["encode_ratio"] = r["cantools_encode_us"] / r["codec_encode_us"]
    return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=300, help="cycles per timing round")
    ap.add_argument("--rounds", type=int, default=15, help="interleaved timing rounds (best is kept)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "codec.json")
    args = ap.parse_args(argv)
    sets = {layout: _frames(_cycle_messages(load_dbc(p))) for layout, p in REFERENCE_DBC.items()}
    odrive = load_dbc(VENDOR)
    sets["odrive"] = _frames([odrive.get_message_by_frame_id(i) for i in (0x09, 0x0E, 0x29, 0x2E)])
    result = {
        "what": "per-frame codec time vs cantools on the same frames, best of %d interleaved rounds" % args.rounds,
        "python": platform.python_version(), "cantools": cantools.__version__,
        "command": "python benchmarks/bench_codec.py --repeat %d --rounds %d" % (args.repeat, args.rounds),
        "sets": {name: bench(frames, args.repeat, args.rounds) for name, frames in sets.items()},
    }
    all_dec = [s["decode_ratio"] for s in result["sets"].values()]
    all_enc = [s["encode_ratio"] for s in result["sets"].values()]
    result["min_decode_ratio"], result["min_encode_ratio"] = min(all_dec), min(all_enc)
    result["goal_10x_met"] = min(all_dec + all_enc) >= 10
    text = json.dumps(result, indent=2)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
