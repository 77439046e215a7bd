"""report.json from the files a bench run wrote: the emulator's truth, the telemetry MCAP, the
daemon's --stats-json and CAN logs, plus the offline simulator's run of the same scenario.

metrics: ``exo_rt.sim.metrics.compute`` on a Trace built from the truth (q, q0, true cuff
moments, delivered torque, true load) and the daemon's telemetry (q_d, e, desired/applied
command, p̂), over the cycles the controller was running; time 0 is the enable, so the
``settle_seconds`` the offline metrics skip after the start are skipped after the enable here.
The bench emulator starts with ``[scenario] start = "on_enable"`` (configs/plant-bench.toml): held
at the user's initial posture until the daemon enables every drive, then the gait from physics
t = 0, the offline run's start; the offline run covers the same physics seconds (the lockstep
bench runs slower than the wall clock).

``success``: the run completed, the comparison is within the tolerance, ``bus.frames_lost`` is 0,
the CAN log is complete (``bus.tap_frames_lost`` 0) and replays bit for bit (``replay``: the
tap's logs through ``exo-rt replay``, the daemon's frames found by their ids; ``replay.frames``
compared, ``replay.mismatches`` 0; a bus layout replay cannot follow yet, a bus without SYNC,
is ``replay.unsupported`` and no problem of the run), and, in the default free-running mode,
the real-time criteria hold (``REALTIME_CRITERIA``, figures under ``timing``): plant seconds over
walked seconds >= 0.99, executed cycles over deadlines >= 0.97, cycles with incomplete feedback
<= 1 %, the daemon's overrun ratio <= 3 x the late ratio of a bare SCHED_FIFO sleep loop run
beside it on its CPU during the walk (exo_rt.bench.baseline; ``baseline_late_ratio``: the share of
periods in which the sleep loop woke later than the period less the daemon's median wake-up-to-end
time, ``baseline_late_threshold_us``, i.e. in which the machine alone would overrun a typical
cycle; until session 5 it was the share late by more than a whole period, which missed the
3.4-4.8 ms stalls of the VM that overran the daemon's cycles: docs/benchmarks.md), and
the daemon's busy CPU per cycle (every phase but its waits) p50 <= 15 % and p99 <= 40 % of the
period: 150 us and 400 us at the 1 kHz target, scaled with the period at a lower ``--rate-hz``
(the CPU share of one core the loop leaves to the emulator, tap and monitor is what the bound
keeps; ``timing.busy_limit_p50_us`` / ``busy_limit_p99_us`` say the bounds that applied).
``timing.mode`` says which mode ran; with ``--lockstep`` the physics waits for the controller (a
co-simulation): the real-time figures are reported but are not part of ``success`` then, and the
report says it was not real time. ``success_problems`` says which criterion failed.

Why the free-running bench can match the offline run: the offline simulator (and lockstep)
applies the command computed from x_k in the step to x_{k+1}. The free emulator does the same
only when it answers each SYNC after its latest step and each command of the cycle reaches it
before the next step; a command that arrives after the step acts a period later (one period of
extra command latency, by chance per joint and per run: the start-up fixed the phase between
the two clocks). Its clock is therefore phase-locked to the SYNCs it sees, as a synchronous
drive's is (plant_emulator.phase: bounded slew, never waiting for a SYNC, so the plant stays on
the wall clock and ``timing.plant_wall_ratio`` is measured as before); ``emulator.cmd_age_hist``
counts the steps by the age of the command they applied (index 0: the offline ordering;
``comparison.offline_ordering_ratio`` its share) and ``comparison.phase_lock`` the lock's
figures. The compared stretch ends with the walk (``walk_window``): the bench's teardown after
it is not part of the walk. The comparison itself is unchanged: no delay is modelled in the offline run, so a
bench whose commands act late says so in its ratios. The free plant does not wait through a
stall of the controller either (measured: the in-run baseline's exit at the daemon's FIFO
priority stalled it 38-54 ms at the end of each walk, and that stretch alone put the right
knee and ankle 60-200 % off; exo_rt.bench.baseline now leaves SCHED_FIFO first).

The ``emulator`` section is the emulator's DONE record (plant_emulator.stats): beside its step
lateness it counts the deadlines its free clock missed (a stall of the emulator, a step past the
next deadline) and caught up, ``deadlines_caught_up`` (``catchups``, the largest
``catchup_max_periods``, the bound ``catchup_limit_periods``), and those it skipped beyond the
bound, ``deadlines_skipped``: only the skipped ones cost physics time, so only they lower
``timing.plant_wall_ratio`` (measured on the truth's step times).

A frame is lost when it was sent and its receiver never got it: ``bus.frames_lost`` = commands
the emulator did not count (DriveCmd frames in the CAN log minus the emulator's receive counters)
+ feedback the daemon never got (E2E counter gaps in its per-node receive accounting) + SYNCs the
emulator never stepped on (cycles the daemon ran minus the emulator's SYNC steps). A frame that
arrives after its cycle's collection window is late, not lost: it is taken in the next cycle
(counted in ``bus.feedback_late_slots`` and ``timing.cycles_feedback_incomplete``, the cycles
whose controller step ran on one-cycle-old data for some slot). The tap's own gaps
(``tap_frames_lost``) say whether the CAN log is complete; SYNC is left out of them because its
counter is the cycle number, which jumps over the deadlines an overrun skips.
The state key is published below the control rate (configs.py), so the trace holds the cycles
with a state sample; RMS values are over those cycles.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from exo_rt.bench.baseline import late_ratio_over

# (key under timing, bound, "min" | "max"): the real-time part of success (free mode)
REALTIME_CRITERIA = (("plant_wall_ratio", 0.99, "min"), ("executed_ratio", 0.97, "min"),
                     ("incomplete_feedback_ratio", 0.01, "max"),
                     ("overrun_vs_baseline", 3.0, "max"),
                     ("busy_p50_us", "busy_limit_p50_us", "max"), ("busy_p99_us", "busy_limit_p99_us", "max"))
# the busy CPU bounds as fractions of the period (issue 11: 150 / 400 us of the 1 ms period)
BUSY_P50_SHARE, BUSY_P99_SHARE = 0.15, 0.40
TIMING_KEYS = {"rate_hz": "rate_hz", "period_jitter_p99_us": "jitter_p99_us",
               "compute_p50_us": "compute_p50_us", "compute_p99_us": "compute_p99_us",
               "overrun_ratio": "overrun_rate"}
# Two senders share the panel counter on purpose (ctl jumps ahead of the heartbeat:
# exo_rt.loop.operator), so its counter gaps are not losses.
NOT_COUNTED_FOR_LOSS = ("Panel", "SYNC")
PANEL_NODE = 1  # exo_rt.loop.hardware.PANEL_NODE: its counter gaps are not losses either


def _json_load(path: Path | None) -> dict[str, Any] | None:
    if path is None or not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def running_window(transitions: list[list[Any]]) -> tuple[int, int | None] | None:
    """(first cycle, end cycle or None) of the last stretch in lifecycle state running."""
    start = end = None
    for k, _old, new, _why in transitions:
        if new == "running":
            start, end = int(k), None
        elif start is not None and end is None:
            end = int(k)
    return None if start is None else (start, end)


def unwrap_cycles(sync: np.ndarray) -> np.ndarray:
    """SYNC carries the cycle modulo 2^16; the truth rows are in time order, so unwrap."""
    s = sync.astype(np.int64)
    valid = s >= 0
    out = np.full_like(s, -1)
    v = s[valid]
    if v.size:
        jumps = np.concatenate([[0], np.cumsum(np.diff(v) < -32768)])
        out[valid] = v + 65536 * jumps
    return out


def _ffill_index(seq: np.ndarray, cycles: np.ndarray) -> np.ndarray:
    """Index of the latest sample with seq <= cycle (-1 before the first)."""
    return np.searchsorted(seq, cycles, side="right") - 1


def bench_trace(truth: dict[str, np.ndarray], state: np.ndarray, adapt: np.ndarray | None,
                window: tuple[int, int | None], n_p: int) -> Any:
    """The Trace of the running cycles that have a telemetry state sample (module docstring)."""
    from exo_rt.sim.trace import Trace

    cyc = unwrap_cycles(truth["sync"])
    k0, k1 = window
    k1 = int(cyc.max()) + 1 if k1 is None else k1
    # one truth row per cycle: the first step of each SYNC cycle
    rows = np.flatnonzero((cyc >= k0) & (cyc < k1))
    if rows.size:
        _, first = np.unique(cyc[rows], return_index=True)
        rows = rows[first]
    seq = state["seq"].astype(np.int64)
    order = np.argsort(seq, kind="stable")
    state, seq = state[order], seq[order]
    pos = np.searchsorted(seq, cyc[rows])
    hit = (pos < seq.size) & (seq[np.minimum(pos, seq.size - 1)] == cyc[rows])
    rows, pos = rows[hit], pos[hit]
    n, m = truth["q"].shape[1], truth["f_true"].shape[1]
    tr = Trace(max(1, rows.size), n, m, n_p)
    if rows.size == 0:
        return tr
    t_all = truth["t"]
    # from the enable on: before it the emulator holds the plant at t = 0 (repeated times)
    i0 = int(rows[0])
    a_all = np.zeros_like(truth["v"])
    if t_all.size - i0 > 1:
        with np.errstate(divide="ignore", invalid="ignore"):  # a free-run repeat of t, if any
            a_all[i0:] = np.nan_to_num(np.gradient(truth["v"][i0:], t_all[i0:], axis=0),
                                       nan=0.0, posinf=0.0, neginf=0.0)
    k = rows.size
    t_enable = t_all[rows[0]]
    tr.t[:k] = t_all[rows] - t_enable
    tr.q[:k], tr.v[:k], tr.a_est[:k] = truth["q"][rows], truth["v"][rows], a_all[rows]
    tr.q_user[:k], tr.f_true[:k], tr.tau_act[:k] = truth["q_user"][rows], truth["f_true"][rows], truth["tau_act"][rows]
    st = state[pos]
    tr.q_d[:k], tr.e[:k], tr.f_meas[:k] = st["q_d"], st["e"], st["f"]
    tr.u_desired[:k], tr.u_applied[:k] = st["u_desired"], st["u_applied"]
    tr.limited[:k] = np.any(np.abs(st["u_desired"] - st["u_applied"]) > 1e-9, axis=1)
    if n_p:
        tr.p_true[:k] = truth["p_true"][rows]
        if adapt is not None and len(adapt):
            aseq = adapt["seq"].astype(np.int64)
            ao = np.argsort(aseq, kind="stable")
            idx = _ffill_index(aseq[ao], cyc[rows])
            ok = idx >= 0
            tr.p_hat[:k][ok] = adapt["p_hat"][ao][idx[ok]]
    tr.k = k
    return tr


DRIVE_COMMAND_ROLES = ("command", "drive_request", "drive_reset")  # the frames the drives take


def run_bus(daemon_config: Path) -> tuple[Any, set[int]]:
    """The robot the run's daemon config names and the frame ids of its drives' commands (the
    signal map's command, drive_request and drive_reset entries, whatever the drive profile)."""
    from exo_rt.loop.config import load_config

    cfg = load_config(daemon_config, budget_check=False)
    ids = {r.frame_id for r in cfg.bus.smap.refs.values() if r.role in DRIVE_COMMAND_ROLES}
    return cfg.robot, ids


def walk_window(truth_path: Path, window: tuple[int, int | None], walk_end: float | None,
                now: tuple[float, float] | None = None) -> tuple[int, int | None]:
    """The running window cut at the end of the walk (``walk_end``: wall clock, s): the bench's
    own teardown after it (stopping the baseline, then the daemon) is not walking, and a free
    plant keeps moving through any pause it causes. ``now``: (time.time(), time.monotonic()) to
    map the wall clock onto the truth's monotonic ``wall`` column (default: read now)."""
    import time

    from plant_emulator.truth import load_truth

    if walk_end is None:
        return window
    truth = load_truth(truth_path)
    if "wall" not in truth:
        return window
    real, mono = now if now is not None else (time.time(), time.monotonic())
    end_mono = walk_end - (real - mono)
    cyc = unwrap_cycles(truth["sync"])
    rows = np.flatnonzero((truth["wall"] <= end_mono) & (cyc >= 0))
    if rows.size == 0:
        return window
    last = int(cyc[rows].max()) + 1
    k0, k1 = window
    return (k0, last if k1 is None else min(k1, last))


def metrics_from_files(truth_path: Path, mcap: Path, window: tuple[int, int | None],
                        law: str, robot: Any = None) -> dict[str, Any]:
    from exo_rt.sim.metrics import compute
    from exo_rt.telemetry.recorder import read_arrays
    from plant_emulator.truth import load_truth

    if robot is None:
        from exo_rt.model import load_exo7

        robot = load_exo7()
    truth = load_truth(truth_path)
    _device, arrays = read_arrays(mcap)
    if "state" not in arrays:
        raise ValueError(f"{mcap}: no state samples")
    tr = bench_trace(truth, arrays["state"], arrays.get("adapt"), window, robot.n_load_params)
    if tr.k == 0:
        raise ValueError("no cycle of the running stretch has both truth and telemetry")
    out = compute(tr, robot, law)
    out["cycles_in_trace"] = int(tr.k)
    return out


def offline_metrics(scenario: str, law: str, seconds: float, seed: int,
                    rate_hz: float | None = None) -> dict[str, Any]:
    """The offline simulator's run of ``scenario``; at the bench's control rate if given (the
    same discretisation as the bench's controller and plant)."""
    import dataclasses

    from exo_rt.sim.metrics import compute
    from exo_rt.sim.scenarios import get
    from exo_rt.sim.simulator import run_law

    sc = get(scenario)
    if rate_hz is not None and abs(sc.dt * rate_hz - 1.0) > 1e-9:
        sc = dataclasses.replace(sc, dt=1.0 / rate_hz)
    res = run_law(sc, law, seconds, seed, progress=None)
    out = compute(res.trace, res.robot, law, stopped_early=res.stopped_early)
    out["scenario"], out["seed"], out["wall_seconds"] = scenario, seed, res.wall_seconds
    return out


def compare(bench: dict[str, Any], offline: dict[str, Any], tol: float = 0.10) -> dict[str, Any]:
    """Per-link/joint ratios bench / offline of the interface-moment and tracking RMS."""
    out: dict[str, Any] = {"tolerance": tol}
    ok = True
    for key in ("interface_moment_rms", "tracking_rms_deg"):
        b, o = bench.get(key) or [], offline.get(key) or []
        ratios = [bv / ov if ov else None for bv, ov in zip(b, o)]
        out[f"{key}_ratio"] = [None if r is None else round(r, 4) for r in ratios]
        worst = max((abs(r - 1) for r in ratios if r is not None), default=None)
        out[f"{key}_max_rel_diff"] = None if worst is None else round(worst, 4)
        ok = ok and worst is not None and worst <= tol
    out["within_tolerance"] = ok
    return out


def command_ordering(plant_done: dict[str, Any] | None) -> dict[str, Any]:
    """How the free emulator's steps applied the commands (module docstring): the share of steps
    in the offline ordering (the command answered the state of the step before) from its
    ``cmd_age_hist``; None in lockstep, which steps on SYNC (the ordering by construction)."""
    hist = (plant_done or {}).get("cmd_age_hist")
    total = sum(hist) if hist else 0
    return {"command_age_hist": hist or None,
            "offline_ordering_ratio": round(hist[0] / total, 6) if total else None,
            "phase_lock": (plant_done or {}).get("phase_lock")}


def timing_from_stats(stats: dict[str, Any] | None) -> dict[str, Any]:
    if not stats:
        return {k: None for k in TIMING_KEYS}
    t = stats.get("timing", {})
    out = {k: t.get(src) for k, src in TIMING_KEYS.items()}
    out["cycles"], out["overruns"] = t.get("cycles"), t.get("overruns")
    hist = ((stats.get("bus") or {}).get("frames_per_cycle_hist"))
    need = (stats.get("bus") or {}).get("expected_per_cycle")
    # every cycle with fewer than the expected frames in its window, nodes' start-up included
    out["cycles_feedback_incomplete"] = int(sum(hist[:need])) if hist and need else None
    return out


def _ratio(a: Any, b: Any) -> float | None:
    try:
        return round(float(a) / float(b), 6) if b else None
    except (TypeError, ValueError):
        return None


def plant_wall_from_truth(truth_path: Path | None, window: tuple[int, int | None] | None) -> float | None:
    """Physics seconds over wall seconds across the truth rows of the running cycles (the
    emulator's ``wall`` column: each step's start on the monotonic clock)."""
    if truth_path is None or window is None or not Path(truth_path).is_file():
        return None
    from plant_emulator.truth import load_truth

    truth = load_truth(truth_path)
    if "wall" not in truth:
        return None
    cyc = unwrap_cycles(truth["sync"])
    k0, k1 = window
    sel = cyc >= k0 if k1 is None else (cyc >= k0) & (cyc < k1)
    rows = np.flatnonzero(sel & np.isfinite(truth["wall"]))
    if rows.size < 2:
        return None
    i, j = int(rows[0]), int(rows[-1])
    wall = float(truth["wall"][j] - truth["wall"][i])
    return round(float(truth["t"][j] - truth["t"][i]) / wall, 6) if wall > 0 else None


def realtime_timing(stats: dict[str, Any] | None, plant_done: dict[str, Any] | None,
                    baseline: dict[str, Any] | None, mode: str,
                    plant_wall: float | None, target_rate_hz: float = 1000.0) -> dict[str, Any]:
    """The real-time figures (module docstring) from the daemon's ``realtime`` stats (running
    cycles: executed, deadlines, overruns, phase breakdown, feedback policy counts), the
    emulator's DONE (its step breakdown, its own plant/wall ratio) and the baseline's DONE."""
    rt = (stats or {}).get("realtime") or {}
    run = rt.get("running") or {}
    phases = rt.get("phases") or {}
    fb = rt.get("feedback") or {}
    busy = phases.get("busy") or {}
    cpu = rt.get("cpu") or {}
    executed = run.get("executed")
    active = rt.get("active") or {}
    base_ratio, threshold = baseline_late_ratio(baseline, active.get("p50_us"), target_rate_hz)
    overrun_ratio = _ratio(run.get("overruns"), executed)
    if plant_wall is None:
        plant_wall = (plant_done or {}).get("plant_wall_ratio")
    out: dict[str, Any] = {
        "mode": mode,
        "real_time": mode == "free",
        "plant_wall_ratio": plant_wall,
        "executed": executed, "deadlines": run.get("deadlines"),
        "executed_ratio": _ratio(executed, run.get("deadlines")),
        "incomplete_feedback_cycles": fb.get("incomplete"),
        "incomplete_feedback_ratio": _ratio(fb.get("incomplete"), fb.get("cycles")),
        "running_overrun_ratio": overrun_ratio,
        "baseline_late_ratio": base_ratio,
        "baseline_late_threshold_us": threshold,
        "daemon_active_us": active or None,
        "baseline": baseline,
        "overrun_vs_baseline": (None if overrun_ratio is None or base_ratio is None else
                                (0.0 if overrun_ratio == 0 else
                                 (round(overrun_ratio / base_ratio, 3) if base_ratio else float("inf")))),
        # busy: the loop thread's CPU time per running cycle (its waits cost none); the wall
        # time of the non-waiting phases beside it (includes waiting for a core or the GIL)
        "busy_p50_us": cpu.get("p50_us"), "busy_p99_us": cpu.get("p99_us"),
        "target_rate_hz": target_rate_hz,
        "busy_limit_p50_us": round(BUSY_P50_SHARE * 1e6 / target_rate_hz, 3),
        "busy_limit_p99_us": round(BUSY_P99_SHARE * 1e6 / target_rate_hz, 3),
        "busy_wall_p50_us": busy.get("p50_us"), "busy_wall_p99_us": busy.get("p99_us"),
        "daemon_cycle": phases or None,
        # running cycles busy (wall, waits excluded) over half a period: phases and CPU each
        "daemon_slow_cycles": rt.get("slow_cycles"), "daemon_slow_total": rt.get("slow_total"),
        "emulator_step": (plant_done or {}).get("phases"),
        "feedback_policy": fb or None,
    }
    return out


def baseline_late_ratio(baseline: dict[str, Any] | None, active_p50_us: float | None,
                        rate_hz: float) -> tuple[float | None, float | None]:
    """The share of the baseline's periods in which the machine held the daemon's CPU longer
    than a period leaves free (the period less the daemon's median wake-up-to-end time), and
    that threshold (us): a stall that long overruns a typical cycle whatever its code does, so
    this is the overrun ratio the machine alone gives (exo_rt.bench.baseline)."""
    if not baseline or active_p50_us is None or not rate_hz:
        return None, None
    threshold = round(max(0.0, 1e6 / rate_hz - active_p50_us), 1)
    return late_ratio_over(baseline, threshold), threshold


def realtime_problems(timing: dict[str, Any]) -> list[str]:
    """The failed real-time criteria of ``timing`` (unknown figures fail: nothing is assumed)."""
    problems = []
    for key, bound, kind in REALTIME_CRITERIA:
        v = timing.get(key)
        if isinstance(bound, str):  # a bound computed for the run (the busy CPU's, from the period)
            bound = timing.get(bound)
            if bound is None:
                problems.append(f"real time: timing.{key}'s bound unknown")
                continue
        if v is None:
            problems.append(f"real time: timing.{key} unknown")
        elif (kind == "min" and not v >= bound) or (kind == "max" and not v <= bound):
            problems.append(f"real time: timing.{key} = {v} ({'>=' if kind == 'min' else '<='} {bound} needed)")
    return problems


def _e2e_checkers(dbc_paths: list[Path]) -> tuple[dict[int, Any], dict[int, str]]:
    from exo_rt.can.codec import Codec
    from exo_rt.can.dbcload import load_dbc
    from exo_rt.can.e2e import E2EError, E2EProfile

    profiles, names = {}, {}
    for p in dbc_paths:
        for msg in load_dbc(p).messages:
            names[msg.frame_id] = msg.name
            try:
                profiles[msg.frame_id] = E2EProfile.from_codec(Codec(msg))
            except E2EError:
                continue  # DriveDiag carries no E2E
    return profiles, names


def bus_from_logs(logs: dict[str, Path], dbc_paths: list[Path], loads: dict[str, float],
                  plant_done: dict[str, Any] | None, stats: dict[str, Any] | None,
                  command_ids: set[int] | None = None) -> dict[str, Any]:
    """Per bus: the daemon's sent/received counters (--stats-json), the load and the frames lost
    as the bench's CAN tap saw them (E2E counter gaps per frame id, every sender), and the
    commands lost toward the emulator (drive command frames on the bus, ``command_ids``, minus
    those it counted; default: the frames named DriveCmd_*)."""
    from exo_rt.can.e2e import E2EChecker
    from exo_rt.can.recording import read_log

    profiles, names = _e2e_checkers(dbc_paths)
    ports = ((stats or {}).get("bus") or {}).get("ports") or {}
    out: dict[str, Any] = {"per_bus": {}}
    total = {"frames_sent": 0, "frames_received": 0, "tap_frames_lost": 0, "e2e_errors": 0}
    drivecmd = 0
    for bus, path in logs.items():
        chk = E2EChecker([p for fid, p in profiles.items() if names[fid] not in NOT_COUNTED_FOR_LOSS],
                         age_budget=1_000_000)
        seen = 0
        for i, msg in enumerate(read_log(path)):
            if msg.is_error_frame:
                continue
            seen += 1
            chk.check(msg.arbitration_id, bytes(msg.data), i)
            if (msg.arbitration_id in command_ids if command_ids is not None
                    else names.get(msg.arbitration_id, "").startswith("DriveCmd_")):
                drivecmd += 1
        lost = sum(c.lost for c in chk.counters.values())
        e2e = sum(c.corrupted for c in chk.counters.values())
        port = ports.get(bus) or {}
        row = {"load": loads.get(bus), "frames_sent": port.get("sent"), "frames_received": port.get("received"),
               "frames_on_bus_seen": seen, "tap_frames_lost": lost, "e2e_errors": e2e,
               "send_failed": port.get("send_failed"), "error_frames": port.get("error_frames"), "log": str(path)}
        out["per_bus"][bus] = row
        for k in total:
            total[k] += int(row[k] or 0)
    cmds_rx = None
    if plant_done is not None:
        cmds_rx = sum(int(plant_done.get(k, 0)) for k in ("cmds_ok", "cmds_bad_e2e", "cmds_invalid"))
    # without a CAN log nothing counts the commands that were on the bus
    cmds_lost = None if cmds_rx is None or not logs else max(0, drivecmd - cmds_rx)
    out["commands_to_emulator"] = {"on_bus": drivecmd, "received": cmds_rx, "lost": cmds_lost}
    out.update(total)
    if not logs:
        out["tap_frames_lost"] = None
    sbus = (stats or {}).get("bus") or {}
    nodes = (sbus.get("rx_accounting") or {}).get("e2e_nodes") or {}
    fb_lost = sum(int(c.get("lost", 0)) for n, c in nodes.items() if int(n) != PANEL_NODE) if nodes else None
    cycles = ((stats or {}).get("timing") or {}).get("cycles")
    # cycles whose SYNC reached the emulator (free mode answers them without stepping on them)
    steps = (plant_done or {}).get("sync_cycles", (plant_done or {}).get("sync_steps"))
    syncs_lost = None if cycles is None or steps is None else max(0, int(cycles) - int(steps))
    out["commands_lost"] = cmds_lost
    out["feedback_lost_at_daemon"] = fb_lost
    out["syncs_lost"] = syncs_lost
    parts = (cmds_lost, fb_lost, syncs_lost)
    out["frames_lost"] = None if any(v is None for v in parts) else sum(parts)
    # from the moment every node was alive (misses while nodes start are nodes still starting)
    missing = sbus.get("missing_per_slot_since_alive", sbus.get("missing_per_slot")) or {}
    out["feedback_late_slots"] = int(sum(missing.values()))
    out["load"] = {b: v["load"] for b, v in out["per_bus"].items()}
    return out


def measured_loads(logs: dict[str, Path], fd: bool, bitrate: int, data_bitrate: int,
                   per_bus: dict[str, dict[str, Any]] | None = None) -> dict[str, float]:
    """Bus time of every logged frame (worst-case stuffing, exo_rt.can.busload) over the log span;
    ``per_bus``: a bus's own fd / bitrate / data_bitrate (its [[bus]] table) over the defaults."""
    from exo_rt.can.busload import FrameSpec, frame_bits_and_time
    from exo_rt.can.recording import read_log

    out = {}
    defaults = (fd, bitrate, data_bitrate)
    for bus, path in logs.items():
        t = (per_bus or {}).get(bus) or {}
        fd = bool(t.get("fd", defaults[0]))
        bitrate = int(t.get("bitrate") or defaults[1])
        data_bitrate = int(t.get("data_bitrate") or defaults[2])
        busy, t0, t1 = 0.0, math.inf, -math.inf
        cache: dict[int, float] = {}
        for msg in read_log(path):
            if msg.is_error_frame:
                continue
            t0, t1 = min(t0, msg.timestamp), max(t1, msg.timestamp)
            n = len(msg.data)
            if n not in cache:
                spec = FrameSpec(name="", id=msg.arbitration_id, length=n, extended=msg.is_extended_id,
                                 fd=fd, brs=fd, per_second=0.0)
                cache[n] = frame_bits_and_time(spec, bitrate, data_bitrate)[1]
            busy += cache[n]
        out[bus] = round(busy / (t1 - t0), 4) if t1 > t0 else None
    return out


def replay_logs(daemon_cfg: Path, logs: dict[str, Path], stats: dict[str, Any] | None = None) -> dict[str, Any]:
    """The bench's own CAN logs (the tap's) through the daemon's code offline (exo_rt.loop.replay):
    every frame the daemon sent, recomputed from the frames it read, compared byte for byte; the
    daemon's read counts (its stats' ``bus.reads``) say which cycle read each of the tap's frames."""
    import time

    from exo_rt.loop.config import load_config
    from exo_rt.loop.replay import ReplayUnsupported, replay

    t0 = time.perf_counter()
    reads = ((stats or {}).get("bus") or {}).get("reads")
    try:
        res = replay(load_config(daemon_cfg), [logs[b] for b in sorted(logs)], max_report=5, reads=reads)
    except ReplayUnsupported as exc:  # said in the report; not a failure of the run
        return {"unsupported": str(exc)}
    return {"cycles": res.cycles, "frames": res.frames_compared, "mismatches": res.frames_mismatched,
            "regrouped_frames": res.regrouped, "split_by_daemon_reads": res.split_by_reads,
            "mismatch_cycles": res.mismatch_cycles, "first_mismatches": [str(m) for m in res.mismatches],
            "seconds": round(time.perf_counter() - t0, 1)}


def _file_list(out: Path) -> dict[str, Any]:
    files: dict[str, Any] = {}
    for name, pattern in (("report", "report.json"), ("daemon_config", "daemon.toml"),
                          ("plant_config", "plant.toml"), ("truth", "truth.npz"),
                          ("telemetry", "telemetry.mcap"), ("daemon_stats", "daemon-stats.json")):
        p = out / pattern
        if p.exists() or name == "report":
            files[name] = str(p)
    files["can_logs"] = sorted(str(p) for p in (out / "can").glob("*.blf"))
    files["figures"] = sorted(str(p) for p in (out / "figures").glob("*.png"))
    files["logs"] = sorted(str(p) for p in (out / "logs").glob("*"))
    return files


def _guard(errors: list[str], what: str, fn: Any, *args: Any) -> Any:
    """Run one part of the report; a partial run (Ctrl+C) may lack its inputs, so record why."""
    try:
        return fn(*args)
    except Exception as exc:  # the report must still be written with what is there
        errors.append(f"{what}: {type(exc).__name__}: {exc}")
        return None


def build(rec: Any, opts: Any, *, offline: bool = True, figures: bool = True) -> dict[str, Any]:
    """report.json (module docstring) from a RunRecord; writes it and the figures into opts.out."""
    out: Path = opts.out
    errors: list[str] = []
    stats = _json_load(rec.stats_json)
    transitions = (stats or {}).get("transitions") or [
        [t.get("cycle"), t.get("old"), t.get("new"), t.get("reason")]
        for t in ((rec.monitor_done or {}).get("transitions_seen") or [])]
    window = running_window(transitions)
    metrics = None
    robot, command_ids = _guard(errors, "daemon config", run_bus, rec.configs.daemon) or (None, None)
    if window is None:
        errors.append("metrics: the controller never reached running")
    elif rec.truth is not None and rec.mcap is not None:
        started = getattr(rec, "walk_started", None)
        walk_end = None if started is None else started + float(rec.walk_seconds)
        compared = _guard(errors, "walk end", walk_window, rec.truth, window, walk_end) or window
        metrics = _guard(errors, "metrics", metrics_from_files, rec.truth, rec.mcap, compared, rec.configs.law,
                         robot)
    walked = round(float(rec.walk_seconds), 3)
    off = None
    # the physics seconds the bench walked (its trace's time axis starts at the enable)
    plant_seconds = float(metrics["seconds_simulated"]) if metrics else walked
    if offline and walked > 0:
        off = _guard(errors, "offline", offline_metrics, opts.scenario, rec.configs.law,
                     max(plant_seconds, 1.5), opts.seed, getattr(rec.configs, "rate_hz", None))
    logs = {p.stem.split("-", 1)[1]: p for p in sorted((out / "can").glob("bus-*.blf"))}
    from exo_rt.loop.cli_ctl import config_dbc_paths
    dbcs = list(config_dbc_paths(rec.configs.daemon))
    per_bus = {b["name"]: b for b in rec.transport.buses}
    loads = _guard(errors, "bus load", measured_loads, logs, True, 1_000_000, 5_000_000, per_bus) or {}
    bus = _guard(errors, "bus", bus_from_logs, logs, dbcs, loads, rec.plant_done, stats, command_ids)
    if bus is not None and stats:
        bus["daemon_e2e_errors"] = int(sum(stats.get("e2e_errors") or []))
        bus["daemon_missing_per_slot"] = (stats.get("bus") or {}).get("missing_per_slot")
        bus["daemon_missing_per_slot_since_alive"] = (stats.get("bus") or {}).get(
            "missing_per_slot_since_alive")
        bus["daemon_late_frames"] = (stats.get("bus") or {}).get("late_frames")
    replayed = _guard(errors, "replay", replay_logs, rec.configs.daemon, logs, stats) if logs else None
    if figures and rec.mcap is not None and rec.mcap.is_file():
        from exo_rt.telemetry.plot import plot_recording
        _guard(errors, "figures", plot_recording, rec.mcap, out / "figures")
    # faults while or after the controller ran; those before the first enable are the drives'
    # watchdog latched while no controller ran, cleared by the bench's operator reset
    first_run = next((k for k, _a, b, _w in transitions if b == "running"), None)
    faults = [{"cycle": k, "from": a, "to": b, "reason": why} for k, a, b, why in transitions
              if b in ("safe_stop", "fault") and not (a == "safe_stop" and b == "fault")
              and why != "shutdown"  # the bench's own orderly stop (SIGTERM ramp), not a fault
              and first_run is not None and k >= first_run]
    complete = rec.phase == "done" and not rec.failures and not errors and not faults
    comparison = compare(metrics, off) if metrics and off else None
    if comparison is not None:
        comparison.update(command_ordering(rec.plant_done))
    problems = []
    if not complete:
        problems.append("run not complete (phase, failures, report errors or faults)")
    if off is None:  # --no-offline, or the offline run failed (then it is in errors)
        problems.append("no offline run to compare with (--no-offline, nothing walked, or its error)")
    elif not (comparison and comparison["within_tolerance"]):
        problems.append("bench metrics not within the tolerance of the offline run")
    if bus is None or bus.get("frames_lost") != 0:
        problems.append(f"frames lost: {None if bus is None else bus.get('frames_lost')}")
    if bus is not None and logs and bus.get("tap_frames_lost") != 0:
        problems.append(f"CAN log incomplete: the tap missed {bus.get('tap_frames_lost')} frames")
    if replayed and "unsupported" in replayed:
        pass  # this bus layout cannot be replayed yet (replay.unsupported says why)
    elif not (replayed and replayed["frames"] > 0 and replayed["mismatches"] == 0):
        problems.append("the CAN log does not replay bit for bit: "
                        + (f"{replayed['mismatches']} of {replayed['frames']} frames differ" if replayed
                           else "no replay (no CAN log, or it failed: report_errors)"))
    mode = getattr(rec.configs, "mode", "lockstep")
    timing = timing_from_stats(stats)
    plant_wall = _guard(errors, "plant/wall", plant_wall_from_truth, rec.truth, window)
    timing.update(realtime_timing(stats, rec.plant_done, getattr(rec, "baseline_done", None), mode,
                                  plant_wall, float(getattr(rec.configs, "rate_hz", 1000.0))))
    rt_problems = realtime_problems(timing)
    timing["realtime_criteria_met"] = not rt_problems
    if mode == "free":
        problems.extend(rt_problems)
    report: dict[str, Any] = {
        "transport": {**rec.transport.to_report(), **rec.launcher_identity,
                      "sched_fifo": rec.priorities, "cpus": getattr(rec, "cpus", None)},
        "success": not problems, "success_problems": problems,
        "seconds": {"requested": opts.seconds, "walked": walked, "plant": round(plant_seconds, 3)},
        "scenario": opts.scenario, "seed": opts.seed, "law": rec.configs.law,
        "complete": complete,
        "phase_reached": rec.phase, "stopped_by": rec.stopped_by,
        "metrics": metrics, "offline": off,
        "comparison": comparison,
        "timing": timing,
        "bus": bus,
        "replay": replayed,
        "faults": faults,
        "transitions": transitions,
        "failures": rec.failures, "report_errors": errors,
        "exit_codes": rec.exit_codes,
        "cpu_share_during_walk": getattr(rec, "cpu_share", None),
        "steal_ms_during_walk": getattr(rec, "steal_ms", None),
        "emulator": rec.plant_done, "can_tap": rec.canlog_done, "telemetry": {k: v for k, v in (rec.monitor_done or {}).items()
                                                  if k != "transitions_seen"},
        "progress": rec.progress,
    }
    report["files"] = _file_list(out)
    (out / "report.json").write_text(json.dumps(_clean(report), indent=1, default=_jsonable,
                                                allow_nan=False))
    return report


def _jsonable(o: Any) -> Any:
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)


def _clean(o: Any) -> Any:
    """NaN/inf -> null: strict JSON readers reject them (same rule as the telemetry JSON)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o
