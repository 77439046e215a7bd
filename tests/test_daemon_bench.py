"""Daemon + real plant emulator (``exo-plant``) + panel/listener peer: three processes over
udp_multicast in one private network namespace, the bench FD config (two buses, 1 kHz).

The emulator and the peer run for the whole module; each test starts its own daemon (configs
derived from configs/exo7-bench-fd.toml and configs/plant-bench.toml). The peer presses the
panel buttons and decodes every DriveCmd independently (E2E, limits); the daemon's transitions
and counters come from its --stats-json, the emulator's from its control channel and truth.

Numbers are printed (``-s``), never asserted on time: sequences and counts only.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest

from daemon_peers import bench_plant_toml
from exo_rt.can.netns import ChildHandle, NetnsSession
from exo_rt.model import load_exo7
from plant_emulator.faults.control import send_control

ROOT = Path(__file__).resolve().parents[1]
DAEMON_CFG = ROOT / "exo_rt" / "data" / "configs" / "exo7-bench-fd.toml"
SCENARIO = "exo7-known"  # the emulator's "walking": the known-load gait with the 50 kg load
pytestmark = [pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(300)]

# This VM deschedules processes for 15-100 ms several times a second (configs/exo7-bench-fd.toml):
# the emulated drives' watchdog must outlast that, or every stall is a drive fault.
BENCH_WATCHDOG_MS = 250.0
WALK_S = 10.0
SETTLE_S = 1.0  # plant seconds after the enable (= gait start) left out, as metrics.compute does


def _rt_prefix(prio: int = 20) -> list[str]:
    """chrt -f PRIO if this machine lets us (the daemon takes SCHED_FIFO from its [rt] table):
    the emulator must answer within the collection window, and the peer keep up with the bus."""
    from exo_rt.bench.orchestrate import rt_prefix

    return rt_prefix(prio)


def _scenario_impedance() -> str:
    """[controller.impedance] of the offline scenario, so the daemon follows its tuning."""
    from exo_rt.sim import scenarios

    imp = scenarios.get(SCENARIO).common_settings["impedance"]
    vals = {k: list(v) if isinstance(v, (tuple, list)) else float(v) for k, v in imp.items()}
    return "[controller.impedance]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in vals.items())


# The emulator steps exactly one period per SYNC, so an overrun only slows the bench down; a
# cycle whose feedback missed the collection window runs on one-cycle-old data instead, which
# the offline simulator never does (measured, frames_per_cycle_hist in the walk report: 0.6 of
# the period left 20-50 % of the cycles incomplete on this VM, 0.9 about 10 %). The bench runs
# in lockstep: up to 3 periods for the complete feedback, deadlines skipped meanwhile. The walk
# compared with the offline run waits up to 50 periods, as `exo-rt bench` does
# (exo_rt.bench.configs): with 3, VM stalls left 44-90 cycles of a walk on old data, and the
# agreement failed in 2 of 6 runs per law; with 50, 5-13 cycles of ~7,000.
BENCH_COLLECT_FRACTION = 3.0
WALK_COLLECT_FRACTION = 50.0


def daemon_config(tmp: Path, name: str, law: str, lifecycle: str = "",
                  collect_fraction: float = BENCH_COLLECT_FRACTION, elapsed: str = "steps") -> Path:
    """``elapsed = "steps"``: the lockstep plant steps once per SYNC, so the controller integrates one
    period per step, not the deadlines an overrun skipped (exo_rt.loop.feedback); "deadlines" for
    a free-running plant."""
    text = DAEMON_CFG.read_text()
    assert "[loop.feedback]" not in text
    text += f'\n[loop.feedback]\nelapsed = "{elapsed}"\n'
    text = re.sub(r"(?m)^collect_fraction = .*$", f"collect_fraction = {collect_fraction}", text)
    text = text.replace('"../dbc/', f'"{ROOT}/exo_rt/data/dbc/')
    text = re.sub(r'(?m)^law = ".*"$', f'law = "{law}"', text)
    text = re.sub(r"(?ms)^\[controller\.impedance\]\n.*?(?=^\[)", _scenario_impedance(), text)
    if lifecycle:
        text = text.replace("[lifecycle]\n", "[lifecycle]\n" + lifecycle + "\n")
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


def plant_config(tmp: Path) -> Path:
    """configs/plant-bench.toml (start = "on_enable": held at the user's initial posture until
    the daemon enables every drive, then the gait from t = 0, as the offline simulator starts)."""
    # physics follows the controller's SYNC through its stalls (as the offline simulator does);
    # free-running is for a controller that is gone, not one descheduled for 50 ms
    text = bench_plant_toml(watchdog_ms=BENCH_WATCHDOG_MS, free_run_after_periods=200, decimation=1)
    assert 'start = "on_enable"' in text
    path = tmp / "plant.toml"
    path.write_text(text)
    return path


def _wait_log(handle: ChildHandle, text: str, timeout: float, start: int = 0) -> int:
    """Wait until ``text`` appears in the child's stderr after offset ``start``; return its end."""
    deadline = time.monotonic() + timeout
    while True:
        err = handle.errors()
        i = err.find(text, start)
        if i >= 0:
            return i + len(text)
        if handle.poll() is not None:
            raise AssertionError(f"{handle.name} exited before {text!r}:\n{err[-3000:]}")
        if time.monotonic() > deadline:
            raise AssertionError(f"{text!r} not seen within {timeout} s:\n{err[-3000:]}")
        time.sleep(0.05)


