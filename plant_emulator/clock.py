"""The emulator's clock: what wakes it up (frames, its own deadlines) and when it steps.

``Inbox`` hands over the frames of all ports in their arrival order; ``serve_free`` (free mode)
and ``serve`` (lockstep) are the loops around ``Emulator.on_frame`` / ``Emulator.step``: one
thread that sleeps in ``select`` (or a queue) until the next frame or the next deadline, never
busy-waiting (it runs at SCHED_FIFO on two cores shared with the controller).

Free mode's deadlines are absolute, ``t0 + k dt`` on the monotonic clock
(``exo_rt.loop.scheduler.CycleClock``'s ``t0``/``k``/``deadline``): a late step never shifts the
ones after it. The wait for the next deadline is ``select``'s timeout, computed from the absolute
deadline just before the call (the kernel's timer, like ``clock_nanosleep``; the frames that
arrive meanwhile are handled without missing the deadline).

Missed deadlines are caught up, bounded (``CatchUp``, ``[emulator] max_catchup_periods``): a real
leg never loses time, so when the emulator itself stalled (descheduled, the VM's steal time,
suspended) or a step ran past the next deadline (an overrun), the physics runs one step per
deadline it missed, back to back, with the same ``Emulator.step`` (the drives' held outputs,
their watchdogs and the fault injector advance with the steps), until it is at the current
deadline again. Commands keep their arrival order around each of those deadlines, as below: a
command that arrived before a missed deadline acts in that deadline's step (ports with a file
descriptor, as every bench and hardware bus has; a ``virtual`` port's frames wait for the end of
the catch-up, as its receive order cannot be compared with a deadline). Nothing stale goes
out (a burst of old feedback is worse than useless to a controller, which would take it for the
current cycle's): the catch-up steps send no frames of their own, only the step at the current
deadline does, with the frames of a longer period whose turn fell in the catch-up
(``Transmitter.send_due``'s ``since``); and the SYNCs received while the clock was behind are
answered after that step, in their order, with its (the newest) sample, as a drive answering
them then would (their receive stamps still feed the phase lock). At most
``max_catchup_periods`` deadlines are caught up per catch-up (default: the periods of 100 ms);
the rest are skipped as before catch-up existed (the clock waits for the next deadline ahead,
the physics loses that wall time) and counted in ``deadlines_skipped``; 0 skips them all, as before (SYNCs answered as before too).
``deadlines_caught_up``, ``catchups`` and ``catchup_max_periods`` count what was caught up, and
``plant_wall_ratio`` shows the result (1.0: the physics kept the wall clock's pace).

Free mode's phase (``[emulator] sync_phase = "lock"``, the default): each new SYNC cycle's
receive stamp feeds ``phase.PhaseLock``, whose bounded correction moves ``t0`` once a period (the
period itself never changes, and nothing waits for a SYNC: with none the clock keeps its phase).
Around a deadline frames keep their arrival order by their receive stamps: at the deadline the
frames already received before it are handled first (read without waiting), and a frame
received after it waits for the step.
"""

from __future__ import annotations

import collections
import gc
import queue
import select
import threading
import time
from typing import TYPE_CHECKING, Callable, Sequence

import can

from exo_rt.can.bus import CanPort
from exo_rt.loop.scheduler import CycleClock

from .phase import PhaseLock

if TYPE_CHECKING:
    from .runner import Emulator
    from .stats import EmulatorStats

__all__ = ["CatchUp", "Inbox", "phase_lock_for", "serve", "serve_free"]

MAX_WAIT_S = 0.05  # wake at least this often: a stop request is seen within it


