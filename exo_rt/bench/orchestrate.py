"""Start, arm, walk, stop: the bench's processes in order, with a stop request honoured anywhere.

Order (why): emulator first (frames sent before a udp_multicast receiver joined are lost; it
prints READY once its buses are open), daemon (listens on the Zenoh endpoint), telemetry monitor
(connects to it), panel heartbeat (``exo-rt ctl heartbeat``: the daemon treats a silent panel as an
e-stop), then ``exo-rt ctl reset`` (the drives latched their watchdog fault while no controller
ran) and ``exo-rt ctl enable``. Stop: SIGTERM to the daemon first (ramp to zero, drives disabled,
--stats-json written), then panel, emulator (saves its truth) and monitor (finishes the MCAP);
finally the launcher ends whatever is left and, on the udp_multicast path, the namespace.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

from exo_rt.bench.configs import DEFAULT_ROBOT, RunConfigs, bench_bases, bus_tables, write_run_configs
from exo_rt.bench.transport import Child, Launcher, Transport, choose, launcher_for

PY = sys.executable
# The emulator answers every SYNC within the daemon's collection window only if the scheduler
# lets it: at the daemon's own SCHED_FIFO priority (configs/exo7-bench-fd.toml [rt]), as
# tests/test_daemon_bench.py runs it. Without it, other load on the 2 cores left up to 97 of
# 4,000 cycles without their feedback and ls_safeguarded on that feedback was unstable. The CAN
# tap just below, so the log stays complete. Panel, ctl and monitor at 5: below the loop, but
# above SCHED_OTHER, which the prioritised loop and emulator can starve for tens of seconds
# (seen: the panel heartbeat's start-up took 27 s, then a ctl reset timed out).
PLANT_PRIORITY = 20
TAP_PRIORITY = 10
HELPER_PRIORITY = 5
# The orchestrator itself (this process and the namespace's supervisor, which starts the children)
# while it starts, arms and walks: above every SCHED_OTHER process, below every bench helper. At
# SCHED_OTHER it saw the daemon's "-> fault" 30 s late on the loaded machine and its 10 s wait
# for the reset ran out. Children start at SCHED_OTHER (reset on fork); the report is built back
# at SCHED_OTHER.
ORCHESTRATOR_PRIORITY = 2


def promote(pid: int, priority: int, reset_on_fork: bool = False, cpus: set[int] | None = None,
            others: tuple[int, set[int] | None] | None = None) -> bool:
    """SCHED_FIFO ``priority`` for every thread of ``pid`` (threads it creates later inherit it;
    with ``reset_on_fork`` its child processes start at SCHED_OTHER). The bench starts its
    helpers at SCHED_OTHER and promotes them once they are READY, so that start-up work
    (imports, numba compilation) never runs at a real-time priority, where it would hold a core
    for seconds; False if not permitted. ``others`` = (priority, CPUs): every thread but the main
    one gets that instead (the daemon: its loop is the main thread)."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return False
    policy = os.SCHED_FIFO | (os.SCHED_RESET_ON_FORK if reset_on_fork else 0)
    ok = True
    for tid in tids:
        prio, where = (priority, cpus) if others is None or tid == pid else others
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(prio))
            if where:
                os.sched_setaffinity(tid, where)
        except (OSError, PermissionError):
            ok = False
    return ok


def cpu_layout() -> dict[str, set[int]]:
    """Which CPUs each bench process may use: the daemon's loop alone on the last CPU (its cache
    is not the emulator's, and nothing of the bench at its priority competes for it), the
    emulator, tap, panel and monitor on the others; the sleep-loop baseline beside the daemon.
    One CPU: no pinning."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return {}
    loop, rest = {cpus[-1]}, set(cpus[:-1])
    return {"daemon": loop, "baseline": loop, "plant": rest, "canlog": rest, "panel": rest,
            "monitor": rest}


def demote(pid: int) -> None:
    """Back to SCHED_OTHER (every thread of ``pid``)."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except (OSError, PermissionError):
            pass


