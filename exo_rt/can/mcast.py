"""``exo_mcast``: a python-can interface carrying CAN and CAN FD frames between processes on one
machine as Cannelloni datagrams on a loopback multicast group, inside a private network namespace.

Why: python-can's ``udp_multicast`` sends one msgpack datagram per frame and every process of the
group reads back its own frames; on the 2-core bench that cost 17-30 us of Python per frame and
per process (benchmarks/bench_transport.py). This interface keeps the python-can API (chosen by
``interface = "exo_mcast"`` in a ``[[bus]]`` table, registered under python-can's
``can.interface`` entry points, so the daemon runs the code it runs on SocketCAN) and adds:

* **Several frames per datagram.** ``stage(msg)`` appends a frame, ``flush()`` sends everything
  staged as one datagram (``exo_rt.can.bus.CanPort.queue`` / ``flush``; on SocketCAN each frame
  stays one write and flush does nothing). ``send(msg)`` is one frame, one datagram.
* **Cannelloni's UDP framing**, version 2 (published format, mguentner/cannelloni
  ``doc/udp_format.md``): a 5-byte header ``version (2) | op_code (0 = DATA) | seq_no (u8) |
  count (u16)``, then per frame ``can_id (u32, <linux/can.h> flags: EFF 1<<31, RTR 1<<30, ERR
  1<<29) | len (u8, | 0x80 for CAN FD) | flags (u8, CAN FD only: BRS 0x01, ESI 0x02) | data``, all
  big-endian. ``seq_no`` counts the datagrams of one sender: receivers count the gaps
  (``stats.datagrams_lost``), which is the loss accounting of the transport itself.
* **The sender is the datagram's UDP source port.** Each bus sends from its own socket bound to
  an ephemeral port of 127.0.0.1, and its receive socket carries a classic BPF filter that drops
  datagrams from that port in the kernel: a process never reads its own frames, as on SocketCAN.
  Sequence numbers are tracked per source address and port.
* **Cheap receive.** ``recv_batch(timeout)`` takes every queued datagram (``recvmsg_into`` into one
  preallocated buffer, kernel receive timestamps) and returns their frames as ``can.Message``
  objects built without python-can's per-argument checks; ``accept_ids(ids)`` drops other ids
  while decoding (error frames always pass). ``recv()`` hands them out one by one; frames of a
  datagram not yet handed out do not make the socket readable, so after a ``select`` read until
  ``recv(0)`` returns None (what ``CanPort.drain`` does).
* ``receive=False`` opens a send-only bus: no socket joins the group, so the senders' kernel does
  not copy every datagram to a process that reads nothing (the panel heartbeat).
* ``spool`` mode for a recorder (the bench's CAN tap): ``recv_datagrams`` returns the raw
  datagrams with their timestamps and source; ``decode_datagram`` turns them into messages later.

Refusal: multicast would leave the machine from the root namespace (joining a group sends
membership reports), so the bus refuses to open outside a private namespace made by
``exo_rt.can.netns`` unless ``allow_outside_netns=True`` is passed deliberately (a test of the
refusal's bypass only). Datagrams are sent with TTL 0 through 127.0.0.1 (never routed).
"""

from __future__ import annotations

import collections
import ctypes
import select
import socket
import struct
import time
from typing import Any, Iterable, Sequence

import can
from can import BusABC, Message
from can.typechecking import CanFilters

from exo_rt.can.netns import MULTICAST_GROUP_V4, in_private_netns

__all__ = ["INTERFACE", "McastBus", "McastStats", "decode_datagram", "encode_datagram"]