class JsonlTail:
    """The listener's file from byte ``pos`` on, parsed once: each read parses only what was
    written since the last (a long session's file is megabytes: parsing it whole costs seconds a
    time here). A line still being written waits for its newline; a first line cut by ``pos``
    does not parse and is dropped."""

    def __init__(self, path: Path, pos: int = 0) -> None:
        self.path, self.pos, self.partial = path, pos, b""
        self.recs: list[dict] = []

    def read(self) -> list[dict]:
        with self.path.open("rb") as fh:
            fh.seek(self.pos)
            chunk = fh.read()
        self.pos += len(chunk)
        lines = (self.partial + chunk).split(b"\n")
        self.partial = lines.pop()
        for line in lines:
            try:
                self.recs.append(json.loads(line))
            except json.JSONDecodeError:  # the line cut by a start offset
                pass
        return self.recs


@dataclass
class Bench:
    ns: NetnsSession
    tmp: Path
    plant: ChildHandle
    peer: ChildHandle
    sock: Path
    cmd: Path
    listen: Path
    truth: Path
    walk: dict[str, Any] = field(default_factory=dict)
    t_start: int = 0
    presses_repeated: int = 0
    plants_started: int = 1
    tail: JsonlTail | None = None

    def restart_plant(self) -> Path:
        """Power-cycle the emulator: SIGTERM (it saves its truth), then a fresh one, held at the
        user's initial posture until the next daemon enables every drive. Returns the old truth."""
        old = self.truth
        if self.plant.poll() is None:
            os.kill(self.plant.pid, signal.SIGTERM)
        assert self.plant.wait(timeout=30) == 0, self.plant.errors()[-2000:]
        self.truth = self.tmp / f"truth-{self.plants_started}.npz"
        self.plants_started += 1
        self.plant = _spawn_plant(self.ns, self.tmp, self.sock, self.truth)
        return old

    def fresh_plant(self) -> None:
        """A plant whose gait has not started (a previous session released it: restart)."""
        if not self.control({"cmd": "status"})["held"]:
            self.restart_plant()

    def press(self, word: str) -> None:
        with self.cmd.open("a") as fh:
            fh.write(word + "\n")

    def press_and_watch(self, word: str, cycles: int = 50, timeout: float = 30.0) -> list[dict]:
        """Press ``word`` and return the daemon's commands (decoded by the peer) of the first
        ``cycles`` cycles whose commands reached the bus after the frame carrying the press
        left: the observable reaction, or its absence over that many cycles."""
        since = time.monotonic_ns()
        self.press(word)
        end = time.monotonic() + timeout
        while True:
            recs = self.records(since)
            t = next((r["t"] for r in recs if r.get("press") == word), None)
            if t is not None:
                cmds = [r for r in recs if "j" in r and r["t"] > t]
                syncs = sorted({r["sync"] for r in cmds})
                if len(syncs) >= cycles:
                    return [r for r in cmds if r["sync"] <= syncs[cycles - 1]]
            assert time.monotonic() < end, (word, "pressed" if t is not None else "never pressed")
            time.sleep(0.05)

    def records(self, since: int = 0) -> list[dict]:
        if self.tail is None or self.tail.path != self.listen:
            self.tail = JsonlTail(self.listen)
        return [r for r in self.tail.read() if r.get("t", 0) >= since]

    def control(self, req: dict) -> dict:
        reply = send_control(self.sock, req)
        assert reply["ok"], reply
        return reply

    def wait_faults_over(self, timeout: float = 15.0) -> None:
        """Fault durations run in plant time, which the lockstep bench makes slower than ours."""
        end = time.monotonic() + timeout
        while self.control({"cmd": "status"})["faults"]:
            assert time.monotonic() < end, self.control({"cmd": "status"})["faults"]
            time.sleep(0.05)

    def start_daemon(self, cfg: Path, name: str) -> tuple[ChildHandle, Path]:
        """The peer's records of this daemon start at ``self.t_start`` (cycle numbers restart)."""
        stats = self.tmp / f"{name}.json"
        self.t_start = time.monotonic_ns()
        d = self.ns.spawn([sys.executable, "-m", "exo_rt.cli", "run", "--config", str(cfg),
                           "--stats-json", str(stats)], name=name, cwd=str(ROOT))
        return d, stats

    def arm(self, d: ChildHandle, pos: int = 0) -> int:
        """Fresh daemon to running: the drives latched their watchdog while no controller ran,
        so it reports fault; the operator resets, then enables."""
        pos = _wait_log(d, "-> ready", 60, pos)
        # the daemon goes to fault on the drives' fault status: wait for that event, not a time
        drives = self.control({"cmd": "status"})["drives"]
        if "-> fault" in d.errors()[pos:] or any(v["status"] == "fault" for v in drives.values()):
            pos = self.reset_enable(d, _wait_log(d, "-> fault", 10, pos))
        else:
            pos = self._press_until(d, "enable", "ready -> running", pos)
        return pos

    def reset_enable(self, d: ChildHandle, pos: int) -> int:
        pos = self._press_until(d, "reset", "fault -> ready", pos)
        time.sleep(0.15)
        return self._press_until(d, "enable", "ready -> running", pos)

    def _press_until(self, d: ChildHandle, word: str, text: str, pos: int) -> int:
        """Like an operator: press again if nothing happened (a VM stall of the peer can cost
        a press; a refused reset is logged by the daemon and fails here)."""
        for attempt in range(3):
            self.press(word)
            try:
                return _wait_log(d, text, 4, pos)
            except AssertionError:
                assert "refused" not in d.errors()[pos:], d.errors()[pos:]
                self.presses_repeated += 1
        return _wait_log(d, text, 1, pos)

    def stop_daemon(self, d: ChildHandle, stats: Path) -> dict:
        if d.poll() is None:
            os.kill(d.pid, signal.SIGTERM)
        assert d.wait(timeout=20) == 0, d.errors()[-3000:]
        self.settle_listener()
        return json.loads(stats.read_text())

    def settle_listener(self, quiet_s: float = 0.4, timeout: float = 10.0) -> None:
        """Until the peer's file stops growing: it may lag the bus, and flushes every 0.1 s."""
        end = time.monotonic() + timeout
        size, since = -1, time.monotonic()
        while time.monotonic() < end:
            now_size = self.listen.stat().st_size
            if now_size != size:
                size, since = now_size, time.monotonic()
            elif time.monotonic() - since >= quiet_s:
                return
            time.sleep(0.05)


