"""The systemd watchdog with the real daemon (issue 14 item 2): ``exo-rt run`` under a real
``$NOTIFY_SOCKET`` listener with ``$WATCHDOG_USEC``, its cycles observed on the bus.

The daemon runs the bench config in a private namespace with the independent listener
(tests/daemon_peers.py) and no emulator: it stays WAITING for its nodes, and still runs every
cycle (SYNC k, a disabled command per drive), so the listener's records are the daemon's executed
cycles, proven complete by the commands' E2E counters. With the bench's lockstep collection
window (3 periods for feedback that never comes) every executed cycle skips 2-3 cycle numbers:
the case in which feeding at ``k % every == 0`` starved the watchdog. Each ping carries its
cycle (``X_CYCLE=``), so the test checks pacing against the executed cycles, by counts: a ping in
the first executed cycle at least ``every`` cycle numbers after the last one, never earlier, never
later. Then the loop is stalled (SIGSTOP) for 3 watchdog intervals: no ping arrives while it is
stopped (the positive controls: pings before, and at the first cycle after SIGCONT), and SIGTERM
ends with STOPPING=1 and exit 0.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Iterator

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from exo_rt.loop.systemd import NotifyError, WatchdogPacer, watchdog_cycles  # noqa: E402

WATCHDOG_USEC = 200_000  # 0.2 s: a ping every 100 cycles at the bench's 1 kHz
RATE_HZ = 1000.0
EVERY = watchdog_cycles(WATCHDOG_USEC / 1e6, RATE_HZ)


# ---- the pacing rule, pure ----------------------------------------------------------------------

def expected_pings(executed: list[int], every: int) -> list[int]:
    """The cycles that must feed: the first executed cycle, then each first executed cycle at
    least ``every`` cycle numbers after the previous feed."""
    out: list[int] = []
    for k in executed:
        if not out or k - out[-1] >= every:
            out.append(k)
    return out


def test_pacer_feeds_after_skipped_cycle_numbers() -> None:
    p = WatchdogPacer(100)
    executed = list(range(0, 3000, 3))  # a loop that runs every third period
    fed = [k for k in executed if p.due(k)]
    assert fed == expected_pings(executed, 100)
    assert all(100 <= b - a <= 102 for a, b in zip(fed, fed[1:]))
    # the rule it replaces: k % every == 0 fed only every 300 periods here
    assert [k for k in executed if k % 100 == 0] == list(range(0, 3000, 300))
    stalled = [0, 50, 99, 700, 701, 801]  # a 600-period stall: fed at once when the loop is back
    p = WatchdogPacer(100)
    assert [k for k in stalled if p.due(k)] == [0, 700, 801]
    assert not any(WatchdogPacer(0).due(k) for k in range(10))
    with pytest.raises(NotifyError, match="every must be >= 0"):
        WatchdogPacer(-1)


# ---- the real daemon ----------------------------------------------------------------------------

class NotifyListener:
    """The service manager's side of sd_notify: one AF_UNIX datagram per notification, each
    kept with its arrival time (monotonic ns)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.msgs: list[tuple[int, dict[str, str]]] = []

    def drain(self, timeout: float = 0.0) -> int:
        """Take every datagram queued now (waiting up to ``timeout`` for the first)."""
        n = 0
        if timeout > 0:
            self.sock.settimeout(timeout)
        else:
            self.sock.setblocking(False)
        while True:
            try:
                data = self.sock.recv(4096)
            except (BlockingIOError, socket.timeout):
                return n
            self.msgs.append((time.monotonic_ns(),
                              dict(line.split("=", 1) for line in data.decode().splitlines())))
            n += 1
            self.sock.setblocking(False)

    def wait_for(self, pred, timeout: float) -> dict[str, str]:
        end = time.monotonic() + timeout
        seen = 0
        while True:
            for _, m in self.msgs[seen:]:
                if pred(m):
                    return m
            seen = len(self.msgs)
            left = end - time.monotonic()
            assert left > 0, ("no such notification", self.msgs[-5:])
            self.drain(min(left, 0.5))

    def pings(self) -> list[int]:
        return [int(m["X_CYCLE"]) for _, m in self.msgs if m.get("WATCHDOG") == "1"]

    def close(self) -> None:
        self.sock.close()


