"""Telemetry payload schema (version 1): key names, key ids and the per-key record dtypes.

The dtypes are packed little-endian numpy structured dtypes whose shape depends only on the
`Layout` (n joints, m cuffs, number of load parameters, buses, ...). The layout numbers travel in
every binary message header, so a decoder in any language rebuilds the dtype from
docs/telemetry.md without out-of-band information.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SCHEMA_VERSION = 1

# Binary (high-rate) keys in wire order; the id is the byte in the header.
BINARY_KEYS: dict[str, int] = {"state": 1, "adapt": 2, "timing": 3, "bus": 4, "health": 5}
JSON_KEYS: tuple[str, ...] = ("events",)
ALL_KEYS: tuple[str, ...] = (*BINARY_KEYS, *JSON_KEYS)
KEY_BY_ID: dict[int, str] = {v: k for k, v in BINARY_KEYS.items()}

STATE_NAME_BYTES = 16  # lifecycle state name in health: NUL-padded ASCII


@dataclass(frozen=True)
class Layout:
    """The sizes that fix every record dtype. Built once at start-up, never changed."""

    n_joints: int
    n_cuffs: int
    n_params: int = 4
    n_combos: int = 4
    n_buses: int = 1
    joint_names: tuple[str, ...] = field(default=())
    link_names: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        for name in ("n_joints", "n_cuffs", "n_params", "n_combos", "n_buses"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value < 65536:
                raise ValueError(f"Layout.{name} must be an int in [0, 65535], got {value!r}")
        if self.joint_names and len(self.joint_names) != self.n_joints:
            raise ValueError(
                f"Layout.joint_names has {len(self.joint_names)} names for n_joints={self.n_joints}"
            )
        if self.link_names and len(self.link_names) != self.n_cuffs:
            raise ValueError(
                f"Layout.link_names has {len(self.link_names)} names for n_cuffs={self.n_cuffs}"
            )
        if not self.joint_names:
            object.__setattr__(self, "joint_names", tuple(f"j{i}" for i in range(self.n_joints)))
        if not self.link_names:
            object.__setattr__(self, "link_names", tuple(f"l{i}" for i in range(self.n_cuffs)))

    def to_dict(self) -> dict[str, object]:
        return {
            "n_joints": self.n_joints,
            "n_cuffs": self.n_cuffs,
            "n_params": self.n_params,
            "n_combos": self.n_combos,
            "n_buses": self.n_buses,
            "joint_names": list(self.joint_names),
            "link_names": list(self.link_names),
        }


def _head() -> list[tuple]:
    return [("seq", "<u8"), ("t", "<f8")]


def state_dtype(lay: Layout) -> np.dtype:
    n, m = lay.n_joints, lay.n_cuffs
    return np.dtype(
        _head()
        + [
            ("q", "<f8", (n,)),
            ("v", "<f8", (n,)),
            ("q0", "<f8", (n,)),
            ("q_d", "<f8", (n,)),
            ("e", "<f8", (n,)),
            ("f", "<f8", (m,)),
            ("u_desired", "<f8", (n,)),
            ("u_applied", "<f8", (n,)),
        ]
    )


def adapt_dtype(lay: Layout) -> np.dtype:
    p, n, c = lay.n_params, lay.n_joints, lay.n_combos
    return np.dtype(
        _head()
        + [
            ("p_hat", "<f8", (p,)),
            ("h_diag", "<f8", (p,)),
            ("eps", "<f8", (n,)),
            ("combos", "<f8", (c,)),
            ("p_true", "<f8", (p,)),
        ]
    )


def timing_dtype(lay: Layout) -> np.dtype:
    return np.dtype(
        _head()
        + [
            ("period", "<f8"),
            ("jitter", "<f8"),
            ("compute", "<f8"),
            ("overruns", "<u8"),
        ]
    )


def bus_dtype(lay: Layout) -> np.dtype:
    b = lay.n_buses
    return np.dtype(
        _head()
        + [
            ("load", "<f8", (b,)),
            ("frames_rx", "<u8", (b,)),
            ("frames_tx", "<u8", (b,)),
            ("e2e_errors", "<u8", (b,)),
            ("error_frames", "<u8", (b,)),
        ]
    )


def health_dtype(lay: Layout) -> np.dtype:
    return np.dtype(
        _head()
        + [
            ("state", f"S{STATE_NAME_BYTES}"),
            ("faults", "<u8"),
            ("dropped", "<u8", (len(BINARY_KEYS),)),
            ("events_overflow", "<u8"),
        ]
    )


_DTYPES = {
    "state": state_dtype,
    "adapt": adapt_dtype,
    "timing": timing_dtype,
    "bus": bus_dtype,
    "health": health_dtype,
}


def dtype_for(key: str, lay: Layout) -> np.dtype:
    """The record dtype of a binary key for this layout."""
    try:
        return _DTYPES[key](lay)
    except KeyError:
        raise ValueError(f"unknown binary telemetry key {key!r}; known: {sorted(_DTYPES)}") from None


def key_expr(device_id: str, key: str) -> str:
    """`exo/<device-id>/<key>`: the one place key expressions are spelled."""
    return f"exo/{device_id}/{key}"


def check_device_id(device_id: str) -> str:
    """A device id is one key-expression chunk: no '/', no wildcards, not empty."""
    if not device_id or any(ch in device_id for ch in "/*$?#") or device_id.strip() != device_id:
        raise ValueError(
            f"telemetry device id {device_id!r} must be a non-empty key chunk without '/', '*', "
            "'$', '?', '#' or surrounding spaces"
        )
    return device_id