def _spawn_plant(ns: NetnsSession, tmp: Path, sock: Path, truth: Path) -> ChildHandle:
    plant = ns.spawn([*_rt_prefix(), sys.executable, "-m", "plant_emulator.cli", "--config",
                      str(plant_config(tmp)), "--control", str(sock), "--truth", str(truth)],
                     name="plant", cwd=str(ROOT))
    plant.wait_for_output("READY", timeout=60)
    deadline = time.monotonic() + 10  # the control socket is bound after READY is printed
    while True:
        try:
            if send_control(sock, {"cmd": "status"})["ok"]:
                return plant
        except Exception:
            assert time.monotonic() < deadline, plant.errors()[-2000:]
            time.sleep(0.05)


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Bench]:
    if shutil.which("unshare") is None:
        pytest.fail("unshare (util-linux) is missing; run scripts/bootstrap")
    tmp = tmp_path_factory.mktemp("bench")
    cmd = tmp / "panel.cmd"
    cmd.write_text("")
    sock, listen, truth = tmp / "plant.sock", tmp / "listen.jsonl", tmp / "truth-0.npz"
    ns = NetnsSession()
    try:
        plant = _spawn_plant(ns, tmp, sock, truth)
        peer = ns.spawn([*_rt_prefix(10), sys.executable, str(ROOT / "tests" / "daemon_peers.py"), str(DAEMON_CFG),
                         "--commands", str(cmd), "--out", str(listen)], name="peer", cwd=str(ROOT))
        peer.wait_for_output("READY", timeout=60)
        yield Bench(ns, tmp, plant, peer, sock, cmd, listen, truth)
    finally:
        for h in getattr(ns, "_children", []):
            if h.poll() is None:
                os.kill(h.pid, signal.SIGTERM)
                try:
                    h.wait(timeout=15)
                except Exception:
                    h.kill()
        ns.close()


