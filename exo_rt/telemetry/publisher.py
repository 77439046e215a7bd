"""Telemetry publisher: the control loop offers samples, a background thread publishes them.

Control-thread side (`offer_*`, `event`): copy into preallocated rings, never wait, never raise
on congestion; a full ring drops the sample and counts it. Background side: every `flush_ms`
drain each ring in batches of up to `max_batch` samples per Zenoh message (a put costs ~50 us,
STACK.md), congestion control DROP so a slow subscriber cannot stall the drain. Events have their
own thread and BLOCK congestion control: they are rare and must not be lost.

Nothing is subscribed here: the only inbound path is the `info` queryable, which answers
precomputed bytes, so nothing received over Zenoh can reach the controller.
"""

from __future__ import annotations

import collections
import hashlib
import itertools
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from .config import TelemetryConfig
from .encoding import HEADER_SIZE, HEADER, MAGIC, encode_event, to_json
from .schema import BINARY_KEYS, SCHEMA_VERSION, Layout, check_device_id, dtype_for, key_expr

__all__ = ["TelemetryPublisher", "file_identity", "text_identity"]


class _Ring:
    """Single-producer single-consumer ring of structured records.

    Safe without locks because the producer writes only slot `head` after checking there is room,
    and the consumer advances `tail` only after copying; CPython makes each int store atomic.
    """

    def __init__(self, key: str, lay: Layout, capacity: int, decimation: int) -> None:
        self.key = key
        self.key_id = BINARY_KEYS[key]
        self.dtype = dtype_for(key, lay)
        self.buf = np.zeros(capacity, dtype=self.dtype)
        self.buf.view(np.uint8).fill(0)  # map every page now, not from the cycle that first writes it
        self.cols = tuple(self.buf[name] for name in self.dtype.names)
        self.cap = capacity
        self.mask = capacity - 1
        self.head = 0
        self.tail = 0
        self.decimation = decimation
        self.countdown = 1 if decimation else -1  # first offered cycle is published
        self.floats, self.lengths = _float_block(self.buf, self.dtype.names[2:])
        self.valid: tuple[Any, ...] = ()  # the arrays write_floats last checked
        self.offered = 0
        self.dropped = 0
        self.messages = 0
        self.published = 0

    def claim(self) -> int:
        """Slot index for this cycle, or -1 when decimated away or full (then counted)."""
        if self.countdown < 0:
            return -1
        self.countdown -= 1
        if self.countdown:
            return -1
        self.countdown = self.decimation
        self.offered += 1
        if self.head - self.tail >= self.cap:
            self.dropped += 1
            return -1
        return self.head & self.mask


def _float_block(buf: np.ndarray, names: tuple[str, ...]) -> tuple[np.ndarray | None, tuple[int, ...]]:
    """Per record, the fields ``names`` as one float64 row (cap, count) when they are float64
    and lie back to back in the record, in that order (else None), and each field's length:
    one write of a record's vectors instead of one per field (``write_floats``)."""
    dt = buf.dtype
    lengths = tuple(int(np.prod(dt.fields[name][0].shape)) for name in names)
    if not names or dt.itemsize % 8:
        return None, lengths
    off = pos = dt.fields[names[0]][1]
    for name in names:
        sub, o = dt.fields[name][:2]
        if o != pos or sub.base != np.float64 or pos % 8:
            return None, lengths
        pos += sub.itemsize
    rows = buf.view(np.uint8).reshape(buf.shape[0], dt.itemsize)[:, off:pos]
    return rows.view(np.float64), lengths


