"""python-can bus configuration and a loop-safe port around ``can.BusABC``.

``BusConfig.from_dict`` parses one TOML ``[[bus]]`` table (errors name the key and the table);
``open_bus(cfg)`` opens it through python-can and returns a ``CanPort`` that

* never raises into the control loop on send: failures (``ENOBUFS`` on a full SocketCAN tx queue,
  a closed bus, an FD frame on a classic bus) are counted and kept as ``BusEvent``s;
* turns error frames (``msg.is_error_frame``; SocketCAN error class bits in ``arbitration_id``,
  ``0x40`` bus-off, ``0x04`` controller problems, ``0x100`` restarted) into events and counters
  instead of handing them out as data;
* optionally mirrors every sent and received frame into a ``CanRecorder`` (non-blocking).

Interfaces: ``socketcan`` (``can0``, ``vcan0``; bitrates are set on the link with ``ip``, see
docs/can-setup.md), ``virtual`` (in-process), ``exo_mcast`` (this project's python-can interface:
Cannelloni datagrams on a loopback multicast group, several frames per datagram; the bench's
transport where the kernel has no CAN, ``exo_rt.can.mcast``), ``udp_multicast`` (python-can's own,
one msgpack datagram per frame), and any other python-can interface by name with its keyword
arguments under ``options``. Both multicast interfaces are refused outside a private network
namespace (``exo_rt.can.netns``).

A cycle's frames: ``queue(msg)`` then ``flush()``. On ``exo_mcast`` the queued frames leave as one
datagram at ``flush``; on every other interface ``queue`` is ``send`` (on SocketCAN each frame is
one write anyway) and ``flush`` does nothing, so the caller's code is the same on every bus.
Receiving from ``exo_mcast`` takes every queued datagram at once (``McastBus.recv_batch``);
``recv``/``drain`` hand the frames out one by one as on any other bus.
"""

from __future__ import annotations

import collections
import errno
import socket
import time
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import can

from exo_rt.can.netns import MULTICAST_GROUP_V4, in_private_netns
from exo_rt.can.recording import CanRecorder

# SocketCAN error classes (linux/can/error.h), carried in an error frame's arbitration_id.
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100

# udp_multicast receive buffer: the default 208 KiB holds about 9 ms of 22 frames/ms, so one
# scheduling gap of the receiver on 2 busy cores loses frames; 4 MiB holds a few hundred ms.
UDP_MULTICAST_RCVBUF = 4 * 1024 * 1024
# interfaces that put frames on an IP multicast group: only inside a private namespace
MULTICAST_INTERFACES = frozenset({"udp_multicast", "exo_mcast"})

BUS_KEYS = ("name", "interface", "channel", "bitrate", "data_bitrate", "fd", "options")


class BusConfigError(ValueError):
    """A bus table is malformed or asks for something the harness refuses."""


@dataclass(frozen=True)
class BusConfig:
    name: str
    interface: str
    channel: str | int | None = None
    bitrate: int = 1_000_000
    data_bitrate: int | None = None
    fd: bool = False
    options: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "[[bus]]",
                  extra_keys: frozenset[str] = frozenset()) -> "BusConfig":
        """Parse a ``[[bus]]`` table; ``extra_keys`` are keys another part (busload) consumes."""
        if not isinstance(d, Mapping):
            raise BusConfigError(f"{where}: expected a table, got {type(d).__name__}")
        unknown = sorted(set(d) - set(BUS_KEYS) - extra_keys)
        if unknown:
            raise BusConfigError(f"{where}: unknown key(s) {unknown}; known: {list(BUS_KEYS)}")
        name = _get(d, "name", str, where, required=True)
        where = f"{where} {name!r}"
        interface = _get(d, "interface", str, where, required=True)
        channel = d.get("channel")
        if channel is not None and not isinstance(channel, (str, int)):
            raise BusConfigError(f"{where}: key 'channel' must be a string or integer, got {channel!r}")
        bitrate = _get(d, "bitrate", int, where, default=1_000_000)
        data_bitrate = _get(d, "data_bitrate", int, where, default=None)
        fd = _get(d, "fd", bool, where, default=False)
        options = _get(d, "options", Mapping, where, default={})
        if bitrate <= 0:
            raise BusConfigError(f"{where}: key 'bitrate' must be > 0, got {bitrate}")
        if data_bitrate is not None:
            if not fd:
                raise BusConfigError(f"{where}: key 'data_bitrate' needs fd = true")
            if data_bitrate < bitrate:
                raise BusConfigError(
                    f"{where}: key 'data_bitrate' ({data_bitrate}) is below 'bitrate' ({bitrate})")
        clash = sorted(set(options) & {"interface", "channel", "bitrate", "data_bitrate", "fd"})
        if clash:
            raise BusConfigError(f"{where}: options {clash} must be top-level keys of the bus table")
        return cls(name, interface, channel, bitrate, data_bitrate, fd, dict(options))


