"""The generic path (``EXO_RT_COMPILED=0``) never imports a numba kernel module: importing one
compiles it, and a fresh install's first start would then compile after the daemon opened its
sockets, its receive buffers overflowing meanwhile (seen: 696-1496 feedback frames lost in the
install test's bench). Positive control: the compiled default builds the fast tables."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

PROBE = r"""
import json, sys
from exo_rt.loop.config import load_config
from exo_rt.loop.daemon import Daemon
from exo_rt.resources import resolve_config
d = Daemon(load_config(resolve_config("exo7-virtual")))
d.open()
kernels = sorted(m for m in sys.modules if m.endswith("kernels") or m.endswith("compiled_trace"))
print(json.dumps({"fast": d.hw.fast, "kernels": kernels}))
d.close()
"""


@pytest.mark.parametrize("compiled", ["0", "1"])
def test_the_generic_daemon_imports_no_kernel_module(compiled: str) -> None:
    env = {**os.environ, "EXO_RT_COMPILED": compiled}
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    if compiled == "0":
        assert out == {"fast": False, "kernels": []}, out
    else:
        assert out["fast"] is True and "exo_rt.can.cycle_kernels" in out["kernels"], out
