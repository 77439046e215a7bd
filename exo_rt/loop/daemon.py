"""The manager (ros2_control's "controller manager" part): lifecycle, the cycle loop, shutdown.

Per cycle k, on absolute deadlines (``scheduler.CycleClock``):

    SYNC k → collect feedback (until complete or ``collect_fraction`` of the period) →
    fault detection → ``Lifecycle.step`` → ControlPipeline (RUNNING) or safe output (SAFE_STOP)
    or zero (else) → ``SetpointGate`` → DriveCmd frames → timing record → telemetry offers
    (non-blocking rings) → CtrlState every 10 ms, systemd watchdog every N cycles.

Logging from the loop goes through a ``QueueHandler`` (a listener thread writes stderr), so the
loop never waits on a write. SIGTERM/SIGINT set a flag; the loop then ramps (SAFE_STOP), disables,
sends ``STOP_DISABLED_CYCLES`` more disabled commands, and ``run`` closes telemetry and the buses
(recorders flush on close).
"""

from __future__ import annotations

import gc
import logging
import logging.handlers
import math
import queue
import signal
import time
from typing import Any

import numpy as np

from exo_rt.control import make_law
from exo_rt.control.pipeline import ControlPipeline
from exo_rt.loop.config import DaemonConfig
from exo_rt.loop.hardware import MODE_FORCE, MODE_OFF, MODE_SAFE_STOP, STATUS_FAULT, HardwareInterface
from exo_rt.loop.lifecycle import Actions, CycleFlags, Fault, Lifecycle, Output, State
from exo_rt.loop.safety import SafeOutput, SetpointGate
from exo_rt.loop.scheduler import CycleClock, TimingStats

log = logging.getLogger("exo_rt.daemon")

STOP_DISABLED_CYCLES = 3  # disabled commands after the ramp, so every drive sees one
# A drive reset (Mode off + Enable 1) is repeated until every drive reports a non-fault status,
# at most this long: one frame can be lost, and the feedback that shows the cleared state comes
# back through the bus one or more cycles later (many under load on the bench).
DRIVE_RESET_HOLD_S = 0.05


class _DaemonMeasurement:
    """What the ControlPipeline reads (``MeasurementLike``), filled from the hardware's arrays."""

    def __init__(self, n: int, m: int) -> None:
        self.t = 0.0
        self.q, self.v, self.q0, self.v0, self.a0 = (np.zeros(n) for _ in range(5))
        self.f = np.zeros(m)