def _get(d: Mapping[str, Any], key: str, typ: type, where: str, required: bool = False,
         default: Any = None) -> Any:
    if key not in d:
        if required:
            raise BusConfigError(f"{where}: missing key {key!r}")
        return default
    value = d[key]
    ok = isinstance(value, typ) and not (typ is int and isinstance(value, bool))
    if not ok:
        raise BusConfigError(f"{where}: key {key!r} must be {typ.__name__}, got {value!r}")
    return value


def parse_buses(tables: Any, where: str = "bus",
                extra_keys: frozenset[str] = frozenset()) -> list[BusConfig]:
    """All ``[[bus]]`` tables of a config; names must be unique."""
    if not isinstance(tables, list) or not tables:
        raise BusConfigError(f"{where}: expected one or more [[{where}]] tables")
    buses = [BusConfig.from_dict(t, f"[[{where}]] #{i + 1}", extra_keys) for i, t in enumerate(tables)]
    seen: set[str] = set()
    for b in buses:
        if b.name in seen:
            raise BusConfigError(f"[[{where}]]: bus name {b.name!r} used twice")
        seen.add(b.name)
    return buses


@dataclass(frozen=True)
class BusEvent:
    """Something on the bus that is not a data frame: error frame, bus-off, a failed send."""

    kind: str  # "bus_off", "controller", "restarted", "error_frame", "send_failed", "recv_failed"
    timestamp: float
    error_class: int = 0
    data: bytes = b""
    detail: str = ""


@dataclass
class PortStats:
    sent: int = 0
    received: int = 0
    send_failed: int = 0
    send_enobufs: int = 0
    recv_failed: int = 0
    error_frames: int = 0
    bus_off: int = 0
    events_dropped: int = 0
    prefilter_dropped: int = 0  # queued before the acceptance filter: discarded, never decoded
    # exo_mcast only (0 elsewhere): datagrams, and the gaps in their senders' sequence numbers
    datagrams_sent: int = 0
    datagrams_received: int = 0
    datagrams_lost: int = 0


def classify_error_frame(msg: can.Message) -> str:
    cls = msg.arbitration_id
    if cls & CAN_ERR_BUSOFF:
        return "bus_off"
    if cls & CAN_ERR_RESTARTED:
        return "restarted"
    if cls & CAN_ERR_CRTL:
        return "controller"
    return "error_frame"


