"""The daemon's fault policy, in one place: which of a cycle's inputs and counts is a fault.

The hardware only counts (``HardwareHealth``: per node the cycles since its last usable frame,
this cycle's rejected frames; bus-off); the lifecycle only reacts to the fault it is given. This
monitor turns counts into the cycle's fault, first match wins:

    a fault left by the previous cycle (adaptation diverged: ``defer``)
    bus-off on any bus                                   BUS_OFF
    e-stop pressed (panel level)                         ESTOP
    -- not checked while WAITING, CONFIGURING or STOPPED --
    panel silent (when ``panel_required``)               ESTOP (the panel's heartbeat is the e-stop loop)
    any node silent > heartbeat_timeout × its budget     BUS_TIMEOUT
    a frame without E2E older than feedback_timeout × its period   BUS_TIMEOUT (stale feedback)
    a node's rejected frames in the last e2e_window_cycles > e2e_max_errors   E2E
    a drive reports a fault (not while a reset is held)  DRIVE_FAULT
    a measurement non-finite or outside its signal range SENSOR_FAULT
    a sensor frozen while an independent one moves       SENSOR_STUCK (exo_rt.loop.stuck)
    a joint past its limit by more than the margin       LIMIT

plus the drive-reset hold: after an operator reset the drives are sent their reset until every
drive reports no fault, at most ``reset_hold`` cycles (one frame can be lost, and the feedback
that shows the cleared state comes one or more cycles later); meanwhile a drive fault is not a
new fault and an enable is refused.

``observe(health)`` must be called once per executed cycle (the E2E window moves by one), and
``detect`` once per executed cycle too (``cycle`` does both, and counts the silent nodes, in one
compiled kernel, exo_rt.loop.monitor_kernel, when the monitor is given the joint limits as arrays): the stuck-sensor detector takes every cycle's
measurement, in every state (its frozen runs and windows must be current when the checks start),
and is consulted only where the chain reaches it.
"""

from __future__ import annotations

import math
from operator import is_
from typing import Any

import numpy as np

from exo_rt.loop.config import LifecycleSettings
from exo_rt.loop.hardware import HardwareHealth, Measurement
from exo_rt.loop.lifecycle import Fault, State

__all__ = ["FaultMonitor"]

_QUIET_STATES = (State.WAITING, State.CONFIGURING, State.STOPPED)
_FAULT = {int(f): f for f in Fault}  # the kernel's codes


