"""apply_realtime in real subprocesses: as root, as an unprivileged user with and without rlimits,
and with impossible settings (each reported as a line, never raised)."""

from __future__ import annotations

import atexit
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import textwrap

import pytest

from exo_rt.loop.rt import apply_realtime, check_rt_table

# The child applies and reports; the launcher prefix decides its privileges: util-linux `setpriv`
# drops to an unprivileged uid with only the capabilities the unit grants, `prlimit` sets rlimits.
# rt.py uses only the standard library; the child loads a world-readable copy of it, because the
# checkout itself may sit in a folder the unprivileged uid cannot enter (e.g. a 0700 mktemp dir).
CHILD = textwrap.dedent("""
    import importlib.util, json, sys
    spec = importlib.util.spec_from_file_location("exo_rt_rt", sys.argv[2])
    rt = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rt)
    problems = rt.apply_realtime(json.loads(sys.argv[1]))
    print(json.dumps({"problems": problems, "now": rt.describe_realtime()}))
""")


def _readable_rt_copy() -> str:
    import exo_rt.loop.rt as rt_module

    folder = tempfile.mkdtemp(prefix="exo-rt-rt-")
    atexit.register(shutil.rmtree, folder, True)
    os.chmod(folder, 0o755)
    dst = os.path.join(folder, "rt.py")
    shutil.copyfile(rt_module.__file__, dst)
    os.chmod(dst, 0o644)
    return dst


RT_COPY = _readable_rt_copy()

NOBODY = 65534


def unprivileged(caps: str = "-all", **limits: str) -> list[str]:
    """Prefix running a command as nobody with only ``caps`` and the given rlimits (soft:hard)."""
    pre = [shutil.which("prlimit") or "prlimit", *[f"--{k}={v}" for k, v in limits.items()]] if limits else []
    ambient = ["--ambient-caps", caps] if caps != "-all" else []
    return [*pre, shutil.which("setpriv") or "setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}",
            "--clear-groups", "--inh-caps", caps, *ambient, "--"]


def run_child(rt: dict, prefix: list[str] | None = None) -> dict:
    res = subprocess.run([*(prefix or []), sys.executable, "-c", CHILD, json.dumps(rt), RT_COPY],
                         capture_output=True, text=True, timeout=60, cwd="/")
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="needs root to test privileged and dropped paths")

ALL = {"sched_fifo": True, "priority": 10, "mlockall": True, "cpu_affinity": [0], "gc_freeze": True}


@needs_root
def test_root_applies_everything() -> None:
    out = run_child(ALL)
    assert out["problems"] == []
    now = out["now"]
    assert now["policy"] == "SCHED_FIFO" and now["priority"] == 10
    assert now["cpus"] == [0]
    assert now["locked_kb"] > 1000  # the interpreter and its libraries are resident and locked
    assert now["gc_frozen"] > 1000


def test_nothing_requested_changes_nothing() -> None:
    out = run_child({})
    assert out["problems"] == []
    assert out["now"]["policy"] == "SCHED_OTHER" and out["now"]["locked_kb"] == 0
    assert out["now"]["gc_frozen"] == 0


def test_cpu_that_does_not_exist_is_reported() -> None:
    out = run_child({"cpu_affinity": [4000]})
    assert len(out["problems"]) == 1
    line = out["problems"][0]
    assert line.startswith("rt.cpu_affinity [4000]: not applied") and "may run on CPUs" in line
    assert len(out["now"]["cpus"]) == os.cpu_count()


def test_impossible_priority_is_reported_and_not_raised() -> None:
    out = run_child({"sched_fifo": True, "priority": 200})
    assert out["problems"] == ["rt.priority: must be an integer in [1, 99] (SCHED_FIFO), got 200"]
    assert out["now"]["policy"] == "SCHED_OTHER"