def _cmds(recs: list[dict], t0: int, t1: int) -> list[dict]:
    return [r for r in recs if "j" in r and t0 <= r["t"] <= t1]


def _limits() -> dict[str, float]:
    return {a.joint: a.limit for a in load_exo7().actuators}


def _report(name: str, **values: Any) -> None:
    print(f"\n[{name}] " + json.dumps(values, default=float))


# ---- 1. walking --------------------------------------------------------------------------------

# Each walk starts on a fresh emulator held at the user's initial posture (start = "on_enable"):
# the daemon arms on the offline simulator's t = 0 state and the gait starts with the enable.
@pytest.mark.parametrize("law", ["proposed", "ls_safeguarded"])
def test_walk_stays_running_and_every_command_is_within_limits(bench: Bench, law: str) -> None:
    bench.fresh_plant()
    cfg = daemon_config(bench.tmp, f"walk-{law}", law, collect_fraction=WALK_COLLECT_FRACTION)
    d, stats_path = bench.start_daemon(cfg, f"walk-{law}")
    try:
        held = bench.control({"cmd": "status"})
        assert held["held"] and held["t"] == 0.0 and held["gait_start"] is None, held
        pos = bench.arm(d)
        t0 = time.monotonic_ns()
        time.sleep(WALK_S)
        t1 = time.monotonic_ns()
        status = bench.control({"cmd": "status"})
        emu, plant_t1 = status["stats"], status["t"]
    finally:
        st = bench.stop_daemon(d, stats_path)
    truth = bench.restart_plant()  # saves this walk's truth; the next test gets a held plant
    trans = st["transitions"]
    k_run = next(k for k, old, new, _ in trans if new == "running")
    after = [t for t in trans if t[0] >= k_run]
    assert after[1][1:] == ["running", "safe_stop", "shutdown"], after  # no fault while walking
    # the gait started with the enable: at the first SYNC after the enabling commands
    assert not status["held"] and status["gait_start"]["cycle"] > k_run, (status["gait_start"], k_run)
    cmds = _cmds(bench.records(), t0, t1)
    lim = _limits()
    per_joint = {j: [r for r in cmds if r["j"] == j] for j in lim}
    for j, rs in per_joint.items():
        assert rs, j
        assert all(r["e2e"] in ("OK", "SKIPPED") for r in rs), j
        assert all(math.isfinite(r["u"]) and abs(r["u"]) <= lim[j] + 1e-9 for r in rs), j
        assert all(r["mode"] == 1 and r["en"] == 1 for r in rs), j
        syncs = [r["sync"] for r in rs]
        assert all(b > a for a, b in zip(syncs, syncs[1:])), j  # one command per cycle, in order
    cyc = {j: len(rs) for j, rs in per_joint.items()}
    # every feedback frame the emulator sent reached the daemon (late ones too): no counter gaps
    nodes = st["bus"]["rx_accounting"]["e2e_nodes"]
    assert {n: c["lost"] for n, c in nodes.items() if n != "1" and c["lost"]} == {}, nodes  # 1: panel
    first, last = min(r["sync"] for r in cmds), max(r["sync"] for r in cmds)
    sent = st["timing"]["cycles"]
    bus = st["bus"]
    bench.walk[law] = {"truth": truth, "plant_t1": plant_t1}
    _report(f"walk {law}", cycles_executed=sent, window_cycles=last - first + 1, plant_seconds=plant_t1,
            armed_cycle=k_run, gait_start=status["gait_start"],
            peer_commands_per_joint=cyc, overruns=st["timing"]["overruns"],
            overrun_rate=st["timing"]["overrun_rate"], rate_hz=st["timing"].get("rate_hz"),
            compute_p50_us=st["timing"].get("compute_p50_us"),
            compute_p99_us=st["timing"].get("compute_p99_us"),
            frames_per_cycle_hist=bus["frames_per_cycle_hist"], late_frames=bus["late_frames"],
            missing_per_slot=bus["missing_per_slot"], ports=bus["ports"],
            emulator_fresh_cmds_hist=emu["fresh_cmds_hist"], emulator_syncs=
            {k: emu[k] for k in ("sync_steps", "syncs_copies", "syncs_old", "syncs_partial", "syncs_bad")})