INTERFACE = "exo_mcast"
DEFAULT_PORT = 43113
VERSION = 2
OP_DATA = 0
HEADER = struct.Struct(">BBBH")
CANFD_FRAME = 0x80  # in len: a CAN FD frame, a flags byte follows
CANFD_BRS, CANFD_ESI = 0x01, 0x02
CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
CAN_EFF_MASK, CAN_SFF_MASK = 0x1FFFFFFF, 0x7FF
_FD_HDR = struct.Struct(">IBB")
_CL_HDR = struct.Struct(">IB")
_ID_LEN = struct.Struct(">IB")
_TS = struct.Struct("@ll")
SO_TIMESTAMPNS = 35
SO_ATTACH_FILTER = 26
SO_RCVBUFFORCE = 33
DEFAULT_RCVBUF = 4 * 1024 * 1024
MAX_DATAGRAM = 65507  # UDP payload over IPv4
DEFAULT_MAX_PAYLOAD = 1472  # an Ethernet frame's UDP payload, as a Cannelloni gateway would use
_ANC = socket.CMSG_SPACE(_TS.size)
_new = object.__new__


class McastError(can.CanInitializationError):
    """The bus cannot be opened as asked (the message says why)."""


class McastStats:
    """Receive accounting of one bus (read by ``CanPort`` into ``PortStats``)."""

    __slots__ = ("datagrams_sent", "datagrams_received", "datagrams_lost", "datagrams_bad",
                 "frames_bad", "frames_filtered", "senders")

    def __init__(self) -> None:
        self.datagrams_sent = 0
        self.datagrams_received = 0
        self.datagrams_lost = 0  # sequence gaps, summed over senders
        self.datagrams_bad = 0  # not Cannelloni v2 DATA, or truncated
        self.frames_bad = 0  # a frame whose length field does not fit (rest of the datagram dropped)
        self.frames_filtered = 0  # ids not accepted (accept_ids)
        self.senders: dict[tuple[str, int], int] = {}  # source -> last seq_no

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.__slots__ if k != "senders"} | {
            "senders": len(self.senders)}


class _RxMessage(Message):
    """A received ``can.Message`` set up without python-can's per-field checks (the frame was
    parsed here): about half the cost of ``Message(..., check=False)``."""

    __slots__ = ()

    def __init__(self, ts: float, ident: tuple[int, bool, bool, bool], data: bytes, fd: bool,
                 flags: int) -> None:  # noqa: D107 - the fields are Message's
        self.timestamp = ts
        self.arbitration_id, self.is_extended_id, self.is_remote_frame, self.is_error_frame = ident
        self.channel = None
        self.data = data
        self.dlc = len(data)
        self.is_fd = fd
        self.is_rx = True
        self.bitrate_switch = flags & CANFD_BRS != 0
        self.error_state_indicator = flags & CANFD_ESI != 0


_IDENT: dict[int, tuple[int, bool, bool, bool]] = {}


def _ident(cid: int) -> tuple[int, bool, bool, bool]:
    """(arbitration_id, is_extended_id, is_remote_frame, is_error_frame) of a can_id (cached)."""
    got = _IDENT.get(cid)
    if got is None:
        err = bool(cid & CAN_ERR_FLAG)
        ext = bool(cid & CAN_EFF_FLAG)
        got = (cid & (CAN_EFF_MASK if ext or err else CAN_SFF_MASK), ext, bool(cid & CAN_RTR_FLAG), err)
        if len(_IDENT) < 65536:
            _IDENT[cid] = got
    return got


def _message(ts: float, cid: int, data: bytes, fd: bool, flags: int) -> Message:
    return _RxMessage(ts, _ident(cid), data, fd, flags)


def can_id_of(msg: Message) -> int:
    """The <linux/can.h> can_id of a python-can message (id plus EFF/RTR/ERR flags)."""
    cid = msg.arbitration_id
    if msg.is_extended_id:
        cid |= CAN_EFF_FLAG
    if msg.is_remote_frame:
        cid |= CAN_RTR_FLAG
    if msg.is_error_frame:
        cid |= CAN_ERR_FLAG
    return cid


def _append(buf: bytearray, msg: Message) -> None:
    data = msg.data
    n = len(data)
    if msg.is_fd:
        if n > 64:
            raise can.CanOperationError(f"id 0x{msg.arbitration_id:X}: {n} data bytes, CAN FD carries 64")
        fl = (CANFD_BRS if msg.bitrate_switch else 0) | (CANFD_ESI if msg.error_state_indicator else 0)
        buf += _FD_HDR.pack(can_id_of(msg), n | CANFD_FRAME, fl)
    else:
        if n > 8:
            raise can.CanOperationError(f"id 0x{msg.arbitration_id:X}: {n} data bytes on a classic frame")
        buf += _CL_HDR.pack(can_id_of(msg), n)
    buf += data


