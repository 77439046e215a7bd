"""Reliability fault matrix beyond tests/test_daemon_bench.py (issue 7 item 3), real processes.

Daemon + emulator + panel/listener peer in one private namespace (as the bench tests), plus an
``exo-telemetry echo events`` subscriber on the daemon's Zenoh endpoint (inside the namespace:
its loopback is the namespace's own) for every case:

* emulator SIGKILLed and restarted: silent nodes -> bus_timeout -> safe state; a reset while the
  emulator is gone is refused, the daemon stays in fault after the emulator is back, enable alone
  does nothing; reset + enable recovers;
* adaptation divergence: ls_safeguarded with p̂(0) = [10, 0.6, 11, 5.1] and ``p_bound`` 12 (the
  true p is [50, 1, 16, 5.12]): the running estimate drifts over the bound (measured: m_l, 10 ->
  12.007 after ~16,000 cycles, while h_g·m_l went to 9.9), the law reports ``diverged``; the first
  crossing cycle comes from the published ``adapt`` samples (1 kHz);
* joint limit: no config can tighten a joint limit (``joint_limit_margin_rad`` >= 0, one value
  for every joint) and no emulator scenario comes near one (offline exo7-known, 4 s: knee q >=
  0.057 rad above its 0 limit, torso within 0.04..0.14 of [-0.35, 0.79]), so the posture beyond
  the limit is what a drive's encoder reports: one DriveFb_knee_l frame with a valid counter and
  CRC and Position 2.5 rad (limit 2.094 + margin 0.05), sent by a second sender at SYNC k with the
  counter the drive uses next (tests/test_reliability_fuzz.py ``posture``).

Detection is counted in cycles the daemon executed (distinct SYNC cycles of the commands the
independent listener decoded; it must have decoded every command the daemon sent, which the
commands' E2E counters prove) from the first affected cycle, against the detector's own need
(1 cycle; bus_timeout: heartbeat_timeout_cycles + 1 SYNCs, and not fewer than
heartbeat_timeout_cycles - 1: silent nodes are never given up early). The kill is dated by the
emulator's last feedback frame on the bus (kernel stamps), not by this process. No timing
asserts.
"""

from __future__ import annotations

import json
import os
import re
import signal
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_daemon_bench import (DAEMON_CFG, ROOT, Bench, _rt_prefix, _wait_log,  # noqa: E402
                               daemon_config)
from test_reliability_fuzz import (HERE as FUZZ, check_commands, check_disabled_after_fault,  # noqa: E402,F401
                                  injector_rt, press_and_wait, rbench, spawn_plant, start_daemon,
                                  STARTUP_PRIO, stop_all, wait_listener)

pytestmark = [pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(400)]
HEARTBEAT = 150  # configs/exo7-bench-fd.toml heartbeat_timeout_cycles
ZPORT = [47610]


def with_telemetry(path: Path, adapt_hz: float = 0.0, extra: str = "") -> tuple[Path, int]:
    """The daemon config with telemetry on (events; adapt at ``adapt_hz``) on a fresh port."""
    ZPORT[0] += 1
    text = path.read_text()
    tel = ("[telemetry]\nenabled = true\n[telemetry.rates]\nstate = 0.0\n"
           f"adapt = {adapt_hz}\ntiming = 0.0\nbus = 0.0\nhealth = 2.0\n"
           f'[telemetry.zenoh]\nlisten = ["tcp/127.0.0.1:{ZPORT[0]}"]\n')
    text = text.replace("[telemetry]\nenabled = false\n", tel)
    if extra:
        text = text.replace("[controller.adaptation]\n", "[controller.adaptation]\n" + extra)
    path.write_text(text)
    return path, ZPORT[0]


