"""Kernel receive filters: a CAN controller's acceptance filter for the buses that lack one.

On a real CAN bus a node's controller drops, in hardware, every id it does not listen to, and
SocketCAN never hands a socket its own frames back. python-can's ``udp_multicast`` does neither:
every process in the group receives every frame, its own included, and pays 13-18 us of Python
per frame (docs/../shared/notes/STACK.md). At 1 kHz on the two FD buses that is about 20 frames a
millisecond per process, about half of them useless to it.

``udp_multicast_filter(ids)`` builds a classic BPF socket filter that reads the CAN id out of
python-can's msgpack datagram (layout of ``can.interfaces.udp_multicast.utils.pack_message``:
a map of 11 entries whose first two are ``timestamp`` as a float64 and ``arbitration_id``) and
keeps the frame if its id is listed or it is an error frame (bus-off must still be seen). A
datagram whose layout differs is kept (fail open: the Python side classifies it as before).
"""

from __future__ import annotations

import ctypes
import socket
import struct
from typing import Iterable

__all__ = ["attach_filter", "udp_multicast_filter"]

SO_ATTACH_FILTER = 26
_UDP_HDR = 8  # a UDP socket filter sees the datagram from its UDP header on

# classic BPF opcodes (linux/filter.h)
_LD_B_ABS, _LD_H_ABS, _LD_B_IND, _LD_MEM = 0x30, 0x28, 0x50, 0x60
_LDX_IMM, _ST, _JA, _JEQ, _JGE, _RET = 0x01, 0x02, 0x05, 0x15, 0x35, 0x06

# msgpack bytes at fixed payload offsets (see module docstring)
_FIXMAP11, _FLOAT64, _UINT8, _UINT16, _TRUE = 0x8B, 0xCB, 0xCC, 0xCD, 0xC3
_OFF_MAP, _OFF_TS_TYPE, _OFF_ID = 0, 11, 35
# from the end of the id value: is_extended_id key+value (16), is_remote_frame (17), key (15)
_ERR_AFTER_ID = 16 + 17 + 15

ACCEPT, DROP = 0xFFFFFFFF, 0


def _asm(prog: list[tuple]) -> list[tuple[int, int, int, int]]:
    """Resolve labels: items are ("label", name) or (code, jt, jf, k) with jt/jf/k maybe names."""
    where: dict[str, int] = {}
    code: list[tuple] = []
    for item in prog:
        if item[0] == "label":
            where[item[1]] = len(code)
        else:
            code.append(item)
    out = []
    for pc, (op, jt, jf, k) in enumerate(code):
        rel = lambda x: where[x] - pc - 1 if isinstance(x, str) else x  # noqa: E731
        if op == _JA:
            k = rel(k)
        jt, jf = rel(jt), rel(jf)
        if not (0 <= jt < 256 and 0 <= jf < 256):
            raise ValueError(f"BPF jump out of range at {pc}")
        out.append((op, jt, jf, k))
    return out


def udp_multicast_filter(ids: Iterable[int]) -> list[tuple[int, int, int, int]]:
    """The filter program keeping standard (11-bit) ``ids`` and error frames."""
    wanted = sorted({int(i) for i in ids})
    if not wanted:
        raise ValueError("udp_multicast_filter: no ids to accept")
    if any(not 0 <= i <= 0x7FF for i in wanted):
        raise ValueError(f"udp_multicast_filter: only 11-bit ids, got {[hex(i) for i in wanted if i > 0x7FF]}")
    u = _UDP_HDR
    prog: list[tuple] = [
        (_LD_B_ABS, 0, 0, u + _OFF_MAP), (_JEQ, 0, "accept", _FIXMAP11),
        (_LD_B_ABS, 0, 0, u + _OFF_TS_TYPE), (_JEQ, 0, "accept", _FLOAT64),
        (_LD_B_ABS, 0, 0, u + _OFF_ID), (_JGE, "not_fixint", 0, 0x80),
        (_LDX_IMM, 0, 0, u + _OFF_ID + 1), (_JA, 0, 0, "check"),
        ("label", "not_fixint"), (_JEQ, 0, "not_u8", _UINT8),
        (_LD_B_ABS, 0, 0, u + _OFF_ID + 1), (_LDX_IMM, 0, 0, u + _OFF_ID + 2), (_JA, 0, 0, "check"),
        ("label", "not_u8"), (_JEQ, 0, "accept", _UINT16),  # 29-bit ids and the unknown: kept
        (_LD_H_ABS, 0, 0, u + _OFF_ID + 1), (_LDX_IMM, 0, 0, u + _OFF_ID + 3),
        ("label", "check"), (_ST, 0, 0, 0),
        (_LD_B_IND, 0, 0, _ERR_AFTER_ID), (_JEQ, "accept", 0, _TRUE),
        (_LD_MEM, 0, 0, 0),
    ]
    for i in wanted:
        prog.append((_JEQ, "accept", 0, i))
    prog += [(_RET, 0, 0, DROP), ("label", "accept"), (_RET, 0, 0, ACCEPT)]
    return _asm(prog)


def attach_filter(sock: socket.socket, program: list[tuple[int, int, int, int]]) -> None:
    """SO_ATTACH_FILTER; the kernel copies the program, so the buffer may go afterwards."""
    raw = b"".join(struct.pack("HBBI", *ins) for ins in program)
    buf = ctypes.create_string_buffer(raw, len(raw))
    fprog = struct.pack("HL", len(program), ctypes.addressof(buf))
    sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