class Inbox:
    """Frames of all ports, each port's in its arrival order, tagged with the port index.

    With file descriptors (udp_multicast, socketcan) one thread selects on all of them: two
    receive threads would hand SYNC copies of different buses over out of order and fight the
    main thread for the GIL. Ports without a descriptor (``virtual``) get a receive thread each.
    """

    def __init__(self, ports: Sequence[CanPort]) -> None:
        self.ports = list(ports)
        self._ready: collections.deque[tuple[int, can.Message]] = collections.deque()
        self._fds = _filenos(self.ports)
        self._q: queue.SimpleQueue[tuple[int, can.Message]] | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        if self._fds is None and len(self.ports) > 1:
            self._q = queue.SimpleQueue()
            for i, p in enumerate(self.ports):
                th = threading.Thread(target=self._pump, args=(i, p), daemon=True, name=f"rx-{p.config.name}")
                th.start()
                self._threads.append(th)

    def _pump(self, i: int, port: CanPort) -> None:
        assert self._q is not None
        while not self._stop.is_set():
            msg = port.recv(0.05)
            if msg is not None:
                self._q.put((i, msg))

    def get(self, timeout: float) -> tuple[int, can.Message] | None:
        if self._ready:
            return self._ready.popleft()
        if self._fds is not None:
            return self._select(timeout)
        if self._q is None:
            msg = self.ports[0].recv(timeout)
            return None if msg is None else (0, msg)
        try:
            return self._q.get(timeout=timeout) if timeout > 0 else self._q.get_nowait()
        except queue.Empty:
            return None

    def _select(self, timeout: float) -> tuple[int, can.Message] | None:
        assert self._fds is not None
        try:
            ready, _, _ = select.select(self._fds, (), (), max(timeout, 0.0))
        except (OSError, ValueError):  # a port closed under us: nothing to read
            return None
        batch = [(self._fds.index(fd), msg) for fd in ready for msg in self.ports[self._fds.index(fd)].drain()]
        if len(ready) > 1:
            # the kernel's receive stamps restore the arrival order across buses: a backlog must
            # not hand over one bus's SYNCs k, k+1, ... before the other bus's SYNC k
            batch.sort(key=_stamp)
        self._ready.extend(batch)
        return self._ready.popleft() if self._ready else None

    def push_back(self, item: tuple[int, can.Message]) -> None:
        """Hand ``item`` out again first (taken before its turn)."""
        self._ready.appendleft(item)

    def arrived_before(self, stamp: float) -> tuple[int, can.Message] | None:
        """The next frame if it was received before ``stamp`` (receive stamp, s), else None.
        Reads what the sockets hold without waiting (descriptor ports only; others: None)."""
        if self._fds is None:
            return None
        if not self._ready:
            got = self._select(0.0)
            if got is None:
                return None
            self._ready.appendleft(got)
        item = self._ready[0]
        if 0 < item[1].timestamp < stamp:
            return self._ready.popleft()
        return None

    def close(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=1.0)


def _stamp(item: tuple[int, can.Message]) -> float:
    return item[1].timestamp


def _filenos(ports: Sequence[CanPort]) -> list[int] | None:
    fds = []
    for p in ports:
        try:
            fd = p.bus.fileno()
        except (NotImplementedError, AttributeError, OSError):
            return None
        if not isinstance(fd, int) or fd < 0:
            return None
        fds.append(fd)
    return fds


def _prepare(emu: "Emulator") -> Inbox:
    inbox = Inbox(emu.ports)
    gc.collect()
    gc.freeze()  # the model and plant are long-lived: later collections skip them (no ms pauses)
    return inbox


def phase_lock_for(emu: "Emulator") -> PhaseLock | None:
    """The clock's SYNC phase discipline from ``[emulator] sync_phase|sync_lead|sync_slew``."""
    cfg = emu.cfg
    if cfg.sync_phase != "lock":
        return None
    period = max(1, round(emu.dt * 1e9))
    return PhaseLock(period, round(cfg.sync_lead * period), max_slew_ns=max(1, round(cfg.sync_slew * period)))


class CatchUp:
    """Free mode's missed deadlines (module docstring): which are caught up, which skipped.

    A deadline is missed when it passed before the previous step ended (the clock is behind);
    up to ``limit`` of them are stepped per catch-up, back to back, the rest skipped. Pure
    bookkeeping: the loop asks ``skip_now`` and ``silent`` at a deadline and tells ``stepped``,
    ``after_step`` and ``skip`` what it did."""

    def __init__(self, limit: int) -> None:
        if limit < 0:
            raise ValueError(f"CatchUp: limit must be >= 0 periods, got {limit}")
        self.limit = limit
        self.behind = False  # the deadline at hand passed before the previous step ended
        self.run = 0  # deadlines caught up in the current catch-up
        self.overruns = 0  # times the clock fell behind (a step ended after the next deadline)
        self.caught_up = 0
        self.skipped = 0
        self.catchups = 0  # catch-ups that stepped at least one missed deadline
        self.largest = 0  # the most deadlines one catch-up stepped

    def skip_now(self) -> bool:
        """The deadline at hand was missed and this catch-up has used its bound: skip it and
        every later deadline already passed (the clock waits for the next one ahead)."""
        return self.behind and self.run >= self.limit

    def silent(self, later: int) -> bool:
        """Physics only: ``later`` deadlines after the one at hand have passed too and the next
        of them will be caught up (only the step at the current deadline sends frames)."""
        return later > 0 and self.run + self.behind < self.limit

    def stepped(self) -> None:
        if self.behind:
            self.caught_up += 1
            self.run += 1

    def after_step(self, next_passed: bool) -> None:
        """After a step: whether the next deadline has passed already."""
        if not next_passed:
            self._end()
        elif not self.behind:
            self.overruns += 1
            self.behind = True

    def skip(self, n: int) -> None:
        self.skipped += n
        self._end()

    def _end(self) -> None:
        if self.run:
            self.catchups += 1
            if self.run > self.largest:
                self.largest = self.run
        self.run = 0
        self.behind = False


