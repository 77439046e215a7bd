"""Where the daemon's helper threads run: never at the loop's SCHED_FIFO priority on its CPU.

A thread inherits its creator's policy and CPUs, so threads started after the loop thread raised
itself (Zenoh's runtime, telemetry, logging) would compete with the loop at its own priority,
where equal-priority FIFO threads never preempt each other. ``rt.demote_other_threads`` (the
daemon, after opening) and ``orchestrate.promote(..., others=...)`` (the bench) place them.
Needs root (SCHED_FIFO); real threads and a real child process.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from exo_rt.bench.orchestrate import promote
from exo_rt.loop import rt


def _fifo_permitted() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


pytestmark = pytest.mark.skipif(not _fifo_permitted(), reason="SCHED_FIFO not permitted here")


def test_demote_other_threads_leaves_only_the_caller_realtime() -> None:
    cpus = sorted(os.sched_getaffinity(0))
    before_aff = set(cpus)
    stop = threading.Event()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setaffinity(0, {cpus[-1]})
        t = threading.Thread(target=stop.wait)
        t.start()
        tid = t.native_id
        assert tid is not None
        # positive control: the new thread inherited the caller's policy and CPU
        assert os.sched_getscheduler(tid) == os.SCHED_FIFO
        assert os.sched_getaffinity(tid) == {cpus[-1]}
        changed = rt.demote_other_threads()
        assert tid in changed
        assert os.sched_getscheduler(tid) == os.SCHED_OTHER
        want = set(cpus[:-1]) or {cpus[-1]}  # off the caller's CPU where there is another
        assert os.sched_getaffinity(tid) == want
        assert os.sched_getscheduler(0) == os.SCHED_FIFO  # the caller keeps its own
        assert os.sched_getaffinity(0) == {cpus[-1]}
    finally:
        stop.set()
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.sched_setaffinity(0, before_aff)


CHILD = """
import threading, sys
ev = threading.Event()
t = threading.Thread(target=ev.wait, daemon=True)
t.start()
print(t.native_id, flush=True)
sys.stdin.readline()
"""


def test_promote_gives_the_other_threads_their_own_priority() -> None:
    child = subprocess.Popen([sys.executable, "-c", CHILD], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             text=True)
    try:
        helper = int(child.stdout.readline())  # type: ignore[union-attr]
        assert promote(child.pid, 3, others=(2, None))
        assert os.sched_getparam(child.pid).sched_priority == 3
        assert os.sched_getparam(helper).sched_priority == 2
        assert os.sched_getscheduler(helper) == os.SCHED_FIFO
        # without ``others`` every thread gets the one priority (the other processes of the bench)
        assert promote(child.pid, 4)
        assert os.sched_getparam(helper).sched_priority == 4
    finally:
        child.kill()
        child.wait(timeout=10)
