"""Where the offline simulator's time goes (issue 12): a py-spy profile of one `exo-rt sim` run,
summarised per component of the simulation loop.

    .venv/bin/python benchmarks/profile_sim.py [--scenario exo7-adaptive] [--law ls_safeguarded]
        [--seconds 4] [--rate 500] [--tag NAME] [--summarise RAW.txt]

Runs ``py-spy record -f raw -r RATE -- exo-rt sim --scenario S --law L --seconds T --no-figures``
(the compiled path unless ``EXO_RT_COMPILED=0`` is set), then counts, among the samples inside
`run_law`'s loop, the share of each component (the outermost matching frame decides: the plant
step, the pipeline step, the trace row, cond(M̂), the rest of the loop), the share inside each
Pinocchio call and numba kernel (innermost frames), and the top innermost functions. Output:
benchmarks/results/profiles/sim-TAG.json and a Markdown table on stdout (the raw stacks,
sim-TAG.txt beside it, are not committed). ``PYTHONPATH=TREE`` profiles another checkout (e.g.
the commit before a change) with the same venv. py-spy is not a project dependency: ``pip install py-spy`` into the venv first.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "profiles"

# loop components: substrings of a frame "function (file:line)"; the outermost match below
# run_law decides
COMPONENTS: list[tuple[str, tuple[str, ...]]] = [
    ("plant step", ("Plant.step ", "Plant.sense ", "PlantEngine.step ", "PlantEngine.read ",
                    "PlantEngine.bound_step")),
    ("pipeline step", ("ControlPipeline.step ", "CompiledEngine.step ", "CompiledEngine.bound_step")),
    ("trace record", ("Trace.record ", "CompiledRecorder.record ", "_entry_record")),
    ("cond(M̂) sampling", ("_cond (exo_rt/sim/simulator.py", "_cond_of ", "_CondSamples")),
    ("load change", ("Plant.set_load ",)),
]
# innermost frames (what the time is spent in)
INNER: list[tuple[str, tuple[str, ...]]] = [
    ("pin.aba + plant substep kernel (one source line)", tuple(
        f"compiled_plant.py:{i + 1})" for i, line in enumerate(
            (ROOT / "plant_emulator/physics/compiled_plant.py").read_text().splitlines())
        if "aba(model, data" in line)),
    ("pin.aba", ("aba (",)),
    ("pin.crba", ("crba (",)),
    ("pin.nonLinearEffects", ("nonLinearEffects (",)),
    ("pin.computeJointTorqueRegressor", ("computeJointTorqueRegressor (",)),
    ("gait reference", ("gait.py",)),
    ("rng (sensor noise)", ("standard_normal",)),
]


def _frames(line: str) -> tuple[list[str], int]:
    stack, _, count = line.rstrip("\n").rpartition(" ")
    return stack.split(";"), int(count)


def summarise(raw: Path) -> dict[str, Any]:
    total = loop = 0
    comp: collections.Counter[str] = collections.Counter()
    inner: collections.Counter[str] = collections.Counter()
    top: collections.Counter[str] = collections.Counter()
    for line in raw.read_text().splitlines():
        if not line.strip():
            continue
        frames, n = _frames(line)
        total += n
        idx = next((i for i, f in enumerate(frames) if f.startswith("run_law ")), None)
        if idx is None or "simulator.py" not in frames[idx]:
            continue
        below = frames[idx + 1:]
        while below and below[0].startswith(("_loop ", "_loop_compiled ", "_run_compiled ")):
            below = below[1:]   # the loop itself (simulator.py) is "rest of the loop"
        # construction (make_plant/make_law/make_pipeline, reset, warm start) is not the loop
        if below and any(below[0].startswith(x) for x in ("Scenario.make_", "Plant.reset ",
                                                           "ControlPipeline.reset ")):
            comp["construction"] += n
            continue
        loop += n
        name = "rest of the loop (simulator.py)"
        for f in below:
            hit = next((c for c, keys in COMPONENTS if any(k in f for k in keys)), None)
            if hit is not None:
                name = hit
                break
        comp[name] += n
        inner_hit = None
        for f in reversed(below):
            inner_hit = next((c for c, keys in INNER if any(k in f for k in keys)), None)
            if inner_hit is not None:
                break
        if inner_hit is not None:
            inner[inner_hit] += n
        top[below[-1] if below else frames[idx]] += n
    def share(c: collections.Counter[str]) -> dict[str, float]:
        return {k: round(v / loop, 4) for k, v in c.most_common()} if loop else {}
    return {"samples_total": total, "samples_loop": loop, "components": share(comp),
            "inside": share(inner), "top_innermost": share(collections.Counter(dict(top.most_common(15))))}


def markdown(s: dict[str, Any]) -> str:
    lines = [f"samples in the loop: {s['samples_loop']} of {s['samples_total']}", "",
             "| component | share of loop samples |", "| --- | --- |"]
    lines += [f"| {k} | {100 * v:.1f} % |" for k, v in s["components"].items()]
    lines += ["", "| inside (innermost) | share |", "| --- | --- |"]
    lines += [f"| {k} | {100 * v:.1f} % |" for k, v in s["inside"].items()]
    lines += ["", "| top innermost frames | share |", "| --- | --- |"]
    lines += [f"| `{k}` | {100 * v:.1f} % |" for k, v in s["top_innermost"].items()]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="exo7-adaptive")
    ap.add_argument("--law", default="ls_safeguarded")
    ap.add_argument("--robot", default=None)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--rate", type=int, default=500)
    ap.add_argument("--tag", default="latest")
    ap.add_argument("--summarise", type=Path, default=None, help="only summarise this raw file")
    a = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    raw = OUT / f"sim-{a.tag}.txt"
    if a.summarise is None:
        spy = shutil.which("py-spy", path=str(Path(sys.executable).parent)) or shutil.which("py-spy")
        if spy is None:
            print("profile_sim: py-spy not found (pip install py-spy into the venv)", file=sys.stderr)
            return 2
        exo = str(Path(sys.executable).parent / "exo-rt")
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [spy, "record", "-o", str(raw), "-f", "raw", "-r", str(a.rate), "--", exo, "sim",
                   "--scenario", a.scenario, "--law", a.law, "--seconds", str(a.seconds),
                   "--out", tmp, "--no-figures", "--quiet"]
            if a.robot:
                cmd[cmd.index("sim") + 1:cmd.index("sim") + 1] = ["--robot", a.robot]
            load0 = os.getloadavg()[0]
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    else:
        raw, load0 = a.summarise, float("nan")
    s = summarise(raw)
    s.update({"scenario": a.scenario, "law": a.law, "seconds": a.seconds, "rate": a.rate,
              "compiled": os.environ.get("EXO_RT_COMPILED", "1") != "0",
              "load_average_1min": load0})
    (OUT / f"sim-{a.tag}.json").write_text(json.dumps(s, indent=1) + "\n")
    print(markdown(s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
