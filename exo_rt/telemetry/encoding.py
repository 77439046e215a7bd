"""Wire encoding of telemetry payloads (schema version 1, docs/telemetry.md).

Binary keys: a fixed 28-byte little-endian header, then `count` packed records of the key's
dtype. Events and info: UTF-8 JSON objects. JSON views of records (echo, MCAP) map NaN and
infinities to null because strict JSON readers (Foxglove, browsers) reject them.
"""

from __future__ import annotations

import functools
import json
import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from .schema import BINARY_KEYS, KEY_BY_ID, SCHEMA_VERSION, Layout, dtype_for

MAGIC = b"EXOT"
# magic, version, key id, flags, count, itemsize, n_joints, n_cuffs, n_params, n_combos,
# n_buses, reserved
HEADER = struct.Struct("<4sHBBIIHHHHHH")
HEADER_SIZE = HEADER.size  # 28


class DecodeError(ValueError):
    """A payload that is not a valid schema-1 telemetry message."""


@dataclass(frozen=True)
class Header:
    version: int
    key: str
    count: int
    itemsize: int
    layout: Layout


def pack_header(key_id: int, count: int, itemsize: int, lay: Layout, out: bytearray) -> None:
    """Write the header into the first HEADER_SIZE bytes of `out` (no allocation)."""
    HEADER.pack_into(
        out, 0, MAGIC, SCHEMA_VERSION, key_id, 0, count, itemsize,
        lay.n_joints, lay.n_cuffs, lay.n_params, lay.n_combos, lay.n_buses, 0,
    )


def encode_records(key: str, records: np.ndarray, lay: Layout) -> bytes:
    """One message carrying `records` (a 1-D array of the key's dtype)."""
    dt = dtype_for(key, lay)
    if records.dtype != dt:
        raise ValueError(f"records for {key!r} have dtype {records.dtype}, expected {dt}")
    buf = bytearray(HEADER_SIZE + records.nbytes)
    pack_header(BINARY_KEYS[key], len(records), dt.itemsize, lay, buf)
    buf[HEADER_SIZE:] = np.ascontiguousarray(records).tobytes()
    return bytes(buf)


def decode_header(payload: bytes | memoryview) -> Header:
    if len(payload) < HEADER_SIZE:
        raise DecodeError(f"payload of {len(payload)} bytes is shorter than the header")
    magic, ver, kid, _flags, count, itemsize, nj, nc, npar, ncomb, nb, _r = HEADER.unpack_from(
        payload, 0
    )
    if magic != MAGIC:
        raise DecodeError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if ver != SCHEMA_VERSION:
        raise DecodeError(f"schema version {ver} is not supported (this decoder: {SCHEMA_VERSION})")
    if kid not in KEY_BY_ID:
        raise DecodeError(f"unknown key id {kid}")
    lay, _dt = _layout_dtype(KEY_BY_ID[kid], nj, nc, npar, ncomb, nb)
    return Header(version=ver, key=KEY_BY_ID[kid], count=count, itemsize=itemsize, layout=lay)


@functools.lru_cache(maxsize=256)
def _layout_dtype(key: str, nj: int, nc: int, npar: int, ncomb: int,
                  nb: int) -> tuple[Layout, np.dtype | None]:
    """One Layout and record dtype per header shape: a subscriber decodes hundreds of messages a
    second of the same few shapes (building them each time took most of the bench monitor's CPU)."""
    lay = Layout(n_joints=nj, n_cuffs=nc, n_params=npar, n_combos=ncomb, n_buses=nb)
    try:
        return lay, dtype_for(key, lay)
    except ValueError:
        return lay, None  # a JSON key: no record dtype


def decode_records(payload: bytes | memoryview) -> tuple[Header, np.ndarray]:
    """Header and a read-only structured array view of the records."""
    hdr = decode_header(payload)
    lay = hdr.layout
    dt = _layout_dtype(hdr.key, lay.n_joints, lay.n_cuffs, lay.n_params, lay.n_combos, lay.n_buses)[1]
    if dt is None:
        dt = dtype_for(hdr.key, lay)  # raises: the key has no binary records
    if dt.itemsize != hdr.itemsize:
        raise DecodeError(
            f"{hdr.key}: header itemsize {hdr.itemsize} != schema itemsize {dt.itemsize}"
        )
    body = len(payload) - HEADER_SIZE
    if body != hdr.count * hdr.itemsize:
        raise DecodeError(
            f"{hdr.key}: body of {body} bytes, expected {hdr.count} x {hdr.itemsize}"
        )
    return hdr, np.frombuffer(payload, dtype=dt, count=hdr.count, offset=HEADER_SIZE)


def _clean(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, list):
        return [_clean(v) for v in x]
    if isinstance(x, bytes):
        return x.rstrip(b"\0").decode("ascii", "replace")
    return x


def record_to_dict(rec: np.void) -> dict[str, Any]:
    """A JSON-ready dict of one record: arrays as lists, NaN/inf as None, names as str."""
    return {name: _clean(rec[name].tolist()) for name in rec.dtype.names}


def dict_to_record(d: dict[str, Any], dt: np.dtype) -> np.ndarray:
    """Inverse of record_to_dict into a 1-element array (None back to NaN)."""
    out = np.zeros(1, dtype=dt)
    for name in dt.names:
        value = d[name]
        base = dt[name].base
        if base.kind == "f":
            value = _nan_for_none(value)
        elif base.kind == "S":
            value = value.encode("ascii")
        out[name][0] = value
    return out


def _nan_for_none(v: Any) -> Any:
    if v is None:
        return math.nan
    if isinstance(v, list):
        return [_nan_for_none(x) for x in v]
    return v


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, bytes):
        return o.decode("utf-8", "replace")
    return str(o)


def to_json(obj: dict[str, Any]) -> str:
    """Strict JSON (no NaN) with numpy values converted."""
    return json.dumps(_clean_tree(obj), default=_json_default, allow_nan=False, separators=(",", ":"))


def _clean_tree(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _clean_tree(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean_tree(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean_tree(obj.tolist())
    if isinstance(obj, np.generic):
        return _clean_tree(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def encode_event(seq: int, t: float, kind: str, fields: dict[str, Any]) -> bytes:
    body = {"v": SCHEMA_VERSION, "seq": seq, "t": t, "kind": kind}
    for k, v in fields.items():
        if k in body:
            raise ValueError(f"event field {k!r} collides with a reserved event key")
        body[k] = v
    return to_json(body).encode()


def decode_json(payload: bytes | memoryview) -> dict[str, Any]:
    try:
        obj = json.loads(bytes(payload))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DecodeError(f"not a JSON payload: {exc}") from None
    if not isinstance(obj, dict):
        raise DecodeError("JSON payload is not an object")
    return obj