def serve_free(emu: "Emulator", on_step: Callable[[], None] | None = None) -> None:
    """Free mode: a step at every deadline of the own clock, missed ones caught up (bounded);
    frames in between (module docstring)."""
    inbox = _prepare(emu)
    cfg = emu.cfg
    tx = emu.tx
    st = emu.stats
    stream = cfg.sensor_mode == "stream"
    stream_dt = 1.0 / cfg.stream_hz
    clk = CycleClock(max(1, round(emu.dt * 1e9)))
    period = clk.period_ns
    lock = phase_lock_for(emu)
    cu = CatchUp(emu.max_catchup_periods)
    st.catchup_limit_periods = cu.limit
    # a SYNC's receive stamp is usable this long after it (older: its handling time); a SYNC
    # received during a stall is handled after the catch-up, up to the bound's periods later
    stamp_ns = (cu.limit + 2) * period
    deferred: list[tuple[int, can.Message]] = []  # SYNCs received during a catch-up, in arrival order
    clk.start()
    next_stream = clk.t0 * 1e-9 + stream_dt
    max_steps = cfg.max_steps
    # receive stamps are CLOCK_REALTIME (SO_TIMESTAMPNS, python-can's time.time()): this offset
    # puts them on the monotonic clock of the deadlines (refreshed every step: no drift)
    off_ns = time.monotonic_ns() - time.time_ns()
    try:
        while not emu.stop_requested and not (max_steps and emu.k >= max_steps):
            now_ns = time.monotonic_ns()
            if now_ns >= clk.deadline:
                # frames that arrived before this deadline but are not handled yet go first: a
                # command that reached the drive before the step is applied in it, and a SYNC
                # that came before it is answered with the state before it (arrival order)
                early = inbox.arrived_before((clk.deadline - off_ns) * 1e-9)
                if early is not None:
                    if cu.limit and (cu.behind or now_ns - clk.deadline >= period) and _is_sync(emu, early[1]):
                        deferred.append(early)  # a catch-up is on: answered after it, with its newest state
                    else:
                        _handle(emu, early, lock, clk, off_ns, stamp_ns)
                    continue
                later = (now_ns - clk.deadline) // period  # deadlines after this one passed too
                if cu.skip_now():  # past the bound: skipped, the loop waits for the next deadline ahead
                    clk.k += later + 1
                    clk.deadline += (later + 1) * period
                    cu.skip(later + 1)
                    _count_catchup(st, cu)
                    while deferred:
                        _handle(emu, deferred.pop(0), lock, clk, off_ns, stamp_ns)
                    continue
                now = now_ns * 1e-9
                send = not cu.silent(later)
                emu.clock_step(now, (now_ns - clk.deadline) * 1e-9, send=send)
                cu.stepped()
                clk.k += 1
                clk.deadline += period
                if lock is not None:
                    c = lock.correction()
                    if c:  # the phase moves, the period stays: t0 + k period on a shifted t0
                        clk.t0 += c
                        clk.deadline += c
                    off_ns = time.monotonic_ns() - time.time_ns()
                cu.after_step(time.monotonic_ns() >= clk.deadline)
                _count_catchup(st, cu)
                while send and deferred:
                    _handle(emu, deferred.pop(0), lock, clk, off_ns, stamp_ns)
                if on_step is not None:
                    on_step()
                continue
            wake = clk.deadline * 1e-9
            due = tx.next_delayed()
            if due is not None and due < wake:
                wake = due
            if stream and next_stream < wake:
                wake = next_stream
            got = inbox.get(min(max(wake - now_ns * 1e-9, 0.0), MAX_WAIT_S))
            if got is not None:
                if time.monotonic_ns() >= clk.deadline and got[1].timestamp >= (clk.deadline - off_ns) * 1e-9:
                    inbox.push_back(got)  # it arrived after the deadline: the step comes first
                    continue
                _handle(emu, got, lock, clk, off_ns, stamp_ns)
            now = time.monotonic()
            if tx.next_delayed() is not None:
                tx.release_delayed(now)
            if stream and now >= next_stream:
                tx.send_stream(emu.k)
                next_stream += stream_dt
                if next_stream < now - 5 * stream_dt:
                    next_stream = now + stream_dt
    finally:
        inbox.close()
        cu.after_step(False)  # a catch-up the stop cut short still counts
        _count_catchup(st, cu)
        if lock is not None:
            st.phase_lock = lock.summary()