class Daemon:
    def __init__(self, cfg: DaemonConfig, allow_multicast_outside_netns: bool = False,
                 max_cycles: int | None = None) -> None:
        from exo_rt.control.compiled import warm_up
        from exo_rt.model import load_exo7

        # compile or load the numba kernels before anything reports ready (issue 12); a first
        # start with an empty cache compiles for about a minute of CPU: ask systemd for the time
        from exo_rt.loop.systemd import Notifier
        Notifier.from_env().extend_timeout(180.0)
        warm_up()
        self.cfg = cfg
        self.robot = load_exo7()
        self.n, self.m = self.robot.nv, len(self.robot.link_names)
        self.dt = 1.0 / cfg.loop.rate_hz
        self.max_cycles = max_cycles
        self.hw = HardwareInterface(cfg, self.robot, allow_multicast_outside_netns)
        c = cfg.controller
        law = make_law(c.law, self.robot, self.dt, impedance=dict(c.impedance) or None,
                       adaptation=dict(c.adaptation) or None, p=c.p, check_inputs=False)
        self.pipeline = ControlPipeline(self.robot, law, cfg.estimation.build(), cfg.limits.build(),
                                        cfg.estimation.build_user_motion())
        self.gate = SetpointGate(self.robot, cfg.limits, self._dbc_setpoint_range(),
                                 cfg.lifecycle.joint_limit_margin_rad)
        self.safe = SafeOutput(self.robot, cfg.safe_state)
        self.lifecycle = Lifecycle(self.safe.cycles)
        self.clock = CycleClock(cfg.loop.period_ns)
        self.stats = TimingStats(cfg.loop.stats_window, cfg.loop.period_ns)
        self.meas = _DaemonMeasurement(self.n, self.m)
        self.u_cmd = np.zeros(self.n)
        self.u_desired = np.zeros(self.n)
        self.u_last = np.zeros(self.n)
        self._u0 = np.zeros(self.n)
        self._zero = np.zeros(self.n)
        self._nan_mask = np.zeros(self.n, dtype=bool)
        self.flags = CycleFlags()
        self._stop = False
        self._pending_fault = Fault.NONE
        self._resetting = 0  # cycles left of the drive reset hold
        self._reset_hold = max(3, round(DRIVE_RESET_HOLD_S * cfg.loop.rate_hz))
        self._m_lo, self._m_hi = self._measurement_ranges()
        self.faults_seen = 0
        self.last_fault = Fault.NONE
        self.telemetry: Any = None
        self.exit_code = 0
        self.stop_signal_ns = 0
        self.last_disabled_ns = 0
        self.transitions: list[tuple[int, str, str, str]] = []
        self._nodes_alive_marked = False
        self._k_prev = -1

    # ---- set-up helpers -------------------------------------------------------------------
    def _dbc_setpoint_range(self) -> list[float]:
        out = []
        for j in self.robot.joint_names:
            msg = self.hw._messages[f"DriveCmd_{j}"]
            sig = next(s for s in msg.signals if s.name == "Setpoint")
            out.append(min(abs(sig.minimum), abs(sig.maximum)))
        return out

    def _measurement_ranges(self) -> tuple[np.ndarray, np.ndarray]:
        """Plausible range of [q, v, f, q0, v0, a0] from the DBC signals' [min|max]."""
        lo = np.full(5 * self.n + self.m, -np.inf)
        hi = np.full_like(lo, np.inf)
        msgs = self.hw._messages
        n, m = self.n, self.m
        for i, j in enumerate(self.robot.joint_names):
            for name, off in (("Position", 0), ("Velocity", n)):
                s = next(s for s in msgs[f"DriveFb_{j}"].signals if s.name == name)
                lo[off + i], hi[off + i] = s.minimum, s.maximum
        for s in (s for msg in msgs.values() for s in msg.signals):
            for k, link in enumerate(self.robot.link_names):
                if s.name == f"Moment_{link}" and s.minimum is not None:
                    lo[2 * n + k], hi[2 * n + k] = s.minimum, s.maximum
        self._mbuf = np.zeros_like(lo)
        return lo, hi

    def _install_signals(self) -> None:
        def on_signal(signum: int, _frame: Any) -> None:
            if not self._stop:
                self.stop_signal_ns = time.monotonic_ns()
            self._stop = True

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)

    def request_stop(self) -> None:
        self._stop = True

    def _open_telemetry(self) -> None:
        from exo_rt.telemetry.publisher import TelemetryPublisher, text_identity
        from exo_rt.telemetry.schema import Layout

        lay = Layout(self.n, self.m, n_params=self.robot.n_load_params, n_combos=4,
                     n_buses=len(self.cfg.buses), joint_names=tuple(self.robot.joint_names),
                     link_names=tuple(self.robot.link_names))
        self.telemetry = TelemetryPublisher(self.cfg.telemetry, self.cfg.device_id, lay,
                                            self.cfg.loop.rate_hz,
                                            info={"config": text_identity(self.cfg.text)})

    # ---- run --------------------------------------------------------------------------------
    def run(self) -> int:
        """Open, loop until stopped, close. Returns the exit code (0 after a clean stop)."""
        from exo_rt.loop import rt, systemd

        q: queue.SimpleQueue = queue.SimpleQueue()
        qh = logging.handlers.QueueHandler(q)
        listener = logging.handlers.QueueListener(q, *logging.getLogger().handlers,
                                                  respect_handler_level=True)
        log.addHandler(qh)
        log.propagate = False
        listener.start()
        notifier = systemd.Notifier.from_env()
        self._install_signals()
        try:
            for problem in rt.apply_realtime(self.cfg.rt):
                log.warning("realtime setting not applied: %s", problem)
            self._open_telemetry()
            self.hw.open()
            log.info("buses open: %s; loop %.0f Hz; law %s", [b.bus.name for b in self.cfg.buses],
                     self.cfg.loop.rate_hz, self.cfg.controller.law)
            self._loop(notifier)
            summ = self.stats.summary(self.clock.overruns)
            log.info("stopped after %d cycles; overruns %d; compute p99 %.0f us; jitter p99 %.0f us",
                     self.stats.n, self.clock.overruns, summ.get("compute_p99_us", 0.0),
                     summ.get("jitter_p99_us", 0.0))
        finally:
            notifier.stopping()
            if gc.isenabled() is False:
                gc.enable()
            self.hw.close()
            if self.telemetry is not None:
                self.telemetry.close()
            listener.stop()
            log.removeHandler(qh)
            log.propagate = True
        return self.exit_code

    def _loop(self, notifier: Any) -> None:
        from exo_rt.loop import systemd

        cfg = self.cfg
        hw, clock, stats, lc = self.hw, self.clock, self.stats, self.lifecycle
        period = cfg.loop.period_ns
        collect_ns = int(period * cfg.loop.collect_fraction)
        pacer = systemd.WatchdogPacer(notifier.watchdog_every(cfg.loop.rate_hz) or cfg.loop.watchdog_every)
        state_every = hw.state_every
        tel = self.telemetry
        stop_after = -1
        if cfg.loop.gc_freeze:
            gc.collect()
            gc.freeze()
            gc.disable()  # a collection pause of several ms would be an overrun
        clock.start()
        ready_sent = False
        while True:
            k = clock.k
            start = clock.wait()
            hw.write_sync(k)
            # the window is the schedule's, not the wake-up's: a late wake-up must not push the
            # commands past the next deadline
            meas = hw.collect(k, clock.deadline + collect_ns)
            t_c = time.monotonic_ns()
            act = self._cycle(k, meas)
            t_s = time.monotonic_ns()
            stats.record(start, clock.deadline, t_s - t_c, t_s - start)
            if act.transition is not None:
                self._on_transition(k, act, notifier, tel)
            if not act.drive_enable:
                self.last_disabled_ns = t_s
            self._offer(k, meas, act, tel, t_s - t_c)
            if k % state_every == 0:
                hw.write_state(int(act.state), self.lifecycle.fault.bus_code,
                               0x7F if act.drive_enable else 0)
            if pacer.due(k):  # not k % every: an overrun skips cycle numbers, and the feed with them
                notifier.watchdog(k)
            if act.state is State.WAITING and k % 1000 == 500:
                log.info("waiting for nodes %s (frames this cycle %d)",
                         hw.silent_node_ids(k, cfg.lifecycle.heartbeat_timeout_cycles), meas.frames)
            if not ready_sent:
                notifier.ready("waiting for nodes")
                ready_sent = True
            if act.state is State.STOPPED and stop_after < 0:
                stop_after = k + STOP_DISABLED_CYCLES
            if 0 <= stop_after <= k:
                break
            if self.max_cycles is not None and k >= self.max_cycles:
                self._stop = True
            clock.advance()

    # ---- one cycle ----------------------------------------------------------------------------
    def _detect(self, k: int, meas: Any, silent: int | None = None) -> Fault:
        """The first fault present in this cycle's inputs (Fault.NONE if none). ``silent``: the
        cycle's count of silent nodes, if the caller has it already."""
        hw, lcs = self.hw, self.cfg.lifecycle
        if self._pending_fault is not Fault.NONE:
            f, self._pending_fault = self._pending_fault, Fault.NONE
            return f
        if hw.counters.bus_off:
            return Fault.BUS_OFF
        if meas.panel[3] > 0.5:
            return Fault.ESTOP
        state = self.lifecycle.state
        if state in (State.WAITING, State.CONFIGURING, State.STOPPED):
            return Fault.NONE
        if lcs.panel_required and hw.panel_silent(k, lcs.heartbeat_timeout_cycles):
            return Fault.ESTOP  # the panel's heartbeat is the e-stop loop (DBC Panel comment)
        if silent is None:
            silent = hw.silent_nodes(k, lcs.heartbeat_timeout_cycles)
        if silent:
            return Fault.BUS_TIMEOUT
        if hw.e2e_errors_in_window() > lcs.e2e_max_errors:
            return Fault.E2E
        if self._resetting == 0 and np.any(meas.drive_status == STATUS_FAULT):
            return Fault.DRIVE_FAULT
        b = self._mbuf
        n, m = self.n, self.m
        b[:n], b[n:2 * n], b[2 * n:2 * n + m] = meas.q, meas.v, meas.f
        b[2 * n + m:3 * n + m], b[3 * n + m:4 * n + m], b[4 * n + m:] = meas.q0, meas.v0, meas.a0
        if not np.all(np.isfinite(b)) or np.any(b < self._m_lo) or np.any(b > self._m_hi):
            return Fault.SENSOR_FAULT
        if self.gate.joint_limit_violated(meas.q):
            return Fault.LIMIT
        return Fault.NONE

    def _cycle(self, k: int, meas: Any) -> Actions:
        fl = self.flags
        silent = self.hw.silent_nodes(k, self.cfg.lifecycle.heartbeat_timeout_cycles)
        fault = self._detect(k, meas, silent)
        if self._resetting:
            cleared = not np.any(meas.drive_status == STATUS_FAULT)
            self._resetting = 0 if cleared else self._resetting - 1
        if (fault is Fault.DRIVE_FAULT and meas.reset_edge
                and self.lifecycle.state is State.FAULT):
            fault = Fault.NONE  # the reset this cycle is what clears the drives' fault
        fl.fault = fault
        fl.nodes_alive = silent == 0
        # enabling a drive that has not yet left its fault would only fault again
        fl.enable = meas.enable_edge and self._resetting == 0
        if meas.enable_edge and self._resetting:
            log.warning("cycle %d: enable ignored, drives still resetting", k)
        fl.disable = meas.disable_edge
        fl.reset = meas.reset_edge
        if meas.reset_edge and fault is not Fault.NONE and self.lifecycle.state is State.FAULT:
            log.warning("cycle %d: reset refused, fault %s still present", k, fault.name.lower())
        fl.estop = bool(meas.panel[3] > 0.5)
        fl.shutdown = self._stop
        fl.periods = k - self._k_prev if self._k_prev >= 0 else 1
        self._k_prev = k
        if fault is not Fault.NONE:
            self.last_fault = fault
        act = self.lifecycle.step(fl)
        if act.drive_reset:
            self._resetting = self._reset_hold
        self._fill_measurement(k, meas)
        u = self.u_cmd
        mode = MODE_OFF
        if act.output is Output.CONTROL:
            if act.rearm:
                self._arm()
            out = self.pipeline.step(self.meas)
            np.copyto(self.u_desired, out.u_desired)
            np.copyto(u, out.u_applied)
            diag = out.control.diagnostics
            if diag.get("diverged", False) or not np.all(np.isfinite(out.tau)):
                self._pending_fault = Fault.ADAPTATION
            mode = MODE_FORCE
        elif act.output is Output.SAFE:
            if act.safe_cycle == 0:
                self.safe.start(self.u_last)
            self.safe.step(act.safe_cycle, self.meas.q, self.meas.v, u)
            np.copyto(self.u_desired, u)
            mode = MODE_SAFE_STOP
        else:
            u.fill(0.0)
            self.u_desired.fill(0.0)
        self.gate.check(u)
        reset = act.drive_reset or (self._resetting > 0 and not act.drive_enable)
        failed = self.hw.write_commands(u, mode, act.drive_enable, reset)
        if failed:
            self.send_failures = getattr(self, "send_failures", 0) + failed
        np.copyto(self.u_last, u)
        return act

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

    def _fill_measurement(self, k: int, hwm: Any) -> None:
        dm = self.meas
        dm.t = k * self.dt
        if self.hw.q0_from_encoders:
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

    # ---- reporting (non-blocking) ----------------------------------------------------------------
    def _on_transition(self, k: int, act: Actions, notifier: Any, tel: Any) -> None:
        old, new = act.transition
        fault = self.lifecycle.fault
        self.transitions.append((k, old.name.lower(), new.name.lower(), act.reason))
        if old is State.WAITING and new is State.READY and not self._nodes_alive_marked:
            self.hw.mark_nodes_alive()
            self._nodes_alive_marked = True
        level = logging.WARNING if new in (State.FAULT, State.SAFE_STOP) and fault is not Fault.NONE else logging.INFO
        log.log(level, "cycle %d: %s -> %s (%s)", k, old.name.lower(), new.name.lower(), act.reason)
        if new is State.FAULT or (new is State.SAFE_STOP and fault is not Fault.NONE):
            self.faults_seen += 1
            if fault is Fault.DRIVE_FAULT:
                hm = self.hw.meas
                log.warning("drive status %s fault codes %s", hm.drive_status.tolist(),
                            hm.drive_fault.tolist())
            elif fault is Fault.BUS_TIMEOUT:
                log.warning("silent nodes %s (last heard cycles %s)",
                            self.hw.silent_node_ids(k, self.cfg.lifecycle.heartbeat_timeout_cycles),
                            dict(zip(self.hw.node_ids, self.hw.node_last.tolist())))
            tel.event("fault", cycle=k, fault=fault.name.lower(), state=new.name.lower())
        tel.event("transition", cycle=k, old=old.name.lower(), new=new.name.lower(), reason=act.reason)
        notifier.status(f"{new.name.lower()} ({act.reason})")

    def _offer(self, k: int, meas: Any, act: Actions, tel: Any, compute_ns: int) -> None:
        t = k * self.dt
        out = self.pipeline.out
        ctrl = out.control
        tel.offer_state(k, t, self.meas.q, self.meas.v, self.meas.q0, ctrl.q_d, ctrl.e, self.meas.f,
                        self.u_desired, self.u_cmd)
        if ctrl.p_hat is not None:
            tel.offer_adapt(k, t, ctrl.p_hat, self._zero[:ctrl.p_hat.shape[0]],
                            ctrl.eps if ctrl.eps is not None else self._zero)
        tel.offer_timing(k, t, self.clock.period_ns * 1e-9, 0.0, compute_ns * 1e-9,
                         self.clock.overruns)
        c = self.hw.counters
        tel.offer_bus(k, t, 0.0, meas.frames, 0, int(c.e2e_errors.sum()), c.error_frames)
        tel.offer_health(k, t, act.state.name.lower(), self.faults_seen)


def finite_or(x: float, default: float) -> float:
    return x if math.isfinite(x) else default
