"""What the daemon's "pipeline", "other" and "telemetry" cycle phases contain, in one process.

The daemon of the shipped bench config (exo7-bench-fd) on python-can ``virtual`` buses, its nodes
scripted (tests/frame_pin.py: smooth E2E-protected feedback answering every SYNC, the panel's
heartbeat, one Enable press), is stepped into RUNNING; then, over ``--cycles`` running cycles,
``Daemon.step`` and ``Daemon._account`` (stats record, telemetry offers: on, as the bench runs
them, Zenoh on a loopback port) are timed as the real-time loop times them (the phases of
exo_rt.loop.phases, wall ns), in blocks of 250 cycles alternating the shipped shortcuts ("fast")
and the generic code each replaces ("generic", ``_Variants``), and in a second pass every piece
between the phase stamps is timed on its own (wrappers on the instance: ~0.2 us each). Beside it, in the same run: the same pipeline stepped in a hot loop
on the daemon's own measurement (what benchmarks/bench_control_step.py times offline). Not a
test; no timing bound. Figures are p50 us per cycle.

    nice -n 19 .venv/bin/python benchmarks/bench_daemon_cycle.py [--cycles N] [--json PATH]
        [--state-hz HZ] [--only fast|generic] [--idle-ms MS]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def _timed(store: dict[str, list[int]], name: str, fn: Callable[..., Any],
           last: dict[str, Any]) -> Callable[..., Any]:
    """fn timed per call (wall ns into store[name]); its last arguments into last[name]."""
    acc = store.setdefault(name, [])
    clock = time.perf_counter_ns

    def wrapper(*a: Any, **kw: Any) -> Any:
        t = clock()
        r = fn(*a, **kw)
        acc.append(clock() - t)
        last[name] = (fn, a, kw)
        return r
    return wrapper


def _hot(fn: Callable[..., Any], a: tuple, kw: dict, reps: int) -> float:
    """p50 us of fn(*a, **kw) called back to back (warm caches), wall."""
    xs = []
    clock = time.perf_counter_ns
    for _ in range(reps):
        t = clock()
        fn(*a, **kw)
        xs.append(clock() - t)
    return _p50(xs)


def _p50(xs: list[int]) -> float:
    return round(float(np.percentile(np.asarray(xs, dtype=np.float64), 50)) / 1e3, 2) if xs else 0.0


class _Variants:
    """Switches the daemon between its shipped shortcuts and the generic code each replaces:
    the fault monitor's kernel, the kernels around the pipeline's step, the telemetry offer's
    one write of the state vectors, and the offers' inputs refreshed only when an offer takes
    them (``_publish_every_cycle``: the code before, every cycle)."""

    def __init__(self, d: Any) -> None:
        import exo_rt.telemetry.publisher as pub

        self.d, self.pub = d, pub
        self.kernel, self.glue, self.write_floats = d.monitor._kernel, d._glue, pub.write_floats

    def set(self, generic: bool) -> None:
        d = self.d
        d.monitor._kernel = None if generic else self.kernel
        d._glue = None if generic else self.glue
        self.pub.write_floats = self.pub.write_fields if generic else self.write_floats
        if generic:
            d._publish = lambda k, r: _publish_every_cycle(d, k, r)
        elif "_publish" in vars(d):
            del d._publish


def _publish_every_cycle(d: Any, k: int, r: Any) -> None:
    """Daemon._publish before issue 11's shell work: the bus counts and load and the
    adaptation's values refreshed every cycle."""
    st, tel = d.stats, d.telemetry
    if tel is None or not tel.enabled:
        if k % 16 == 0:
            d.update_bus_stats()
        return
    d.update_bus_stats()
    d._update_adapt()
    t = k * d.dt
    dm, ctrl = d.meas, d.pipeline.out.control
    tel.offer_state(k, t, dm.q, dm.v, dm.q0, ctrl.q_d, ctrl.e, dm.f, d.u_desired, d.command.u)
    if ctrl.p_hat is not None:
        tel.offer_adapt(k, t, st.p_hat, st.h_diag, st.eps)
    last = st.last
    tel.offer_timing(k, t, last.period, last.jitter, last.compute, last.overruns)
    b = st.bus
    tel.offer_bus(k, t, b.load, b.frames_rx, b.frames_tx, b.e2e_errors, b.error_frames)
    tel.offer_health(k, t, r.actions.state.name.lower(), st.faults_seen)


