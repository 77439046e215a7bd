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

import importlib
import importlib.util
import os
from pathlib import Path
import time
from types import ModuleType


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
                   "exo_rt.loop.stuck_kernel", "exo_rt.loop.monitor_kernel", "exo_rt.loop.glue_kernel",
                   "exo_rt.sim.compiled_trace",
                   "exo_rt.can.cycle_kernels")


def load_kernels(module: str) -> ModuleType:
    """Import a kernel module (its import compiles or loads the kernels).

    numba treats a missing or stale cache as a miss, but raises on a cache file it cannot
    unpickle (a truncated write, a disk error). That must cost only start-up time, so such a
    module's cache files are deleted and the import compiles afresh."""
    try:
        return importlib.import_module(module)
    except Exception as exc:
        if not _raised_by_numba_cache(exc):
            raise
        _drop_cache(module)
        return importlib.import_module(module)


def _raised_by_numba_cache(exc: BaseException) -> bool:
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_filename.replace(os.sep, "/").endswith("numba/core/caching.py"):
            return True
        tb = tb.tb_next
    return False


def _drop_cache(module: str) -> None:
    """Delete `module`'s index and data files where numba's locator puts them."""
    from numba.core import caching

    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        return
    src = Path(spec.origin)
    # the first locator that accepts the file is the one numba uses (caching.CacheImpl)
    for cls in caching.CacheImpl._locator_classes:
        loc = cls.from_function(_drop_cache, str(src))  # a function only for its line number
        if loc is not None:
            for f in Path(loc.get_cache_path()).glob(f"{src.stem}.*"):
                if f.suffix in (".nbi", ".nbc"):
                    f.unlink(missing_ok=True)
            return


def entry(kernel: object) -> object:
    """The native entry of a kernel compiled for one explicit signature: the same compiled
    function without the dispatcher's per-call argument typing (about 0.3 us a call plus
    0.1 us an array argument, measured: benchmarks/results/profiles/period-*.json). It does
    not check types: only for arguments the caller owns and knows to match the signature
    (preallocated float64/int64 buffers, Pinocchio's float64 results); anything else goes
    through the dispatcher. Falls back to the dispatcher itself if it has not exactly one
    overload."""
    overloads = getattr(kernel, "overloads", None)
    if not overloads or len(overloads) != 1:
        return kernel
    ep = getattr(next(iter(overloads.values())), "entry_point", None)
    return kernel if ep is None else ep


def warm_up() -> float:
    """Compile (first start) or load (cached start) every kernel; returns the seconds it took.
    A missing or stale cache only costs this time; an unreadable one is deleted and recompiled
    (`load_kernels`)."""
    t0 = time.perf_counter()
    if enabled():
        for mod in _KERNEL_MODULES:
            if importlib.util.find_spec(mod) is not None:
                load_kernels(mod)
    return time.perf_counter() - t0


__all__ = ["enabled", "entry", "load_kernels", "warm_up"]