class CanPort:
    """A python-can bus that the 1 kHz loop can use without ever being thrown an exception."""

    def __init__(self, bus: can.BusABC, config: BusConfig, recorder: CanRecorder | None = None,
                 event_capacity: int = 1024, send_timeout: float = 0.0) -> None:
        self.bus = bus
        self.config = config
        self.recorder = recorder
        self.stats = PortStats()
        self.bus_off = False  # latched by a bus-off error frame, cleared by "restarted"
        self._events: collections.deque[BusEvent] = collections.deque(maxlen=event_capacity)
        self._send_timeout = send_timeout
        self._closed = False
        # exo_mcast: frames are staged into one datagram and received a datagram at a time
        self._batching = bool(getattr(bus, "supports_batching", False))
        self._rxq: collections.deque[can.Message] = collections.deque()

    # -- events ---------------------------------------------------------------------------
    def _event(self, ev: BusEvent) -> None:
        if len(self._events) == self._events.maxlen:
            self.stats.events_dropped += 1  # oldest goes; the counters still tell the total
        self._events.append(ev)

    def pop_events(self) -> list[BusEvent]:
        out = list(self._events)
        self._events.clear()
        return out

    def _on_error_frame(self, msg: can.Message) -> None:
        kind = classify_error_frame(msg)
        self.stats.error_frames += 1
        if kind == "bus_off":
            self.stats.bus_off += 1
            self.bus_off = True
        elif kind == "restarted":
            self.bus_off = False
        self._event(BusEvent(kind, msg.timestamp, msg.arbitration_id, bytes(msg.data)))

    # -- traffic --------------------------------------------------------------------------
    def _send_failed(self, msg: can.Message, exc: BaseException, frames: int = 1) -> None:
        self.stats.send_failed += frames
        code = getattr(exc, "errno", None) or getattr(exc, "error_code", None)
        if code == errno.ENOBUFS or "No buffer space" in str(exc):
            self.stats.send_enobufs += frames
        self._event(BusEvent("send_failed", msg.timestamp, 0, bytes(msg.data),
                             f"id 0x{msg.arbitration_id:X}: {type(exc).__name__}: {exc}"))

    def send(self, msg: can.Message) -> bool:
        """Send without raising; False (counted, with an event) if the bus refused the frame."""
        try:
            self.bus.send(msg, timeout=self._send_timeout)
        except (can.CanError, OSError, ValueError, TypeError) as exc:
            self._send_failed(msg, exc)
            return False
        self.stats.sent += 1
        if self._batching:
            self.stats.datagrams_sent = self.bus.stats.datagrams_sent
        if self.recorder is not None:
            self.recorder.put(msg, is_rx=False)
        return True

    def queue(self, msg: can.Message) -> bool:
        """Add ``msg`` to this cycle's frames (sent at ``flush``; on buses without batching it
        is sent now). The frame's bytes are copied: ``msg`` may be reused at once."""
        if not self._batching:
            return self.send(msg)
        try:
            self.stats.sent += self.bus.stage(msg)  # a full datagram goes out first
        except (can.CanError, OSError, ValueError, TypeError) as exc:
            self._send_failed(msg, exc)
            return False
        if self.recorder is not None:
            self.recorder.put(msg, is_rx=False)
        return True

    def flush(self) -> int:
        """Send the queued frames (one datagram on exo_mcast); returns how many failed."""
        if not self._batching or not self.bus.staged:
            return 0
        n = self.bus.staged
        try:
            self.stats.sent += self.bus.flush()
        except (can.CanError, OSError, ValueError) as exc:
            self._send_failed(can.Message(timestamp=time.time(), data=b""), exc, n)
            return n
        finally:
            self.stats.datagrams_sent = self.bus.stats.datagrams_sent
        return 0

    def send_records(self, buf: Any, n_bytes: int, n_frames: int) -> int:
        """exo_mcast: ``n_frames`` frame records built by the caller, one datagram
        (``McastBus.send_records``), counted as ``flush`` counts them; returns how many failed."""
        try:
            self.stats.sent += self.bus.send_records(buf, n_bytes, n_frames)
        except (can.CanError, OSError, ValueError) as exc:
            self._send_failed(can.Message(timestamp=time.time(), data=b""), exc, n_frames)
            return n_frames
        finally:
            self.stats.datagrams_sent = self.bus.stats.datagrams_sent
        return 0

    def recv(self, timeout: float | None = 0.0) -> can.Message | None:
        """Next data frame within ``timeout`` (error frames become events); None if none."""
        if self._batching:
            return self._recv_batched(timeout)
        while True:
            try:
                msg = self.bus.recv(timeout)
            except (can.CanError, OSError, ValueError) as exc:
                self._recv_failed(exc)
                return None
            if msg is None:
                return None
            if self.recorder is not None:
                self.recorder.put(msg, is_rx=True)
            if msg.is_error_frame:
                self._on_error_frame(msg)
                timeout = 0.0  # the error frame used up the wait; only collect what is queued
                continue
            self.stats.received += 1
            return msg

    def _recv_failed(self, exc: BaseException) -> None:
        self.stats.recv_failed += 1
        self._event(BusEvent("recv_failed", 0.0, detail=f"{type(exc).__name__}: {exc}"))

    def _fill(self, timeout: float | None) -> bool:
        """exo_mcast: take every queued datagram's frames into the port's queue (recorded,
        error frames turned into events); False if nothing came within ``timeout``."""
        try:
            got = self.bus.recv_batch(timeout)
        except (can.CanError, OSError, ValueError) as exc:
            self._recv_failed(exc)
            return False
        st, bst = self.stats, self.bus.stats
        st.datagrams_received = bst.datagrams_received
        st.datagrams_lost = bst.datagrams_lost
        if not got:
            return False
        rec = self.recorder
        q = self._rxq
        before = len(q)
        if rec is None and not any(m.is_error_frame for m in got):
            q.extend(got)  # the usual case: data frames only, nothing to record
        else:
            for msg in got:
                if rec is not None:
                    rec.put(msg, is_rx=True)
                if msg.is_error_frame:
                    self._on_error_frame(msg)
                else:
                    q.append(msg)
        st.received += len(q) - before
        return True

    def _recv_batched(self, timeout: float | None) -> can.Message | None:
        q = self._rxq
        if not q:
            self._fill(timeout)
            if not q:
                return None
        return q.popleft()

    def drain(self, max_frames: int = 256) -> list[can.Message]:
        """Every data frame already queued, up to ``max_frames``, without waiting."""
        if self._batching:
            q = self._rxq
            if not q:
                self._fill(0.0)
            if len(q) <= max_frames:
                out = list(q)
                q.clear()
                return out
            return [q.popleft() for _ in range(max_frames)]
        out: list[can.Message] = []
        while len(out) < max_frames:
            msg = self.recv(0.0)
            if msg is None:
                break
            out.append(msg)
        return out

    def accept_only(self, ids: Iterable[int]) -> bool:
        """Receive only these standard ids (and error frames), dropped in the kernel; True if
        applied. udp_multicast: a BPF socket filter (``exo_rt.can.rxfilter``); socketcan: its
        CAN_RAW_FILTER; other interfaces keep receiving everything (False)."""
        ids = sorted(set(ids))
        if self._batching:
            self.stats.prefilter_dropped += len(self._rxq)
            self._rxq.clear()
            self._drop_queued(lambda: self.bus.recv_batch(0.0) or None, count=len)
            self.bus.accept_ids(ids)
            return True
        if self.config.interface == "udp_multicast":
            from exo_rt.can.rxfilter import attach_filter, udp_multicast_filter

            sock = getattr(getattr(self.bus, "_multicast", None), "_socket", None)
            if sock is None:
                return False
            attach_filter(sock, udp_multicast_filter(ids))
            self._drop_queued(lambda: sock.recv(65536, socket.MSG_DONTWAIT))
            return True
        if self.config.interface == "socketcan":
            self.bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids])
            self._drop_queued(lambda: self.bus.recv(0.0))
            return True
        return False

    def _drop_queued(self, recv_one: Any, count: Any = None) -> None:
        """A kernel filter only applies to what arrives after it: frames already queued since
        the bus opened (any id) are thrown away, counted, so every frame Python later sees has
        passed the filter (seen: DriveDiag frames of a free-running emulator as unknown ids)."""
        while True:
            try:
                got = recv_one()
            except (BlockingIOError, InterruptedError):
                return
            except (OSError, can.CanError):
                return
            if got is None:
                return
            self.stats.prefilter_dropped += 1 if count is None else count(got)

    def shutdown(self) -> None:
        if not self._closed:
            self._closed = True
            self.bus.shutdown()

    def __enter__(self) -> "CanPort":
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()