# ---- 2. faults ---------------------------------------------------------------------------------

EMULATOR_FAULTS = [
    # (request, expected daemon fault or None, cycles the daemon needs to see it). The detection
    # delay in executed cycles must lie in [need - 1 - slack, need - 1 + 3]: slack 0 for one-frame
    # detectors (not before the first affected cycle), 2 for counting detectors (two late frames
    # of one node can land in one cycle): a daemon faulting on the first bad frame of an E2E
    # fault, or giving up a silent node early, fails the lower bound.
    ({"fault": "drive_fault", "node": "drive_knee_l"}, "drive_fault", 1),
    ({"fault": "sensor_nan", "node": "cuffsensor_r", "duration_ms": 50}, "sensor_fault", 1),
    ({"fault": "crc_corrupt", "node": "imu_l", "duration_ms": 100}, "e2e", 11),  # > 10 in the window
    ({"fault": "counter_stuck", "node": "imu_r", "duration_ms": 100}, "e2e", 11),
    # a silent per-cycle sensor: the heartbeat's 150 cycles, which is also the feedback policy's
    # bound when [loop.feedback] max_missing_cycles is unset (control steps without a sample)
    ({"fault": "silent", "node": "cuffsensor_l", "duration_ms": 400}, "bus_timeout", 151),
    ({"fault": "counter_skip", "node": "cuffsensor_r", "duration_ms": 100, "skip": 2}, None, 0),
    ({"fault": "garbage_burst", "node": "drive_hip_l", "count": 20}, None, 0),
    ({"fault": "error_frame_burst", "node": "drive_hip_r", "count": 3, "error_class": 0x04}, None, 0),
    ({"fault": "error_frame_burst", "node": "drive_hip_r", "count": 1, "error_class": 0x40}, "bus_off", 1),
]
COUNTING_SLACK = 2


def detection_bounds(need: int) -> tuple[int, int]:
    """Executed cycles from the first affected cycle to the safe stop: (at least, at most)."""
    low = need - 1 - (COUNTING_SLACK if need > 1 else 0)
    return max(low, 0), need - 1 + 3


def _transition_after(st_trans: list, k: int, new: str) -> list:
    return next(t for t in st_trans if t[0] >= k and t[2] == new)


def _emulator_node_id(name: str) -> int:
    """The node id the bench's bus description gives an emulator node (its layout)."""
    from exo_rt.can.signalmap import SignalMap
    from exo_rt.resources import dbc_dir
    from plant_emulator.nodes.layout import build_layout

    r = load_exo7()
    layout = build_layout(SignalMap.from_toml(dbc_dir() / "exo7_fd.map.toml"), r.joint_names, r.link_names)
    return layout.by_name[name].node_id


