"""What the process-level benchmarks (bench_loop.py, soak.py) share: the SCHED_FIFO prefix of
the bench (exo_rt.bench.orchestrate.rt_prefix), waiting for a line in a child's log, arming."""

from __future__ import annotations

import time
from typing import Any

from exo_rt.bench.orchestrate import rt_prefix

__all__ = ["arm", "rt_prefix", "wait_log"]


def wait_log(handle: Any, text: str, timeout: float, start: int = 0) -> int:
    """Offset just past ``text`` in the child's stderr after ``start``; raises after ``timeout``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        i = handle.errors().find(text, start)
        if i >= 0:
            return i + len(text)
        if handle.poll() is not None:
            break
        time.sleep(0.05)
    raise RuntimeError(f"{text!r} not seen within {timeout} s:\n{handle.errors()[-2000:]}")


def arm(daemon: Any, press: Any, pos: int = 0) -> int:
    """Ready -> running as an operator would: a reset first if the drives latched their watchdog
    while the daemon started, then enable. ``press(button)`` sends one panel button."""
    pos = wait_log(daemon, "-> ready", 60, pos)
    time.sleep(0.3)
    if "-> fault" in daemon.errors()[pos:]:
        press("reset")
        pos = wait_log(daemon, "fault -> ready", 10, pos)
        time.sleep(0.15)
    press("enable")
    return wait_log(daemon, "ready -> running", 10, pos)