class FaultMonitor:
    def __init__(self, settings: LifecycleSettings, n_nodes: int, ranges: tuple[np.ndarray, np.ndarray],
                 joint_limit_violated: Any, reset_hold: int, stuck: Any = None,
                 joint_limits: tuple[np.ndarray, np.ndarray] | None = None,
                 compiled: bool | None = None) -> None:
        """``stuck``: an exo_rt.loop.stuck.StuckDetector over the packed measurement (None: no
        stuck-sensor detection). ``joint_limits``: the (lo, hi) arrays ``joint_limit_violated``
        checks q against (a joint is past its limit when q < lo or q > hi); with them, and
        ``compiled`` (default: exo_rt.control.compiled.enabled()), ``cycle`` runs the compiled
        kernel, else the generic methods."""
        self.s = settings
        self.stuck = stuck
        self.stuck_channel = -1  # the detector's channel of the last SENSOR_STUCK
        self._lo, self._hi = ranges
        self._buf = np.zeros_like(self._lo)
        # the stuck detector's copy: a value at its signal's range limit is saturated, not
        # stuck (the plant's motion beyond the sensor's range, e.g. a cuff at 200 Nm after a
        # stall); NaN there makes no frozen run and no reference motion
        self._sbuf = np.zeros_like(self._lo)
        self._sat = np.zeros(self._lo.shape, dtype=bool)
        self._sat2 = np.zeros(self._lo.shape, dtype=bool)
        self._nan = np.full(self._lo.shape, np.nan)
        self._lim = tuple(zip(self._lo.tolist(), self._hi.tolist()))  # _implausible's plain floats
        self._limit = joint_limit_violated
        self.reset_hold = reset_hold
        self.resetting = 0  # cycles left of the drive reset hold
        self._deferred = Fault.NONE
        self.silent = 0  # the silent nodes counted by the last ``cycle``
        self._kernel = None
        if compiled is None:
            from exo_rt.control.compiled import enabled

            compiled = enabled()
        kernel_stuck = stuck is None or not stuck.enabled or stuck._kernel is not None
        if compiled and joint_limits is not None and kernel_stuck:
            from exo_rt.control.compiled import load_kernels

            self._build_kernel(load_kernels("exo_rt.loop.monitor_kernel"), joint_limits)
        self.resize(n_nodes)
        if self._kernel is not None:
            self._warm()

    def resize(self, n_nodes: int) -> None:
        """The node count is known once the hardware has built its tables (``open``)."""
        self._win = np.zeros((self.s.e2e_window_cycles, n_nodes), dtype=np.int64)
        self._sum = np.zeros(n_nodes, dtype=np.int64)  # column sums of the window
        self._i = -1
        if self._kernel is not None:
            self._out[self._km.OUT_WIN_POS] = -1
            self._pack_blocks()

    def _pack_blocks(self) -> None:
        """The kernel's arrays as views of one float64 and one int64 block (exo_rt.loop.
        monitor_kernel: one unboxing each instead of one per array), their values kept: this
        monitor's buffers, window sums, settings, and the stuck detector's state (its arrays
        become views too; its own code reads them as before)."""
        K, st = self._km, self.stuck
        stuck_on = st is not None and st.enabled
        if stuck_on:
            sf = [st._thr, st._x0, st._disp]
            si = [st._idx, st._ref_idx, st._run, st._moved, st._state]
            ring = st._ring
        else:
            sf = [np.zeros(0) for _ in range(3)]
            si = [np.zeros(0, dtype=np.int64) for _ in range(4)] + [np.zeros(2, dtype=np.int64)]
            ring = np.zeros((2, 0))
        fparts = [self._buf, self._lo, self._hi, self._sbuf, *self._kargs_limits, *sf]  # F_* order
        iparts = [self._sum, *si, self._flags, self._cfg, self._out]  # I_* order
        fb = np.zeros(sum(a.size for a in fparts))
        ib = np.zeros(K.H_LEN + sum(a.size for a in iparts), dtype=np.int64)
        fviews, iviews = [], []
        pos = 0
        for j, a in enumerate(fparts):
            ib[j], ib[18 + j] = pos, a.size
            fb[pos:pos + a.size] = a
            fviews.append(fb[pos:pos + a.size])
            pos += a.size
        pos = K.H_LEN
        for j, a in enumerate(iparts, start=9):
            ib[j], ib[18 + j] = pos, a.size
            ib[pos:pos + a.size] = a
            iviews.append(ib[pos:pos + a.size])
            pos += a.size
        self._buf, self._lo, self._hi, self._sbuf, qlo, qhi, *sf = fviews
        self._kargs_limits = (qlo, qhi)
        self._sum, *si, self._flags, self._cfg, self._out = iviews
        if stuck_on:
            st._thr, st._x0, st._disp = sf
            st._idx, st._ref_idx, st._run, st._moved, st._state = si
        self._kargs_state = (fb, ib, self._win, ring)

    def _build_kernel(self, kernel_module: Any, joint_limits: tuple[np.ndarray, np.ndarray]) -> None:
        """The kernel's own arrays and settings (exo_rt.loop.monitor_kernel), preallocated."""
        self._km = K = kernel_module
        s = self.s
        self._flags = np.zeros(K.N_FLAGS, dtype=np.int64)
        self._out = np.zeros(K.N_OUT, dtype=np.int64)
        cfg = np.zeros(K.N_CFG, dtype=np.int64)
        cfg[K.CF_TIMEOUT], cfg[K.CF_STALE_AFTER] = s.heartbeat_timeout_cycles, s.stale_after
        cfg[K.CF_E2E_MAX], cfg[K.CF_PANEL_REQUIRED] = s.e2e_max_errors, s.panel_required
        cfg[K.CF_PANEL] = -1  # the health's panel index, set per cycle
        st = self.stuck
        if st is not None and st.enabled:
            cfg[K.CF_STUCK_ON], cfg[K.CF_WINDOW], cfg[K.CF_CONFIRM] = 1, st.window, st.confirm
        else:
            cfg[K.CF_WINDOW], cfg[K.CF_CONFIRM] = 2, 1
        self._cfg = cfg
        lo, hi = (np.ascontiguousarray(a, dtype=np.float64) for a in joint_limits)
        self._kargs_limits = (lo, hi)
        self._kernel = K.cycle
        from exo_rt.control.compiled import entry

        self._native = entry(K.cycle)
        self._hw_checked: tuple[Any, ...] = (None,) * 13  # as many as cycle() passes: none yet

    def _warm(self) -> None:
        """One call of the kernel on a quiet measurement, the monitor's state restored after it:
        numba's first call of a kernel costs about 11 ms (measured on this machine, the stuck
        kernel's alike), which must not fall into the loop's first cycle."""
        n = self._kargs_limits[0].size
        meas = Measurement(n, self._lo.size - 5 * n)
        nn = self._sum.size
        health = HardwareHealth(tuple(range(nn)), np.ones(nn, dtype=np.int64), np.zeros(nn, dtype=np.int64),
                                np.zeros(nn, dtype=np.int64), np.zeros(nn, dtype=np.int64))
        blocks = self._kargs_state
        saved = [b.copy() for b in blocks]
        state = (self._deferred, self.silent, self.stuck_channel)
        self.cycle(meas, health, State.RUNNING)
        for b, c in zip(blocks, saved):
            np.copyto(b, c)
        self._deferred, self.silent, self.stuck_channel = state
        self._hw_checked = (None,) * len(self._hw_checked)

    # ---- per cycle ---------------------------------------------------------------------------
    def cycle(self, meas: Measurement, health: HardwareHealth, state: State) -> Fault:
        """``observe(health)``, ``silent = silent_nodes(health)``, ``detect(meas, health, state,
        silent)`` (the count kept in ``self.silent``): one compiled call when the monitor has
        its kernel (pinned bit for bit to the three methods by tests/test_fault_monitor_fast.py),
        else those methods."""
        kernel = self._kernel
        if kernel is None:
            self.observe(health)
            self.silent = silent = self.silent_nodes(health)
            return self.detect(meas, health, state, silent)
        deferred = self._deferred
        hw = (meas.q, meas.v, meas.f, meas.q0, meas.v0, meas.a0, meas.panel, meas.drive_faulted,
              health.e2e_errors, health.node_age, health.node_budget, health.unprotected_age,
              health.unprotected_budget)
        scalars = (deferred, health.bus_off, state in _QUIET_STATES, self.resetting, meas.complete,
                   health.panel)
        if all(map(is_, hw, self._hw_checked)):
            # the arrays the dispatcher accepted before: its native entry, no per-argument typing
            code = self._native(*hw, *self._kargs_state, *scalars)
        else:
            code = kernel(*hw, *self._kargs_state, *scalars)  # types every argument
            self._hw_checked = hw
        out = self._out
        self.silent = int(out[0])
        if deferred is not Fault.NONE:
            self._deferred = Fault.NONE
        fault = _FAULT[code]
        if fault is Fault.SENSOR_STUCK:
            self.stuck_channel = int(out[1])
        return fault

    def observe(self, health: HardwareHealth) -> None:
        """Move the E2E window on by this cycle's rejected frames (once per executed cycle)."""
        self._i = (self._i + 1) % len(self._win)
        row = self._win[self._i]
        if row.any() or health.e2e_errors.any():
            self._sum -= row
            np.copyto(row, health.e2e_errors)
            self._sum += row

    def e2e_errors_in_window(self) -> int:
        """Largest per-node count of rejected frames over the last e2e_window_cycles."""
        return int(self._sum.max()) if self._sum.size else 0

    def silent_nodes(self, health: HardwareHealth) -> int:
        return int(np.count_nonzero(health.silent(self.s.heartbeat_timeout_cycles)))

    def detect(self, meas: Measurement, health: HardwareHealth, state: State,
               silent: int | None = None) -> Fault:
        """The first fault present in this cycle's inputs (module docstring), Fault.NONE if none."""
        self._pack(meas)
        # only complete cycles are samples: a cycle whose feedback did not all come holds the
        # last values, and a stall of the nodes would look like every sensor frozen while the
        # references' last moves are still in the window (a silent node is the heartbeat's)
        stuck = -1
        if self.stuck is not None and meas.complete:
            np.equal(self._buf, self._lo, out=self._sat)
            np.equal(self._buf, self._hi, out=self._sat2)
            np.logical_or(self._sat, self._sat2, out=self._sat)
            np.copyto(self._sbuf, self._buf)
            np.copyto(self._sbuf, self._nan, where=self._sat)
            stuck = self.stuck.update(self._sbuf)
        if self._deferred is not Fault.NONE:
            f, self._deferred = self._deferred, Fault.NONE
            return f
        if health.bus_off:
            return Fault.BUS_OFF
        if meas.estop:
            return Fault.ESTOP
        if state in _QUIET_STATES:
            return Fault.NONE
        s = self.s
        if s.panel_required and self._panel_silent(health):
            return Fault.ESTOP
        if silent is None:
            silent = self.silent_nodes(health)
        if silent:
            return Fault.BUS_TIMEOUT
        if health.unprotected_age.size and self._stale(health):
            return Fault.BUS_TIMEOUT  # a frame without E2E stopped coming (its node may still talk)
        if self.e2e_errors_in_window() > s.e2e_max_errors:
            return Fault.E2E
        if self.resetting == 0 and meas.drive_faulted.any():
            return Fault.DRIVE_FAULT
        if self._implausible():
            return Fault.SENSOR_FAULT
        if stuck >= 0:
            self.stuck_channel = stuck
            return Fault.SENSOR_STUCK
        if self._limit(meas.q):
            return Fault.LIMIT
        return Fault.NONE

    def defer(self, fault: Fault) -> None:
        """A fault found after this cycle's commands were computed: reported by the next detect."""
        self._deferred = fault

    def after_detect(self, meas: Measurement) -> None:
        """Count the reset hold down; it ends early once no drive reports a fault."""
        if self.resetting:
            self.resetting = 0 if not meas.drive_faulted.any() else self.resetting - 1

    def start_reset(self) -> None:
        self.resetting = self.reset_hold

    # ---- helpers -----------------------------------------------------------------------------
    def _panel_silent(self, h: HardwareHealth) -> bool:
        if h.panel < 0:
            return True
        return bool(h.node_age[h.panel] > self.s.heartbeat_timeout_cycles * h.node_budget[h.panel])

    def _stale(self, h: HardwareHealth) -> bool:
        return bool(np.any(h.unprotected_age > self.s.stale_after * h.unprotected_budget))

    def _pack(self, meas: Measurement) -> None:
        """[q, v, f, q0, v0, a0] into the one buffer the range check and the stuck detector read."""
        b = self._buf
        n, m = meas.n, meas.m
        b[:n], b[n:2 * n], b[2 * n:2 * n + m] = meas.q, meas.v, meas.f
        b[2 * n + m:3 * n + m], b[3 * n + m:4 * n + m], b[4 * n + m:] = meas.q0, meas.v0, meas.a0

    def _implausible(self) -> bool:
        """``implausible(self._buf, lo, hi)`` in plain floats: its three numpy reductions over
        these few dozen values cost about 20 us a cycle (docs/benchmarks.md, issue 11; pinned
        bit for bit by tests/test_fault_monitor_fast.py)."""
        isfinite = math.isfinite
        for x, (lo, hi) in zip(self._buf.tolist(), self._lim):
            if x < lo or x > hi or not isfinite(x):
                return True
        return False

    def stuck_description(self) -> str:
        """The last stuck channel, its frozen value and what its reference did (for the log)."""
        if self.stuck is None or self.stuck_channel < 0:
            return "none"
        i = self.stuck_channel
        text = self.stuck.describe(i)
        c = self.stuck.channels[i].index
        if self.stuck.frozen_value(i) in (self._lo[c], self._hi[c]):
            text += "; the value is its signal's range limit: saturated, the measurement is lost"
        return text


def implausible(b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Any value of the packed measurement not finite or outside its signal's range (the
    reference of ``FaultMonitor._implausible``)."""
    return bool(not np.all(np.isfinite(b)) or np.any(b < lo) or np.any(b > hi))