def test_faults_reach_the_safe_state_and_recover_only_by_reset_and_enable(bench: Bench) -> None:
    cfg = daemon_config(bench.tmp, "faults", "proposed")
    d, stats_path = bench.start_daemon(cfg, "faults")
    events: list[tuple[str, Any, int, int]] = []  # (name, expected, first affected cycle, need)
    try:
        pos = bench.arm(d)
        time.sleep(1.0)
        for req, expect, need in EMULATOR_FAULTS:
            n_log = len(bench.control({"cmd": "status"})["fault_log"])
            bench.control(req)
            if expect is None:
                bench.wait_faults_over()
                time.sleep(0.3)
                log = bench.control({"cmd": "status"})["fault_log"]
                events.append((req["fault"], None, log[n_log]["cycle"], 0))
                assert "-> safe_stop" not in d.errors()[pos:], (req, d.errors()[pos:])
                continue
            pos = _wait_log(d, f"fault {expect}", 10, pos)
            pos = _wait_log(d, "safe_stop -> fault", 5, pos)
            log = bench.control({"cmd": "status"})["fault_log"]
            events.append((req["fault"], expect, log[n_log]["cycle"], need))
            if expect == "bus_off":
                break  # latched until the bus restarts: this daemon's session ends here
            bench.wait_faults_over()
            time.sleep(0.4)  # the E2E window (100 executed cycles) empties
            if expect == "drive_fault":  # enable alone never re-arms from fault
                refused = bench.press_and_watch("enable")  # on the bus: commands stay disabled
                assert refused and all(r["en"] == 0 for r in refused), refused[:3]
                assert "fault -> " not in d.errors()[pos:], d.errors()[pos:]
            pos = bench.reset_enable(d, pos)
            time.sleep(0.5)
        # e-stop from the panel, on a fresh session (bus-off is latched)
    finally:
        st = bench.stop_daemon(d, stats_path)
    # positive controls of the tolerated faults: the daemon did receive them, and counted them
    skip = next(r for r, *_ in EMULATOR_FAULTS if r["fault"] == "counter_skip")
    node = _emulator_node_id(skip["node"])
    counts = st["bus"]["rx_accounting"]["e2e_nodes"][str(node)]
    frames = skip["duration_ms"]  # the sensor's frames in the fault's window (one per 1 ms step)
    assert frames - 5 <= counts["skipped"] <= frames + 5, (skip, counts)
    assert counts["lost"] >= skip["skip"] * (frames - 5), (skip, counts)
    bursts = [r for r, *_ in EMULATOR_FAULTS if r["fault"] == "error_frame_burst"]
    assert sum(int(p["error_frames"]) for p in st["bus"]["ports"].values()) == sum(r["count"] for r in bursts), \
        st["bus"]["ports"]
    recs = bench.records(bench.t_start)
    trans = st["transitions"]
    delays = {}
    for name, expect, first, need in events:
        if expect is None:
            continue
        k_safe, _, _, reason = _transition_after(trans, first, "safe_stop")
        assert reason == f"fault {expect}", (name, reason)
        # in cycles the daemon executed (overruns skip cycle numbers; thresholds count SYNCs)
        ran = len({r["sync"] for r in recs if "j" in r and first <= r["sync"] < k_safe})
        delays[name] = {"executed": ran, "cycle_numbers": k_safe - first}
        low, high = detection_bounds(need)
        assert first <= k_safe and low <= ran <= high, (name, first, k_safe, ran, need, low, high)
        k_fault = _transition_after(trans, k_safe, "fault")[0]
        assert k_fault > k_safe
        # every command from the fault to the next transition (the operator's reset) disables
        # the drives; by cycle window, not k_fault + 5: a descheduled daemon can skip more
        # cycle numbers than that (seen in CI: none in (k_fault, k_fault + 5])
        k_next = min((k for k, *_ in trans if k > k_fault), default=math.inf)
        after = [r for r in recs if "j" in r and k_fault < r["sync"] < k_next]
        assert after and all(r["en"] == 0 for r in after), (name, k_fault, k_next, after[:3])
        ramp = [r for r in recs if "j" in r and k_safe <= r["sync"] < k_fault and r["j"] == "hip_l"]
        assert ramp and all(r["mode"] == 3 for r in ramp), name
        us = [abs(r["u"]) for r in ramp]
        assert all(b <= a + 1e-6 for a, b in zip(us, us[1:])), (name, us)
    # recovery: after each reset + enable the first commands continue the controller's
    # gravity-holding output (warm start): no step from zero, no jump between cycles
    lim = _limits()
    rearms = [k for k, old, new, _ in trans if old == "ready" and new == "running"]
    jumps = {}
    firsts = {}
    for k in rearms[1:]:
        for j in ("hip_l", "knee_l", "hip_r", "knee_r"):
            us = [r["u"] for r in recs if "j" in r and r["j"] == j and r["sync"] >= k][:6]
            assert len(us) >= 3 and us[0] != 0.0, (k, j, us)
            jumps[f"{k}:{j}"] = max(abs(b - a) for a, b in zip(us, us[1:])) / lim[j]
            firsts[f"{k}:{j}"] = us[0]
    assert jumps and max(jumps.values()) < 0.1, jumps
    _report("faults", detection_cycles=delays, max_rearm_step_fraction=max(jumps.values()),
            first_command_after_rearm=firsts,
            e2e_errors=st["e2e_errors"])


