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


def rt_prefix(priority: int) -> list[str]:
    """``chrt -f PRIORITY`` where this machine permits it, else nothing (reported)."""
    chrt = shutil.which("chrt")
    if chrt is None:
        return []
    import subprocess

    ok = subprocess.run([chrt, "-f", str(priority), "true"], capture_output=True).returncode == 0
    return [chrt, "-f", str(priority)] if ok else []
STOP_WAIT_S = 15.0
CANLOG_STOP_WAIT_S = 180.0  # converting a long walk's datagram spool into BLF takes a while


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
        o, rec = self.opts, self.record
        assert rec is not None
        rec.truth = o.out / "truth.npz"
        rec.stats_json = o.out / "daemon-stats.json"
        rec.mcap = o.out / "telemetry.mcap"
        rec.phase = "emulator"
        plant_rt, tap_rt = rt_prefix(PLANT_PRIORITY), rt_prefix(TAP_PRIORITY)
        rec.priorities = {"plant": PLANT_PRIORITY if plant_rt else None, "canlog": TAP_PRIORITY if tap_rt else None,
                          "panel, ctl, monitor": HELPER_PRIORITY if tap_rt else None}
        if not plant_rt:
            self.say("SCHED_FIFO not permitted: the emulator runs unprioritised (expect late feedback)")
        plant = self._spawn("plant", [*plant_rt, PY, "-m", "plant_emulator.cli", "--config", str(rec.configs.plant),
                                      "--truth", str(rec.truth)])
        _wait_until(lambda: "READY" in plant.output(), plant, "READY", 60.0, self.stop)
        self.say("emulator ready")
        if o.can_log:
            rec.phase = "can tap"
            tap = self._spawn("canlog", [*tap_rt, PY, "-m", "exo_rt.bench.canlog", "--config", str(rec.configs.daemon),
                                         "--out-dir", str(rec.configs.can_log_stem.parent)])
            _wait_until(lambda: "READY" in tap.output(), tap, "READY", 60.0, self.stop)
        rec.phase = "daemon"
        daemon = self._spawn("daemon", [PY, "-m", "exo_rt.cli", "run", "--config", str(rec.configs.daemon),
                                        "--stats-json", str(rec.stats_json)])
        _wait_until(lambda: "buses open" in daemon.errors(), daemon, "'buses open' in its log", 60.0, self.stop)
        self.say("daemon running its loop")
        rec.phase = "monitor"
        mon = self._spawn("monitor", [*rt_prefix(HELPER_PRIORITY), PY, "-m", "exo_rt.bench.monitor", "--connect",
                                      f"tcp/127.0.0.1:{rec.transport.zenoh_port}",
                                      "--device", rec.configs.device_id, "--out", str(rec.mcap)])
        _wait_until(lambda: "READY" in mon.output(), mon, "READY", 60.0, self.stop)
        self.panel_cmds = o.out / "panel.cmd"
        self.panel_cmds.write_text("")
        panel = self._spawn("panel", [*rt_prefix(HELPER_PRIORITY), PY, "-m", "exo_rt.bench.panel", "--config", str(rec.configs.daemon),
                                      "--commands", str(self.panel_cmds)])
        _wait_until(lambda: "READY" in panel.output(), panel, "READY", 60.0, self.stop)
        self.say("telemetry monitor and panel heartbeat up")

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
            for name in ("daemon", "panel", "plant"):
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
                                    daemon_base=daemon_base, plant_base=plant_base)
        self.record = RunRecord(transport, configs)
        try:
            self.launcher = launcher_for(transport)
            self.record.launcher_identity = self.launcher.identity()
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
        return self.record
