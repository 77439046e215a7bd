"""``exo-rt bench --seconds N --out DIR``: emulator + daemon + telemetry on the bench bus.

Runs the plant emulator, the control daemon and a telemetry monitor as separate processes on
vcan0/vcan1 where the kernel has them, else on udp_multicast inside a private network namespace
that the command creates and removes (Zenoh on tcp/127.0.0.1 inside it, scouting off). It enables
the controller from the CAN panel, walks the scenario for N seconds with one progress line a
second, stops everything and writes DIR/report.json, figures/, can/, telemetry.mcap, truth.npz.
Ctrl+C (or SIGTERM) at any point stops every process in order and still writes the report of what
ran. A second Ctrl+C skips the orderly stop: the processes are killed and the namespace goes.

Exit codes: 0 success (the run completed, within 10 % of the offline run, no frame lost: report
``success``), 1 a process failed, the report is incomplete or not a success, 2 bad arguments,
130 stopped by Ctrl+C/SIGTERM (report written).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
from pathlib import Path
from typing import Any

DEFAULT_SCENARIO = "exo7-adaptive"
MODES = ("free", "lockstep")
# lockstep until the free-running bench meets the real-time criteria here (issue 11): measured
# free at 1000/500/250 Hz on this 2-core VM, none met them (the daemon's busy CPU is 0.7-1.1 ms a
# cycle at every rate; docs/benchmarks.md, real-time bench); the report says which mode ran, and
# lockstep is never reported as real time
DEFAULT_MODE = "lockstep"
DEFAULT_STATE_HZ = 250
DEFAULT_ROBOT = "exo7"
MIN_SECONDS = 2.0  # the metrics skip the first second after the enable


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seconds: {text!r} is not a number") from None
    if not math.isfinite(v) or v < MIN_SECONDS:
        raise argparse.ArgumentTypeError(f"--seconds: must be finite and >= {MIN_SECONDS:g}, got {text!r}")
    return v


def _rate(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--state-hz: {text!r} is not an integer") from None
    if not 1 <= v <= 1000 or 1000 % v:
        raise argparse.ArgumentTypeError(f"--state-hz: must divide the 1000 Hz control rate, got {text!r}")
    return v


def _loop_rate(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--rate-hz: {text!r} is not a number") from None
    if not math.isfinite(v) or not 10.0 <= v <= 1000.0:
        raise argparse.ArgumentTypeError(f"--rate-hz: must be in [10, 1000], got {text!r}")
    return v


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--dashboard: {text!r} is not a port number") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"--dashboard: port {v} outside 0..65535 (0: any free)")
    return v


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=_seconds, default=20.0, help="walking time after the enable (default 20)")
    p.add_argument("--out", type=Path, required=True, help="output folder (created; report.json goes here)")
    p.add_argument("--robot", default=DEFAULT_ROBOT,
                   help=f"the robot to walk (default {DEFAULT_ROBOT}): its shipped daemon and emulator configs "
                        "(configs/bench-robots.toml)")
    p.add_argument("--scenario", default=None,
                   help=f"offline scenario to compare with (default: the robot's adaptive walk, "
                        f"{DEFAULT_SCENARIO} for exo7); must run the daemon's law")
    p.add_argument("--seed", type=int, default=0, help="emulator and offline simulator seed (default 0)")
    p.add_argument("--transport", choices=("auto", "vcan", "netns", "netns-udp"), default="auto",
                   help="auto: vcan0/vcan1 if present, else exo_mcast (Cannelloni datagrams) in a private "
                        "namespace; netns-udp: python-can's udp_multicast there instead")
    p.add_argument("--state-hz", type=_rate, default=None,
                   help=f"telemetry rate of the state key recorded for the metrics (default {DEFAULT_STATE_HZ}, "
                        "or the loop's rate below that)")
    p.add_argument("--no-can-log", action="store_true",
                   help="do not record the CAN logs (frames_lost is then unknown: the log counts the commands)")
    p.add_argument("--mode", choices=MODES, default=DEFAULT_MODE,
                   help=f"free: the emulator's physics runs on the wall clock (real time); lockstep: one "
                        f"physics step per SYNC, the plant waits for the controller (a deterministic "
                        f"co-simulation for debugging, NOT real time) (default {DEFAULT_MODE})")
    p.add_argument("--lockstep", dest="mode", action="store_const", const="lockstep",
                   help="the same as --mode lockstep")
    p.add_argument("--rate-hz", type=_loop_rate, default=None, metavar="HZ",
                   help="control loop and physics rate (default: the shipped config's)")
    p.add_argument("--dashboard", type=_port, default=None, metavar="PORT",
                   help="also serve the browser dashboard (exo-telemetry serve) on http://127.0.0.1:PORT/ "
                        "during the run (relayed from the bench's private namespace)")
    p.add_argument("--no-offline", action="store_true", help="skip the offline simulator comparison")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def _check(args: argparse.Namespace) -> str | None:
    from exo_rt.bench.configs import _load, bench_bases
    from exo_rt.sim.scenarios import find

    try:
        daemon_base, _plant = bench_bases(args.robot)
        base = _load(daemon_base)
    except ValueError as exc:
        return str(exc)
    robot = str(base.get("model", {}).get("robot", DEFAULT_ROBOT))
    try:
        sc = find(args.scenario or "adaptive", robot)
    except ValueError as exc:
        return f"--scenario: {exc}"
    args.scenario = sc.name
    rate = float(args.rate_hz if args.rate_hz is not None else base.get("loop", {}).get("rate_hz", 1000.0))
    if args.state_hz is None:
        args.state_hz = min(DEFAULT_STATE_HZ, int(rate))
    elif args.state_hz > rate:
        return f"--state-hz {args.state_hz}: exceeds the control rate {rate:g} Hz (--rate-hz or the config's loop.rate_hz)"
    law = str(base.get("controller", {}).get("law", "ls_safeguarded"))
    if law not in sc.laws:
        return f"--scenario {args.scenario!r} does not run the daemon's law {law!r} (its laws: {list(sc.laws)})"
    out: Path = args.out
    if out.exists() and not out.is_dir():
        return f"--out {out}: exists and is not a folder"
    if out.is_dir() and (out / "report.json").exists():
        pass  # a re-run overwrites its own earlier output
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"--out {out}: cannot create: {exc.strerror or exc}"
    return None


def _progress_line(doc: dict[str, Any], elapsed: float, total: float) -> str:
    f = doc.get("f_rms_measured")
    f_txt = "-" if not f else f"{max(f):.2f} Nm (max link)"
    return (f"  t {elapsed:5.1f}/{total:.0f} s  state {doc.get('daemon_state') or doc.get('state', '?')}  "
            f"cycles {doc.get('cycle', 0)}  overruns {doc.get('overruns', 0)}  "
            f"e2e errors {doc.get('e2e_errors', 0)}  interface RMS {f_txt}")


def _f(v: Any, digits: int = 4) -> str:
    return "?" if v is None else f"{v:.{digits}f}"


def _summary(rep: dict[str, Any]) -> str:
    lines = [f"transport {rep['transport']['kind']}; walked {rep['seconds']['walked']:.1f} s; "
             f"complete {rep['complete']}; success {rep['success']}"
             + (f" ({'; '.join(rep['success_problems'])})" if rep["success_problems"] else "")]
    m, c, t, b = rep.get("metrics"), rep.get("comparison"), rep.get("timing") or {}, rep.get("bus") or {}
    if m:
        lines.append(f"  {m['law']}: stable {m['stable']}, interface RMS max "
                     f"{max(m['interface_moment_rms']):.2f} Nm, tracking RMS max {max(m['tracking_rms_deg']):.3f} deg")
    if c:
        lines.append(f"  vs offline: interface max rel diff {c['interface_moment_rms_max_rel_diff']}, "
                     f"tracking {c['tracking_rms_deg_max_rel_diff']} (within {c['tolerance']:.0%}: "
                     f"{c['within_tolerance']})")
    mode = t.get("mode")
    if mode is not None:
        what = "real time" if mode == "free" else "co-simulation: the physics waited for the controller, NOT real time"
        lines.append(f"  mode {mode} ({what}): plant/wall {_f(t.get('plant_wall_ratio'))}, executed/deadlines "
                     f"{_f(t.get('executed_ratio'))}, incomplete feedback {_f(t.get('incomplete_feedback_ratio'))}, "
                     f"overruns {_f(t.get('running_overrun_ratio'))} (baseline {_f(t.get('baseline_late_ratio'))}), "
                     f"busy p50/p99 {_f(t.get('busy_p50_us'), 0)}/{_f(t.get('busy_p99_us'), 0)} us")
    if t.get("rate_hz") is not None:
        lines.append(f"  timing: {t['rate_hz']:.1f} Hz, jitter p99 {t['period_jitter_p99_us']:.0f} us, "
                     f"compute p50/p99 {t['compute_p50_us']:.0f}/{t['compute_p99_us']:.0f} us, "
                     f"overruns {t['overrun_ratio']:.4f}")
    if b:
        lines.append(f"  bus: sent {b.get('frames_sent')}, received {b.get('frames_received')}, "
                     f"lost {b.get('frames_lost')}, late feedback slots {b.get('feedback_late_slots')}, "
                     f"e2e errors {b.get('e2e_errors')}, load {b.get('load')}")
    rp = rep.get("replay")
    if rp and "unsupported" in rp:
        lines.append(f"  replay of the CAN log: not possible: {rp['unsupported']}")
    elif rp:
        lines.append(f"  replay of the CAN log: {rp['cycles']} cycles, {rp['frames']} frames compared, "
                     f"{rp['mismatches']} differ ("
                     + ("frames placed by the daemon's read counts, " if rp.get("split_by_daemon_reads")
                        else f"{rp['regrouped_frames']} frames regrouped as read, ")
                     + 
                     f"{rp['seconds']} s)")
    lines.append(f"  faults: {rep['faults'] or 'none'}")
    for e in rep.get("failures", []) + rep.get("report_errors", []):
        lines.append(f"  ! {e.splitlines()[0]}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    problem = _check(args)
    if problem:
        print(f"exo-rt bench: {problem}", file=sys.stderr)
        return 2
    from exo_rt.bench.orchestrate import Bench, BenchOptions, StopFlag
    from exo_rt.bench.report import build
    from exo_rt.bench.transport import TransportError

    stop = StopFlag()

    def on_signal(signum: int, _frame: Any) -> None:
        if stop.requested:
            raise KeyboardInterrupt  # second request: skip the orderly stop, the launcher kills
        stop.requested, stop.signal_name = True, signal.Signals(signum).name

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    opts = BenchOptions(seconds=args.seconds, out=args.out.resolve(), scenario=args.scenario,
                        seed=args.seed, transport=args.transport, state_hz=args.state_hz,
                        can_log=not args.no_can_log, lockstep=args.mode == "lockstep",
                        dashboard_port=args.dashboard, rate_hz=args.rate_hz,
                        robot=args.robot)
    bench = Bench(opts, stop)
    try:
        try:
            rec = bench.run(lambda doc, el: print(_progress_line(doc, el, opts.seconds), flush=True))
        except TransportError as exc:
            print(f"exo-rt bench: {exc}", file=sys.stderr)
            return 2
        if stop:
            bench.say("writing the partial report")
        rep = build(rec, opts, offline=not args.no_offline, figures=not args.no_figures)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    print(_summary(rep))
    print(f"report: {opts.out / 'report.json'}")
    if stop:
        return 130
    return 0 if rep["success"] else 1