def frame_header(msg: Message) -> bytes:
    """The record header of ``msg`` in a datagram (its data follows), as ``stage`` writes it."""
    buf = bytearray()
    _append(buf, msg)
    return bytes(buf[:len(buf) - len(msg.data)])


def encode_datagram(msgs: Iterable[Message], seq: int = 0) -> bytes:
    """One Cannelloni v2 DATA datagram holding ``msgs`` (tests, tools)."""
    buf = bytearray(HEADER.size)
    count = 0
    for m in msgs:
        _append(buf, m)
        count += 1
    HEADER.pack_into(buf, 0, VERSION, OP_DATA, seq & 0xFF, count)
    return bytes(buf)


def decode_datagram(buf: bytes, ts: float, accept: frozenset[int] | None = None,
                    stats: McastStats | None = None) -> list[Message]:
    """The frames of one Cannelloni v2 DATA datagram (``bytes``: each frame's data is a slice of
    it). ``accept``: ids to keep (error frames always kept). A malformed frame ends the datagram
    (counted in ``stats.frames_bad``); a datagram that is not v2 DATA gives []."""
    out: list[Message] = []
    n = len(buf)
    if n < HEADER.size or buf[0] != VERSION or buf[1] != OP_DATA:
        if stats is not None:
            stats.datagrams_bad += 1
        return out
    count = (buf[3] << 8) | buf[4]
    pos = HEADER.size
    unpack = _ID_LEN.unpack_from
    ident = _IDENT.get
    append = out.append
    for _ in range(count):
        if pos + 5 > n:
            if stats is not None:
                stats.frames_bad += 1
            break
        cid, ln = unpack(buf, pos)
        pos += 5
        if ln & CANFD_FRAME:
            fd = True
            ln &= 0x7F
            flags = buf[pos] if pos < n else 0
            pos += 1
            bad = ln > 64
        else:
            fd, flags = False, 0
            bad = ln > 8
        end = pos + ln
        if bad or end > n:
            if stats is not None:
                stats.frames_bad += 1
            break
        if accept is not None and not cid & CAN_ERR_FLAG and (cid & CAN_EFF_MASK) not in accept:
            pos = end
            if stats is not None:
                stats.frames_filtered += 1
            continue
        append(_RxMessage(ts, ident(cid) or _ident(cid), buf[pos:end], fd, flags))
        pos = end
    return out


def own_port_filter(port: int) -> bytes:
    """sock_fprog data of a classic BPF program dropping datagrams whose UDP source port is
    ``port`` (a UDP socket's filter sees the datagram from its UDP header on)."""
    prog = [(0x28, 0, 0, 0),          # ldh [0]: UDP source port
            (0x15, 0, 1, port),       # jeq #port ? next : accept
            (0x06, 0, 0, 0),          # ret 0: drop
            (0x06, 0, 0, 0xFFFFFFFF)]  # ret all: accept
    return b"".join(struct.pack("HBBI", *ins) for ins in prog)


def _attach(sock: socket.socket, raw: bytes) -> None:
    n = len(raw) // 8
    buf = ctypes.create_string_buffer(raw, len(raw))
    sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, struct.pack("HL", n, ctypes.addressof(buf)))


