"""The emulator's counters: one record shared by the SYNC merge, the fault injector, the frame
builder and the clock; ``DONE {json}`` and the control channel's ``status`` print it whole."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["EmulatorStats", "LATE_EDGES_US"]

# upper edges of the step-lateness histogram bins (us); the last bin is everything later
LATE_EDGES_US = (50, 100, 200, 500, 1000, 2000, 5000)


@dataclass
class EmulatorStats:
    mode: str = "free"  # the clock that ran: "free" (wall clock) or "lockstep" (a step per SYNC)
    steps: int = 0
    sync_steps: int = 0  # steps a SYNC triggered (lockstep)
    free_steps: int = 0  # steps of the own clock (free mode: all; lockstep: no SYNC for a while)
    sync_cycles: int = 0  # distinct SYNC cycles received (any bus); lockstep: = sync_steps
    syncs_answered: int = 0  # free mode: SYNC frames answered with the newest sample (per bus)
    syncs_bad: int = 0  # SYNC frames failing E2E or repeating a counter on their own bus
    syncs_copies: int = 0  # the same cycle's SYNC on another bus (expected: SYNC goes on both)
    syncs_old: int = 0  # a cycle not newer than the last stepped one (reordered or late copy)
    syncs_partial: int = 0  # steps made after sync_wait without every bus's SYNC (a copy lost)
    # per step with a controller on the bus: how many drives latched a fresh command since the
    # previous step (index 0..n)
    fresh_cmds_hist: list[int] = field(default_factory=list)
    cmds_missed: int = 0  # drive-steps without a fresh command while a controller is on the bus
    cmds_late: int = 0  # commands replaced by a newer one before any step used them
    # free mode, per step with a controller on the bus: steps between the state the oldest held
    # command answered and the step that applies it (index 0: x_{j+1} = f(x_j, u(x_j)), the
    # offline and lockstep ordering; 1: one period of extra command latency; the last bin: more)
    cmd_age_hist: list[int] = field(default_factory=lambda: [0] * 4)
    cmds_ok: int = 0
    cmds_bad_e2e: int = 0
    cmds_invalid: int = 0
    unknown_frames: int = 0
    rx_exceptions: int = 0
    last_rx_exception: str = ""
    encode_errors: int = 0
    frames_sent: int = 0
    frames_suppressed: int = 0
    frames_delayed: int = 0
    error_frames_sent: int = 0
    garbage_sent: int = 0
    # the own clock (absolute deadlines, plant_emulator.clock): the clock falls behind (an
    # overrun) when a step ends after the next deadline; the deadlines it missed are caught up,
    # a step each back to back, up to catchup_limit_periods per catch-up, and the rest skipped
    # (the physics loses that wall time)
    clock_overruns: int = 0
    deadlines_caught_up: int = 0
    deadlines_skipped: int = 0
    catchups: int = 0  # catch-ups that stepped at least one missed deadline
    catchup_max_periods: int = 0  # the most missed deadlines one catch-up stepped
    catchup_limit_periods: int = 0  # [emulator] max_catchup_periods as it applied (0: skip them all)
    step_late_max_us: float = 0.0  # step start - its deadline
    step_late_hist: list[int] = field(default_factory=lambda: [0] * (len(LATE_EDGES_US) + 1))
    # free mode: the SYNC phase discipline of the own clock (plant_emulator.phase; None: off)
    phase_lock: dict | None = None
    wall_s: float = 0.0  # first to last step, wall clock
    plant_wall_ratio: float | None = None  # physics s / wall s from the gait start (None: not started)