def bus_kwargs(cfg: BusConfig) -> dict[str, Any]:
    """Keyword arguments for ``can.Bus`` from a config (no checks on the namespace)."""
    kw: dict[str, Any] = {"interface": cfg.interface}
    if cfg.interface == "exo_mcast":
        from exo_rt.can.mcast import DEFAULT_PORT

        kw["channel"] = cfg.channel if cfg.channel is not None else MULTICAST_GROUP_V4
        kw["fd"] = cfg.fd
        kw["port"] = DEFAULT_PORT
        kw.update(cfg.options)  # receive_buffer_bytes, receive, max_payload: the bus's own
        return kw
    if cfg.interface == "udp_multicast":
        kw["channel"] = cfg.channel if cfg.channel is not None else MULTICAST_GROUP_V4
        kw["fd"] = cfg.fd
    elif cfg.interface == "socketcan":
        # bitrates belong to the link (`ip link set can0 type can bitrate ...`), not the socket
        kw["channel"] = cfg.channel if cfg.channel is not None else "can0"
        kw["fd"] = cfg.fd
    else:
        if cfg.channel is not None:
            kw["channel"] = cfg.channel
        kw["bitrate"] = cfg.bitrate
        if cfg.fd:
            kw["fd"] = True
            if cfg.data_bitrate is not None:
                kw["data_bitrate"] = cfg.data_bitrate
    kw.update(cfg.options)
    kw.pop("receive_buffer_bytes", None)  # ours, applied after opening (udp_multicast only)
    return kw