def _count_catchup(st: "EmulatorStats", cu: CatchUp) -> None:
    st.clock_overruns, st.deadlines_skipped = cu.overruns, cu.skipped
    st.deadlines_caught_up, st.catchups = cu.caught_up, cu.catchups
    st.catchup_max_periods = max(cu.largest, cu.run)


def _is_sync(emu: "Emulator", msg: can.Message) -> bool:
    return msg.arbitration_id == emu.sync.frame_id and not msg.is_extended_id


def _handle(emu: "Emulator", got: tuple[int, can.Message], lock: PhaseLock | None, clk: CycleClock,
            off_ns: int, stamp_ns: int) -> None:
    """One received frame; a new SYNC cycle's receive stamp feeds the phase discipline."""
    emu.on_frame(got[1], got[0])
    if emu.sync_arrival:
        if lock is not None:
            arrival = round(emu.sync_arrival * 1e9) + off_ns
            now = time.monotonic_ns()
            if not 0 <= now - arrival < stamp_ns:  # no usable stamp: the handling time
                arrival = now
            lock.observe(arrival, clk.deadline)
        emu.sync_arrival = 0.0


def serve(emu: "Emulator", on_step: Callable[[], None] | None = None) -> None:
    """Serve the bus until ``emu.stop_requested`` or ``max_steps``; sleeps to deadlines.

    Lockstep: a step per SYNC cycle (``Emulator.on_frame``); no SYNC for
    ``free_run_after_periods`` periods: a step per period on the own clock (absolute deadlines),
    so a dead controller still means a moving robot whose drive watchdogs expire and whose nodes
    keep sending heartbeats; a SYNC switches back at once.
    """
    inbox = _prepare(emu)
    cfg = emu.cfg
    dt = emu.dt
    tx = emu.tx
    sync = emu.sync
    wait_sync = cfg.free_run_after_periods * dt
    stream = cfg.sensor_mode == "stream"
    stream_dt = 1.0 / cfg.stream_hz
    now = time.monotonic()
    next_free = now + wait_sync
    next_stream = now + stream_dt
    max_steps = cfg.max_steps
    try:
        while not emu.stop_requested and not (max_steps and emu.k >= max_steps):
            now = time.monotonic()
            deadline = next_free
            due = tx.next_delayed()
            if due is not None and due < deadline:
                deadline = due
            if stream and next_stream < deadline:
                deadline = next_stream
            due = sync.deadline()
            if due is not None and due < deadline:
                deadline = due
            got = inbox.get(min(max(deadline - now, 0.0), MAX_WAIT_S))
            stepped = False
            if got is not None:
                stepped = emu.on_frame(got[1], got[0])
            now = time.monotonic()
            if not stepped:
                stepped = sync.overdue(now)
            if stepped:
                next_free = now + wait_sync
            elif now >= next_free:
                emu.free_running = True
                sync.accept_any = True
                emu.step(None)
                stepped = True
                next_free += dt
                if next_free < now - 5 * dt:
                    next_free = now + dt  # fell far behind (suspended?): no catch-up burst
            if tx.next_delayed() is not None:
                tx.release_delayed(now)
            if stream and now >= next_stream:
                tx.send_stream(emu.k)
                next_stream += stream_dt
                if next_stream < now - 5 * stream_dt:
                    next_stream = now + stream_dt
            if stepped and on_step is not None:
                on_step()
    finally:
        inbox.close()
