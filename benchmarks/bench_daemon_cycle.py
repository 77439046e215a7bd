"""What the daemon's "pipeline" and "other" cycle phases contain, measured in one process.

The daemon of the shipped bench config (exo7-bench-fd) on python-can ``virtual`` buses, its nodes
scripted (tests/frame_pin.py: smooth E2E-protected feedback answering every SYNC, the panel's
heartbeat, one Enable press), is stepped into RUNNING; then, over ``--cycles`` running cycles,
``Daemon.step`` is timed as the real-time loop times it (the phases of exo_rt.loop.phases, wall
ns), and in a second pass every piece between the phase stamps is timed on its own (wrappers on
the instance: ~0.2 us each). Beside it, in the same run: the same pipeline stepped in a hot loop
on the daemon's own measurement (what benchmarks/bench_control_step.py times offline). Not a
test; no timing bound. Figures are p50 us per cycle.

    nice -n 19 .venv/bin/python benchmarks/bench_daemon_cycle.py [--cycles N] [--json PATH]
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
    """Switches the daemon between its shipped shortcuts and the generic code each replaces."""

    def __init__(self, d: Any) -> None:
        self.d = d
        self.kernel = d.monitor._kernel

    def set(self, generic: bool) -> None:
        self.d.monitor._kernel = None if generic else self.kernel


def build() -> tuple[Any, Any, Callable[[int], Any]]:
    import frame_pin
    from exo_rt.can.dbcload import load_dbc
    from exo_rt.loop.daemon import Daemon

    frame_pin.DRIVE_FAULT = range(0)  # the pin session's scripted drive fault and broken CRC: off
    frame_pin.BAD_CRC_CYCLE = -1
    cfg = frame_pin._config(ROOT, "fd")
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


def run(cycles: int) -> dict[str, Any]:
    from exo_rt.loop.lifecycle import State

    d, nodes, step = build()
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
        names = ("rx_incl_nodes", "rx", "pipeline", "tx", "other", "record_cycle", "publish", "busy")
        both = {v: {n: [] for n in names} for v in ("fast", "generic")}
        cpus: dict[str, list[int]] = {"fast": [], "generic": []}
        stats = d.stats
        fresh = elapsed1 = 0
        for c in range(cycles * 2):
            variant = "generic" if (c // 250) % 2 else "fast"
            generic.set(variant == "generic")
            ph, cpu = both[variant], cpus[variant]
            del d._answer_ns[:]
            c0 = time.thread_time_ns()
            t0 = time.monotonic_ns()
            r = step(k)
            stats.record_cycle(t0, t0, r.compute_ns, r.sent_ns - t0, 0)
            t_p = time.monotonic_ns()
            d._publish(k, r)
            t_e = time.monotonic_ns()
            cpu.append(time.thread_time_ns() - c0)
            assert r.actions.state is State.RUNNING, r.actions.state
            nodes_ns = sum(d._answer_ns)
            ph["rx_incl_nodes"].append(d._t_rx)
            ph["rx"].append(d._t_rx - nodes_ns)
            ph["pipeline"].append(d._t_pipe)
            ph["tx"].append(d._t_tx)
            ph["record_cycle"].append(t_p - r.sent_ns)
            ph["publish"].append(t_e - t_p)
            ph["other"].append(t_p - t0 - d._t_rx - d._t_pipe - d._t_tx)
            ph["busy"].append(t_e - t0 - nodes_ns)
            fresh += d.feedback.verdict.fresh
            elapsed1 += d.feedback.verdict.elapsed_periods == 1
            k += 1
        generic.set(False)
        for v in both:
            out[f"phases_p50_us_{v}"] = {n: _p50(x) for n, x in both[v].items()}
            out[f"thread_cpu_p50_us_incl_nodes_{v}"] = _p50(cpus[v])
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
                           (lc, ("step",)), (d, ("_on_transition",))):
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
            step(k)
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
    a = ap.parse_args()
    res = run(a.cycles)
    text = json.dumps(res, indent=2)
    print(text)
    if a.json is not None:
        a.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
