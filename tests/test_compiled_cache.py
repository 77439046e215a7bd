"""The numba kernel cache (issue 12): a fresh cache directory is filled by `warm_up()`, the next
process loads it, and a corrupted cache only costs a recompile (the kernels still run and give
the generic path's result). Real processes with their own NUMBA_CACHE_DIR."""

from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]

_PROBE = r"""
import json, time
t0 = time.perf_counter()
from exo_rt.control.compiled import warm_up
dt = warm_up()
import numpy as np
from exo_rt.control import make_law
from exo_rt.control.pipeline import ControlPipeline
from exo_rt.model import load_onedof
from plant_emulator.physics.plant import Plant, PlantConfig
r = load_onedof()
out = {}
for comp in (False, True):
    plant = Plant(r, PlantConfig(), seed=0, compiled=comp)
    pipe = ControlPipeline(r, make_law("proposed", r, 1e-3), compiled=comp)
    plant.reset(0.0)
    u = np.zeros(1)
    for _ in range(200):
        plant.step(u, 1e-3)
        u = pipe.step(plant.sense()).u_applied.copy()
    out[str(comp)] = u.tolist()
print(json.dumps({"warm_up": dt, "u": out, "compiled": pipe.compiled and plant.compiled}))
"""


def _run(cache: Path) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    env.pop("EXO_RT_COMPILED", None)
    p = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_fresh_then_cached_then_corrupted_cache(tmp_path):
    cache = tmp_path / "numba"
    first = _run(cache)
    files = sorted(cache.rglob("*.nbi")) + sorted(cache.rglob("*.nbc"))
    assert first["compiled"] and files, "warm_up wrote no cache"
    assert first["u"]["True"] == first["u"]["False"]          # 1 DOF: bit for bit
    second = _run(cache)
    assert second["u"] == first["u"]
    for f in cache.rglob("*.nbc"):                             # corrupt every compiled blob
        f.write_bytes(b"not a numba cache")
    third = _run(cache)
    assert third["compiled"] and third["u"] == first["u"]
