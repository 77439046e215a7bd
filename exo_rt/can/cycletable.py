"""Decode / encode tables compiled from the cantools database for the daemon's cycle (issue 11).

The generic path handles one frame at a time in Python (``Codec.decode_into``,
``E2EChecker.check``, ``CanHardware._store``; ``Codec.encode_seq`` + ``E2EProtector.protect``):
about 15-20 us a frame on this machine. These tables carry the same facts, taken from the
``Codec``'s ``SignalInfo`` (itself from cantools' ``Signal``: start bit, length, byte order, sign,
scale, offset, range) and the ``E2EProfile`` (CRC and counter fields, data id), as integer and
float arrays, so that one call of a numba kernel (``exo_rt.can.cycle_kernels``) decodes, checks
and stores a whole batch of frames, or encodes and protects a whole cycle's commands. Pinned bit
for bit to the generic path by tests/test_cycle_table.py.

What a table cannot carry exactly is refused at build (``Unsupported``, the caller keeps the
generic path): multiplexed messages, integer signals longer than 52 bits (the kernel computes in
float64, the generic path in Python integers), integer conversions whose results leave float64's
exact range, and on the encode side cantools' integer-scale conversions (``divmod`` arithmetic).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from exo_rt.can import e2e as _e2e
from exo_rt.can.codec import Codec, RawField, _conversion_kind, _raw_limits

__all__ = ["CRC_TABLE", "MAX_DLC", "RxEntry", "RxTable", "TxTable", "Unsupported", "kernels"]

MAX_DLC = 64
CRC_TABLE = np.array(_e2e._TABLE, dtype=np.uint8)
_EXACT = 2 ** 53


class Unsupported(ValueError):
    """A message the tables cannot carry bit for bit (the message says why)."""


def kernels() -> Any:
    """The compiled kernels (compiled, or loaded from numba's cache, on first use)."""
    from exo_rt.control.compiled import load_kernels

    return load_kernels("exo_rt.can.cycle_kernels")


def _check_message(c: Codec, profile: _e2e.E2EProfile | None) -> None:
    """What the tables cannot carry as they are: multiplexing, frames over MAX_DLC bytes, an E2E
    profile of another length."""
    if c.is_multiplexed:
        raise Unsupported(f"message {c.name}: multiplexed")
    if c.length > MAX_DLC:
        raise Unsupported(f"message {c.name}: {c.length} bytes")
    if profile is not None and profile.length != c.length:
        raise Unsupported(f"message {c.name}: E2E length {profile.length} != {c.length}")


def _e2e_rows(c: Codec, fields: Sequence[RawField], sig_i: list, sig_f: list) -> list[int]:
    """Appends a signal row per E2E field, in the order given; returns their row numbers."""
    out = []
    for field in fields:
        if field.length > 52:
            raise Unsupported(f"message {c.name}: {field.length}-bit E2E field")
        out.append(len(sig_i))
        fi, ff = _field_row(field)
        sig_i.append(fi)
        sig_f.append(ff)
    return out


def _signal_row(codec: Codec, si: int, encode: bool) -> tuple[list[int], list[float]]:
    from exo_rt.can import cycle_kernels as K

    s = codec.signals[si]
    sig = codec.message.signals[si]
    where = f"message {codec.name} signal {s.name}"
    kind = _conversion_kind(sig)
    if s.is_float:
        k = K.KIND_RAW if kind == "identity" else K.KIND_SCALED
    elif kind == "int":
        if encode:
            raise Unsupported(f"{where}: integer-scale conversion (cantools' divmod arithmetic)")
        rlo, rhi = _raw_limits(sig)
        if max(abs(int(rlo) * s.scale + s.offset), abs(int(rhi) * s.scale + s.offset)) >= _EXACT:
            raise Unsupported(f"{where}: integer results beyond float64's exact range")
        k = K.KIND_SCALED
    else:
        k = K.KIND_RAW if kind == "identity" else K.KIND_SCALED
    if not s.is_float and s.length > 52:
        raise Unsupported(f"{where}: {s.length}-bit integer (the kernel computes in float64)")
    rlo, rhi = _raw_limits(sig)
    ints = [s.shift, s.length, int(s.big_endian), int(s.signed), int(s.is_float), k,
            0 if s.is_float else int(rlo), 0 if s.is_float else int(rhi)]
    return ints, [float(s.scale), float(s.offset), float(s.lo), float(s.hi)]


def _keep_mask(field: RawField, length: int) -> bytes:
    """Per payload byte, the bits that are not the CRC field's (the CRC is computed over zeros there)."""
    buf = bytearray(b"\xff" * length)
    field.set(buf, 0)
    return bytes(buf)


def _field_row(field: RawField) -> tuple[list[int], list[float]]:
    return [field.shift, field.length, int(field.big_endian), 0, 0, 0, 0, field.mask], [1.0, 0.0, 0.0, 0.0]


def _start_register(profile: _e2e.E2EProfile) -> int:
    return _e2e._register_after(profile.data_id, 0xFF)


@dataclass
class RxEntry:
    """One receive message as ``CanHardware`` knows it."""

    codec: Codec
    targets: Sequence[tuple[int, int, int]]  # (signal index, array code, index)
    scaled: Sequence[tuple[int, int, int, float, float]]  # + map scale, offset
    node_idx: int
    slot: int
    age_idx: int
    profile: _e2e.E2EProfile | None
    budget: int
    e2e_node: int  # index into the E2E node list (-1: not protected)
    wire: Sequence[float]  # per port


class RxTable:
    """The receive tables of a set of messages (rows in ``entries`` order)."""

    def __init__(self, entries: Sequence[RxEntry], n_ports: int, dest: Any) -> None:
        """``dest(code, index) -> (is_int, position)``: where a target's value goes."""
        from exo_rt.can import cycle_kernels as K

        mt, sig_i, sig_f, tgt_i, tgt_f = [], [], [], [], []
        keep = np.full((max(len(entries), 1), MAX_DLC), 0xFF, dtype=np.uint8)
        wire = np.zeros((max(len(entries), 1), max(n_ports, 1)))
        for mi, e in enumerate(entries):
            c = e.codec
            _check_message(c, e.profile)
            row = [0] * K.M_COLS
            row[K.M_LEN], row[K.M_NODE], row[K.M_SLOT], row[K.M_AGE] = c.length, e.node_idx, e.slot, e.age_idx
            row[K.M_BUDGET], row[K.M_ENODE], row[K.M_CRC], row[K.M_CTR] = e.budget, e.e2e_node, -1, -1
            if e.profile is not None:
                p = e.profile
                row[K.M_E2E], row[K.M_START] = 1, _start_register(p)
                row[K.M_CRC], row[K.M_CTR] = _e2e_rows(c, (p.crc, p.counter), sig_i, sig_f)
                keep[mi, :c.length] = np.frombuffer(_keep_mask(p.crc, c.length), dtype=np.uint8)
            row[K.M_TFIRST] = len(tgt_i)
            rows: dict[int, int] = {}
            for t in (*((si, code, idx, None, None) for si, code, idx in e.targets), *e.scaled):
                si, code, idx, scale, offset = t
                if si not in rows:
                    rows[si] = len(sig_i)
                    ints, floats = _signal_row(c, si, encode=False)
                    sig_i.append(ints)
                    sig_f.append(floats)
                is_int, pos = dest(code, idx)
                tgt_i.append([rows[si], int(is_int), pos, 0 if scale is None else 1])
                tgt_f.append([1.0, 0.0] if scale is None else [float(scale), float(offset)])
            row[K.M_TCOUNT] = len(tgt_i) - row[K.M_TFIRST]
            wire[mi, :len(e.wire)] = e.wire
            mt.append(row)
        self.mt = np.array(mt or [[0] * K.M_COLS], dtype=np.int64).reshape(-1, K.M_COLS)
        self.sig_i = np.array(sig_i or [[0] * K.S_COLS], dtype=np.int64).reshape(-1, K.S_COLS)
        self.sig_f = np.array(sig_f or [[1.0, 0.0, 0.0, 0.0]], dtype=np.float64).reshape(-1, K.F_COLS)
        self.tgt_i = np.array(tgt_i or [[0] * K.T_COLS], dtype=np.int64).reshape(-1, K.T_COLS)
        self.tgt_f = np.array(tgt_f or [[1.0, 0.0]], dtype=np.float64).reshape(-1, 2)
        self.keep = keep
        self.wire = wire


class TxTable:
    """The transmit tables of a set of outgoing frames (``codec``, E2E ``profile`` or None, each);
    ``vals`` holds every frame's values (frame f's at ``first[f]``), ``buf`` the encoded payloads
    (MAX_DLC bytes a frame), ``counters`` the E2E counters (the generic ``E2EProtector.counter``)."""

    def __init__(self, frames: Sequence[tuple[Codec, _e2e.E2EProfile | None]]) -> None:
        tm, sig_i, sig_f = [], [], []
        first = 0
        keep = np.full((max(len(frames), 1), MAX_DLC), 0xFF, dtype=np.uint8)
        self.first: list[int] = []
        for f, (c, p) in enumerate(frames):
            _check_message(c, p)
            row = [c.length, len(sig_i), len(c.signals), first, 0, -1, -1, 0]
            for si in range(len(c.signals)):
                ints, floats = _signal_row(c, si, encode=True)
                sig_i.append(ints)
                sig_f.append(floats)
            if p is not None:
                row[4] = 1
                row[5], row[6] = _e2e_rows(c, (p.counter, p.crc), sig_i, sig_f)
                row[7] = _start_register(p)
                keep[f, :c.length] = np.frombuffer(_keep_mask(p.crc, c.length), dtype=np.uint8)
            self.first.append(first)
            first += len(c.signals)
            tm.append(row)
        self.tm = np.array(tm or [[0] * 8], dtype=np.int64).reshape(-1, 8)
        self.sig_i = np.array(sig_i or [[0] * 8], dtype=np.int64).reshape(-1, 8)
        self.sig_f = np.array(sig_f or [[1.0, 0.0, 0.0, 0.0]], dtype=np.float64).reshape(-1, 4)
        self.vals = np.zeros(max(first, 1))
        self.buf = np.zeros(max(len(frames), 1) * MAX_DLC, dtype=np.uint8)
        self.counters = np.zeros(max(len(frames), 1), dtype=np.int64)
        self.status = np.zeros(max(len(frames), 1), dtype=np.uint8)
        self.keep = keep