def build(state_hz: float) -> tuple[Any, Any, Callable[[int], Any]]:
    """The daemon (telemetry on, as the bench runs it: Zenoh on a loopback port, its rates;
    ``state_hz`` 0: telemetry off), its scripted nodes and one step."""
    import dataclasses

    import frame_pin
    from exo_rt.telemetry.config import TelemetryConfig
    from exo_rt.telemetry.testing import free_port
    from exo_rt.can.dbcload import load_dbc
    from exo_rt.loop.daemon import Daemon

    frame_pin.DRIVE_FAULT = range(0)  # the pin session's scripted drive fault and broken CRC: off
    frame_pin.BAD_CRC_CYCLE = -1
    cfg = frame_pin._config(ROOT, "fd")
    if state_hz > 0:  # exo_rt.bench.configs.daemon_doc's table
        tel = TelemetryConfig.from_dict({
            "enabled": True, "rates": {"state": state_hz, "adapt": 100, "timing": 100, "bus": 10, "health": 2},
            "zenoh": {"mode": "peer", "listen": [f"tcp/127.0.0.1:{free_port()}"], "connect": [],
                      "multicast_scouting": False}})
        cfg = dataclasses.replace(cfg, telemetry=tel)
    d = Daemon(cfg)
    messages: dict[str, Any] = {}
    for p in cfg.dbc_paths:
        for m in load_dbc(p).messages:
            messages.setdefault(m.name, m)
    nodes = frame_pin.Nodes(cfg, messages, tuple(d.robot.joint_names), presses={40: "Enable"})
    inner = d.hw
    answer_ns: list[int] = []

    class Scripted:
        def __getattr__(self, name: str) -> Any:
            return getattr(inner, name)

        def read(self, k: int, deadline_ns: int) -> Any:
            inner.start_cycle(k)
            t = time.perf_counter_ns()
            nodes.drain(k)
            nodes.answer(k)
            answer_ns.append(time.perf_counter_ns() - t)  # the nodes' work: not the daemon's
            return inner.collect(k, time.monotonic_ns())

    d.hw = Scripted()
    d.open()
    d._answer_ns = answer_ns
    return d, nodes, lambda k: d.step(k, time.monotonic_ns())