@needs_root
def test_unprivileged_without_capabilities_reports_both() -> None:
    out = run_child({"sched_fifo": True, "priority": 10, "mlockall": True, "gc_freeze": True},
                    unprivileged("-all", rtprio="0:0", memlock="65536:65536"))
    problems = out["problems"]
    assert len(problems) == 2, problems
    assert problems[0].startswith("rt.sched_fifo priority 10: not applied")
    assert "RLIMIT_RTPRIO >= 10 (now 0)" in problems[0]
    assert problems[1].startswith("rt.mlockall: not applied") and "(now 65536)" in problems[1]
    assert out["now"]["policy"] == "SCHED_OTHER" and out["now"]["locked_kb"] == 0
    assert out["now"]["gc_frozen"] > 0  # needs no privilege


@needs_root
def test_unprivileged_with_the_units_capabilities_gets_fifo_and_lock() -> None:
    # deploy/exo-rt.service: User=exo-rt, AmbientCapabilities=CAP_SYS_NICE CAP_IPC_LOCK, nothing else
    out = run_child({"sched_fifo": True, "priority": 80, "mlockall": True, "cpu_affinity": [0]},
                    unprivileged("+sys_nice,+ipc_lock", rtprio="0:0", memlock="65536:65536"))
    assert out["problems"] == []
    assert out["now"]["policy"] == "SCHED_FIFO" and out["now"]["priority"] == 80
    assert out["now"]["locked_kb"] > 1000


def _can_raise(limit: int, value: int) -> bool:
    soft, hard = resource.getrlimit(limit)
    return hard == resource.RLIM_INFINITY or hard >= value or os.geteuid() == 0 and _has_sys_resource()


def _has_sys_resource() -> bool:
    with open("/proc/self/status") as f:
        eff = next(int(line.split()[1], 16) for line in f if line.startswith("CapEff:"))
    return bool(eff >> 24 & 1)  # CAP_SYS_RESOURCE


@needs_root
@pytest.mark.skipif(not (_can_raise(resource.RLIMIT_RTPRIO, 90) and _can_raise(resource.RLIMIT_MEMLOCK, 1 << 40)),
                    reason="this container cannot raise RLIMIT_RTPRIO/MEMLOCK hard limits (no CAP_SYS_RESOURCE)")
def test_unprivileged_with_rlimits_only_gets_fifo_and_lock() -> None:
    # the alternative documented in deploy/README.md: LimitRTPRIO= and LimitMEMLOCK=, no capability
    out = run_child({"sched_fifo": True, "priority": 80, "mlockall": True},
                    unprivileged("-all", rtprio="90:90", memlock="unlimited:unlimited"))
    assert out["problems"] == []
    assert out["now"]["policy"] == "SCHED_FIFO" and out["now"]["locked_kb"] > 1000


def test_check_rt_table_names_each_key() -> None:
    bad = {"sched_fifo": "yes", "priority": 1.5, "cpu_affinity": [], "mlockall": 1, "nice": 3}
    problems = check_rt_table(bad)
    assert problems == [
        "rt.nice: unknown key; known: ['sched_fifo', 'priority', 'mlockall', 'cpu_affinity', 'gc_freeze']",
        "rt.sched_fifo: must be true or false, got 'yes'",
        "rt.mlockall: must be true or false, got 1",
        "rt.priority: must be an integer in [1, 99] (SCHED_FIFO), got 1.5",
        "rt.cpu_affinity: must be a non-empty list of CPU numbers >= 0, got []",
    ]
    assert check_rt_table(ALL) == []


def test_bad_table_in_process_never_raises() -> None:
    # in-process only for what changes nothing: malformed values are reported, not applied
    assert apply_realtime({"cpu_affinity": "0-1", "sched_fifo": True, "priority": "high"}) == [
        "rt.priority: must be an integer in [1, 99] (SCHED_FIFO), got 'high'",
        "rt.cpu_affinity: must be a non-empty list of CPU numbers >= 0, got '0-1'",
    ]