def _enlarge_multicast_rcvbuf(bus: can.BusABC, size: int) -> None:
    import socket

    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if not isinstance(sock, socket.socket):
        return
    try:
        sock.setsockopt(socket.SOL_SOCKET, 33, size)  # SO_RCVBUFFORCE (root): past rmem_max
    except OSError:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)


def check_multicast_allowed(cfg: BusConfig, allow_outside_netns: bool = False) -> None:
    """Raise unless a multicast bus (udp_multicast, exo_mcast) would stay inside a private
    namespace."""
    if cfg.interface not in MULTICAST_INTERFACES:
        return
    if cfg.options.get("receive_own_messages"):
        raise BusConfigError(f"bus {cfg.name!r}: {cfg.interface} does not support receive_own_messages")
    if not allow_outside_netns and not in_private_netns():
        raise BusConfigError(
            f"bus {cfg.name!r}: refusing {cfg.interface} outside a private network namespace "
            "(it would put frames on the LAN); run inside exo_rt.can.netns (NetnsSession / "
            "netns_argv) or pass allow_multicast_outside_netns=True deliberately"
        )


def open_bus(cfg: BusConfig, allow_multicast_outside_netns: bool = False,
             recorder: CanRecorder | None = None, event_capacity: int = 1024) -> CanPort:
    """Open ``cfg`` through python-can; errors name the bus and the interface."""
    check_multicast_allowed(cfg, allow_multicast_outside_netns)
    kw = bus_kwargs(cfg)
    if cfg.interface == "exo_mcast" and allow_multicast_outside_netns:
        kw["allow_outside_netns"] = True  # the bus refuses on its own otherwise
    try:
        bus = can.Bus(**kw)
    except Exception as exc:  # python-can raises many types; the caller needs the bus name
        raise BusConfigError(
            f"bus {cfg.name!r}: cannot open interface {cfg.interface!r} channel "
            f"{kw.get('channel')!r}: {type(exc).__name__}: {exc}") from exc
    if cfg.interface == "udp_multicast":
        size = cfg.options.get("receive_buffer_bytes", UDP_MULTICAST_RCVBUF)
        if not isinstance(size, int) or isinstance(size, bool) or size <= 0:
            bus.shutdown()
            raise BusConfigError(f"bus {cfg.name!r}: options.receive_buffer_bytes must be a "
                                 f"positive integer, got {size!r}")
        _enlarge_multicast_rcvbuf(bus, size)
    return CanPort(bus, cfg, recorder=recorder, event_capacity=event_capacity)
