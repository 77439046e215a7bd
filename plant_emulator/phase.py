"""SYNC phase discipline of the free-running emulator's clock: a drive's PLL, as a pure object.

Why: in free mode (``clock.serve_free``) the plant steps at its own absolute deadlines and answers
each SYNC with the state of its latest step; a command that reaches it before the next step is
applied there, x_{j+1} = f(x_j, u(x_j)), the offline simulator's (and lockstep's) ordering,
otherwise a step later, x_{j+2} = f(x_{j+1}, u(x_j)): one period of extra command latency. Which
one holds depends on the phase between the controller's clock and the emulator's, which the
start-up fixed by chance: measured on main 71c77ba (``exo-rt bench --mode free --rate-hz 500``),
the step fell inside the controller's burst of seven commands (33 % of the steps had 1-6 fresh
commands), so some joints ran one period late, and the run was 2.2x off the offline run.

A synchronous drive (CANopen SYNC, DS402 cyclic synchronous modes) phase-locks its own cycle to
the SYNCs it sees; so does this clock. The step's deadline is placed ``lead`` before the expected
arrival of the next SYNC: the state it answers is then the newest step's, and the commands of the
cycle, sent after the feedback, have the whole rest of the period to arrive. Each SYNC arrival
gives a phase error, the wrapped distance of ``arrival - lead`` from the clock's next deadline; once
per period the clock moves by ``gain`` times the newest error, at most ``max_slew`` (a bounded
slew, like a PLL: a late or jittering SYNC moves the plant's pace by at most that share of a
period). The clock stays absolute-deadline and free running: it never waits for a SYNC, and
without SYNCs (no controller) it keeps its last phase. The controller's period is assumed to be
the emulator's (they are derived from one bus description); a proportional loop leaves a small
constant phase error for a clock-rate difference (rate error x period / gain).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["PhaseLock", "ERR_EDGES_US", "wrap"]

# upper edges of the |phase error| histogram bins (us); the last bin is everything larger
ERR_EDGES_US = (20, 50, 100, 200, 500, 1000)


def wrap(x_ns: int, period_ns: int) -> int:
    """``x`` modulo the period, in [-period/2, period/2)."""
    return (x_ns + period_ns // 2) % period_ns - period_ns // 2


@dataclass
class PhaseLock:
    """The clock's phase discipline (module docstring); all times in ns on the monotonic clock."""

    period_ns: int
    lead_ns: int  # the step's deadline this long before the SYNC's expected arrival
    gain: float = 0.25  # share of the phase error corrected per period
    max_slew_ns: int = 0  # most the clock moves per period (0: 1 % of the period)
    lock_ns: int = 0  # |error| below this counts as locked (0: 5 % of the period)

    def __post_init__(self) -> None:
        if self.period_ns <= 0:
            raise ValueError(f"PhaseLock: period must be > 0 ns, got {self.period_ns}")
        if not 0 <= self.lead_ns < self.period_ns:
            raise ValueError(f"PhaseLock: lead must be in [0, period), got {self.lead_ns} ns of {self.period_ns}")
        if not 0.0 < self.gain <= 1.0:
            raise ValueError(f"PhaseLock: gain must be in (0, 1], got {self.gain}")
        if self.max_slew_ns <= 0:
            self.max_slew_ns = max(1, self.period_ns // 100)
        if self.lock_ns <= 0:
            self.lock_ns = max(1, self.period_ns // 20)
        self.error_ns = 0  # the newest SYNC's phase error, not yet corrected
        self._pending = False
        self.observed = 0  # SYNCs observed
        self.corrections = 0  # periods the clock moved
        self.slew_limited = 0  # of those, moved by max_slew (the error was larger than gain allows)
        self.moved_ns = 0  # sum of the moves (the total phase change since the start)
        self.locked = 0  # SYNCs whose |error| was below lock_ns
        self.err_hist = [0] * (len(ERR_EDGES_US) + 1)

    def error(self, arrival_ns: int, next_deadline_ns: int) -> int:
        """Phase error of a SYNC that arrived at ``arrival_ns``: > 0, the deadline should move
        later (the SYNC came later than ``lead`` after it)."""
        return wrap(arrival_ns - self.lead_ns - next_deadline_ns, self.period_ns)

    def observe(self, arrival_ns: int, next_deadline_ns: int) -> int:
        """One SYNC (the first copy of a new cycle); returns its phase error (ns)."""
        e = self.error(arrival_ns, next_deadline_ns)
        self.error_ns = e
        self._pending = True
        self.observed += 1
        a = abs(e)
        if a < self.lock_ns:
            self.locked += 1
        us = a * 1e-3
        b = 0
        while b < len(ERR_EDGES_US) and us >= ERR_EDGES_US[b]:
            b += 1
        self.err_hist[b] += 1
        return e

    def correction(self) -> int:
        """The move of the next deadline (ns), once per period: ``gain`` x the newest error,
        bounded by ``max_slew``; 0 when no SYNC came since the last call (the clock keeps its phase)."""
        if not self._pending:
            return 0
        self._pending = False
        c = round(self.gain * self.error_ns)
        if c > self.max_slew_ns:
            c = self.max_slew_ns
            self.slew_limited += 1
        elif c < -self.max_slew_ns:
            c = -self.max_slew_ns
            self.slew_limited += 1
        if c:
            self.corrections += 1
            self.moved_ns += c
        return c

    def summary(self) -> dict[str, object]:
        return {"lead_us": self.lead_ns * 1e-3, "gain": self.gain, "max_slew_us": self.max_slew_ns * 1e-3,
                "lock_us": self.lock_ns * 1e-3, "observed": self.observed, "locked": self.locked,
                "corrections": self.corrections, "slew_limited": self.slew_limited,
                "moved_us": round(self.moved_ns * 1e-3, 3),
                "err_edges_us": list(ERR_EDGES_US), "err_hist": list(self.err_hist)}
