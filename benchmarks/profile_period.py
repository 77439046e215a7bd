"""One simulated period of the offline simulator, call by call (issue 12): what each Pinocchio
call, each numba kernel (through numba's dispatcher and through its native entry) and the Python
around them cost, and the floor a period cannot go below while Pinocchio is called per period.

    .venv/bin/python benchmarks/profile_period.py [--scenario exo7-adaptive] [--law ls_safeguarded]
        [--periods 3000] [--rounds 5] [--tag NAME]

A run of `run_law`'s compiled loop is built and advanced 0.5 s (settled state), then:
- `period_us`: whole periods of the loop (plant step, pipeline step, trace row, the sampled
  cond(M̂) of every 10th step amortised), best of rounds of process CPU time per period;
- `calls_us`: each call of the period on that state, repeated (best of rounds, per call):
  Pinocchio on the period's arguments, every kernel through the dispatcher and its entry;
- `floor_us`: the bare Pinocchio calls of one period plus, for each kernel call the period
  needs, the native entry of a kernel of the same arguments that does nothing: what one period
  costs with all the arithmetic free and no Python between the calls, and its real-time factor.
Writes benchmarks/results/profiles/period-TAG.json and prints it. Not a test (no asserts).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import time
from typing import Any, Callable

import numpy as np
import pinocchio as pin

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "profiles"


def _best(fn: Callable[[], Any], calls: int, rounds: int) -> float:
    best = float("inf")
    for _ in range(rounds):
        t0 = time.process_time()
        for _ in range(calls):
            fn()
        best = min(best, time.process_time() - t0)
    return best / calls * 1e6


def _null_kernels() -> dict[str, Any]:
    """Do-nothing kernels with the real kernels' argument types (their dispatch cost alone)."""
    from numba import njit

    from exo_rt.control.compiled import entry

    sigs = {
        "plant begin (B, I, u, t)": "int64(float64[::1], int64[::1], float64[:], float64)",
        "plant substep/end (B, I, a, s)": "int64(float64[::1], int64[::1], float64[:], int64)",
        "control pre (12 args)": "int64(float64[:, ::1], float64[::1], int64[::1], boolean[:, ::1], "
                                 "float64[:], float64[:], float64[:], float64[:], float64[:], "
                                 "float64[:], int64, boolean)",
        "control post (7 args)": "int64(float64[:, ::1], float64[::1], int64[::1], boolean[:, ::1], "
                                 "float64[:, :], float64[:], float64[:, :])",
        "trace row (9 args)": "int64(float64[:, ::1], int64, float64[::1], float64[::1], float64[::1], "
                              "float64[::1], int64[:, ::1], boolean[:, ::1], float64[:, ::1])",
        "2 arrays (B, I)": "int64(float64[::1], int64[::1])",
    }
    out = {}
    for name, sig in sigs.items():
        n_args = len(sig[sig.index("(") + 1:-1].replace("[:, ::1]", "").replace("[:, :]", "").split(","))
        src = "def f(" + ", ".join(f"a{i}" for i in range(n_args)) + "):\n    return 0\n"
        ns: dict[str, Any] = {}
        exec(src, ns)  # noqa: S102 - a generated do-nothing function of n arguments
        k = njit(sig)(ns["f"])
        out[name] = (k, entry(k))
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="exo7-adaptive")
    ap.add_argument("--law", default="ls_safeguarded")
    ap.add_argument("--periods", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--tag", default=None)
    args = ap.parse_args(argv)

    from exo_rt.control.compiled import entry, load_kernels
    from exo_rt.sim import simulator as S
    from exo_rt.sim.scenarios import get

    sc = get(args.scenario)
    S.run_law(sc, args.law, seconds=0.01, progress=None)  # kernels loaded, not timed
    n_all = args.periods * (args.rounds + 1) + 500
    robot = sc.make_robot()
    plant = sc.make_plant(robot, 0)
    law = sc.make_law(args.law, robot)
    pipe = sc.make_pipeline(robot, law)
    plant.reset(0.0)
    pipe.reset()
    from exo_rt.sim.trace import Trace
    trace = Trace(n_all, robot.nv, len(robot.link_names), robot.n_load_params)
    lo, hi = robot.joint_limits[:, 0] - 0.5, robot.joint_limits[:, 1] + 0.5
    rec = load_kernels("exo_rt.sim.compiled_trace").CompiledRecorder.build(trace, plant, pipe, lo, hi)
    assert rec is not None, "not a compiled plant and pipeline"
    dt = sc.dt
    pe, ce = plant._engine, pipe._engine
    out = pipe.out
    read = pe.read
    pstep, cstep = pe.bound_step(dt, out.u_applied), ce.bound_step(read(plant.t))
    record = S._entry_record(rec)
    samples = S._CondSamples(robot, n_all, 10, out.control.p_hat)
    state = {"k": 0, "u": np.zeros(robot.nv)}

    def period() -> None:
        k = state["k"]
        pstep(state["u"])
        t = plant.t
        cstep(t)
        state["u"] = out.u_applied
        record(k, t)
        if k % 10 == 0:
            samples.add(k, plant.truth.q)
        state["k"] = k + 1

    for _ in range(500):
        period()
    data = robot.create_data()
    period_us = _best(period, args.periods, args.rounds)
    # the cond samples' share, computed after the loop (per period)
    n_s = samples.count
    cond = np.full(n_all, np.nan)
    t0 = time.process_time()
    samples.fill(robot, data, cond)
    cond_us = (time.process_time() - t0) * 1e6 / max(1, state["k"])

    # call by call on the settled state
    R = 2000
    calls: dict[str, dict[str, float]] = {}
    model, pdata = plant._model, plant._data
    q, v, tau = (x.copy() for x in pe._qvt)
    calls["pin.aba (plant, x substeps)"] = {"us": _best(lambda: pin.aba(model, pdata, q, v, tau), R, args.rounds),
                                            "per_period": plant._S}
    cq, cv, ca = ce._xq.copy(), ce._xv.copy(), ce._xa.copy()
    pin_calls = [("pin.crba", lambda: pin.crba(ce._data._model_p if ce.np_ else ce._model_p,
                                                ce._data._data_p if ce.np_ else ce._data_p, cq))]
    pin_calls.append(("pin.nonLinearEffects", lambda: pin.nonLinearEffects(
        ce._data._model_p if ce.np_ else ce._model_p, ce._data._data_p if ce.np_ else ce._data_p, cq, cv)))
    if ce.np_:
        pi = ce._pi.copy()
        inert, jid = ce._inertias_p, ce._load_jid
        pin_calls.append(("pin.computeJointTorqueRegressor", lambda: pin.computeJointTorqueRegressor(
            robot.model, ce._data.data, cq, cv, ca)))

        def set_inertia() -> None:
            inert[jid] = pin.Inertia.FromDynamicParameters(pi)
        pin_calls.append(("Inertia.FromDynamicParameters + set (p̂ changed)", set_inertia))
    for name, fn in pin_calls:
        calls[name] = {"us": _best(fn, R, args.rounds), "per_period": 1}
    PK = load_kernels("plant_emulator.physics.compiled_kernels")
    CK = load_kernels("exo_rt.control.compiled.kernels")
    a = pin.aba(model, pdata, q, v, tau)
    u = state["u"].copy()
    kern = [("plant begin", PK.begin, (pe.B, pe.I, u, plant.t), 1),
            ("plant substep (the last one ends the period)", PK.substep, (pe.B, pe.I, a, 0), plant._S)]
    m = read(plant.t)
    pre_args = (ce.R, ce.F, ce.I, ce.FL, m.q, m.v, m.f, m.q0, m.v0, m.a0, 1, True)
    kern.append(("control pre", CK.pre, pre_args, 1))
    st = CK.pre(*pre_args)
    if st != CK.ST_DONE:
        M = pin.crba(ce._data._model_p if ce.np_ else ce._model_p, ce._data._data_p if ce.np_ else ce._data_p, cq)
        h = pin.nonLinearEffects(ce._data._model_p if ce.np_ else ce._model_p,
                                 ce._data._data_p if ce.np_ else ce._data_p, cq, cv)
        reg = (pin.computeJointTorqueRegressor(robot.model, ce._data.data, cq, cv, ca) if ce.np_
               else ce._dummy)
        kern.append(("control post", CK.post, (ce.R, ce.F, ce.I, ce.FL, M, h, reg), 1))
    tr_args = (trace._block, 600, rec.b0, rec.b1, rec.b2, rec.b3, rec.plan, rec.flags, rec.lohi)
    kern.append(("trace row", type(rec).kernel(), tr_args, 1))
    n_kernel_calls = 0
    kargs_of = {name: kargs for name, _, kargs, _ in kern}
    for name, k, kargs, per in kern:
        ep = entry(k)
        calls[name] = {"dispatcher_us": _best(lambda: k(*kargs), R, args.rounds),
                       "entry_us": _best(lambda: ep(*kargs), R, args.rounds), "per_period": per}
        n_kernel_calls += per
    if plant._engine._draw is not None:
        noise = pe._noise
        draw = pe._draw
        calls["rng.standard_normal(out=noise)"] = {"us": _best(lambda: draw(out=noise), R, args.rounds),
                                                   "per_period": 1}
    nulls = _null_kernels()
    null_us = {}
    for name, (k, ep) in nulls.items():
        kargs = {"plant begin (B, I, u, t)": (pe.B, pe.I, u, 0.0),
                 "plant substep/end (B, I, a, s)": (pe.B, pe.I, a, 0),
                 "control pre (12 args)": pre_args,
                 "control post (7 args)": kargs_of.get("control post"),
                 "trace row (9 args)": tr_args,
                 "2 arrays (B, I)": (pe.B, pe.I)}[name]
        if kargs is None:
            continue
        null_us[name] = {"dispatcher_us": _best(lambda: k(*kargs), R, args.rounds),
                         "entry_us": _best(lambda: ep(*kargs), R, args.rounds)}
    pin_us = sum(c["us"] * c["per_period"] for n, c in calls.items() if n.startswith(("pin.", "Inertia")))
    kern_entry_us = sum(c["entry_us"] * c["per_period"] for c in calls.values() if "entry_us" in c)
    kern_disp_us = sum(c["dispatcher_us"] * c["per_period"] for c in calls.values() if "dispatcher_us" in c)
    # the floor: Pinocchio + a do-nothing native entry per kernel call the period needs
    null_map = {"plant begin": "plant begin (B, I, u, t)",
                "plant substep (the last one ends the period)": "plant substep/end (B, I, a, s)",
                "control pre": "control pre (12 args)",
                "control post": "control post (7 args)", "trace row": "trace row (9 args)"}
    null_total = sum(null_us[null_map[n]]["entry_us"] * calls[n]["per_period"]
                     for n in null_map if n in calls and null_map[n] in null_us)
    floor = pin_us + null_total
    rng_us = calls.get("rng.standard_normal(out=noise)", {}).get("us", 0.0)
    res = {
        "what": "one simulated period of run_law's compiled loop, call by call (best of rounds of "
                "process CPU time)",
        "command": "python benchmarks/profile_period.py " + " ".join(argv if argv is not None else []),
        "scenario": args.scenario, "law": args.law, "dt": dt,
        "period_us": round(period_us, 2),
        "real_time_factor_loop": round(dt * 1e6 / (period_us + cond_us), 1),
        "cond_samples_us_per_period": round(cond_us, 2), "cond_samples": n_s,
        "calls_us": {n: {k: (round(x, 3) if isinstance(x, float) else x) for k, x in c.items()}
                     for n, c in calls.items()},
        "null_kernel_dispatch_us": {n: {k: round(x, 3) for k, x in c.items()} for n, c in null_us.items()},
        "sum_pinocchio_us": round(pin_us, 2),
        "sum_kernels_entry_us": round(kern_entry_us, 2),
        "sum_kernels_dispatcher_us": round(kern_disp_us, 2),
        "rng_us": round(rng_us, 2),
        "python_glue_us": round(period_us - pin_us - kern_entry_us - rng_us, 2),
        "kernel_calls_per_period": n_kernel_calls,
        "floor_us": round(floor, 2),
        "floor_real_time_factor": round(dt * 1e6 / floor, 1),
        "load_average_1min": os.getloadavg()[0],
    }
    if args.tag:
        OUT.mkdir(parents=True, exist_ok=True)
        (OUT / f"period-{args.tag}.json").write_text(json.dumps(res, indent=1, ensure_ascii=False) + "\n")
    print(json.dumps(res, indent=1, ensure_ascii=False))
    return res


if __name__ == "__main__":
    main()