def steal_ticks() -> list[int] | None:
    """Per CPU, the steal time of /proc/stat (clock ticks): a VM's vCPU kept off its physical CPU
    by the host. None where the kernel does not say."""
    try:
        lines = open("/proc/stat").read().splitlines()
    except OSError:
        return None
    out = []
    for line in lines:
        f = line.split()
        if f and f[0].startswith("cpu") and f[0] != "cpu" and len(f) > 8:
            out.append(int(f[8]))
    return out or None


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a whole process (every thread), s; None if it is gone."""
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rt_prefix(priority: int) -> list[str]:
    """``chrt -f PRIORITY`` where this machine permits it, else nothing (reported)."""
    chrt = shutil.which("chrt")
    if chrt is None:
        return []
    import subprocess

    ok = subprocess.run([chrt, "-f", str(priority), "true"], capture_output=True).returncode == 0
    return [chrt, "-f", str(priority)] if ok else []
STOP_WAIT_S = 15.0
CANLOG_STOP_WAIT_S = 180.0
DASHBOARD_INNER_PORT = 8080  # inside the private namespace: its loopback is the bench's own  # converting a long walk's datagram spool into BLF takes a while


class StopRequested(Exception):
    """Ctrl+C / SIGTERM arrived while the bench was waiting for something."""


class BenchFailure(RuntimeError):
    """A process did not do what the bench needs (names it and shows its last log lines)."""


@dataclass
class StopFlag:
    requested: bool = False
    signal_name: str | None = None

    def __bool__(self) -> bool:
        return self.requested


@dataclass
class BenchOptions:
    seconds: float
    out: Path
    scenario: str = "exo7-adaptive"
    seed: int = 0
    transport: str = "auto"
    state_hz: int = 250
    arm_timeout: float = 60.0
    can_log: bool = True
    lockstep: bool = False  # the physics waits for the controller: a co-simulation
    dashboard_port: int | None = None  # exo-telemetry serve beside the run, on 127.0.0.1:PORT
    pin_cpus: bool = True  # cpu_layout(): the daemon's loop on a CPU of its own
    rate_hz: float | None = None  # loop and physics rate (None: the shipped config's)
    robot: str = DEFAULT_ROBOT  # configs/bench-robots.toml: the shipped configs the run derives from


@dataclass
class RunRecord:
    """What happened, for the report (filled as the run goes, so a stopped run still reports)."""

    transport: Transport
    configs: RunConfigs
    launcher_identity: dict[str, Any] = field(default_factory=dict)
    priorities: dict[str, Any] = field(default_factory=dict)  # SCHED_FIFO per helper process
    phase: str = "starting"
    walk_started: float | None = None
    walk_seconds: float = 0.0
    stopped_by: str | None = None
    failures: list[str] = field(default_factory=list)
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    plant_done: dict[str, Any] | None = None
    monitor_done: dict[str, Any] | None = None
    canlog_done: dict[str, Any] | None = None
    baseline_done: dict[str, Any] | None = None
    dashboard_url: str | None = None
    cpu_share: dict[str, float] = field(default_factory=dict)  # CPU over the walk, of one core
    # per CPU, the time the hypervisor ran something else while this VM's vCPU wanted to run
    steal_ms: list[float] | None = None
    cpus: dict[str, list[int]] = field(default_factory=dict)  # the CPUs each process was pinned to
    progress: list[dict[str, Any]] = field(default_factory=list)
    stats_json: Path | None = None
    truth: Path | None = None
    mcap: Path | None = None
    logs: Path | None = None


def _tail(text: str, n: int = 15) -> str:
    return "\n".join(text.rstrip().splitlines()[-n:])


def _wait_until(cond: Callable[[], bool], child: Child, what: str, timeout: float, stop: StopFlag) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if stop:
            raise StopRequested(what)
        rc = child.poll()
        if rc is not None:
            raise BenchFailure(f"{child.name} exited ({rc}) while waiting for {what}:\n{_tail(child.errors())}")
        if time.monotonic() > deadline:
            raise BenchFailure(f"{child.name}: no {what} within {timeout:g} s:\n{_tail(child.errors())}")
        time.sleep(0.05)


def _line_doc(text: str, tag: str) -> dict[str, Any] | None:
    """The JSON of the last ``TAG {json}`` line in a child's stdout."""
    for line in reversed(text.splitlines()):
        if line.startswith(tag + " "):
            try:
                return json.loads(line[len(tag) + 1:])
            except json.JSONDecodeError:
                return None
    return None