def test_estop_from_the_panel_reaches_the_safe_state(bench: Bench) -> None:
    cfg = daemon_config(bench.tmp, "estop", "proposed")
    d, stats_path = bench.start_daemon(cfg, "estop")
    try:
        pos = bench.arm(d)
        time.sleep(0.5)
        bench.press("estop")
        pos = _wait_log(d, "fault estop", 10, pos)
        pos = _wait_log(d, "safe_stop -> fault", 5, pos)
        bench.press("reset")  # refused while the e-stop is held: the daemon says so
        refused = _wait_log(d, "reset refused, fault estop still present", 10, pos)
        assert "fault -> ready" not in d.errors()[pos:refused]
        pos = refused
        bench.press("release")
        time.sleep(0.2)
        pos = bench.reset_enable(d, pos)
        time.sleep(0.3)
    finally:
        st = bench.stop_daemon(d, stats_path)
    recs = bench.records(bench.t_start)
    press = next(r for r in recs if r.get("press") == "estop" and r["t"] > 0)
    k_safe = next(k for k, _, new, reason in st["transitions"] if reason == "fault estop")
    # cycles whose commands reached the bus after the frame carrying EStop left (the peer sends
    # it at once; kernel receive stamps, so a peer that lags the bus does not misdate them)
    ran = len({r["sync"] for r in recs if "j" in r and r["t"] >= press["t"] and r["sync"] < k_safe})
    assert k_safe >= press["sync"] and ran <= 3, (press, k_safe, ran)  # measured 0 in 3 of 3 runs
    _report("estop", press_cycle=press["sync"], safe_stop_cycle=k_safe, executed_cycles_between=ran)



# ---- 3. SIGTERM --------------------------------------------------------------------------------

def test_sigterm_ramps_disables_and_exits_zero(bench: Bench) -> None:
    cfg = daemon_config(bench.tmp, "sigterm", "proposed")
    d, stats_path = bench.start_daemon(cfg, "sigterm")
    try:
        bench.arm(d)
        time.sleep(1.0)
        t_sig = time.monotonic_ns()
        os.kill(d.pid, signal.SIGTERM)
        assert d.wait(timeout=20) == 0, d.errors()[-3000:]
    finally:
        st = bench.stop_daemon(d, stats_path)
    tail = [r for r in bench.records() if "j" in r and r["t"] >= t_sig]
    assert {r["j"] for r in tail} == set(_limits())
    t_first_disabled = math.inf
    for j in _limits():  # each drive's own command sequence (the two buses are read apart)
        rs = [r for r in tail if r["j"] == j]
        modes = [r["mode"] for r in rs]
        assert 3 in modes and rs[-1]["en"] == 0, (j, modes)
        first_safe = modes.index(3)
        last_safe = len(modes) - 1 - modes[::-1].index(3)
        assert all(m == 1 for m in modes[:first_safe]), (j, modes)
        assert all(m == 3 for m in modes[first_safe:last_safe + 1]), (j, modes)
        assert all(r["en"] == 0 for r in rs[last_safe + 1:]) and last_safe + 1 < len(rs), (j, modes)
        ramp = [abs(r["u"]) for r in rs[first_safe:last_safe + 1]]
        assert ramp[-1] <= ramp[0] and all(b <= a + 1e-6 for a, b in zip(ramp, ramp[1:])), (j, ramp)
        t_first_disabled = min(t_first_disabled, rs[last_safe + 1]["t"])
    _report("sigterm", signal_to_first_disabled_ms=(t_first_disabled - t_sig) / 1e6,
            signal_to_last_disabled_ms=(tail[-1]["t"] - t_sig) / 1e6,
            daemon_signal_to_last_disabled_ms=(st["last_disabled_ns"] - st["stop_signal_ns"]) / 1e6)


