"""Subscriber side: decode exo/<device>/<key> messages into numpy records or event dicts.

Used by the CLI tools (echo, watch, record) and by dashboards. Samples are decoded in the
Zenoh callback thread and handed over through a bounded queue, so a slow consumer never holds
the session's receive thread for long (a full queue drops and counts, like the publisher).
"""

from __future__ import annotations

import json
import queue
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import numpy as np

from .encoding import DecodeError, Header, decode_json, decode_records, record_to_dict
from .schema import ALL_KEYS, BINARY_KEYS, key_expr
from .zenoh_config import ZenohSettings


@dataclass(frozen=True)
class Message:
    """One received Zenoh message: `records` for binary keys, `event` for events."""

    device: str
    key: str
    header: Header | None
    records: np.ndarray | None
    event: dict[str, Any] | None
    recv_monotonic: float

    def dicts(self) -> Iterator[dict[str, Any]]:
        """Each sample as a JSON-ready dict."""
        if self.event is not None:
            yield self.event
            return
        assert self.records is not None
        for rec in self.records:
            yield record_to_dict(rec)


def parse_key(key: str) -> tuple[str, str]:
    """`exo/<device>/<key>` -> (device, key)."""
    parts = key.split("/")
    if len(parts) != 3 or parts[0] != "exo":
        raise DecodeError(f"key expression {key!r} is not exo/<device>/<key>")
    return parts[1], parts[2]


def decode_message(key: str, payload: bytes) -> Message:
    device, name = parse_key(key)
    now = time.monotonic()
    if name in BINARY_KEYS:
        hdr, recs = decode_records(payload)
        if hdr.key != name:
            raise DecodeError(f"{key}: header says key {hdr.key!r}")
        return Message(device, name, hdr, recs, None, now)
    return Message(device, name, None, None, decode_json(payload), now)


def check_keys(keys: list[str] | tuple[str, ...]) -> tuple[str, ...]:
    for k in keys:
        if k not in ALL_KEYS:
            raise ValueError(f"unknown telemetry key {k!r}; known: {list(ALL_KEYS)}")
    return tuple(keys)


class TelemetrySubscriber:
    """Subscribe to some keys of one device ('*' = every device).

    Either pass `callback(Message)` (runs in a Zenoh thread: keep it short) or call `get()`.
    """

    def __init__(
        self,
        settings: ZenohSettings,
        device: str = "*",
        keys: tuple[str, ...] | list[str] = ALL_KEYS,
        callback: Callable[[Message], None] | None = None,
        queue_size: int = 1_000_000,
    ) -> None:
        self.device = device
        self.keys = check_keys(keys)
        self.received = 0
        self.queue_dropped = 0
        self.decode_errors = 0
        self._callback = callback
        self._queue: queue.Queue[Message] = queue.Queue(maxsize=queue_size)
        self.session = settings.open()
        try:
            self._subs = [
                self.session.declare_subscriber(key_expr(device, k), self._on_sample)
                for k in self.keys
            ]
        except Exception:
            self.session.close()
            raise

    def _on_sample(self, sample: Any) -> None:
        try:
            msg = decode_message(str(sample.key_expr), sample.payload.to_bytes())
        except DecodeError:
            self.decode_errors += 1
            return
        self.received += 1
        if self._callback is not None:
            self._callback(msg)
            return
        try:
            self._queue.put_nowait(msg)
        except queue.Full:
            self.queue_dropped += 1

    def get(self, timeout: float | None = None) -> Message | None:
        """Next message, or None after `timeout` seconds."""
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def get_nowait(self) -> Message | None:
        try:
            return self._queue.get_nowait()
        except queue.Empty:
            return None

    def query_info(self, device: str | None = None, timeout: float = 2.0) -> list[dict[str, Any]]:
        """The info JSON of each device answering exo/<device>/info."""
        return query_info(self.session, device or self.device, timeout)

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self.session.close()

    def __enter__(self) -> "TelemetrySubscriber":
        return self

    def __exit__(self, *_exc: Any) -> None:
        self.close()


def query_info(session: Any, device: str = "*", timeout: float = 2.0) -> list[dict[str, Any]]:
    out = []
    for reply in session.get(key_expr(device, "info"), timeout=timeout):
        if reply.ok is not None:
            try:
                out.append(json.loads(reply.ok.payload.to_bytes()))
            except json.JSONDecodeError:
                continue
    return out


def alive_devices(session: Any, timeout: float = 2.0) -> list[str]:
    """Device ids whose liveliness token exo/<id>/alive is present."""
    out = []
    for reply in session.liveliness().get(key_expr("*", "alive"), timeout=timeout):
        if reply.ok is not None:
            out.append(parse_key(str(reply.ok.key_expr))[0])
    return sorted(out)
