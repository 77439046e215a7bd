"""Frame building: each emulated node's frames from the preallocated sources, E2E-protected per
the DBC, through the node's transmit-path faults, onto the node's buses.

Frames are queued per port (``CanPort.queue``) and flushed once a step's, a SYNC answer's, a
stream tick's or the due delayed frames are built: on ``exo_mcast`` one datagram per port, on
SocketCAN and every other bus ``queue`` is the plain send.

Values are filled by index from ``sources`` (lists of Python floats: the codec wants those), so a
frame costs one ``encode_seq`` and one CRC. A node's transmit faults (``NodeTx`` flags, set by
``plant_emulator.faults.inject`` at each step) act here: silent, delay (frames queued and sent
later on the wall clock), frozen or invalid data signals, stuck or skipping counters, wrong CRC.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import can

from exo_rt.can.bus import CanPort
from exo_rt.can.codec import CodecError

from ..stats import EmulatorStats
from .drive import Drive
from .layout import NodeSpec, TxFrame

__all__ = ["NodeTx", "Transmitter", "carries"]


def _invalid_raw(sig: Any) -> int:
    """The raw "invalid" pattern of a data signal: a float's quiet NaN, an integer's most
    negative value (outside the DBC range: integer signals cannot carry a NaN)."""
    if sig.is_float:
        return 0x7FC00000 if sig.length == 32 else 0x7FF8000000000000
    return 1 << (sig.length - 1)


def carries(bus_attr: str | None, port_bus: str | None) -> bool:
    """A frame of DBC Bus ``bus_attr`` goes on a port that carries ``port_bus`` (None: all)."""
    return port_bus is None or bus_attr in (None, "", "both") or bus_attr == port_bus


@dataclass
class NodeTx:
    """A node at run time: its spec, its ports per frame, the fault flags of this step."""

    spec: NodeSpec
    ports: list[list[CanPort]]
    msgs: list[can.Message]
    silent: bool = False
    delay: float = 0.0
    counter_stuck: bool = False
    counter_skip: int = 0
    crc_xor: int = 0
    sensor_stuck: bool = False
    sensor_nan: bool = False
    nan_fields: list[list[tuple[Any, int]]] = field(default_factory=list)

    def clear(self) -> None:
        self.silent = self.counter_stuck = self.sensor_stuck = self.sensor_nan = False
        self.delay, self.counter_skip, self.crc_xor = 0.0, 0, 0


class Transmitter:
    """Every node's frames: built from ``sources``, sent due per step, on the stream timer, or late."""

    def __init__(self, specs: Sequence[NodeSpec], ports: Sequence[CanPort], port_bus: Sequence[str | None],
                 sources: Mapping[str, list[float]], drive_of_node: Mapping[str, Drive],
                 stats: EmulatorStats, stream: bool, clock: Callable[[], float] = time.monotonic) -> None:
        self.ports = list(ports)
        self._port_bus = list(port_bus)
        self._src = sources
        self._drive_of_node = drive_of_node
        self._stats = stats
        self._stream = stream
        self._clock = clock
        self.nodes: list[NodeTx] = [self._node(spec) for spec in specs]
        self.by_name = {nt.spec.name: nt for nt in self.nodes}
        self._sensor_frames = [(nt, i) for nt in self.nodes if nt.spec.kind != "drive"
                               for i in range(len(nt.spec.frames))]
        # the nodes on their own rate (ODrive): they never answer SYNC
        self._periodic = [nt for nt in self.nodes if nt.spec.trigger == "periodic"]
        self._delayed: list[tuple[float, int, CanPort, can.Message]] = []
        self._seq = 0
        # free mode: each port's frames that answer a SYNC on that port (stream mode: drives only)
        self._answers: list[list[tuple[NodeTx, int, TxFrame, tuple[CanPort]]]] = [[] for _ in self.ports]
        for nt in self.nodes:
            if (stream and nt.spec.kind != "drive") or nt.spec.trigger != "sync":
                continue
            for i, fr in enumerate(nt.spec.frames):
                for pi, port in enumerate(self.ports):
                    if any(p is port for p in nt.ports[i]):
                        self._answers[pi].append((nt, i, fr, (port,)))

    def _node(self, spec: NodeSpec) -> NodeTx:
        ports, msgs, nan_fields = [], [], []
        for fr in spec.frames:
            ports.append([p for p, b in zip(self.ports, self._port_bus) if carries(fr.bus_attr, b)])
            fd = fr.codec.is_fd
            msgs.append(can.Message(arbitration_id=fr.frame_id, is_extended_id=fr.frame_id > 0x7FF, is_fd=fd,
                                    bitrate_switch=fd, data=bytearray(fr.codec.length)))
            nan_fields.append([(fr.codec.raw_field(fr.codec.names[i]), _invalid_raw(fr.codec.signals[i]))
                               for i in fr.data_idx
                               if fr.codec.signals[i].signed or fr.codec.signals[i].is_float])
            # bind the fill plan to the source lists once: no dict lookups per frame
            fr.bound = [(i, self._src[s], e, i in fr.data_idx, sc, off) for i, s, e, sc, off in fr.fill]
        return NodeTx(spec, ports, msgs, nan_fields=nan_fields)

    def clear_faults(self) -> None:
        for nt in self.nodes:
            nt.clear()

    # ---- what is due ----------------------------------------------------------------------
    def send_due(self, k: int, periodic_only: bool = False, since: int | None = None) -> None:
        """Step ``k``'s frames: every frame whose period divides ``k`` (stream mode: no sensor
        frames; ``periodic_only``: only the nodes on their own rate, the others answer SYNC).
        ``since``: the step whose frames went out last (default ``k - 1``): a frame whose period
        divides any step after it is due (free mode's catch-up steps send nothing themselves)."""
        stream = self._stream
        last = k - 1 if since is None else since
        for nt in self._periodic if periodic_only else self.nodes:
            sensor = nt.spec.kind != "drive"
            for i, fr in enumerate(nt.spec.frames):
                if k // fr.every == last // fr.every:
                    continue
                if stream and sensor:
                    continue  # stream mode: sent by the stream timer
                self.send_frame(nt, i, fr, k)
        self.flush()

    def send_answer(self, port: int, n: int) -> None:
        """Free mode: the frames answering the ``n``-th SYNC (from 1) received on port ``port``,
        on that port, with the newest sample (a frame of period ``every`` answers every
        ``every``-th SYNC)."""
        for nt, i, fr, ports in self._answers[port]:
            if not n % fr.every:
                self.send_frame(nt, i, fr, n, ports)
        self.ports[port].flush()

    def send_stream(self, k: int) -> None:
        """Stream mode: every sensor frame once, with the latest sample."""
        for nt, i in self._sensor_frames:
            self.send_frame(nt, i, nt.spec.frames[i], k)
        self.flush()

    # ---- one frame ------------------------------------------------------------------------
    def send_frame(self, nt: NodeTx, i: int, fr: TxFrame, k: int, ports: Sequence[CanPort] | None = None) -> None:
        """Frame ``i`` of node ``nt`` (``k``: steps or SYNCs, picks the diagnostic page) on its
        ports, or on ``ports``."""
        st = self._stats
        if nt.silent:
            st.frames_suppressed += 1
            return
        vals = fr.values
        if fr.diag:
            self._fill_diag(nt, fr, k)
        elif fr.identity and not nt.sensor_stuck:
            for idx, src, e, _, _, _ in fr.bound:
                vals[idx] = src[e]
        else:
            stuck = nt.sensor_stuck
            for idx, src, e, is_data, sc, off in fr.bound:
                if not (stuck and is_data):
                    vals[idx] = (src[e] - off) / sc
        try:
            payload = fr.codec.encode_seq(vals)
        except (CodecError, ValueError, TypeError):
            st.encode_errors += 1
            return
        if nt.sensor_nan and nt.nan_fields[i]:
            buf = bytearray(payload)
            for rf, raw in nt.nan_fields[i]:
                rf.set(buf, raw)
            payload = bytes(buf)
        p = fr.protector
        if p is not None:
            if nt.counter_skip:
                p.counter = (p.counter + nt.counter_skip) & p.profile.counter.mask
            payload = p.protect(payload)
            if nt.counter_stuck:
                p.counter = (p.counter - 1) & p.profile.counter.mask
            if nt.crc_xor:
                buf = bytearray(payload)
                rf = p.profile.crc
                rf.set(buf, rf.get(buf) ^ nt.crc_xor)
                payload = bytes(buf)
        msg = nt.msgs[i]
        msg.data = bytearray(payload)
        if ports is None:
            ports = nt.ports[i]
        if nt.delay > 0.0:
            due = self._clock() + nt.delay
            for port in ports:
                self._seq += 1
                copy = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id, is_fd=msg.is_fd,
                                   bitrate_switch=msg.bitrate_switch, data=bytes(payload))
                heapq.heappush(self._delayed, (due, self._seq, port, copy))
                st.frames_delayed += 1
            return
        for port in ports:
            if port.queue(msg):
                st.frames_sent += 1

    def flush(self) -> None:
        """Send what the ports queued (see the module docstring)."""
        for port in self.ports:
            port.flush()

    def _fill_diag(self, nt: NodeTx, fr: TxFrame, k: int) -> None:
        c = fr.codec
        page = fr.mux_pages[(k // fr.every) % len(fr.mux_pages)] if fr.mux_pages else 0
        d = self._drive_of_node.get(nt.spec.name)
        v = fr.values
        for s in c.signals:
            if s.mux_signal is None:
                v[s.index] = page
            elif s.name == "Temperature":
                v[s.index] = 40.0
            elif s.name == "SupplyVoltage":
                v[s.index] = 48.0
            elif s.name == "RxCrcErrors":
                v[s.index] = min(d.rx_crc_errors if d else 0, 65535)
            elif s.name == "RxCounterErrors":
                v[s.index] = min(d.rx_counter_errors if d else 0, 65535)
            else:
                v[s.index] = max(0.0, s.lo)

    # ---- delayed frames -------------------------------------------------------------------
    def next_delayed(self) -> float | None:
        """When the earliest delayed frame is due (monotonic s), or None."""
        return self._delayed[0][0] if self._delayed else None

    def release_delayed(self, now: float) -> None:
        dq = self._delayed
        while dq and dq[0][0] <= now:
            _, _, port, msg = heapq.heappop(dq)
            if port.queue(msg):
                self._stats.frames_sent += 1
        self.flush()
