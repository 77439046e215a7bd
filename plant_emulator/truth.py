"""Truth recording: what really happened in the emulated plant, for tests and benchmarks.

Rows go into preallocated chunks (``np.empty``: pages are touched only as rows are written, so a
new chunk costs no copy and no zeroing); ``save`` concatenates and writes an ``.npz`` atomically
(temporary file + rename), so a reader never sees a half-written file. The runner calls ``save``
on every way out, including SIGTERM/SIGINT.

Fields (each an array over rows): t, sync (SYNC cycle of the step: lockstep the cycle that
triggered it, free mode the newest received; -1 without a controller), wall (the step's start on
the monotonic clock, s), cmds_fresh (drives that latched a command since the previous step),
cmds_late (commands replaced before any step used them), q, v, q_user, v_user, f_true, tau_act,
u_applied (setpoints the actuators held), drive_out (drive outputs before the actuator's own
clamp), p_true, drive_status, drive_fault; and ``mode`` (a string: "free" or "lockstep").
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["TruthRecorder", "load_truth"]

# Chunks stay below numpy's 4 MiB threshold for madvise(MADV_HUGEPAGE): in a huge-page chunk the
# row that enters a new 2 MiB page waits for the kernel to zero all of it, a 2-3 ms stall of the
# emulator's step every 2 MiB of rows (every 3,318 steps for exo7). With 4 KiB pages the faults
# are microseconds, spread over the rows (docs/benchmarks.md, "The emulator's truth recording").
CHUNK_BYTES = 1 << 20


def chunk_rows(width: int) -> int:
    """Rows of one chunk of ``width`` float64 columns (``CHUNK_BYTES``)."""
    return max(1, CHUNK_BYTES // (8 * max(1, width)))


class TruthRecorder:
    def __init__(self, path: Path, n: int, m: int, n_p: int, decimation: int = 1, max_rows: int = 600_000,
                 mode: str = "free") -> None:
        self.path = Path(path)
        self.mode = mode
        self.decimation = decimation
        self.max_rows = max_rows
        widths = {"t": 1, "sync": 1, "wall": 1, "cmds_fresh": 1, "cmds_late": 1, "q": n, "v": n, "q_user": n, "v_user": n, "f_true": m, "tau_act": n,
                  "u_applied": n, "drive_out": n, "p_true": n_p, "drive_status": n, "drive_fault": n}
        self._slices: dict[str, slice] = {}
        c = 0
        for k, w in widths.items():
            self._slices[k] = slice(c, c + w)
            c += w
        self.width = c
        self._chunk_rows = chunk_rows(c)
        self._chunks: list[NDArray[np.float64]] = [np.empty((self._chunk_rows, c))]
        self._row = 0  # row in the last chunk
        self.rows = 0
        self.dropped = 0
        self._tick = 0
        s = self._slices
        self._s_q, self._s_v, self._s_qu, self._s_vu = s["q"], s["v"], s["q_user"], s["v_user"]
        self._s_f, self._s_tau, self._s_u, self._s_out = s["f_true"], s["tau_act"], s["u_applied"], s["drive_out"]
        self._s_p, self._s_st, self._s_fa = s["p_true"], s["drive_status"], s["drive_fault"]

    def record(self, t: float, sync: int, truth: object, drive_out: NDArray[np.float64],
               status: NDArray[np.float64], fault: NDArray[np.float64], wall: float = float("nan"),
               cmds_fresh: int = 0, cmds_late: int = 0) -> None:
        """One step; keeps every ``decimation``-th. ``truth`` is a physics.PlantState."""
        self._tick += 1
        if (self._tick - 1) % self.decimation:
            return
        if self.rows >= self.max_rows:
            self.dropped += 1
            return
        if self._row == self._chunk_rows:
            self._chunks.append(np.empty((self._chunk_rows, self.width)))
            self._row = 0
        r = self._chunks[-1][self._row]
        r[0] = t
        r[1] = sync
        r[2] = wall
        r[3] = cmds_fresh
        r[4] = cmds_late
        r[self._s_q] = truth.q  # type: ignore[attr-defined]
        r[self._s_v] = truth.v  # type: ignore[attr-defined]
        r[self._s_qu] = truth.q_user  # type: ignore[attr-defined]
        r[self._s_vu] = truth.v_user  # type: ignore[attr-defined]
        r[self._s_f] = truth.f_true  # type: ignore[attr-defined]
        r[self._s_tau] = truth.tau_act  # type: ignore[attr-defined]
        r[self._s_u] = truth.u_applied  # type: ignore[attr-defined]
        r[self._s_out] = drive_out
        r[self._s_p] = truth.p  # type: ignore[attr-defined]
        r[self._s_st] = status
        r[self._s_fa] = fault
        self._row += 1
        self.rows += 1

    def arrays(self) -> dict[str, NDArray[np.float64]]:
        full = [c for c in self._chunks[:-1]] + [self._chunks[-1][: self._row]]
        data = np.concatenate(full) if full else np.empty((0, self.width))
        out = {k: data[:, s] for k, s in self._slices.items()}
        out["t"] = out["t"][:, 0]
        out["wall"] = out["wall"][:, 0]
        out["sync"] = out["sync"][:, 0].astype(np.int64)
        out["cmds_fresh"] = out["cmds_fresh"][:, 0].astype(np.int64)
        out["cmds_late"] = out["cmds_late"][:, 0].astype(np.int64)
        out["drive_status"] = out["drive_status"].astype(np.int64)
        out["drive_fault"] = out["drive_fault"].astype(np.int64)
        return out

    def save(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp.npz")
        np.savez(tmp, dropped=np.array(self.dropped), mode=np.array(self.mode), **self.arrays())
        os.replace(tmp, self.path)
        return self.path


def load_truth(path: str | Path) -> dict[str, NDArray[np.float64]]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}
