"""``exo-rt replay LOG... --config FILE``: feed a recorded daemon session through the controller
offline and compare every frame it sends with the recording (exo_rt.loop.replay).

Exit codes: 0 bit-exact, 1 mismatches (listed: cycle, bus, frame id, expected and replayed
bytes), 2 bad arguments, config or log.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", type=Path, metavar="LOG",
                   help="the config's recording.can_log path, or the per-bus files (.blf/.asc)")
    p.add_argument("--config", type=Path, required=True, help="the daemon config the session ran with")
    p.add_argument("--max-report", type=int, default=20, help="mismatches to list (default 20)")
    p.add_argument("--stats-json", type=Path, default=None,
                   help="the run's `exo-rt run --stats-json` file: the daemon's read counts place a "
                        "separate recorder's frames (a CAN tap's, a logger's) exactly where the loop read them")
    p.add_argument("--json", action="store_true", help="result as one JSON object")


def run(args: argparse.Namespace) -> int:
    from exo_rt.loop.config import ConfigError, load_config
    from exo_rt.loop.replay import ReplayError, replay

    if args.max_report < 0:
        print(f"exo-rt replay: --max-report must be >= 0, got {args.max_report}", file=sys.stderr)
        return 2
    try:
        cfg = load_config(args.config)
        reads = None
        if args.stats_json is not None:
            try:
                reads = (json.loads(args.stats_json.read_text()).get("bus") or {}).get("reads")
            except (OSError, ValueError) as exc:
                raise ReplayError(f"--stats-json {args.stats_json}: cannot read: {exc}") from None
            if reads is None:
                raise ReplayError(f"--stats-json {args.stats_json}: no bus.reads (a daemon before read counts?)")
        res = replay(cfg, args.logs, max_report=max(args.max_report, 1), reads=reads)
    except (ConfigError, ReplayError) as exc:
        print(f"exo-rt replay: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({
            "cycles": res.cycles, "frames_compared": res.frames_compared,
            "mismatch_cycles": res.mismatch_cycles, "frames_mismatched": res.frames_mismatched, "shutdown_cycle": res.shutdown_cycle,
            "split_by_reads": res.split_by_reads, "regrouped": res.regrouped,
            "transitions": res.transitions,
            "mismatches": [{"cycle": m.cycle, "bus": m.bus, "index": m.index, "expected_id": m.expected_id,
                            "expected": m.expected.hex() if m.expected is not None else None,
                            "got_id": m.got_id, "got": m.got.hex() if m.got is not None else None}
                           for m in res.mismatches[:args.max_report]]}))
    else:
        for m in res.mismatches[:args.max_report]:
            print(m)
        stop = f", stop request inferred at cycle {res.shutdown_cycle}" if res.shutdown_cycle is not None else ""
        print(f"replayed {res.cycles} cycles, compared {res.frames_compared} frames: "
              f"{res.mismatch_cycles} cycles with mismatches{stop}")
    return 0 if res.mismatch_cycles == 0 else 1
