"""The emulator's truth recording across its chunks: every row kept in order, chunks small enough
for 4 KiB pages (numpy advises huge pages from 4 MiB on; a huge page's first write stalled the
emulator's step 2-3 ms every 2 MiB of rows)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from plant_emulator.truth import CHUNK_BYTES, TruthRecorder, chunk_rows, load_truth

NUMPY_HUGEPAGE_BYTES = 1 << 22


def _state(i: int, n: int, m: int, n_p: int) -> SimpleNamespace:
    v = float(i)
    return SimpleNamespace(q=np.full(n, v), v=np.full(n, -v), q_user=np.full(n, v + 0.5), v_user=np.full(n, v),
                           f_true=np.full(m, 2 * v), tau_act=np.full(n, v), u_applied=np.full(n, v),
                           p=np.full(n_p, 3 * v))


def test_rows_survive_chunk_boundaries_in_order(tmp_path: Path) -> None:
    n, m, n_p = 7, 7, 4
    rec = TruthRecorder(tmp_path / "truth.npz", n, m, n_p)
    per = chunk_rows(rec.width)
    assert per * rec.width * 8 <= CHUNK_BYTES < NUMPY_HUGEPAGE_BYTES
    rows = 2 * per + 17  # three chunks, the last one partly filled
    z = np.zeros(n)
    for i in range(rows):
        rec.record(i * 1e-3, i, _state(i, n, m, n_p), z + i, z, z, wall=float(i), cmds_fresh=i % 8)
    assert len(rec._chunks) == 3
    got = load_truth(rec.save())
    assert got["t"].shape == (rows,) and np.array_equal(got["sync"], np.arange(rows))
    assert np.array_equal(got["q"][:, 3], np.arange(rows, dtype=float))
    assert np.array_equal(got["p_true"][:, 0], 3.0 * np.arange(rows))
    assert np.array_equal(got["cmds_fresh"], np.arange(rows) % 8)


def test_chunk_rows_bounds() -> None:
    assert chunk_rows(79) == CHUNK_BYTES // (8 * 79)
    assert chunk_rows(10 ** 9) == 1  # a row wider than a chunk still gets one row