class Echo:
    """``exo-telemetry echo KEY`` inside the namespace, connected to the daemon's endpoint."""

    def __init__(self, b: Bench, key: str, port: int) -> None:
        self.h = b.ns.spawn([*_rt_prefix(STARTUP_PRIO), sys.executable, "-m", "exo_rt.telemetry.cli", "echo",
                             key, "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}"],
                            name=f"echo-{key}", cwd=str(ROOT))
        end = time.monotonic() + 30
        while "ready" not in self.h.errors():
            assert self.h.poll() is None and time.monotonic() < end, self.h.errors()[-2000:]
            time.sleep(0.05)

    def samples(self) -> list[dict]:
        out = []
        for line in self.h.output().splitlines():
            try:
                out.append(json.loads(line)["sample"])
            except (json.JSONDecodeError, KeyError):
                pass
        return out

    def stop(self) -> None:
        if self.h.poll() is None:
            os.kill(self.h.pid, signal.SIGTERM)
            self.h.wait(timeout=10)


def start(b: Bench, cfg: Path, name: str, port: int, keys: tuple[str, ...] = ("events",)):
    d, stats = start_daemon(b, cfg, name)
    _wait_log(d, "buses open", 60)  # telemetry is open (and listening) before the buses
    return d, stats, {k: Echo(b, k, port) for k in keys}


def executed_between(recs: list[dict], first: int, k_safe: int) -> int:
    return len({r["sync"] for r in recs if "j" in r and first <= r["sync"] < k_safe})


def check_fault_events(ev: list[dict], fault: str) -> dict:
    faults = [e for e in ev if e.get("kind") == "fault" and e.get("fault") == fault]
    assert faults, ev[-10:]
    trans = [e for e in ev if e.get("kind") == "transition" and e.get("new") == "safe_stop"
             and e.get("reason") == f"fault {fault}"]
    assert trans, ev[-10:]
    return faults[0]


def assert_safe_state(st: dict, recs: list[dict], fault: str, first: int, need: int,
                      at_least: int) -> dict:
    """Detection in [at_least, need - 1 + 3] executed cycles from ``first``: every caller states
    its lower bound (a detector that fires early, e.g. before the cause, must fail)."""
    trans = st["transitions"]
    k_safe = next(k for k, _, new, r in trans if new == "safe_stop" and r == f"fault {fault}")
    k_fault = next(k for k, old, new, _ in trans if k > k_safe and old == "safe_stop" and new == "fault")
    # The listener decoded every command the daemon sent (check_commands with the stats: one per
    # joint per executed cycle, counters consecutive), so the commands' distinct cycle numbers
    # are exactly the cycles executed. Gaps between cycle numbers are cycles the daemon never
    # ran (lockstep: a cycle that waits 3 periods for feedback skips 3-4 numbers; a descheduled
    # daemon skips up to ~110 at once, seen), not frames the listener missed: the max gap seen
    # once in CI (117) was taken for a starved listener, which the counters now rule out.
    check_commands(recs, st)
    ran = executed_between(recs, first, k_safe)
    assert first <= k_safe and at_least <= ran <= need - 1 + 3, (fault, first, k_safe, ran, need, at_least)
    syncs = sorted({r["sync"] for r in recs if "j" in r and first <= r["sync"] <= k_safe})
    max_gap = max([b - a for a, b in zip(syncs, syncs[1:])] or [0])
    ramp = [r for r in recs if "j" in r and k_safe <= r["sync"] < k_fault and r["j"] == "hip_l"]
    assert ramp and all(r["mode"] == 3 for r in ramp), ramp[:3]
    us = [abs(r["u"]) for r in ramp]
    assert all(y <= x + 1e-6 for x, y in zip(us, us[1:])), us
    disabled = check_disabled_after_fault(recs, trans, k_fault)
    # recovery: the only way back to running after the fault is reset, then enable
    back = [(old, new, r) for k, old, new, r in trans if k > k_fault]
    assert back[:2] == [("fault", "ready", "operator reset"), ("ready", "running", "operator enable")], back
    return {"first_affected": first, "safe_stop": k_safe, "fault": k_fault, "executed_cycles": ran,
            "cycle_number_span": k_safe - first, "need": need, "max_cycle_number_gap": max_gap,
            "ramp_commands": len(ramp), "disabled_commands_in_fault": disabled}


