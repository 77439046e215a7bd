"""Sweep throughput: trials per minute for exo7 and the 1-DOF model, on Ray Tune with 1 and 2
worker processes, against the same trials run one after the other in this process (the
baseline of the same run). Writes benchmarks/results/sweep.json. Not a test (no asserts).

    .venv/bin/python benchmarks/bench_sweep.py [--trials 6] [--exo7-seconds 2] [--onedof-seconds 5]

The Ray rows time the Tune phase only (from the first trial submitted to the last result); Ray's
start-up and the no-control reference runs are reported beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

EXO7 = """
[sweep]
base = "exo7-bench-fd"
scenario = "exo7-adaptive"
seconds = {seconds}
settle_seconds = 0.5
search = "grid"
[settings]
"controller.impedance.Kd" = {{low = 60.0, high = 160.0, num = {trials}}}
[[loads]]
name = "b50"
mass = 50.0
inertia = 1.0
cog_height = 0.32
"""

ONEDOF = """
[sweep]
scenario = "paper-1dof"
seconds = {seconds}
settle_seconds = 1.0
search = "grid"
[settings]
"controller.impedance.Kd" = {{low = 60.0, high = 160.0, num = {trials}}}
[[constraints]]
"""


def _spec(text: str, folder: Path):
    from exo_rt.sweep.spec import load_sweep

    p = folder / "bench.toml"
    p.write_text(text.replace("[[constraints]]\n", ""))
    return load_sweep(p)


def _in_process(spec, refs) -> float:
    from exo_rt.sweep.engine import trial_rows

    t0 = time.perf_counter()
    for point in spec.grid_points():
        rows, _ = trial_rows(spec, point, refs)
        assert not any(r["error"] for r in rows), rows[0]["error"]
    return time.perf_counter() - t0


def _on_ray(spec, workers: int, folder: Path) -> dict:
    from exo_rt.sweep import engine

    out = folder / f"ray{workers}"
    out.mkdir()
    t0 = time.perf_counter()
    handle = engine.start_ray(None, workers, out)
    t1 = time.perf_counter()
    try:
        refs = engine._references(spec, out, None)
        t2 = time.perf_counter()
        engine._tune(spec, out, refs, out / engine.EXPERIMENT, False, None)
        t3 = time.perf_counter()
    finally:
        handle.stop()
    n = len(engine._read_jsonl(out / engine.TRIALS_JSONL))
    assert n == spec.n_trials, (n, spec.n_trials)
    return {"workers": workers, "ray_start_s": t1 - t0, "references_s": t2 - t1,
            "tune_s": t3 - t2, "trials_per_min": 60.0 * n / (t3 - t2)}


def bench(name: str, text: str, trials: int, seconds: float) -> dict:
    from exo_rt.sweep import engine

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        spec = _spec(text.format(trials=trials, seconds=seconds), folder)
        # references and one warm-up trial in this process: numba's cache and the imports are
        # loaded before the baseline is timed, as a Ray worker has them after its first trial
        from exo_rt.sim.batch import reference_spec, run

        refs = {c.key: run(reference_spec(engine._run_spec(spec, {}, c, None))).metrics for c in spec.cases}
        engine.trial_rows(spec, spec.grid_points()[0], refs)
        base = _in_process(spec, refs)
        ray1 = _on_ray(spec, 1, folder)
        ray2 = _on_ray(spec, 2, folder)
    runs = spec.n_trials * len(spec.cases)
    one = 60.0 * spec.n_trials / base
    return {"model": name, "trials": spec.n_trials, "cases_per_trial": len(spec.cases),
            "sim_seconds_per_run": seconds, "in_process_s": base, "in_process_trials_per_min": one,
            "in_process_real_time_factor": runs * seconds / base, "ray_1_worker": ray1,
            "ray_2_workers": ray2, "ray1_vs_in_process": ray1["trials_per_min"] / one,
            "scaling_2_vs_1_workers": ray2["trials_per_min"] / ray1["trials_per_min"]}


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--exo7-seconds", type=float, default=2.0)
    ap.add_argument("--onedof-seconds", type=float, default=5.0)
    a = ap.parse_args()
    res = {"load_average_before": os.getloadavg(),
           "exo7": bench("exo7 (exo7-adaptive, ls_safeguarded)", EXO7, a.trials, a.exo7_seconds),
           "onedof": bench("1-DOF (paper-1dof, proposed)", ONEDOF, a.trials, a.onedof_seconds),
           "load_average_after": os.getloadavg()}
    out = Path(__file__).parent / "results" / "sweep.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
