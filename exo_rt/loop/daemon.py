"""The manager (ros2_control's "controller manager" part): one cycle, the real-time loop, shutdown.

One cycle is ``Daemon.step(k, deadline_ns)``; the real-time loop (``run``) and ``exo-rt replay``
both call it, so a recorded session replays through exactly the code that ran:

    hw.read(k, deadline)        SYNC k, the cycle's feedback (until complete or the deadline)
    monitor.cycle               the cycle's fault (exo_rt.loop.faults: the one fault policy)
    Lifecycle.step              state, what to output, rearm / drive reset
    ControlPipeline.step        (RUNNING) or the safe output (SAFE_STOP) or zero (else)
    SetpointGate.check          the last check before encoding: finite, within every limit
    hw.write(command)           the drives' commands, then CtrlState when due: one call
    transitions                 log line, telemetry event, systemd status

The loop around it (``_loop``): wait for the absolute deadline, ``step``, record timing and bus
counts in the stats record (``exo_rt.loop.stats``), offer telemetry (non-blocking rings), ping
the systemd watchdog every N cycles.

Logging from the loop goes through a ``QueueHandler`` (a listener thread writes stderr), so the
loop never waits on a write. SIGTERM/SIGINT set a flag; the loop then ramps (SAFE_STOP), disables,
sends ``STOP_DISABLED_CYCLES`` more disabled commands, and ``run`` closes telemetry and the buses
(recorders flush on close).
"""

from __future__ import annotations

import gc
import logging
import logging.handlers
import os
import queue
import signal
import time
from collections.abc import Callable
from operator import is_
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from exo_rt.control import make_law
from exo_rt.control.pipeline import ControlPipeline
from exo_rt.loop.config import DaemonConfig
from exo_rt.loop.faults import FaultMonitor
from exo_rt.loop.feedback import FeedbackPolicy
from exo_rt.loop.phases import DAEMON_PHASES, CyclePhases
from exo_rt.loop.hardware import CanHardware, Command, DriveMode, Hardware, Measurement
from exo_rt.loop.lifecycle import Actions, CycleFlags, Fault, Lifecycle, Output, State
from exo_rt.loop.safety import SafeOutput, SetpointGate
from exo_rt.loop.scheduler import CycleClock
from exo_rt.loop.stats import DaemonStats
from exo_rt.loop.systemd import Notifier

__all__ = ["CycleResult", "Daemon", "STOP_DISABLED_CYCLES", "StopRequest", "build_robot"]

log = logging.getLogger("exo_rt.daemon")

STOP_DISABLED_CYCLES = 3  # disabled commands after the ramp, so every drive sees one
# A drive reset (Mode off + Enable 1) is repeated until every drive reports a non-fault status,
# at most this long: one frame can be lost, and the feedback that shows the cleared state comes
# back through the bus one or more cycles later (many under load on the bench).
DRIVE_RESET_HOLD_S = 0.05
# The test-only hook: with this variable at "1", SIGUSR1 raises InjectedFailure inside the loop
# (tests/test_failsafe_kill.py: the disable to every drive on an exception, seen on the bus).
TEST_FAIL_ENV = "EXO_RT_TEST_FAIL_ON_SIGUSR1"
SLOW_CYCLES_KEPT = 32  # slow running cycles kept with their phases (realtime.slow_cycles)
BUS_STATS_EVERY = 16  # cycles between bus-count updates when no telemetry reads them each cycle
# the cycle's phases (exo_rt.loop.phases): recorded for the cycles run in state RUNNING, one
# row in this order (Daemon._account)
_RX, _PIPE, _TX, _TEL, _OTHER, _WAIT = (DAEMON_PHASES.index(n) for n in
                                        ("rx", "pipeline", "tx", "telemetry", "other", "wait"))
assert (_RX, _PIPE, _TX, _TEL, _OTHER, _WAIT) == tuple(range(6)), DAEMON_PHASES

# stop_request(k, meas, fault) -> True to request a stop in cycle k (replay infers SIGTERM so)
StopRequest = Callable[[int, Measurement, Fault], bool]


class InjectedFailure(RuntimeError):
    """Raised inside the loop by the test-only hook (``TEST_FAIL_ENV``)."""