def _report(name: str, **values: Any) -> None:
    print(f"\n[{name}] " + json.dumps(values, default=float))


def test_adaptation_divergence_reaches_the_safe_state(rbench: Bench) -> None:
    b = rbench
    cfg = daemon_config(b.tmp, "adapt", "ls_safeguarded")
    text = re.sub(r"(?m)^p_hat0 = .*$", "p_hat0 = [10.0, 0.6, 11.0, 5.1]", cfg.read_text())
    cfg.write_text(text)
    cfg, port = with_telemetry(cfg, adapt_hz=1000.0, extra="p_bound = 12.0\n")
    d, stats_path, echo = start(b, cfg, "adapt", port, ("events", "adapt"))
    try:
        pos = b.arm(d)
        pos = _wait_log(d, "fault adaptation", 30, pos)
        pos = _wait_log(d, "safe_stop -> fault", 5, pos)
        press_and_wait(b, "enable")  # enable alone never leaves fault
        assert "fault -> " not in d.errors()[pos:]
        pos = b.reset_enable(d, pos)
        time.sleep(0.2)
    finally:
        st = b.stop_daemon(d, stats_path)
        time.sleep(0.5)
        for e in echo.values():
            e.stop()
    recs = wait_listener(b, st)
    ad = echo["adapt"].samples()
    k_run = next(k for k, _, new, _ in st["transitions"] if new == "running")
    over = [s for s in ad if s["seq"] >= k_run and max(abs(x) for x in s["p_hat"]) > 12.0]
    assert over, ad[-3:]
    first = over[0]["seq"]
    # p̂ crossed in cycle ``first`` (published), the fault is raised the cycle after: >= 1 ran
    res = assert_safe_state(st, recs, "adaptation", first, need=1, at_least=1)
    ev = check_fault_events(echo["events"].samples(), "adaptation")
    before = [s["p_hat"] for s in ad if s["seq"] < first][-1:]
    _report("adaptation", **res, p_hat_at_crossing=over[0]["p_hat"], p_hat_before=before,
            event=ev, adapt_samples=len(ad))


def test_joint_limit_posture_reaches_the_safe_state(rbench: Bench) -> None:
    b = rbench
    cfg, port = with_telemetry(daemon_config(b.tmp, "jlimit", "proposed"))
    d, stats_path, echo = start(b, cfg, "jlimit", port)
    try:
        pos = b.arm(d)
        time.sleep(0.5)
        # Each injection sends 5 forged frames right after the drive's own; on 2 busy cores all 5
        # can still lose the race to the drive's next frame (seen once in CI-like runs), so a
        # fresh injection is made (up to 3); detection is counted from the injection that acted.
        for attempt in range(3):
            out = b.tmp / f"posture{attempt}.json"
            h = b.ns.spawn([*_rt_prefix(STARTUP_PRIO), sys.executable, str(FUZZ), "posture", str(cfg),
                            "--joint", "knee_l", "--position", "2.5", "--out", str(out), *injector_rt()],
                           name=f"posture{attempt}", cwd=str(ROOT))
            assert h.wait(timeout=60) == 0, h.errors()[-2000:]
            inj = json.loads(out.read_text())
            assert inj["sent"], inj
            try:
                pos = _wait_log(d, "fault limit", 4, pos)
                break
            except AssertionError:
                if attempt == 2:
                    raise
        pos = _wait_log(d, "safe_stop -> fault", 5, pos)
        time.sleep(0.3)
        pos = b.reset_enable(d, pos)
        time.sleep(0.3)
    finally:
        st = b.stop_daemon(d, stats_path)
        time.sleep(0.5)
        for e in echo.values():
            e.stop()
    recs = wait_listener(b, st)
    # the frame left after the injector saw SYNC sync_first - 1. That cycle's collection window
    # can still be open (lockstep: the daemon waits for its feedback), so it is the first cycle
    # that can use the frame (seen in CI: the safe stop at sync_first - 1); counting from it is
    # the stricter bound. The injector reads the bus's 16-bit Cycle: a session can outlast 65.5 s.
    k_safe = next(k for k, _, new, r in st["transitions"] if new == "safe_stop" and r == "fault limit")
    first = k_safe - ((k_safe - (inj["sync_first"] - 1)) & 0xFFFF)
    res = assert_safe_state(st, recs, "limit", first, need=1, at_least=0)  # not before `first`
    ev = check_fault_events(echo["events"].samples(), "limit")
    _report("joint limit", **res, injected=inj, event=ev, e2e_errors=st["e2e_errors"])