class McastBus(BusABC):
    """See the module docstring. Keyword arguments (``[bus.options]`` in a config):

    ``port`` (UDP port of the group, default 43113), ``receive`` (join and read, default true),
    ``receive_buffer_bytes`` (SO_RCVBUF, default 4 MiB), ``max_payload`` (bytes per datagram
    before ``stage`` starts a new one, default 1472), ``allow_outside_netns`` (default false).
    """

    supports_batching = True  # CanPort: queue() stages, flush() sends one datagram

    def __init__(self, channel: Any = MULTICAST_GROUP_V4, port: int = DEFAULT_PORT, fd: bool = True,
                 receive: bool = True, receive_buffer_bytes: int = DEFAULT_RCVBUF,
                 max_payload: int = DEFAULT_MAX_PAYLOAD, allow_outside_netns: bool = False,
                 can_filters: CanFilters | None = None, **kwargs: Any) -> None:
        group = MULTICAST_GROUP_V4 if channel is None else str(channel)
        if kwargs.pop("receive_own_messages", False):
            raise McastError("exo_mcast: receive_own_messages is not supported (a process never "
                             "reads its own frames, as on SocketCAN)")
        if not allow_outside_netns and not in_private_netns():
            raise McastError(
                f"exo_mcast {group}:{port}: refusing to open a multicast group outside a private "
                "network namespace (it would reach the LAN); run inside exo_rt.can.netns")
        try:
            packed = socket.inet_aton(group)
        except OSError:
            raise McastError(f"exo_mcast: channel {group!r} is not an IPv4 address") from None
        if not 224 <= packed[0] <= 239:
            raise McastError(f"exo_mcast: channel {group} is not an IPv4 multicast group (224.0.0.0/4)")
        if not isinstance(port, int) or not 0 < port < 65536:
            raise McastError(f"exo_mcast: port must be 1..65535, got {port!r}")
        if not isinstance(max_payload, int) or not HEADER.size + 74 <= max_payload <= MAX_DATAGRAM:
            raise McastError(f"exo_mcast: max_payload must be {HEADER.size + 74}..{MAX_DATAGRAM}, got {max_payload!r}")
        self.channel_info = f"exo_mcast {group}:{port}"
        self._group, self._port, self._fd_ok = group, port, bool(fd)
        self.stats = McastStats()
        self._max_payload = max_payload
        self._accept: frozenset[int] | None = None
        self._pending: collections.deque[Message] = collections.deque()
        self._stage = bytearray(HEADER.size)
        self._staged = 0
        self._seq = 0
        self._anc: list[tuple[int, int, bytes]] = []  # recv_into: the last datagram's ancillary data
        self._rx: socket.socket | None = None
        self._tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
            self._tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            self._tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
            self._tx.bind(("127.0.0.1", 0))
            self._tx.connect((group, port))
            self.source = self._tx.getsockname()
            if receive:
                self._rx = self._open_rx(receive_buffer_bytes)
        except OSError as exc:
            self._close_sockets()
            raise McastError(f"exo_mcast {group}:{port}: cannot open: {exc}") from exc
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        super().__init__(channel=group, can_filters=can_filters, **kwargs)

    def _open_rx(self, rcvbuf: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            try:
                s.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, rcvbuf)  # root: past rmem_max
            except OSError:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            # the filter first, then the group: none of our own datagrams is ever queued
            _attach(s, own_port_filter(self.source[1]))
            s.bind((self._group, self._port))  # the group's address: no other group's traffic
            mreq = socket.inet_aton(self._group) + socket.inet_aton("127.0.0.1")
            s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        except OSError:
            s.close()
            raise
        return s

    def _close_sockets(self) -> None:
        for s in (self._rx, self._tx):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass

    # ---- send ---------------------------------------------------------------------------------
    def _check_fd(self, msg: Message) -> None:
        if msg.is_fd and not self._fd_ok:
            raise can.CanOperationError("cannot send a CAN FD frame on a bus opened with fd=False")

    def send(self, msg: Message, timeout: float | None = None) -> None:
        """One frame, one datagram (frames already staged go first, in their own datagram)."""
        self._check_fd(msg)
        if self._staged:
            self.flush()
        self._append(msg)
        self.flush()

    def _append(self, msg: Message) -> None:
        st = self._stage
        before = len(st)
        try:
            _append(st, msg)
        except BaseException:
            del st[before:]
            raise
        self._staged += 1

    def stage(self, msg: Message) -> int:
        """Append ``msg`` to the datagram being built; a full datagram is sent first (returns
        the number of frames that sent, usually 0)."""
        self._check_fd(msg)
        flushed = 0
        if self._staged and self._max_payload - len(self._stage) < 6 + len(msg.data):
            flushed = self.flush()
        self._append(msg)
        return flushed

    @property
    def staged(self) -> int:
        return self._staged

    def fits(self, n: int) -> bool:
        """Whether a frame of ``n`` data bytes goes into the datagram being built (``stage``
        would not send it first)."""
        return not self._staged or self._max_payload - len(self._stage) >= 6 + n

    def stage_record(self, head: bytes, data: bytes) -> None:
        """``stage`` for a frame whose record header (``frame_header``: id, length, flags) was
        built once; the caller checked ``fits(len(data))`` and that ``len(data)`` is the header's."""
        st = self._stage
        st += head
        st += data
        self._staged += 1

    def flush(self) -> int:
        """Send everything staged as one datagram; returns the number of frames sent. On a
        socket error the staged frames are dropped and ``can.CanOperationError`` raised."""
        n = self._staged
        if not n:
            return 0
        st = self._stage
        HEADER.pack_into(st, 0, VERSION, OP_DATA, self._seq, n)
        self._seq = (self._seq + 1) & 0xFF
        self._staged = 0
        try:
            self._tx.send(st)
        except OSError as exc:
            raise can.CanOperationError(f"exo_mcast: send of {n} frame(s) failed: {exc}",
                                        error_code=exc.errno) from exc
        finally:
            del st[HEADER.size:]
        self.stats.datagrams_sent += 1
        return n

    def send_records(self, buf: Any, n_bytes: int, n_frames: int) -> int:
        """Send ``buf[:n_bytes]`` as one datagram: ``n_frames`` frame records (``frame_header`` +
        data, as ``stage`` writes them) after 5 bytes that this fills with the header (sequence
        number as ``flush``); nothing may be staged. ``buf`` is a writable buffer the caller
        built (the daemon's compiled transmit path); returns ``n_frames``, raises as ``flush``."""
        HEADER.pack_into(buf, 0, VERSION, OP_DATA, self._seq, n_frames)
        self._seq = (self._seq + 1) & 0xFF
        try:
            self._tx.send(buf[:n_bytes])
        except OSError as exc:
            raise can.CanOperationError(f"exo_mcast: send of {n_frames} frame(s) failed: {exc}",
                                        error_code=exc.errno) from exc
        self.stats.datagrams_sent += 1
        return n_frames

    def discard_staged(self) -> int:
        n = self._staged
        self._staged = 0
        del self._stage[HEADER.size:]
        return n

    # ---- receive ------------------------------------------------------------------------------
    @property
    def accepted(self) -> frozenset[int] | None:
        """The ids ``accept_ids`` keeps (None: all)."""
        return self._accept

    @property
    def held(self) -> int:
        """Frames already taken from the socket and not yet handed out (``recv``)."""
        return len(self._pending)

    @property
    def fd_ok(self) -> bool:
        """Whether the bus was opened for CAN FD (FD frames received otherwise are dropped)."""
        return self._fd_ok

    def accept_ids(self, ids: Iterable[int] | None) -> None:
        """Keep only these ids (None: all); applied while decoding, error frames always pass."""
        self._accept = None if ids is None else frozenset(int(i) for i in ids)

    def _wait(self, timeout: float | None) -> bool:
        if self._rx is None:
            if timeout is None:
                raise can.CanOperationError("exo_mcast: this bus was opened with receive=False")
            time.sleep(max(timeout, 0.0))
            return False
        if timeout is not None and timeout <= 0:
            return True
        try:
            r, _, _ = select.select((self._rx,), (), (), timeout)
        except (OSError, ValueError) as exc:
            raise can.CanOperationError(f"exo_mcast: wait failed: {exc}") from exc
        return bool(r)

    def _read_one(self) -> tuple[bytes, float, Any] | None:
        """(datagram, kernel timestamp, source) of the next queued datagram, None if none."""
        assert self._rx is not None
        try:
            data, anc, _flags, src = self._rx.recvmsg(MAX_DATAGRAM, _ANC, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError as exc:
            raise can.CanOperationError(f"exo_mcast: receive failed: {exc}") from exc
        ts = 0.0
        if anc:
            level, kind, raw = anc[0]
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= _TS.size:
                sec, ns = _TS.unpack_from(raw)
                ts = sec + ns * 1e-9
        return data, ts or time.time(), src

    def recv_into(self, bufs: list[bytearray]) -> int:
        """The next queued datagram into ``bufs[0]`` (``recvmsg_into``: nothing allocated for its
        bytes; at least MAX_DATAGRAM long), accounted as ``recv_datagrams`` accounts it (sequence
        per sender; not Cannelloni v2 DATA: counted bad). Returns its length, -1 if none is
        queued, -2 for a datagram counted bad (its bytes are in ``bufs[0]`` all the same);
        ``last_timestamp()`` is its kernel receive time. Raises ``can.CanOperationError`` on a
        socket error."""
        try:
            n, anc, _flags, src = self._rx.recvmsg_into(bufs, _ANC, socket.MSG_DONTWAIT)  # type: ignore[union-attr]
        except (BlockingIOError, InterruptedError):
            return -1
        except (OSError, AttributeError) as exc:
            raise can.CanOperationError(f"exo_mcast: receive failed: {exc}") from exc
        self._anc = anc
        b = bufs[0]
        if n >= HEADER.size and b[0] == VERSION and b[1] == OP_DATA:
            self._account(b[2], src)
            return n
        self.stats.datagrams_bad += 1
        return -2

    def last_timestamp(self) -> float:
        """The kernel receive time of the datagram ``recv_into`` returned last (now if none)."""
        for level, kind, raw in self._anc:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= _TS.size:
                sec, ns = _TS.unpack_from(raw)
                return sec + ns * 1e-9 or time.time()
        return time.time()

    def _account(self, seq: int, src: Any) -> None:
        st = self.stats
        st.datagrams_received += 1
        last = st.senders.get(src)
        if last is not None:
            st.datagrams_lost += (seq - last - 1) & 0xFF
        st.senders[src] = seq

    def recv_batch(self, timeout: float | None = 0.0, max_datagrams: int = 1024) -> list[Message]:
        """Every frame already handed in plus every queued datagram (waits up to ``timeout``
        for the first if none is queued); [] if nothing came."""
        out: list[Message] = []
        if self._pending:
            out.extend(self._pending)
            self._pending.clear()
            timeout = 0.0
        if self._rx is None:
            return out
        if not out and not self._wait(timeout):
            return out
        stats, accept = self.stats, self._accept
        for _ in range(max_datagrams):
            got = self._read_one()
            if got is None:
                break
            data, ts, src = got
            if len(data) >= HEADER.size and data[0] == VERSION and data[1] == OP_DATA:
                self._account(data[2], src)
            frames = decode_datagram(data, ts, accept, stats)
            if not self._fd_ok:
                frames = [m for m in frames if not m.is_fd]
            out.extend(frames)
        if self._filters is not None:
            out = [m for m in out if self._matches_filters(m)]
        return out

    def recv_datagrams(self, timeout: float | None = 0.0,
                       max_datagrams: int = 1024) -> list[tuple[bytes, float]]:
        """Raw queued datagrams with their kernel timestamps (a recorder decodes them later);
        sequence numbers are accounted as in ``recv_batch``."""
        out: list[tuple[bytes, float]] = []
        if self._rx is None or not self._wait(timeout):
            return out
        for _ in range(max_datagrams):
            got = self._read_one()
            if got is None:
                break
            data, ts, src = got
            if len(data) >= HEADER.size and data[0] == VERSION and data[1] == OP_DATA:
                self._account(data[2], src)
            else:
                self.stats.datagrams_bad += 1
            out.append((data, ts))
        return out

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if not self._pending:
            deadline = None if timeout is None else time.monotonic() + timeout
            while True:
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                batch = self.recv_batch(left)
                if batch:
                    self._pending.extend(batch)
                    break
                if deadline is not None and time.monotonic() >= deadline:
                    return None, True
        return self._pending.popleft(), True

    def fileno(self) -> int:
        return -1 if self._rx is None else self._rx.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._close_sockets()

    @staticmethod
    def _detect_available_configs() -> Sequence[dict[str, Any]]:
        return []  # never offered by autodetection: it must be chosen (inside a namespace)
