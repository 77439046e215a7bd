"""Real-time process settings: SCHED_FIFO, CPU affinity, mlockall, a frozen garbage collector.

``apply_realtime(settings)`` takes the daemon config's ``[rt]`` table::

    [rt]
    sched_fifo = true      # SCHED_FIFO for the calling thread (the control loop)
    priority = 80          # 1..99 (sched_get_priority_min/max of SCHED_FIFO)
    cpu_affinity = [1]     # CPUs for the calling thread
    mlockall = true        # MCL_CURRENT | MCL_FUTURE: no page faults in the loop
    gc_freeze = true       # collect once, then move every object to the permanent generation

It tries each requested setting and returns one readable line per setting that was not applied
(``[]``: all applied); it never raises, because a bench or CI machine without the privileges
must still run the loop, only with worse latency. The daemon logs the lines and can publish them.

Privileges. As root everything succeeds. Unprivileged, the kernel allows SCHED_FIFO up to
``RLIMIT_RTPRIO`` and locking up to ``RLIMIT_MEMLOCK`` (sched(7), mlock(2)), so the systemd unit
sets ``LimitRTPRIO=`` and ``LimitMEMLOCK=infinity`` instead of granting CAP_SYS_NICE/CAP_IPC_LOCK;
tests/test_rt.py checks both ways as an unprivileged user.

Scheduler and affinity apply to the calling *thread* (pid 0 means the caller on Linux), so the
loop thread calls this itself; mlockall is process-wide.
"""

from __future__ import annotations

import ctypes
import gc
import os
import resource
import threading
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["RT_KEYS", "apply_realtime", "check_rt_table", "demote_other_threads", "describe_realtime", "lock_memory"]

_MCL_CURRENT, _MCL_FUTURE = 1, 2
RT_KEYS = ("sched_fifo", "priority", "mlockall", "cpu_affinity", "gc_freeze")
DEFAULT_PRIORITY = 50


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_rt_table(settings: Mapping[str, Any], where: str = "rt") -> list[str]:
    """Problems in the ``[rt]`` table's shape and ranges, each naming ``where.key``; [] if fine.

    Only what is wrong regardless of the machine: whether a CPU exists or a privilege is held is
    for ``apply_realtime`` to find out on the machine that runs the loop.
    """
    problems = [f"{where}.{k}: unknown key; known: {list(RT_KEYS)}" for k in sorted(set(settings) - set(RT_KEYS))]
    for key in ("sched_fifo", "mlockall", "gc_freeze"):
        if key in settings and not isinstance(settings[key], bool):
            problems.append(f"{where}.{key}: must be true or false, got {settings[key]!r}")
    if "priority" in settings:
        prio = settings["priority"]
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        if not _is_int(prio) or not lo <= prio <= hi:
            problems.append(f"{where}.priority: must be an integer in [{lo}, {hi}] (SCHED_FIFO), got {prio!r}")
    if "cpu_affinity" in settings:
        cpus = settings["cpu_affinity"]
        if (not isinstance(cpus, (list, tuple)) or not cpus
                or not all(_is_int(c) and c >= 0 for c in cpus)):
            problems.append(f"{where}.cpu_affinity: must be a non-empty list of CPU numbers >= 0, got {cpus!r}")
    return problems


def _set_affinity(cpus: Iterable[int]) -> str | None:
    wanted = sorted(set(cpus))
    try:
        os.sched_setaffinity(0, wanted)
    except (OSError, ValueError, OverflowError) as exc:
        online = sorted(os.sched_getaffinity(0))
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        return f"rt.cpu_affinity {wanted}: not applied ({why}); this thread may run on CPUs {online}"
    return None


def _set_fifo(prio: Any) -> str | None:
    if not _is_int(prio):
        return f"rt.priority {prio!r}: not an integer; SCHED_FIFO not applied"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except (OSError, OverflowError) as exc:
        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        hint = (f"valid priorities are {lo}..{hi}" if not lo <= prio <= hi else
                f"needs root, CAP_SYS_NICE or RLIMIT_RTPRIO >= {prio} (now {_limit(soft)})")
        return f"rt.sched_fifo priority {prio}: not applied ({why}); {hint}; the loop runs SCHED_OTHER"
    return None


def _mlockall() -> str | None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
        return (f"rt.mlockall: not applied ({os.strerror(err)}); needs root, CAP_IPC_LOCK or "
                f"RLIMIT_MEMLOCK above the process size (now {_limit(soft)}); page faults may stall the loop")
    return None


def _limit(value: int) -> str:
    return "unlimited" if value == resource.RLIM_INFINITY else str(value)


def apply_realtime(settings: Mapping[str, Any]) -> list[str]:
    """Apply the ``[rt]`` table; one line per setting not applied (see the module docstring)."""
    problems = check_rt_table(settings)
    bad = {p.split(":", 1)[0].removeprefix("rt.") for p in problems}
    if settings.get("cpu_affinity") and "cpu_affinity" not in bad:
        _add(problems, _set_affinity(settings["cpu_affinity"]))
    if settings.get("sched_fifo") is True and "priority" not in bad:
        _add(problems, _set_fifo(settings.get("priority", DEFAULT_PRIORITY)))
    if settings.get("mlockall") is True:
        _add(problems, _mlockall())
    if settings.get("gc_freeze") is True:
        # the collector would otherwise walk every start-up object (model, DBC, numpy) in the
        # loop; frozen objects are skipped, and what the loop allocates is preallocated anyway
        gc.collect()
        gc.freeze()
    return problems


def lock_memory() -> str | None:
    """mlockall(MCL_CURRENT | MCL_FUTURE) for a process outside the daemon (the bench's
    emulator); None when applied, else the reason (module docstring: privileges)."""
    return _mlockall()


def demote_other_threads() -> list[int]:
    """Every other thread of this process to SCHED_OTHER, off the calling thread's CPUs.

    A thread inherits its creator's policy and CPUs: the Zenoh runtime, the telemetry and the
    logging threads started by the loop thread after ``apply_realtime`` would run SCHED_FIFO at
    the loop's priority on the loop's CPU, where an equal-priority FIFO thread is never preempted
    and the loop waits for it (the control cycle must never wait on telemetry or logging).
    Threads they create later inherit SCHED_OTHER. Returns the thread ids changed."""
    me = threading.get_native_id()
    mine = os.sched_getaffinity(0)
    online = set(range(os.cpu_count() or 1))
    others = (online - mine) or online
    changed = []
    for name in os.listdir("/proc/self/task"):
        tid = int(name)
        if tid == me:
            continue
        try:
            moved = False
            if os.sched_getscheduler(tid) in (os.SCHED_FIFO, os.SCHED_RR):
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                moved = True
            if os.sched_getaffinity(tid) != others:
                os.sched_setaffinity(tid, others)
                moved = True
        except OSError:  # the thread ended meanwhile, or no privilege: it keeps what it had
            continue
        if moved:
            changed.append(tid)
    return changed


def _add(problems: list[str], line: str | None) -> None:
    if line is not None:
        problems.append(line)


def describe_realtime() -> dict[str, Any]:
    """What the calling thread actually has now: policy, priority, CPUs, locked kB, frozen objects."""
    policy = os.sched_getscheduler(0)
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
    locked_kb = 0
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmLck:"):
                    locked_kb = int(line.split()[1])
    except OSError:
        pass
    return {"policy": names.get(policy, str(policy)), "priority": os.sched_getparam(0).sched_priority,
            "cpus": sorted(os.sched_getaffinity(0)), "locked_kb": locked_kb,
            "gc_frozen": gc.get_freeze_count()}