def test_emulator_killed_and_restarted(rbench: Bench) -> None:
    b = rbench
    cfg, port = with_telemetry(daemon_config(b.tmp, "kill", "proposed"))
    d, stats_path, echo = start(b, cfg, "kill", port)
    try:
        pos = b.arm(d)
        time.sleep(0.5)
        os.kill(b.plant.pid, signal.SIGKILL)  # no goodbye frame, no truth file
        t_killed = time.monotonic_ns()
        assert b.plant.wait(timeout=10) == -signal.SIGKILL
        pos = _wait_log(d, "fault bus_timeout", 20, pos)
        pos = _wait_log(d, "safe_stop -> fault", 5, pos)
        b.press("reset")  # refused: the nodes are still silent
        refused = _wait_log(d, "reset refused", 20, pos)
        assert "fault -> ready" not in d.errors()[pos:refused]
        pos = refused
        b.plant = spawn_plant(b.ns, b.tmp, b.sock, "plant2")
        # nodes are back (their frames on the bus again): the daemon stays in fault by itself,
        # and enable alone does nothing in fault: its commands stay disabled after the press
        t_enable = press_and_wait(b, "enable")  # spawn_plant returned once it was READY
        after = [r for r in b.records(t_enable) if "j" in r and r["t"] > t_enable]
        assert len({r["sync"] for r in after}) >= 50 and all(r["en"] == 0 for r in after), after[:3]
        assert "fault -> " not in d.errors()[pos:]
        pos = b.reset_enable(d, pos)
        time.sleep(0.5)
    finally:
        st = b.stop_daemon(d, stats_path)
        time.sleep(0.5)
        for e in echo.values():
            e.stop()
    recs = wait_listener(b, st)
    # The first affected cycle is dated by the emulator's last frame on the bus, not by the kill
    # as this process saw it: this process can be descheduled around os.kill (seen: 154 cycles
    # counted from a time taken just before it, the emulator's last frame 6 cycles later). The
    # first command after that frame is of the cycle it answered (its command waits for it) or,
    # answered late, of the next one (whose SYNC takes the late frame in): the daemon then needs
    # heartbeat_timeout_cycles + 1 or heartbeat_timeout_cycles cycles to the safe stop, one fewer
    # if the kill fell inside the emulator's burst of frames (another node's last frame one cycle
    # older than the watched drive's).
    gaps = [r for r in recs if "fb_gap" in r and r["last_t"] <= t_killed < r["t"]]
    assert sorted(r["fb_gap"] for r in gaps) == [0, 1], gaps  # both buses went silent, came back
    t_last = max(r["last_t"] for r in gaps)
    first = min(r["sync"] for r in recs if "j" in r and r["t"] > t_last)
    res = assert_safe_state(st, recs, "bus_timeout", first, need=HEARTBEAT + 1, at_least=HEARTBEAT - 1)
    ev = check_fault_events(echo["events"].samples(), "bus_timeout")
    silent = re.search(r"silent nodes .*", d.errors())
    _report("emulator killed", **res, event=ev, daemon_log=silent.group(0)[:300] if silent else None,
            emulator_status=b.control({"cmd": "status"})["stats"]["sync_steps"])