def write_floats(r: _Ring, i: int, values: tuple[Any, ...]) -> None:
    """Record ``i``'s fields after seq and t from ``values`` (one per field, in order): one
    concatenation into the ring's float block when every value is a float64 vector of its
    field's length (checked once per set of array objects: the daemon offers the same arrays
    every cycle), else field by field (``write_fields``, the reference; pinned bit for bit by
    tests/test_telemetry_publisher.py)."""
    block = r.floats
    if block is not None:
        valid = r.valid
        if len(valid) == len(values):
            for a, b in zip(values, valid):
                if a is not b:
                    break
            else:
                np.concatenate(values, out=block[i])
                return
        if len(values) == len(r.lengths) and all(
                type(v) is np.ndarray and v.dtype == np.float64 and v.shape == (n,)
                for v, n in zip(values, r.lengths)):
            np.concatenate(values, out=block[i])
            r.valid = values
            return
    write_fields(r, i, values)


def write_fields(r: _Ring, i: int, values: tuple[Any, ...]) -> None:
    """Record ``i``'s fields after seq and t, one assignment per field."""
    c = r.cols
    for j, v in enumerate(values):
        c[j + 2][i] = v


def _noop(*_args: Any, **_kw: Any) -> bool:
    return False


def file_identity(path: str | Path) -> dict[str, str]:
    """{"path", "sha256"} of a file, for the info queryable (config, model, DBC)."""
    p = Path(path)
    return {"path": str(p), "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}


def text_identity(text: str) -> dict[str, str]:
    return {"text": text, "sha256": hashlib.sha256(text.encode()).hexdigest()}


class TelemetryPublisher:
    """Publish exo/<device_id>/{state,adapt,timing,bus,health,events}, alive token, info.

    With `config.enabled = False` every method is a no-op and no Zenoh session is opened.
    """

    def __init__(
        self,
        config: TelemetryConfig,
        device_id: str,
        layout: Layout,
        cycle_hz: float = 1000.0,
        info: dict[str, Any] | None = None,
    ) -> None:
        self.config = config
        self.device_id = check_device_id(device_id)
        self.layout = layout
        self.cycle_hz = float(cycle_hz)
        self.enabled = config.enabled
        self._closed = False
        self._events: collections.deque = collections.deque()
        self._event_seq = itertools.count()
        self.events_offered = 0
        self.events_published = 0
        self.events_overflow = 0
        self._overflow_reported = 0
        self.put_errors = 0
        self._rings = {
            k: _Ring(k, layout, config.buffer, config.decimation(k, self.cycle_hz))
            for k in BINARY_KEYS
        }
        self._state, self._adapt, self._timing, self._bus, self._health = self._rings.values()
        self._health_state = ""
        self._health_state_b = b""
        self._dropped_scratch = np.zeros(len(BINARY_KEYS), dtype=np.uint64)
        if not self.enabled:
            for name in ("offer_state", "offer_adapt", "offer_timing", "offer_bus",
                         "offer_health", "event"):
                setattr(self, name, _noop)
            self._session = None
            return
        self._info_bytes = self._build_info(info or {})
        self._session = config.zenoh.open()
        try:
            self._declare()
        except Exception:
            self._session.close()
            raise
        self._stop = threading.Event()
        self._event_wake = threading.Event()
        self._thread = threading.Thread(target=self._run_binary, name="telemetry-pub", daemon=True)
        self._ev_thread = threading.Thread(target=self._run_events, name="telemetry-events",
                                           daemon=True)
        self._thread.start()
        self._ev_thread.start()

    # ---- set-up -------------------------------------------------------------------------------

    def _declare(self) -> None:
        import zenoh

        s = self._session
        self._pubs = {
            k: s.declare_publisher(
                key_expr(self.device_id, k),
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.DATA,
                reliability=zenoh.Reliability.RELIABLE,
            )
            for k in BINARY_KEYS
        }
        self._ev_pub = s.declare_publisher(
            key_expr(self.device_id, "events"),
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.DATA_HIGH,
            reliability=zenoh.Reliability.RELIABLE,
        )
        info_key = key_expr(self.device_id, "info")
        self._queryable = s.declare_queryable(info_key, self._answer_info)
        self._token = s.liveliness().declare_token(key_expr(self.device_id, "alive"))

    def _build_info(self, info: dict[str, Any]) -> bytes:
        body = {
            "schema_version": SCHEMA_VERSION,
            "device_id": self.device_id,
            "cycle_hz": self.cycle_hz,
            "layout": self.layout.to_dict(),
            "rates_hz": self.config.rates,
            "started_unix": time.time(),
        }
        try:
            from importlib.metadata import version

            body["version"] = version("exo-rt")
        except Exception:  # an uninstalled checkout still publishes
            body["version"] = "unknown"
        body.update(info)
        return to_json(body).encode()

    def _answer_info(self, query: Any) -> None:
        query.reply(key_expr(self.device_id, "info"), self._info_bytes)

    # ---- control-thread API (never blocks) ----------------------------------------------------

    def due(self, key: str) -> bool:
        """Whether this cycle's ``offer_<key>`` will take its sample (not decimated away; it may
        still find the ring full): the caller need not prepare what would not be taken."""
        return self.enabled and self._rings[key].countdown == 1

    def offer_state(self, seq: int, t: float, q: np.ndarray, v: np.ndarray, q0: np.ndarray,
                    q_d: np.ndarray, e: np.ndarray, f: np.ndarray, u_desired: np.ndarray,
                    u_applied: np.ndarray) -> bool:
        r = self._state
        i = r.claim()
        if i < 0:
            return False
        c = r.cols
        c[0][i] = seq
        c[1][i] = t
        write_floats(r, i, (q, v, q0, q_d, e, f, u_desired, u_applied))
        r.head += 1
        return True

    def offer_adapt(self, seq: int, t: float, p_hat: np.ndarray, h_diag: np.ndarray,
                    eps: np.ndarray, combos: np.ndarray | float = np.nan,
                    p_true: np.ndarray | float = np.nan) -> bool:
        """p_true: the load truth when known (simulator, emulator), NaN otherwise."""
        r = self._adapt
        i = r.claim()
        if i < 0:
            return False
        c = r.cols
        c[0][i] = seq
        c[1][i] = t
        write_floats(r, i, (p_hat, h_diag, eps, combos, p_true))
        r.head += 1
        return True

    def offer_timing(self, seq: int, t: float, period: float, jitter: float, compute: float,
                     overruns: int) -> bool:
        r = self._timing
        i = r.claim()
        if i < 0:
            return False
        c = r.cols
        c[0][i] = seq
        c[1][i] = t
        c[2][i] = period
        c[3][i] = jitter
        c[4][i] = compute
        c[5][i] = overruns
        r.head += 1
        return True

    def offer_bus(self, seq: int, t: float, load: np.ndarray | float, frames_rx: np.ndarray | int,
                  frames_tx: np.ndarray | int, e2e_errors: np.ndarray | int,
                  error_frames: np.ndarray | int) -> bool:
        r = self._bus
        i = r.claim()
        if i < 0:
            return False
        c = r.cols
        c[0][i] = seq
        c[1][i] = t
        c[2][i] = load
        c[3][i] = frames_rx
        c[4][i] = frames_tx
        c[5][i] = e2e_errors
        c[6][i] = error_frames
        r.head += 1
        return True

    def offer_health(self, seq: int, t: float, state: str, faults: int) -> bool:
        """Lifecycle state name and fault count; drop counters are filled in here."""
        r = self._health
        i = r.claim()
        if i < 0:
            return False
        if state is not self._health_state:
            # encoded once per state change, not per sample
            self._health_state = state
            self._health_state_b = state.encode("ascii", "replace")
        d = self._dropped_scratch
        for j, ring in enumerate(self._rings.values()):
            d[j] = ring.dropped
        c = r.cols
        c[0][i] = seq
        c[1][i] = t
        c[2][i] = self._health_state_b
        c[3][i] = faults
        c[4][i] = d
        c[5][i] = self.events_overflow
        r.head += 1
        return True

    def event(self, kind: str, t: float | None = None, **fields: Any) -> bool:
        """Queue a lifecycle transition or fault; any thread may call it. JSON-able fields.

        `t` defaults to time.monotonic(). Returns False only if the bounded queue overflowed
        (then counted, and reported by a `telemetry_events_overflow` event).
        """
        if len(self._events) >= self.config.events_capacity:
            self.events_overflow += 1
            return False
        self.events_offered += 1
        self._events.append(
            (next(self._event_seq), time.monotonic() if t is None else t, kind, fields)
        )
        self._event_wake.set()
        return True

    # ---- background side -----------------------------------------------------------------------

    def _run_binary(self) -> None:
        period = self.config.flush_ms / 1000.0
        while not self._stop.wait(period):
            self._drain_binary()
        self._drain_binary()

    def _drain_binary(self) -> None:
        for ring in self._rings.values():
            self._drain_ring(ring, self._pubs[ring.key])

    def _drain_ring(self, r: _Ring, pub: Any) -> None:
        lay = self.layout
        while True:
            head, tail = r.head, r.tail
            if head == tail:
                return
            start = tail & r.mask
            n = min(head - tail, self.config.max_batch, r.cap - start)
            header = HEADER.pack(MAGIC, SCHEMA_VERSION, r.key_id, 0, n, r.dtype.itemsize,
                                 lay.n_joints, lay.n_cuffs, lay.n_params, lay.n_combos,
                                 lay.n_buses, 0)
            payload = header + r.buf[start:start + n].tobytes()
            r.tail = tail + n  # slots are copied: the producer may reuse them now
            try:
                pub.put(payload)
            except Exception:  # a closing session or a transport error must not kill the thread
                self.put_errors += 1
                continue
            r.messages += 1
            r.published += n

    def _run_events(self) -> None:
        while True:
            self._event_wake.wait(0.1)
            self._event_wake.clear()
            self._drain_events()
            if self._stop.is_set():
                self._drain_events()
                return

    def _drain_events(self) -> None:
        while self._events:
            seq, t, kind, fields = self._events.popleft()
            self._put_event(encode_event(seq, t, kind, fields))
        lost = self.events_overflow - self._overflow_reported
        if lost:
            self._overflow_reported += lost
            seq = next(self._event_seq)
            self._put_event(encode_event(seq, time.monotonic(), "telemetry_events_overflow",
                                         {"lost": lost, "lost_total": self._overflow_reported}))

    def _put_event(self, payload: bytes) -> None:
        try:
            self._ev_pub.put(payload)
            self.events_published += 1
        except Exception:
            self.put_errors += 1

    # ---- introspection and shutdown -----------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """Counters per key (offered, dropped, published samples, messages) and for events."""
        out: dict[str, Any] = {
            k: {"offered": r.offered, "dropped": r.dropped, "published": r.published,
                "messages": r.messages, "pending": r.head - r.tail}
            for k, r in self._rings.items()
        }
        out["events"] = {"offered": self.events_offered, "published": self.events_published,
                         "overflow": self.events_overflow}
        out["put_errors"] = self.put_errors
        return out

    def wait_for_subscribers(self, key: str = "state", timeout: float = 10.0) -> bool:
        """Block (off the control loop!) until a subscriber matches `key`; for tests and tools."""
        if not self.enabled:
            return False
        pub = self._ev_pub if key == "events" else self._pubs[key]
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pub.matching_status.matching:
                return True
            time.sleep(0.01)
        return False

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until every ring and the event queue are empty (not from the control loop)."""
        if not self.enabled:
            return True
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not self._events and all(r.head == r.tail for r in self._rings.values()):
                return True
            self._event_wake.set()
            time.sleep(self.config.flush_ms / 1000.0)
        return False

    def close(self) -> None:
        """Publish what is queued, then undeclare everything and close the session. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if not self.enabled:
            return
        self._stop.set()
        self._event_wake.set()
        self._thread.join()
        self._ev_thread.join()
        try:
            self._token.undeclare()
        finally:
            self._session.close()

    def __enter__(self) -> "TelemetryPublisher":
        return self

    def __exit__(self, *_exc: Any) -> None:
        self.close()