# ---- 4. agreement with the offline simulator ---------------------------------------------------

# the offline scenario that runs each law with the daemon's settings (same plant, gait, sensors)
OFFLINE_SCENARIO = {"proposed": "exo7-known", "ls_safeguarded": "exo7-adaptive"}


# Measured (6 module runs, 2 shared cores, another engineer's reliability tests in parallel):
# aligned start, both laws within 10 % in runs with <= 45 cycles that missed their feedback
# (proposed: interface ratios 0.997-1.06, q - q0 0.99-1.03; ls_safeguarded: 0.98-1.07, 0.97-1.07
# on the links above 0.5 Nm); not within it when more cycles missed it (proposed 85-90 missing:
# interface x1.2-5.2; ls_safeguarded 44 missing with the peer starved: hip_r/knee_r x1.35/1.40).
# Such a cycle is computed on the previous cycle's feedback, which the offline run never does.
@pytest.mark.parametrize("law", ["proposed", "ls_safeguarded"])
def test_walk_agrees_with_the_offline_simulator(bench: Bench, law: str) -> None:
    """The walk's truth (time from the gait start, which is the enable) against run_law for the
    same scenario, seed and plant duration: interface moments and the deviation from the user's
    path (q - q0) RMS per link/joint within 10 %, over t >= SETTLE_S (metrics.compute's settle)."""
    from exo_rt.sim import scenarios
    from exo_rt.sim.metrics import _rms
    from exo_rt.sim.simulator import run_law
    from plant_emulator.truth import load_truth

    walk = bench.walk.get(law)
    if walk is None:
        pytest.skip("needs the walking run of this module")
    tr = load_truth(walk["truth"])
    t = tr["t"]
    sel = (t >= SETTLE_S) & (t <= walk["plant_t1"]) & (tr["sync"] >= 0)
    assert sel.sum() > 1000, sel.sum()
    hil_f = np.array(_rms(tr["f_true"][sel]))
    hil_dev = np.degrees(np.array(_rms(tr["q"][sel] - tr["q_user"][sel])))
    sc = scenarios.get(OFFLINE_SCENARIO[law])
    res = run_law(sc, law, seconds=walk["plant_t1"], seed=0, progress=None)
    assert not res.stopped_early
    t_off = res.trace.view("t")
    k0 = int(np.searchsorted(t_off, SETTLE_S))
    off_f = np.array(_rms(res.trace.view("f_true")[k0:]))
    off_dev = np.degrees(np.array(_rms(res.trace.view("q")[k0:] - res.trace.view("q_user")[k0:])))
    _report("presses repeated", count=bench.presses_repeated)
    _report(f"agreement {law}", plant_seconds=walk["plant_t1"], rows=int(sel.sum()),
            hil_interface_rms=hil_f.round(3).tolist(), offline_interface_rms=off_f.round(3).tolist(),
            interface_ratio=(hil_f / off_f).round(3).tolist(),
            hil_user_dev_rms_deg=hil_dev.round(3).tolist(), offline_user_dev_rms_deg=off_dev.round(3).tolist(),
            user_dev_ratio=(hil_dev / off_dev).round(3).tolist())
    # within 10 % of the offline run (per joint, on the links that carry the walking moments)
    big = off_f > 0.5
    assert np.all(np.abs(hil_f[big] - off_f[big]) <= 0.1 * off_f[big]), (hil_f, off_f)
    assert np.all(np.abs(hil_dev - off_dev) <= 0.1 * np.maximum(off_dev, 0.05)), (hil_dev, off_dev)