class Bench:
    def __init__(self, opts: BenchOptions, stop: StopFlag, log: TextIO = sys.stderr) -> None:
        self.opts = opts
        self.stop = stop
        self.log = log
        self.children: dict[str, Child] = {}
        self.launcher: Launcher | None = None
        self.record: RunRecord | None = None
        self._n_ctl = 0
        self.relay: Any = None
        self.cpus = cpu_layout() if opts.pin_cpus else {}

    def say(self, text: str) -> None:
        self.log.write(f"bench: {text}\n")
        self.log.flush()

    # ---- processes --------------------------------------------------------------------------------
    def _spawn(self, name: str, argv: list[str]) -> Child:
        assert self.launcher is not None
        child = self.launcher.spawn(argv, name=name, env={"PYTHONUNBUFFERED": "1"})
        self.children[name] = child
        return child

    def _ctl(self, action: str, stop_ok: bool = False) -> None:
        """One operator button over the panel frame; waits for the ctl process to finish."""
        rec = self.record
        assert rec is not None
        self._n_ctl += 1
        child = self._spawn(f"ctl-{action}-{self._n_ctl}", [*rt_prefix(HELPER_PRIORITY), PY, "-m", "exo_rt.cli", "ctl", action,
                                                             "--config", str(rec.configs.daemon)])
        deadline = time.monotonic() + 30.0
        while child.poll() is None:
            if self.stop and not stop_ok:
                raise StopRequested(f"ctl {action}")
            if time.monotonic() > deadline:
                raise BenchFailure(f"exo-rt ctl {action} did not finish within 30 s")
            time.sleep(0.05)
        if child.poll() != 0:
            raise BenchFailure(f"exo-rt ctl {action} failed ({child.poll()}):\n{_tail(child.errors())}")

    def start(self) -> None:
        """Emulator, CAN tap, panel heartbeat, daemon, monitor; each promoted to its SCHED_FIFO
        priority once READY (``promote``). The panel comes before the daemon: a daemon that
        finds every node alive at once goes to ready without waiting for the panel's start-up."""
        o, rec = self.opts, self.record
        assert rec is not None
        rec.truth = o.out / "truth.npz"
        rec.stats_json = o.out / "daemon-stats.json"
        rec.mcap = o.out / "telemetry.mcap"
        rec.phase = "emulator"
        plant = self._spawn("plant", [PY, "-m", "plant_emulator.cli", "--config", str(rec.configs.plant),
                                      "--truth", str(rec.truth), "--lock-memory"])
        _wait_until(lambda: "READY" in plant.output(), plant, "READY", 120.0, self.stop)
        self._promote("plant", PLANT_PRIORITY)
        self.say("emulator ready")
        if o.can_log:
            rec.phase = "can tap"
            tap = self._spawn("canlog", [PY, "-m", "exo_rt.bench.canlog", "--config", str(rec.configs.daemon),
                                         "--out-dir", str(rec.configs.can_log_stem.parent)])
            _wait_until(lambda: "READY" in tap.output(), tap, "READY", 120.0, self.stop)
            self._promote("canlog", TAP_PRIORITY)
        rec.phase = "panel"
        self.panel_cmds = o.out / "panel.cmd"
        self.panel_cmds.write_text("")
        panel = self._spawn("panel", [PY, "-m", "exo_rt.bench.panel", "--config", str(rec.configs.daemon),
                                      "--commands", str(self.panel_cmds)])
        _wait_until(lambda: "READY" in panel.output(), panel, "READY", 120.0, self.stop)
        self._promote("panel", HELPER_PRIORITY)
        rec.phase = "daemon"
        daemon = self._spawn("daemon", [PY, "-m", "exo_rt.cli", "run", "--config", str(rec.configs.daemon),
                                        "--stats-json", str(rec.stats_json)])
        _wait_until(lambda: "buses open" in daemon.errors(), daemon, "'buses open' in its log", 120.0, self.stop)
        # The daemon raised its loop thread itself and put its other threads (log writer, Zenoh,
        # telemetry) at SCHED_OTHER: starved under the bench's real-time load, its log lines (which
        # the bench reads to arm) then reached the file seconds late (seen: a reset's "fault ->
        # ready" 7 s after the cycle it names, and the bench's 10 s wait for it ran out). They get
        # the helpers' priority, below the loop, on any CPU: at the loop's priority on its CPU the
        # loop waited behind them, and pinned to the emulator's CPU they delayed its answers
        # (docs/benchmarks.md, "The daemon's helper threads").
        self._promote("daemon", rec.configs.daemon_priority,
                      others=(HELPER_PRIORITY, None))
        self.say("daemon running its loop")
        rec.phase = "monitor"
        mon = self._spawn("monitor", [PY, "-m", "exo_rt.bench.monitor", "--connect",
                                      f"tcp/127.0.0.1:{rec.transport.zenoh_port}",
                                      "--device", rec.configs.device_id, "--out", str(rec.mcap)])
        _wait_until(lambda: "READY" in mon.output(), mon, "READY", 120.0, self.stop)
        self._promote("monitor", HELPER_PRIORITY)
        self.say("panel heartbeat and telemetry monitor up")
        if o.dashboard_port is not None:
            self.start_dashboard(o.dashboard_port)

    def start_dashboard(self, port: int) -> None:
        """``exo-telemetry serve`` as an ordinary (SCHED_OTHER) process beside the run; inside the
        private namespace it is reached through a loopback relay (exo_rt.bench.relay)."""
        rec = self.record
        assert rec is not None and self.launcher is not None
        sup = self.launcher.identity().get("supervisor_pid")
        inner = DASHBOARD_INNER_PORT if sup is not None else port
        dash = self._spawn("dashboard", [PY, "-m", "exo_rt.telemetry.cli", "serve", "--connect",
                                         f"tcp/127.0.0.1:{rec.transport.zenoh_port}", "--device",
                                         rec.configs.device_id, "--port", str(inner)])
        _wait_until(lambda: "ready" in (dash.output() + dash.errors()).lower(), dash, "ready", 120.0, self.stop)
        url = f"http://127.0.0.1:{inner}/"
        if sup is not None:
            from exo_rt.bench.relay import Relay, RelayError

            try:
                self.relay = Relay(sup, inner, port)
            except RelayError as exc:
                raise BenchFailure(f"--dashboard {port}: {exc}") from exc
            url = self.relay.url
        rec.dashboard_url = url
        self.say(f"dashboard on {url}")

    def _promote(self, name: str, priority: int, others: tuple[int, set[int] | None] | None = None) -> None:
        rec = self.record
        assert rec is not None
        cpus = self.cpus.get(name)
        ok = promote(self.children[name].pid, priority, cpus=cpus, others=others)
        if cpus:
            rec.cpus[name] = sorted(cpus)
        rec.priorities[name] = priority if ok else None
        if not ok:
            self.say(f"SCHED_FIFO not permitted: {name} runs unprioritised (expect late frames)")

    def start_baseline(self) -> None:
        """The in-run baseline (exo_rt.bench.baseline) on the daemon's CPU, one priority above its
        loop: it measures the machine there, not the daemon's cycles."""
        rec = self.record
        assert rec is not None
        period_us = 1e6 / rec.configs.rate_hz
        b = self._spawn("baseline", [PY, "-m", "exo_rt.bench.baseline", "--period-us", f"{period_us:g}"])
        _wait_until(lambda: "READY" in b.output(), b, "READY", 120.0, self.stop)
        self._promote("baseline", min(99, rec.configs.daemon_priority + 1))

    def arm(self) -> None:
        """Reset (clears the drives' watchdog fault latched before the controller ran), enable."""
        rec = self.record
        assert rec is not None
        rec.phase = "arming"
        daemon = self.children["daemon"]
        deadline = time.monotonic() + self.opts.arm_timeout
        while "-> running" not in daemon.errors():
            if time.monotonic() > deadline:
                raise BenchFailure(f"daemon not running {self.opts.arm_timeout:g} s after the first "
                                   f"enable:\n{_tail(daemon.errors())}")
            _wait_until(lambda: " -> ready" in daemon.errors() or " -> fault" in daemon.errors(),
                        daemon, "ready or fault", max(1.0, deadline - time.monotonic()), self.stop)
            time.sleep(0.3)  # let a fault that follows "ready" (watchdog-latched drives) show
            if self._state(daemon) == "fault":
                seen = daemon.errors().count("fault -> ready")
                self._press("reset")
                _wait_until(lambda: daemon.errors().count("fault -> ready") > seen, daemon,
                            "fault -> ready after reset", 10.0, self.stop)
            self._press("enable")
            t_end = time.monotonic() + 3.0
            while time.monotonic() < t_end and "-> running" not in daemon.errors():
                if self.stop:
                    raise StopRequested("arming")
                time.sleep(0.05)
        self.say("controller enabled (running)")

    def _press(self, button: str) -> None:
        with self.panel_cmds.open("a") as fh:
            fh.write(button + "\n")

    @staticmethod
    def _state(daemon: Child) -> str | None:
        last = None
        for line in daemon.errors().splitlines():
            if " -> " in line and "cycle " in line:
                last = line.split(" -> ", 1)[1].split()[0]
        return last

    def walk(self, progress: Callable[[dict[str, Any], float], None]) -> None:
        rec = self.record
        assert rec is not None
        rec.phase = "walking"
        daemon, mon = self.children["daemon"], self.children["monitor"]
        self.start_baseline()
        cpu0 = {n: cpu_seconds(c.pid) for n, c in self.children.items() if c.poll() is None}
        steal0 = steal_ticks()
        start = time.monotonic()
        rec.walk_started = time.time()
        next_tick = start + 1.0
        while (elapsed := time.monotonic() - start) < self.opts.seconds:
            rec.walk_seconds = elapsed
            if self.stop:
                raise StopRequested("walking")
            for name in [n for n in ("daemon", "plant", "monitor", "canlog") if n in self.children]:
                rc = self.children[name].poll()
                if rc is not None:
                    raise BenchFailure(f"{name} exited ({rc}) during the walk:\n{_tail(self.children[name].errors())}")
            if time.monotonic() >= next_tick:
                doc = _line_doc(mon.output(), "PROGRESS") or {}
                doc["daemon_state"] = self._state(daemon)
                rec.progress.append({"t": round(elapsed, 2), **doc})
                progress(doc, elapsed)
                next_tick += 1.0
            time.sleep(0.05)
        rec.walk_seconds = time.monotonic() - start
        steal1 = steal_ticks()
        if steal0 and steal1 and len(steal0) == len(steal1):
            tick_ms = 1e3 / os.sysconf("SC_CLK_TCK")
            rec.steal_ms = [round((b - a) * tick_ms, 1) for a, b in zip(steal0, steal1)]
        for n, c0 in cpu0.items():
            c1 = cpu_seconds(self.children[n].pid)
            if c0 is not None and c1 is not None:
                rec.cpu_share[n] = round((c1 - c0) / rec.walk_seconds, 4)
        self._term("baseline")
        rec.baseline_done = _line_doc(self.children["baseline"].output(), "DONE")

    # ---- stop -------------------------------------------------------------------------------------
    def _term(self, name: str, timeout: float = STOP_WAIT_S) -> None:
        child = self.children.get(name)
        if child is None or child.poll() is not None:
            return
        try:
            os.kill(child.pid, signal.SIGTERM)
            child.wait(timeout=timeout)
        except Exception as exc:  # a stuck child is killed by the launcher's close
            assert self.record is not None
            self.record.failures.append(f"{name} did not stop after SIGTERM: {exc}")

    def shutdown(self) -> None:
        """Orderly stop (module docstring), then the launcher ends the rest (and the namespace)."""
        rec = self.record
        try:
            if self.relay is not None:
                self.relay.close()
                self.relay = None
            for name in ("dashboard", "baseline", "daemon", "panel", "plant"):
                self._term(name)
            # the tap writes its CAN logs after the stop (exo_rt.bench.canlog): both at once
            for name in ("canlog", "monitor"):
                child = self.children.get(name)
                if child is not None and child.poll() is None:
                    os.kill(child.pid, signal.SIGTERM)
            self._term("canlog", CANLOG_STOP_WAIT_S)
            self._term("monitor")
            if rec is not None:
                rec.exit_codes = {n: c.poll() for n, c in self.children.items()}
                if "plant" in self.children:
                    rec.plant_done = _line_doc(self.children["plant"].output(), "DONE")
                if "canlog" in self.children:
                    rec.canlog_done = _line_doc(self.children["canlog"].output(), "DONE")
                if "monitor" in self.children:
                    rec.monitor_done = _line_doc(self.children["monitor"].output(), "DONE")
                self._copy_logs()
        finally:
            if self.launcher is not None:
                self.launcher.close()

    def _copy_logs(self) -> None:
        assert self.record is not None
        logs = self.opts.out / "logs"
        logs.mkdir(exist_ok=True)
        for name, c in self.children.items():
            for src, ext in ((c.stdout_path, "out"), (c.stderr_path, "err")):
                if src.exists():
                    shutil.copyfile(src, logs / f"{name}.{ext}")
        self.record.logs = logs

    # ---- all of it --------------------------------------------------------------------------------
    def run(self, progress: Callable[[dict[str, Any], float], None]) -> RunRecord:
        o = self.opts
        o.out.mkdir(parents=True, exist_ok=True)
        daemon_base, plant_base = bench_bases(o.robot)
        transport = choose(o.transport, bus_tables(daemon_base))
        self.say(f"robot {o.robot}; bus: {transport.kind} ({transport.detail})")
        configs = write_run_configs(o.out, transport, o.seed, o.state_hz, o.can_log,
                                    daemon_base=daemon_base, plant_base=plant_base,
                                    mode="lockstep" if o.lockstep else "free", rate_hz=o.rate_hz)
        self.record = RunRecord(transport, configs)
        me = os.getpid()
        try:
            promote(me, ORCHESTRATOR_PRIORITY, reset_on_fork=True)
            self.launcher = launcher_for(transport)
            self.record.launcher_identity = self.launcher.identity()
            sup = self.record.launcher_identity.get("supervisor_pid")
            if sup is not None:
                promote(sup, ORCHESTRATOR_PRIORITY, reset_on_fork=True)
            self.start()
            self.arm()
            self.walk(progress)
            self.record.phase = "done"
        except StopRequested as exc:
            self.record.stopped_by = f"{self.stop.signal_name or 'signal'} while {exc}"
            self.say(f"stop requested ({self.record.stopped_by}); stopping everything")
        except BenchFailure as exc:
            self.record.failures.append(str(exc))
            self.say(f"FAILED: {exc}")
        finally:
            self.shutdown()
            demote(me)
        return self.record