def run(cycles: int, state_hz: float = 250.0, only: str | None = None,
        idle_ms: float = 0.0) -> dict[str, Any]:
    from exo_rt.loop.daemon import _OTHER, _PIPE, _RX, _TEL, _TX
    from exo_rt.loop.lifecycle import State

    d, nodes, step = build(state_hz)
    k = 0
    try:
        while d.lifecycle.state is not State.RUNNING:
            step(k)
            k += 1
            if k > 2000:
                raise RuntimeError(f"not RUNNING after {k} cycles: {d.lifecycle.state}")
        for _ in range(200):  # warm
            step(k)
            k += 1
        eng = d.pipeline._engine
        out: dict[str, Any] = {"compiled": d.pipeline.compiled, "law": d.cfg.controller.law,
                               "reached_running_at": k - 200}
        # pass 1: the loop's phases (as exo_rt.loop.daemon._loop computes them), in blocks of
        # 250 cycles alternating the shipped shortcuts ("fast") and the generic code they replace
        # ("generic": the reference each is pinned to by its test; the code before issue 11's
        # shell work)
        generic = _Variants(d)
        names = ("rx_incl_nodes", "rx", "pipeline", "tx", "telemetry", "other", "account_less_telemetry",
                 "busy")
        both = {v: {n: [] for n in names} for v in ("fast", "generic")}
        cpus: dict[str, list[int]] = {"fast": [], "generic": []}
        fresh = elapsed1 = 0
        for c in range(cycles * 2):
            variant = only or ("generic" if (c // 250) % 2 else "fast")
            generic.set(variant == "generic")
            ph, cpu = both[variant], cpus[variant]
            del d._answer_ns[:]
            if idle_ms > 0:
                time.sleep(idle_ms * 1e-3)  # the idle time between cycles at a lower rate
            c0 = time.thread_time_ns()
            t0 = time.monotonic_ns()
            r = step(k)
            t_s = time.monotonic_ns()
            d._account(k, r, t0, t0, t0, 0)  # as the loop: stats record, telemetry, phases
            t_e = time.monotonic_ns()
            cpu.append(time.thread_time_ns() - c0)
            assert r.actions.state is State.RUNNING, r.actions.state
            nodes_ns = sum(d._answer_ns)
            row = d.phases._ns[(d.phases.n - 1) % d.phases.window]
            ph["rx_incl_nodes"].append(int(row[_RX]))
            ph["rx"].append(int(row[_RX]) - nodes_ns)
            ph["pipeline"].append(int(row[_PIPE]))
            ph["tx"].append(int(row[_TX]))
            ph["telemetry"].append(int(row[_TEL]))
            ph["other"].append(int(row[_OTHER]))
            ph["account_less_telemetry"].append(t_e - t_s - int(row[_TEL]))
            ph["busy"].append(t_e - t0 - nodes_ns)
            fresh += d.feedback.verdict.fresh
            elapsed1 += d.feedback.verdict.elapsed_periods == 1
            k += 1
        generic.set(False)
        for v in [v for v in both if both[v]["busy"]]:
            out[f"phases_p50_us_{v}"] = {n: _p50(x) for n, x in both[v].items()}
            out[f"thread_cpu_p50_us_incl_nodes_{v}"] = _p50(cpus[v])
        if only is None:
            out["generic_over_fast"] = {n: round(out["phases_p50_us_generic"][n] / f, 3) if f else None
                                        for n, f in out["phases_p50_us_fast"].items()}
        out["fresh_cycles"], out["elapsed1_cycles"], out["cycles"] = fresh, elapsed1, 2 * cycles
        out["engine_fast_closure"] = eng is not None and eng._run is not None
        out["engine_remembers_daemon_arrays"] = eng is not None and eng._vq is d.meas.q
        # pass 2: every piece on its own
        pieces: dict[str, list[int]] = {}
        last: dict[str, Any] = {}
        mon, lc, fb, pipe, gate = d.monitor, d.lifecycle, d.feedback, d.pipeline, d.gate
        saved = []
        for obj, names in ((d, ("_fill_measurement",)), (fb, ("apply",)), (pipe, ("step",)),
                           (gate, ("check",)), (mon, ("cycle", "after_detect")),
                           (lc, ("step",)), (d, ("_on_transition", "_publish", "update_bus_stats",
                                                  "_update_adapt")), (d.stats, ("record_cycle",)),
                           *(((d.telemetry, ("offer_state", "offer_adapt", "offer_timing", "offer_bus",
                                             "offer_health")),) if d.telemetry.enabled else ())):
            for n in names:
                f = getattr(obj, n)
                saved.append((obj, n))
                setattr(obj, n, _timed(pieces, f"{type(obj).__name__}.{n}", f, last))
        if mon.stuck is not None:
            saved.append((mon.stuck, "update"))
            mon.stuck.update = _timed(pieces, "StuckDetector.update", mon.stuck.update, last)
        if d.gate.joint_limit_violated is not None:
            mon._limit = _timed(pieces, "SetpointGate.joint_limit_violated", mon._limit, last)
        for _ in range(cycles):
            t0 = time.monotonic_ns()
            d._account(k, step(k), t0, t0, t0, 0)
            k += 1
        for obj, n in saved:
            delattr(obj, n)
        mon._limit = d.gate.joint_limit_violated
        out["pieces_p50_us"] = {n: _p50(v) for n, v in pieces.items()}
        # each piece again, back to back with its last arguments: the same code with warm caches
        out["pieces_hot_p50_us"] = {n: _hot(fn, a, kw, cycles) for n, (fn, a, kw) in last.items()
                                    if n != "Daemon._on_transition"}
        out["cycle_vs_hot"] = {n: round(out["pieces_p50_us"][n] / h, 2) if h else None
                               for n, h in out["pieces_hot_p50_us"].items()}
        out["pieces_calls_per_cycle"] = {n: round(len(v) / cycles, 3) for n, v in pieces.items()}
        # the same pipeline in a hot loop on the daemon's measurement (the offline figure)
        meas = d.meas
        hot = []
        for _ in range(cycles):
            t = time.perf_counter_ns()
            pipe.step(meas, 1, True)
            hot.append(time.perf_counter_ns() - t)
        out["hot_loop_pipeline_step_p50_us"] = _p50(hot)
        # control: the same hot loop, the caches flushed before each step by reading 8 MB
        flush = np.ones(1 << 20)
        cold = []
        for _ in range(cycles // 3):
            flush.sum()
            t = time.perf_counter_ns()
            pipe.step(meas, 1, True)
            cold.append(time.perf_counter_ns() - t)
        out["caches_flushed_pipeline_step_p50_us"] = _p50(cold)
        out["packed_values"] = int(mon._lo.size)
        return out
    finally:
        d.close()
        nodes.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--state-hz", type=float, default=250.0,
                    help="telemetry state rate (the bench's default 250; 0: telemetry off)")
    ap.add_argument("--only", choices=("fast", "generic"), default=None,
                    help="pass 1 with one variant only (for a sampling profile of it)")
    ap.add_argument("--idle-ms", type=float, default=0.0,
                    help="sleep between the cycles of pass 1 (the idle time of a lower loop rate: colder caches)")
    a = ap.parse_args()
    res = run(a.cycles, a.state_hz, a.only, a.idle_ms)
    res["idle_ms"] = a.idle_ms
    res["state_hz"] = a.state_hz
    text = json.dumps(res, indent=2)
    print(text)
    if a.json is not None:
        a.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
