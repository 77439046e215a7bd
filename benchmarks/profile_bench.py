"""Sampling profile (py-spy) of every process of an ``exo-rt bench`` walk: where the time goes.

    .venv/bin/python benchmarks/profile_bench.py [--seconds 30] [--rate 200] [--duration 12]
        [--tag before] [-- extra exo-rt bench arguments]

Starts ``exo-rt bench --seconds S --out TMP`` (extra arguments after ``--``), waits for the
controller to run, then records each bench process (daemon, emulator, CAN tap, monitor, panel)
with ``py-spy record --nonblocking --threads`` for ``--duration`` seconds at ``--rate`` Hz, all at
once. ``--nonblocking`` never stops a process to read it (a paused SCHED_FIFO loop would be a
measurement artefact). py-spy samples only threads that are running (not waiting in a system
call), so a thread's busy share is its samples over ``rate x duration`` and the rest of its time
is waiting; samples whose innermost frame is a line calling select/sleep/wait count as waiting
too (py-spy's non-blocking mode does not always tell). Output in benchmarks/results/profiles/TAG/:
per process the collapsed stacks
(``<role>.txt``, flame-graph input, one root frame per thread) and ``summary.json``: per process and
thread the busy share, the share of the samples per category (send, receive, physics, pipeline,
E2E/CRC, codec, telemetry, recording ...: the innermost frame that names one decides), the top 15
innermost functions, and the bench's report figures and the load average. py-spy is not a project
dependency: ``pip install py-spy`` into the venv first.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "profiles"
SPY_PRIORITY = 30  # SCHED_FIFO of the samplers (the bench's highest is 20)
ROLES = {"daemon": "exo_rt.cli run", "plant": "plant_emulator.cli", "canlog": "exo_rt.bench.canlog",
         "monitor": "exo_rt.bench.monitor", "panel": "exo_rt.bench.panel"}

# category: substrings of "function (file)" of a frame; the innermost matching frame decides
CATEGORIES: list[tuple[str, tuple[str, ...]]] = [
    ("can send", ("udp_multicast/bus.py", "send (exo_rt/can/bus.py", "flush (exo_rt/can/bus.py",
                  "queue (exo_rt/can/bus.py", "exo_rt/can/mcast.py:send", "send_many", "_send_datagram")),
    ("can receive", ("recv (exo_rt/can/bus.py", "drain (exo_rt/can/bus.py", "recv_frames", "_recv_internal",
                     "unpack_message", "exo_rt/can/mcast.py", "can/bus.py", "message.py")),
    ("e2e/crc", ("e2e.py",)),
    ("codec", ("codec.py",)),
    ("plant physics", ("plant_emulator/physics",)),
    ("control pipeline", ("exo_rt/control",)),
    ("pinocchio/model", ("exo_rt/model",)),
    ("telemetry", ("exo_rt/telemetry", "zenoh")),
    ("recording", ("recording.py", "blf.py", "asc.py", "can/io", "canlog.py")),
    ("emulator shell", ("plant_emulator/runner.py", "plant_emulator/nodes", "plant_emulator/truth.py")),
    ("daemon shell", ("exo_rt/loop",)),
]


def _descendants(root: int) -> dict[int, str]:
    """pid -> cmdline of every process below ``root`` (any namespace: the pid namespace is shared)."""
    parent: dict[int, int] = {}
    cmd: dict[int, str] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            parent[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
            cmd[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ValueError, IndexError):
            continue
    out = {}
    for pid in cmd:
        p = pid
        while p in parent and p != root and p > 1:
            p = parent[p]
        if p == root and pid != root:
            out[pid] = cmd[pid]
    return out


def _find_roles(root: int) -> dict[str, int]:
    found = {}
    for pid, cmd in _descendants(root).items():
        if "py-spy" in cmd:
            continue
        for role, needle in ROLES.items():
            if needle in cmd and "python" in cmd:
                found.setdefault(role, pid)
    return found


def _thread_of(root: str) -> str:
    """py-spy --threads root frame: 'process 123:"python ..."' then 'thread (0x7f..)' or a name."""
    return root.split(" (")[0].strip('"') if root.startswith("thread") else root


_WAIT_CALLS = ("select.select(", "select(", "time.sleep(", "sleep(", ".wait(", "sub.get(", "_q.get(",
               "recv_datagrams(", "clock.wait(", "inbox.get(", ".acquire(", "gotit = waiter.acquire")
_line_cache: dict[tuple[str, int], str] = {}


def _source_line(frame: str) -> str:
    """The source line a py-spy frame 'func (path:line)' points at ('' if not found)."""
    try:
        where = frame.rsplit("(", 1)[1].rstrip(")")
        path, line = where.rsplit(":", 1)
        key = (path, int(line))
    except (IndexError, ValueError):
        return ""
    if key not in _line_cache:
        text = ""
        for base in [ROOT, *map(Path, sys.path)]:
            f = base / path
            if f.is_file():
                lines = f.read_text(errors="replace").splitlines()
                text = lines[key[1] - 1] if 0 < key[1] <= len(lines) else ""
                break
        _line_cache[key] = text
    return _line_cache[key]


def _category(frames: list[str]) -> str:
    # py-spy --nonblocking also samples a thread blocked in select/sleep (the innermost Python
    # frame is then the line making the call): those samples are waiting, not work
    if frames and any(c in _source_line(frames[-1]) for c in _WAIT_CALLS):
        return "wait"
    for fr in reversed(frames):
        hit = next((c for c, keys in CATEGORIES if any(k in fr for k in keys)), None)
        if hit is not None:
            return hit
    return "other"


def categorize(collapsed: Path, expected_samples: float) -> dict[str, Any]:
    """Per thread: busy share (samples / expected) and category shares of its samples."""
    threads: dict[str, dict[str, Any]] = {}
    for line in collapsed.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        try:
            count = int(n)
        except ValueError:
            continue
        frames = stack.split(";")
        # roots: process, then thread (py-spy --threads)
        tid = next((f for f in frames[:2] if f.startswith("thread")), "thread ?")
        body = [f for f in frames if not f.startswith(("thread", "process"))]
        t = threads.setdefault(tid, {"samples": 0, "cats": collections.Counter(), "leaf": collections.Counter()})
        t["samples"] += count
        t["cats"][_category(body)] += count
        if body:
            t["leaf"][body[-1]] += count
    out: dict[str, Any] = {}
    for tid, t in sorted(threads.items(), key=lambda kv: -kv[1]["samples"]):
        total = t["samples"]
        waiting = t["cats"].get("wait", 0)
        out[tid] = {"samples": total, "sampled_share": round(total / expected_samples, 4),
                    "busy_share": round((total - waiting) / expected_samples, 4),
                    "share_of_samples": {c: round(v / total, 4) for c, v in t["cats"].most_common()},
                    "top_innermost": [[f, round(v / total, 4)] for f, v in t["leaf"].most_common(15)]}
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rate", type=int, default=200)
    ap.add_argument("--duration", type=int, default=12)
    ap.add_argument("--tag", default="run")
    ap.add_argument("extra", nargs="*", help="more exo-rt bench arguments (after --)")
    a = ap.parse_args()
    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(spy).exists():
        print("profile_bench: py-spy not found (pip install py-spy)", file=sys.stderr)
        return 2
    import tempfile

    out = OUT / a.tag
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    tmp = Path(tempfile.mkdtemp(prefix="profile-bench-"))
    load0 = os.getloadavg()
    exo = str(Path(sys.executable).with_name("exo-rt"))
    bench = subprocess.Popen([exo, "bench", "--seconds", str(a.seconds), "--out", str(tmp / "bench"),
                              "--no-figures", *a.extra], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True, start_new_session=True)
    log: list[str] = []
    spies: dict[str, subprocess.Popen] = {}
    try:
        assert bench.stdout is not None
        for line in bench.stdout:
            log.append(line)
            if "controller enabled" in line:
                break
        else:
            raise RuntimeError("bench ended before the controller ran:\n" + "".join(log[-30:]))
        time.sleep(1.0)  # past the enable transient
        roles = _find_roles(bench.pid)
        # py-spy above every bench process: a starved sampler samples only when they wait
        chrt = [c for c in (shutil.which("chrt"),) if c] + ["-f", str(SPY_PRIORITY)]
        for role, pid in roles.items():
            spies[role] = subprocess.Popen(
                [*(chrt if len(chrt) == 3 else []), spy, "record", "--pid", str(pid), "--rate", str(a.rate), "--duration", str(int(a.duration)),
                 "--nonblocking", "--threads", "--format", "raw", "--output", str(out / f"{role}.txt")],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        for s in spies.values():
            s.wait(timeout=a.duration + 60)
        for line in bench.stdout:
            log.append(line)
        bench.wait(timeout=300)
    finally:
        for s in spies.values():
            if s.poll() is None:
                s.kill()
        if bench.poll() is None:
            os.killpg(bench.pid, 15)
            bench.wait(timeout=60)
    (out / "bench.log").write_text("".join(log))
    summary: dict[str, Any] = {"command": " ".join(["python", "benchmarks/profile_bench.py", *sys.argv[1:]]),
                               "loadavg_start": load0, "loadavg_end": os.getloadavg(),
                               "rate_hz": a.rate, "duration_s": a.duration, "processes": {}}
    summary["roles_found"] = sorted(spies)
    summary["spy_errors"] = {r: (s.stderr.read() if s.stderr else "")[-500:] for r, s in spies.items()
                             if not (out / f"{r}.txt").is_file()}
    for role in spies:
        f = out / f"{role}.txt"
        if f.is_file():
            summary["processes"][role] = categorize(f, a.rate * a.duration)
    rep = tmp / "bench" / "report.json"
    if rep.is_file():
        r = json.loads(rep.read_text())
        summary["bench"] = {"success": r.get("success"), "problems": r.get("success_problems"),
                            "seconds": r.get("seconds"), "timing": r.get("timing"),
                            "transport": (r.get("transport") or {}).get("kind")}
        shutil.copyfile(rep, out / "report.json")
    shutil.rmtree(tmp, ignore_errors=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    for role, threads in summary["processes"].items():
        for tid, t in list(threads.items())[:2]:
            print(f"{role:8s} {tid[:28]:28s} busy {t['busy_share']:.2f}  {t['share_of_samples']}")
    print(json.dumps(summary.get("bench"), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