def build_robot(cfg: DaemonConfig) -> Any:
    """The robot the config names (loaded once, by the config)."""
    from exo_rt.loop.config import load_model

    return cfg.robot if cfg.robot is not None else load_model(cfg.model)


def reset_hold_cycles(cfg: DaemonConfig) -> int:
    """How long a drive reset is held at most: DRIVE_RESET_HOLD_S, and at least two periods of
    the slowest drive status frame (an ODrive Heartbeat comes every 100 ms: the cleared error
    shows only with the next one)."""
    period_ms = 1000.0 / cfg.loop.rate_hz
    status_ms = [cfg.bus.cycle_ms(r.message) or period_ms
                 for j in cfg.bus.joints if (r := cfg.bus.ref("drive_status", j)) is not None]
    return max(3, round(DRIVE_RESET_HOLD_S * cfg.loop.rate_hz), *(round(2 * ms / period_ms) for ms in status_ms))


class _ControlMeasurement:
    """What the ControlPipeline reads (``MeasurementLike``), filled from the hardware's arrays."""

    def __init__(self, n: int, m: int) -> None:
        self.t = 0.0
        self.q, self.v, self.q0, self.v0, self.a0 = (np.zeros(n) for _ in range(5))
        self.f = np.zeros(m)


@dataclass
class CycleResult:
    """What one ``step`` did (one object, overwritten every cycle)."""

    k: int = 0
    actions: Actions | None = None
    fault: Fault = Fault.NONE
    meas: Measurement | None = None
    command: Command | None = None
    failed_sends: int = 0
    read_done_ns: int = 0  # feedback collected: the controller starts
    sent_ns: int = 0  # every frame of the cycle written
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def compute_ns(self) -> int:
        return self.sent_ns - self.read_done_ns


