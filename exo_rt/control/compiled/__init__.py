"""The compiled (numba) path of the control cycle and the plant (issue 12).

`warm_up()` is the one entry that compiles the kernels or loads them from numba's on-disk cache
(`NUMBA_CACHE_DIR`, default `__pycache__` beside the sources): the daemon and the emulator call
it before they report ready, so no compilation ever happens inside a control loop. A compiled
`ControlPipeline` (the default) and a compiled `Plant` import the kernels at construction, which
is the same warm-up. Nothing here is imported by the CLI for unrelated commands.

`enabled()`: the compiled path is used unless numba is missing or `EXO_RT_COMPILED=0` is set
(the generic numpy implementation stays importable and tested as the reference).
"""

from __future__ import annotations

import os
import time


def enabled() -> bool:
    """Whether new pipelines and plants take the compiled path by default."""
    if os.environ.get("EXO_RT_COMPILED", "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    try:
        import numba  # noqa: F401
    except ImportError:  # pragma: no cover - numba is a dependency
        return False
    return True


# every module whose import compiles kernels
_KERNEL_MODULES = ("exo_rt.control.compiled.kernels", "plant_emulator.physics.compiled_kernels",
                   "exo_rt.sim.compiled_trace")


def warm_up() -> float:
    """Compile (first start) or load (cached start) every kernel; returns the seconds it took.
    A missing or stale cache only costs this time; a corrupted one is recompiled by numba."""
    t0 = time.perf_counter()
    if enabled():
        import importlib
        import importlib.util

        for mod in _KERNEL_MODULES:
            if importlib.util.find_spec(mod) is not None:
                importlib.import_module(mod)
    return time.perf_counter() - t0


__all__ = ["enabled", "warm_up"]
