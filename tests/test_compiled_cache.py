"""The numba kernel cache (issue 12): a fresh cache directory is filled by `warm_up()`, the next
process loads it, and a corrupted cache only costs a recompile (the kernels still run and give
the generic path's result). Real processes with their own NUMBA_CACHE_DIR."""

from __future__ import annotations

import ast
import hashlib
import json
import os
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

pytestmark = pytest.mark.untimed  # tests/conftest.py: beside the timed process tests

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


def _session_cache() -> Path | None:
    """The suite's own warmed cache (scripts/run-tests sets NUMBA_CACHE_DIR), if there is one."""
    d = os.environ.get("NUMBA_CACHE_DIR")
    if not d:
        return None
    from exo_rt.control.compiled import warm_up

    warm_up()                                  # no-op when an earlier test compiled already
    return Path(d) if any(Path(d).rglob("*.nbi")) else None


def _plant_kernels() -> set[str]:
    """``name-firstline`` of every function in the plant's kernel module, as numba's cache files
    name them (the first line of a decorated function is its first decorator's)."""
    path = ROOT / "plant_emulator" / "physics" / "compiled_kernels.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.FunctionDef):
            out.add(f"{node.name}-{min([node.lineno, *(d.lineno for d in node.decorator_list)])}")
    return out


@pytest.mark.slow
def test_fresh_then_cached_then_corrupted_cache(tmp_path):
    """Fresh: the suite's own first compile (or this test's, without a session cache) fills a
    cache; a copy is loaded by a new process; then one kernel module's blobs are corrupted and
    a third process still runs, bit for bit, after recompiling that module."""
    cache = tmp_path / "numba"
    src = _session_cache()
    if src is not None:
        shutil.copytree(src, cache)
    first = _run(cache)
    files = sorted(cache.rglob("*.nbi")) + sorted(cache.rglob("*.nbc"))
    assert first["compiled"] and files, "warm_up wrote no cache"
    assert first["u"]["True"] == first["u"]["False"]          # 1 DOF: bit for bit
    second = _run(cache)
    assert second["u"] == first["u"]
    # numba keeps a folder per source folder (named after its path) and names a blob after its
    # function and first line: a cache shared with other checkouts or older sources also holds
    # blobs this one never reads (so never repairs); only this checkout's current ones count
    here = cache / f"physics_{hashlib.sha1(str(ROOT / 'plant_emulator' / 'physics').encode()).hexdigest()}"
    blobs = [f for f in here.glob("compiled_kernels.*.nbc") if f.name.split(".")[1] in _plant_kernels()]
    assert blobs, "the plant's kernels left no cache blob"
    for f in blobs:                                             # corrupt the plant's blobs
        f.write_bytes(b"not a numba cache")
    third = _run(cache)
    assert third["compiled"] and third["u"] == first["u"]
    assert all(f.read_bytes() != b"not a numba cache" for f in blobs)