class Daemon:
    def __init__(self, cfg: DaemonConfig, allow_multicast_outside_netns: bool = False,
                 max_cycles: int | None = None, hardware: Hardware | None = None) -> None:
        from exo_rt.control.compiled import warm_up

        # compile or load the numba kernels before anything reports ready (issue 12); a first
        # start with an empty cache compiles for about a minute of CPU: ask systemd for the time
        from exo_rt.loop.systemd import Notifier
        Notifier.from_env().extend_timeout(180.0)
        warm_up()
        self.cfg = cfg
        self.robot = build_robot(cfg)
        self.n, self.m = self.robot.nv, len(self.robot.link_names)
        self.dt = 1.0 / cfg.loop.rate_hz
        self.max_cycles = max_cycles
        self.hw: Hardware = hardware if hardware is not None else CanHardware(
            cfg, self.robot, allow_multicast_outside_netns)
        c = cfg.controller
        law = make_law(c.law, self.robot, self.dt, impedance=dict(c.impedance) or None,
                       adaptation=dict(c.adaptation) or None, p=c.p, check_inputs=False)
        self.pipeline = ControlPipeline(self.robot, law, cfg.estimation, cfg.limits, cfg.user_motion)
        self.gate = SetpointGate(self.robot, cfg.limits, cfg.bus.command_range(),
                                 cfg.lifecycle.joint_limit_margin_rad)
        self.safe = SafeOutput(self.robot, cfg.safe_state)
        self.lifecycle = Lifecycle(self.safe.cycles)
        self.monitor = FaultMonitor(cfg.lifecycle, 0, cfg.bus.measurement_ranges(),
                                    self.gate.joint_limit_violated, reset_hold_cycles(cfg),
                                    self._stuck_detector(),
                                    joint_limits=(self.gate.fault_lo, self.gate.fault_hi))
        self.clock = CycleClock(cfg.loop.period_ns)
        self.stats = DaemonStats(cfg.loop.stats_window, cfg.loop.period_ns,
                                 tuple(e.bus.name for e in cfg.buses), self.robot.n_load_params, self.n)
        self.meas = _ControlMeasurement(self.n, self.m)
        self.command = Command(self.n)
        self.result = CycleResult(command=self.command)
        self.u_desired = np.zeros(self.n)
        self.u_last = np.zeros(self.n)
        self._u0 = np.zeros(self.n)
        self._zero = np.zeros(self.n)
        self.q0_from_encoders = c.q0_source == "encoders"
        # the numpy calls around the pipeline's step in two kernels (exo_rt.loop.glue_kernel),
        # compiled or loaded here, before the loop; None: the numpy statements (the reference)
        self._glue: Any = None
        from exo_rt.control.compiled import enabled, load_kernels
        if enabled():
            from exo_rt.control.compiled import entry

            self._glue = load_kernels("exo_rt.loop.glue_kernel")
            # their native entries for the arrays the dispatcher accepted (checked by identity)
            self._fill_native, self._post_native = entry(self._glue.fill), entry(self._glue.post)
            # a kernel's first call costs more than the later ones: made here, not in a cycle
            z = np.zeros(self.n)
            self._glue.fill(0, *(z,) * 12, False, np.zeros(1, dtype=np.int64))
            self._glue.post(z, z, z, np.zeros(self.n), np.zeros(self.n), z)
        self._fill_checked: tuple[Any, ...] = (None,) * 13
        self._post_checked: tuple[Any, ...] = (None,) * 6
        self.flags = CycleFlags()
        self._stop = False
        self._inject_failure = False  # set by the test-only hook (TEST_FAIL_ENV)
        self.telemetry: Any = None
        self.notifier: Any = Notifier()  # no socket until run() takes systemd's from the environment
        self.exit_code = 0
        self._nodes_alive_marked = False
        self._k_prev = -1
        self._adaptation = getattr(law, "adaptation", None)
        self._wire = np.zeros(len(cfg.buses))
        self._nan_combos = np.full(4, np.nan)  # the telemetry layout's n_combos (_open_telemetry)
        self._nan_p = np.full(self.robot.n_load_params, np.nan)
        # late/incomplete feedback (exo_rt.loop.feedback): built with the hardware's slots at open
        self.feedback = FeedbackPolicy(cfg.loop.feedback, self.dt, [])
        self._slot_cycle = np.zeros(0, dtype=np.int64)
        self._slot_late: np.ndarray | None = None
        self.phases = CyclePhases(DAEMON_PHASES, cfg.loop.stats_window)
        # the loop thread's CPU time per running cycle (the phases above are wall time: they
        # include waiting for a core or the GIL); one clock_gettime a cycle
        self.cpu = CyclePhases(("cpu",), cfg.loop.stats_window, wait_phases=())
        # wake-up to the cycle's end (busy and the wait for feedback): what a period leaves free
        # is the period less this (exo_rt.bench.report: the overrun criterion's baseline)
        self.active = CyclePhases(("active",), cfg.loop.stats_window, wait_phases=())
        self._t_rx = self._t_wait = self._t_pipe = self._t_tx = 0  # the last step's, ns
        # the cycles run in state RUNNING: executed, deadlines passed meanwhile, overruns
        self.running = {"executed": 0, "deadlines": 0, "overruns": 0}
        self._k_run = -1
        self._c_prev = 0  # the loop thread's CPU time at the previous cycle's account (ns)
        # the running cycles whose non-waiting wall time passed half a period, each with its
        # phases and CPU time (CPU far below wall: the thread waited for the GIL or a core;
        # CPU near wall: it computed, or the VM's steal was counted as its CPU); bounded
        self.slow_cycles: list[dict[str, float]] = []
        self.slow_total = 0
        self._slow_ns = cfg.loop.period_ns // 2

    def _stuck_detector(self) -> Any:
        """The stuck-sensor detector over the channels this bus carries (None: detection off)."""
        from exo_rt.loop.stuck import StuckDetector, default_channels, link_joints, present_on_bus

        settings = self.cfg.lifecycle.stuck()
        if not settings.enabled:
            return None
        r = self.robot
        present = present_on_bus(self.cfg.bus, r.joint_names, r.link_names)
        return StuckDetector(settings, default_channels(r.joint_names, r.link_names, link_joints(r), present))

    # ---- stop ---------------------------------------------------------------------------------
    def _install_signals(self) -> None:
        def on_signal(signum: int, _frame: Any) -> None:
            if not self._stop:
                self.stats.stop_signal_ns = time.monotonic_ns()
            self._stop = True

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)

    def request_stop(self) -> None:
        self._stop = True

    @property
    def stop_requested(self) -> bool:
        return self._stop

    # ---- open / close ---------------------------------------------------------------------------
    def _open_telemetry(self) -> None:
        from exo_rt.telemetry.publisher import TelemetryPublisher, text_identity
        from exo_rt.telemetry.schema import Layout

        lay = Layout(self.n, self.m, n_params=self.robot.n_load_params, n_combos=4,
                     n_buses=len(self.cfg.buses), joint_names=tuple(self.robot.joint_names),
                     link_names=tuple(self.robot.link_names))
        self.telemetry = TelemetryPublisher(self.cfg.telemetry, self.cfg.device_id, lay,
                                            self.cfg.loop.rate_hz,
                                            info={"config": text_identity(self.cfg.text)})

    def open(self) -> None:
        """Telemetry (a no-op publisher when disabled), then the hardware; nothing is sent yet."""
        self._open_telemetry()
        self.hw.open()
        self.monitor.resize(len(self.hw.health.node_ids))
        slots = getattr(self.hw, "slot_values", None) or []
        self.feedback = FeedbackPolicy(self.cfg.loop.feedback, self.dt, slots)
        self._slot_cycle = getattr(self.hw, "slot_cycle", np.zeros(0, dtype=np.int64))
        self._slot_late = getattr(self.hw, "slot_late", None)  # frames taken in as late, per slot

    def close(self) -> None:
        try:
            self.hw.close()
        finally:
            if self.telemetry is not None:
                self.telemetry.close()

    # ---- one cycle ----------------------------------------------------------------------------
    def step(self, k: int, deadline_ns: int, stop_request: StopRequest | None = None) -> CycleResult:
        """Cycle ``k``: read until ``deadline_ns``, decide, write (module docstring)."""
        hw, mon, lc, fl = self.hw, self.monitor, self.lifecycle, self.flags
        t_r = time.monotonic_ns()
        meas = hw.read(k, deadline_ns)
        t_c = time.monotonic_ns()
        self._t_wait = getattr(hw, "wait_ns", 0)
        self._t_rx = t_c - t_r - self._t_wait
        health = hw.health
        state = lc.state
        # observe + silent_nodes + detect, one compiled call (exo_rt.loop.monitor_kernel)
        fault = mon.cycle(meas, health, state)
        silent = mon.silent
        if stop_request is not None and not self._stop and stop_request(k, meas, fault):
            self._stop = True
        mon.after_detect(meas)
        if fault is Fault.DRIVE_FAULT and meas.reset_edge and state is State.FAULT:
            fault = Fault.NONE  # the reset this cycle is what clears the drives' fault
        fl.fault = fault
        fl.nodes_alive = silent == 0
        # enabling a drive that has not yet left its fault would only fault again
        fl.enable = meas.enable_edge and mon.resetting == 0
        if meas.enable_edge and mon.resetting:
            log.warning("cycle %d: enable ignored, drives still resetting", k)
        fl.disable = meas.disable_edge
        fl.reset = meas.reset_edge
        if meas.reset_edge and fault is not Fault.NONE and state is State.FAULT:
            log.warning("cycle %d: reset refused, fault %s still present", k, fault.name.lower())
        fl.estop = meas.estop
        fl.shutdown = self._stop
        fl.periods = k - self._k_prev if self._k_prev >= 0 else 1
        self._k_prev = k
        if fault is not Fault.NONE:
            self.stats.last_fault = fault.name.lower()
        act = lc.step(fl)
        if act.drive_reset:
            mon.start_reset()
        t_o = time.monotonic_ns()
        cmd = self._output(k, meas, act)
        t_w = time.monotonic_ns()
        failed = hw.write(cmd)
        t_s = time.monotonic_ns()
        self._t_pipe, self._t_tx = t_w - t_o, t_s - t_w
        np.copyto(self.u_last, cmd.u)
        if failed:
            self.stats.send_failed += failed
        if not act.drive_enable:
            self.stats.last_disabled_ns = t_s
        r = self.result
        r.k, r.actions, r.fault, r.meas, r.failed_sends = k, act, fault, meas, failed
        r.read_done_ns, r.sent_ns = t_c, t_s
        if act.transition is not None:
            self._on_transition(k, act, meas)
        return r

    def _output(self, k: int, meas: Measurement, act: Actions) -> Command:
        """The cycle's command: controller, safe output or zero, gated."""
        glue = self._glue
        dm = self.meas
        all_fresh: bool | None = None  # every feedback slot of this cycle (None: let the policy look)
        if glue is not None:
            dm.t = k * self.dt
            arrays = (meas.q, meas.v, meas.f, meas.q0, meas.v0, meas.a0, dm.q, dm.v, dm.f, dm.q0, dm.v0,
                      dm.a0, self._slot_cycle)
            fill = self._fill_native if all(map(is_, arrays, self._fill_checked)) else glue.fill
            all_fresh = fill(k, *arrays[:12], self.q0_from_encoders, arrays[12])
            self._fill_checked = arrays
        else:
            self._fill_measurement(k, meas)
        cmd = self.command
        u = cmd.u
        mode = DriveMode.OFF
        gated = False
        if act.output is Output.CONTROL:
            if act.rearm:
                self._arm()
                self.feedback.reset()
            # late or incomplete feedback: positions predicted, the adaptation held, the model
            # integrated over the periods since the previous step (exo_rt.loop.feedback)
            v = self.feedback.apply(k, self._slot_cycle, dm, self._slot_late, all_fresh)
            if v.persisted:
                self.monitor.defer(Fault.BUS_TIMEOUT)
            out = self.pipeline.step(dm, v.elapsed_periods, v.fresh)
            diag = out.control.diagnostics
            if glue is not None:
                arrays = (out.u_desired, out.u_applied, out.tau, self.u_desired, u, self.gate.u_max)
                post = self._post_native if all(map(is_, arrays, self._post_checked)) else glue.post
                fl = post(*arrays)
                self._post_checked = arrays
                finite = fl & 1
                gated = fl & 2 != 0  # finite and within every limit: the gate would change nothing
            else:
                np.copyto(self.u_desired, out.u_desired)
                np.copyto(u, out.u_applied)
                finite = np.all(np.isfinite(out.tau))
            if diag.get("diverged", False) or not finite:
                self.monitor.defer(Fault.ADAPTATION)
            mode = DriveMode.FORCE
        elif act.output is Output.SAFE:
            if act.safe_cycle == 0:
                self.safe.start(self.u_last)
            self.safe.step(act.safe_cycle, dm.q, dm.v, u)
            np.copyto(self.u_desired, u)
            mode = DriveMode.SAFE_STOP
        else:
            u.fill(0.0)
            self.u_desired.fill(0.0)
        if not gated:
            self.gate.check(u)
        cmd.cycle, cmd.mode, cmd.enable = k, mode, act.drive_enable
        cmd.reset = act.drive_reset or (self.monitor.resetting > 0 and not act.drive_enable)
        cmd.state, cmd.fault = int(act.state), self.lifecycle.fault.bus_code
        return cmd

    def _arm(self) -> None:
        """Re-arm like the offline simulator's warm start (exo_rt.sim.simulator.run_law): δ = 0,
        filters restart, and the limiter starts at the command the controller wants for the
        measured state (holding the robot against gravity) instead of ramping from zero while
        the robot sags onto its user."""
        self.pipeline.arm(self.meas)
        first = self.pipeline.step(self.meas)
        u0 = self._u0
        np.copyto(u0, first.u_desired)
        self.gate.check(u0)  # finite and within the actuator and DBC limits
        # q_d starts at the measured state (δ0 = q − q0): no jump in the command.
        self.pipeline.arm(self.meas, u0)

    def _fill_measurement(self, k: int, hwm: Measurement) -> None:
        dm = self.meas
        dm.t = k * self.dt
        if self.q0_from_encoders:
            # the paper's other reading: q0 = the robot's own measurement, one sample old
            np.copyto(dm.q0, dm.q)
            np.copyto(dm.v0, dm.v)
            dm.a0.fill(0.0)
        else:
            np.copyto(dm.q0, hwm.q0)
            np.copyto(dm.v0, hwm.v0)
            np.copyto(dm.a0, hwm.a0)
        np.copyto(dm.q, hwm.q)
        np.copyto(dm.v, hwm.v)
        np.copyto(dm.f, hwm.f)

    def _on_transition(self, k: int, act: Actions, meas: Measurement) -> None:
        old, new = act.transition  # type: ignore[misc]
        fault = self.lifecycle.fault
        self.stats.transitions.append((k, old.name.lower(), new.name.lower(), act.reason))
        if old is State.WAITING and new is State.READY and not self._nodes_alive_marked:
            mark = getattr(self.hw, "mark_nodes_alive", None)
            if mark is not None:
                mark()
            self._nodes_alive_marked = True
        level = logging.WARNING if new in (State.FAULT, State.SAFE_STOP) and fault is not Fault.NONE else logging.INFO
        log.log(level, "cycle %d: %s -> %s (%s)", k, old.name.lower(), new.name.lower(), act.reason)
        tel = self.telemetry
        if new is State.FAULT or (new is State.SAFE_STOP and fault is not Fault.NONE):
            self.stats.faults_seen += 1
            health = self.hw.health
            if fault is Fault.DRIVE_FAULT:
                log.warning("drive status %s fault codes %s", meas.drive_status.tolist(),
                            meas.drive_fault.tolist())
            elif fault is Fault.SENSOR_STUCK:
                log.warning("stuck sensor: %s", self.monitor.stuck_description())
            elif fault is Fault.BUS_TIMEOUT:
                log.warning("silent nodes %s (cycles since last heard %s)",
                            health.silent_ids(self.cfg.lifecycle.heartbeat_timeout_cycles),
                            dict(zip(health.node_ids, health.node_age.tolist())))
            if tel is not None:
                tel.event("fault", cycle=k, fault=fault.name.lower(), state=new.name.lower())
        if tel is not None:
            tel.event("transition", cycle=k, old=old.name.lower(), new=new.name.lower(), reason=act.reason)
        self.notifier.status(f"{new.name.lower()} ({act.reason})")

    # ---- the real-time loop ---------------------------------------------------------------------
    def run(self) -> int:
        """Open, loop until stopped, close. Returns the exit code (0 after a clean stop)."""
        from exo_rt.loop import rt

        q: queue.SimpleQueue = queue.SimpleQueue()
        qh = logging.handlers.QueueHandler(q)
        listener = logging.handlers.QueueListener(q, *logging.getLogger().handlers,
                                                  respect_handler_level=True)
        log.addHandler(qh)
        log.propagate = False
        listener.start()
        self.notifier = Notifier.from_env()
        self._install_signals()
        if os.environ.get(TEST_FAIL_ENV) == "1":
            signal.signal(signal.SIGUSR1, lambda *_: setattr(self, "_inject_failure", True))
            log.warning("test hook on (%s=1): SIGUSR1 raises inside the loop", TEST_FAIL_ENV)
        try:
            for problem in rt.apply_realtime(self.cfg.rt):
                log.warning("realtime setting not applied: %s", problem)
            self.open()
            if self.cfg.rt.get("sched_fifo") is True or self.cfg.rt.get("cpu_affinity"):
                log.info("helper threads to SCHED_OTHER off the loop's CPUs: %d", len(rt.demote_other_threads()))
            log.info("buses open: %s; loop %.0f Hz; law %s", [b.bus.name for b in self.cfg.buses],
                     self.cfg.loop.rate_hz, self.cfg.controller.law)
            try:
                self._loop()
            except BaseException as exc:
                self._disable_after(exc)
                raise
            summ = self.stats.timing.summary(self.clock.overruns)
            log.info("stopped after %d cycles; overruns %d; compute p99 %.0f us; jitter p99 %.0f us",
                     self.stats.timing.n, self.clock.overruns, summ.get("compute_p99_us", 0.0),
                     summ.get("jitter_p99_us", 0.0))
        finally:
            self.notifier.stopping()
            if gc.isenabled() is False:
                gc.enable()
            self.close()
            listener.stop()
            log.removeHandler(qh)
            log.propagate = True
        return self.exit_code

    def _disable_after(self, exc: BaseException) -> None:
        """An exception left the loop: disable every drive before the process exits (the
        drives' watchdog would stop them too, but only after its timeout). Best effort, several
        times (a frame can be lost); a failing bus must not hide the original exception."""
        cmd = self.command
        cmd.u.fill(0.0)
        cmd.mode, cmd.enable, cmd.reset = DriveMode.OFF, False, False
        cmd.state, cmd.fault = int(State.FAULT), self.lifecycle.fault.bus_code
        sent = failed = 0
        for i in range(STOP_DISABLED_CYCLES):
            cmd.cycle = self.clock.k + i
            try:
                failed += self.hw.write(cmd)
                sent += 1
            except Exception as write_exc:  # noqa: BLE001 - the loop's exception is the one to report
                log.error("disabling the drives after the failure: %s: %s", type(write_exc).__name__, write_exc)
        log.critical("exception in the loop (%s: %s): drives disabled (%d disabled commands to every "
                     "drive, %d sends failed)", type(exc).__name__, exc, sent, failed)

    def _loop(self) -> None:
        from exo_rt.loop import systemd

        cfg = self.cfg
        clock = self.clock
        collect_ns = int(cfg.loop.period_ns * cfg.loop.collect_fraction)
        notifier = self.notifier
        pacer = systemd.WatchdogPacer(notifier.watchdog_every(cfg.loop.rate_hz) or cfg.loop.watchdog_every)
        stop_after = -1
        if cfg.loop.gc_freeze:
            gc.collect()
            gc.freeze()
            gc.disable()  # a collection pause of several ms would be an overrun
        clock.start()
        ready_sent = False
        self._c_prev = time.thread_time_ns()
        while True:
            k = clock.k
            t_w = time.monotonic_ns()
            start = clock.wait()
            # the window is the schedule's, not the wake-up's: a late wake-up must not push the
            # commands past the next deadline
            r = self.step(k, clock.deadline + collect_ns)
            if self._inject_failure:
                raise InjectedFailure(f"test hook: exception injected into the loop at cycle {k}")
            running = self._account(k, r, t_w, start, clock.deadline, clock.overruns)
            act = r.actions
            if pacer.due(k):  # not k % every: an overrun skips cycle numbers, and the feed with them
                notifier.watchdog(k)
            if act.state is State.WAITING and k % 1000 == 500:
                log.info("waiting for nodes %s (frames this cycle %d)",
                         self.hw.health.silent_ids(cfg.lifecycle.heartbeat_timeout_cycles), r.meas.frames)
            if not ready_sent:
                notifier.ready("waiting for nodes")
                ready_sent = True
            if act.state is State.STOPPED and stop_after < 0:
                stop_after = k + STOP_DISABLED_CYCLES
            if 0 <= stop_after <= k:
                break
            if self.max_cycles is not None and k >= self.max_cycles:
                self._stop = True
            over = clock.overruns
            clock.advance()
            if running and clock.overruns > over:
                self.running["overruns"] += 1
        self.update_bus_stats()

    def _account(self, k: int, r: CycleResult, t_w: int, start: int, deadline: int, overruns: int) -> bool:
        """After cycle k's step (woken at ``start`` after waiting since ``t_w``): the stats
        record, the telemetry offers and, for a cycle run in state RUNNING, its phases and its
        thread CPU since the previous cycle's account (sleeping costs none). True if RUNNING."""
        self.stats.record_cycle(start, deadline, r.compute_ns, r.sent_ns - start, overruns)
        t_p = time.monotonic_ns()
        self._publish(k, r)
        t_e = time.monotonic_ns()
        c_now = time.thread_time_ns()
        running = r.actions.state is State.RUNNING
        if running:
            run = self.running
            tel = t_e - t_p
            wait, rx, pipe, tx = self._t_wait, self._t_rx, self._t_pipe, self._t_tx
            # one row each (DAEMON_PHASES order: rx, pipeline, tx, telemetry, other, wait)
            other = t_e - start - wait - rx - pipe - tx - tel
            self.phases.put((rx, pipe, tx, tel, other, start - t_w + wait))
            cpu, active = c_now - self._c_prev, t_e - start
            self.cpu.put((cpu,))
            self.active.put((active,))
            if active - wait > self._slow_ns:
                self._note_slow(k, start, start - deadline, (rx, pipe, tx, tel, other), cpu)
            run["executed"] += 1
            run["deadlines"] += k - self._k_run if self._k_run >= 0 else 1
            self._k_run = k
        self._c_prev = c_now
        return running

    def _note_slow(self, k: int, start_ns: int, late_ns: int, phases: tuple[int, ...], cpu_ns: int) -> None:
        """A slow running cycle into ``slow_cycles`` (the first SLOW_CYCLES_KEPT; counted after)."""
        self.slow_total += 1
        if len(self.slow_cycles) >= SLOW_CYCLES_KEPT:
            return
        row = {"cycle": k, "t_monotonic_s": start_ns / 1e9, "wake_late_us": late_ns / 1e3, "busy_us": sum(phases) / 1e3,
               "cpu_us": cpu_ns / 1e3}
        row.update({name: ns / 1e3 for name, ns in zip(DAEMON_PHASES, phases)})
        self.slow_cycles.append(row)

    # ---- stats and telemetry (non-blocking) -------------------------------------------------------
    def update_bus_stats(self) -> None:
        """Cumulative per-bus counts and the measured load into the stats record."""
        b = self.stats.bus
        self.hw.bus_counts(b.frames_rx, b.frames_tx, b.e2e_errors, b.error_frames, self._wire)
        self.stats.record_bus(time.monotonic_ns(), self._wire)

    def _publish(self, k: int, r: CycleResult) -> None:
        st = self.stats
        tel = self.telemetry
        if tel is None or not tel.enabled:
            if k % BUS_STATS_EVERY == 0:  # the load's average takes any spacing
                self.update_bus_stats()
            return
        # the bus counts and load and the adaptation's values are read by their offers (and by
        # stats_json, which refreshes them): refreshed when an offer takes them, the bus load at
        # least every BUS_STATS_EVERY cycles (as without telemetry), not every cycle
        if k % BUS_STATS_EVERY == 0 or tel.due("bus"):
            self.update_bus_stats()
        t = k * self.dt
        dm, ctrl = self.meas, self.pipeline.out.control
        tel.offer_state(k, t, dm.q, dm.v, dm.q0, ctrl.q_d, ctrl.e, dm.f, self.u_desired, self.command.u)
        if ctrl.p_hat is not None:
            if tel.due("adapt"):
                self._update_adapt()
            # combos and p_true unknown here: NaN arrays (the record's one float write)
            tel.offer_adapt(k, t, st.p_hat, st.h_diag, st.eps, self._nan_combos, self._nan_p)
        last = st.last
        tel.offer_timing(k, t, last.period, last.jitter, last.compute, last.overruns)
        b = st.bus
        tel.offer_bus(k, t, b.load, b.frames_rx, b.frames_tx, b.e2e_errors, b.error_frames)
        tel.offer_health(k, t, r.actions.state.name.lower(), st.faults_seen)

    def _update_adapt(self) -> None:
        """p̂, the diagonal of the adaptation's covariance H and ε into the stats record."""
        st, ctrl = self.stats, self.pipeline.out.control
        if ctrl.p_hat is None:
            return
        np.copyto(st.p_hat, ctrl.p_hat)
        ad = self._adaptation
        if ad is not None:
            np.copyto(st.h_diag, ad.H.diagonal())
        if ctrl.eps is not None:
            np.copyto(st.eps, ctrl.eps)

    def stats_json(self) -> dict[str, Any]:
        """The ``--stats-json`` document (off the loop)."""
        self.update_bus_stats()
        self._update_adapt()
        doc = self.stats.to_json(self.gate.counters, self.hw.report(),
                                 self.hw.health.e2e_total.tolist(), self.clock.overruns)
        # the real-time figures of the cycles run in state RUNNING (exo_rt.bench.report)
        doc["realtime"] = {"running": dict(self.running), "phases": self.phases.summary(),
                           "cpu": self.cpu.summary().get("cpu"),
                           "active": self.active.summary().get("active"),
                           "slow_cycles": list(self.slow_cycles), "slow_total": self.slow_total,
                           "feedback": self.feedback.stats.as_dict(),
                           "feedback_settings": vars(self.cfg.loop.feedback)}
        return doc