def _proc_state(pid: int) -> str:
    """The process's scheduler state letter (/proc/PID/stat): 'T' once SIGSTOP took effect."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat[stat.rindex(")") + 2]


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[dict]:
    from exo_rt.can.netns import NetnsSession
    from test_daemon_bench import DAEMON_CFG, ROOT, _rt_prefix, daemon_config
    from test_reliability_fuzz import LISTENER_PRIO, STARTUP_PRIO, stop_all

    cmd, listen = tmp_path / "panel.cmd", tmp_path / "listen.jsonl"
    cmd.write_text("")
    notify = NotifyListener(tmp_path / "notify.sock")
    ns = NetnsSession()
    try:
        prio = ["--rt-priority", str(LISTENER_PRIO)] if _rt_prefix() else []
        peer = ns.spawn([*_rt_prefix(STARTUP_PRIO), sys.executable, str(ROOT / "tests" / "daemon_peers.py"),
                         str(DAEMON_CFG), "--commands", str(cmd), "--out", str(listen), *prio],
                        name="peer", cwd=str(ROOT))
        peer.wait_for_output("READY", timeout=60)
        cfg = daemon_config(tmp_path, "wd", "proposed")
        yield {"ns": ns, "tmp": tmp_path, "notify": notify, "listen": listen, "cfg": cfg, "root": ROOT,
               "prefix": _rt_prefix(STARTUP_PRIO)}
    finally:
        stop_all(ns)
        notify.close()


def _records(path: Path) -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


@pytest.mark.netns
@pytest.mark.timeout(300)
def test_watchdog_pings_pace_the_executed_cycles_and_stop_while_stalled(rig: dict) -> None:
    from test_reliability_fuzz import check_commands

    ns, notify = rig["ns"], rig["notify"]
    stats = rig["tmp"] / "wd.json"
    env = {"NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": str(WATCHDOG_USEC)}
    t_start = time.monotonic_ns()
    d = ns.spawn([*rig["prefix"], sys.executable, "-m", "exo_rt.cli", "run", "--config", str(rig["cfg"]),
                  "--stats-json", str(stats)], name="daemon", env=env, cwd=str(rig["root"]))
    try:
        notify.wait_for(lambda m: m.get("READY") == "1", 90)
        # pings flowing: a few intervals' worth before the stall
        notify.wait_for(lambda m: m.get("WATCHDOG") == "1" and int(m["X_CYCLE"]) >= 5 * EVERY, 60)
        os.kill(d.pid, signal.SIGSTOP)
        end = time.monotonic() + 10
        while _proc_state(d.pid) != "T":  # stopped: from now on it cannot send anything
            assert time.monotonic() < end, _proc_state(d.pid)
            time.sleep(0.01)
        notify.drain()  # what it sent before it stopped
        before = notify.pings()
        time.sleep(3 * WATCHDOG_USEC / 1e6)  # the stall: three watchdog intervals
        stalled = notify.drain()
        os.kill(d.pid, signal.SIGCONT)
        # positive control: the loop is back, so is the watchdog
        notify.wait_for(lambda m: m.get("WATCHDOG") == "1" and int(m["X_CYCLE"]) > before[-1], 30)
        notify.wait_for(lambda m: m.get("WATCHDOG") == "1" and int(m["X_CYCLE"]) > before[-1] + 3 * EVERY, 30)
        os.kill(d.pid, signal.SIGTERM)
        assert d.wait(timeout=30) == 0, d.errors()[-3000:]
    finally:
        if d.poll() is None:
            os.kill(d.pid, signal.SIGCONT)
            d.kill()
    notify.drain(0.5)
    assert stalled == 0, notify.msgs[-5:]
    st = json.loads(stats.read_text())
    # the listener decoded every command the daemon sent: its cycles are the executed cycles
    end = time.monotonic() + 30
    while True:
        recs = [r for r in _records(rig["listen"]) if r.get("t", 0) >= t_start]
        try:
            check_commands(recs, st)
            break
        except AssertionError:
            if time.monotonic() > end:
                raise
            time.sleep(0.2)
    executed = sorted({r["sync"] for r in recs if r.get("j") == "torso"})
    pings = notify.pings()
    assert pings == expected_pings(executed, EVERY), (pings[:10], executed[:40])
    kinds = [next(iter(m)) for _, m in notify.msgs]
    assert kinds.count("READY") == 1 and kinds[-1] == "STOPPING" and kinds.count("STOPPING") == 1, kinds
    ready = next(i for i, (_, m) in enumerate(notify.msgs) if "READY" in m)
    assert all(m.get("WATCHDOG") != "1" or int(m["X_CYCLE"]) == 0 for _, m in notify.msgs[:ready])
    # the stall as the cycle numbers saw it: one jump of at least the stall's periods, fed at once
    gap_at = max(range(1, len(executed)), key=lambda i: executed[i] - executed[i - 1])
    resumed = executed[gap_at]
    assert executed[gap_at] - executed[gap_at - 1] >= 3 * WATCHDOG_USEC / 1e6 * RATE_HZ
    assert resumed in pings
    skipped = sum(1 for a, b in zip(executed, executed[1:]) if b - a > 1)
    assert skipped > len(executed) // 2  # the lockstep window really did skip cycle numbers
    t_ping = [t for t, m in notify.msgs if m.get("WATCHDOG") == "1"]
    gaps_ms = sorted((b - a) / 1e6 for a, b in zip(t_ping, t_ping[1:]))
    print("\n[watchdog daemon] " + json.dumps({
        "every_cycles": EVERY, "pings": len(pings), "executed_cycles": len(executed),
        "cycle_span": executed[-1] - executed[0], "stall_cycle_numbers": executed[gap_at] - executed[gap_at - 1],
        "ping_gap_ms_p50_max_outside_stall": [gaps_ms[len(gaps_ms) // 2], gaps_ms[-2] if len(gaps_ms) > 1 else None],
        "load_avg": os.getloadavg()}))
