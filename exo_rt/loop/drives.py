"""Drive protocols on the daemon side: how a cycle's command becomes frames, and how a drive's
feedback says "fault". The signal map names each joint's ``profile`` and the frames of its roles
(docs/daemon.md, "Drive profiles"):

``exo_rt`` (the project's own drives, the exo7 reference bus): one command frame per cycle with
  ``drive_mode`` (Mode: off / force / hold / safe_stop), ``drive_enable`` (Enable) and ``command``
  (Setpoint), E2E protected, and a feedback frame per SYNC with ``drive_status`` and
  ``drive_fault``. A fault reset is Mode = off with Enable = 1 (no spare bit on classic CAN).
  Faulted: Status equals the Status table's "fault" entry (4 on the reference bus).

``odrive_cansimple`` (ODrive's CAN Simple protocol as ODrive publishes it, firmware 0.5.6):
  ``command`` is Set_Input_Torque (Nm) every cycle (0 while disabled); ``drive_request`` is
  Set_Axis_State: CLOSED_LOOP_CONTROL on enable, IDLE on disable and reset, sent when the wanted
  state changes and again every ``REQUEST_RESEND_MS`` while the Heartbeat's Axis_State differs;
  ``drive_reset`` is Clear_Errors (a frame without data), sent every cycle of a reset. Feedback
  comes at the drive's own rate, without SYNC, counter or CRC: Heartbeat (Axis_Error, Axis_State)
  and Get_Encoder_Estimates (turns, turns/s: the map's scale 2 pi makes them rad, rad/s).
  Faulted: Axis_Error != 0 (a drive that drops out of closed loop sets it, its watchdog too).

Each profile object drives every joint of its kind in one call per cycle (``encode``), appending
the frames due to the per-port output lists that the hardware then flushes, one port at a time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Sequence

import can
import numpy as np

from exo_rt.can.codec import Codec
from exo_rt.can.e2e import E2EProfile, E2EProtector

__all__ = ["DRIVE_ROLES", "ExoRtDrives", "OdriveDrives", "PROFILE_FEEDBACK", "TxFrame", "fault_status_code",
           "wire_seconds"]

# the roles each profile needs, per joint: command side, feedback side
DRIVE_ROLES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "exo_rt": (("command", "drive_mode", "drive_enable"), ("position", "velocity", "drive_status", "drive_fault")),
    "odrive_cansimple": (("command", "drive_request", "drive_reset"),
                         ("position", "velocity", "drive_status", "drive_fault")),
}
PROFILE_FEEDBACK = {p: fb for p, (_, fb) in DRIVE_ROLES.items()}

# ODrive's published numbers (odrive-cansimple 0.5.6: AxisState), used when the DBC has no table
ODRIVE_IDLE, ODRIVE_CLOSED_LOOP = 1, 8
REQUEST_RESEND_MS = 100.0
EXO_MODES = {"off": 0, "force_torque": 1, "hold": 2, "safe_stop": 3}  # the reference DBC's Mode table
EXO_STATUS_FAULT = 4


def wire_seconds(codec: Codec, bus: Any) -> float:
    """Worst-case seconds one frame of ``codec`` takes on ``bus`` (exo_rt.can.busload)."""
    from exo_rt.can.busload import FrameSpec, frame_bits_and_time

    fd = bool(codec.is_fd) and bool(bus.fd)
    spec = FrameSpec(codec.name, codec.frame_id, codec.length, codec.is_extended, fd,
                     fd and bus.data_bitrate is not None, 0.0)
    return frame_bits_and_time(spec, bus.bitrate, bus.data_bitrate)[1]


class TxFrame:
    """One frame the daemon sends: codec, E2E protector (or none), prebuilt python-can Message,
    value list, its port and the port's wire-time accumulator."""

    __slots__ = ("codec", "prot", "msg", "vals", "port", "pi", "wire", "acc", "empty")

    def __init__(self, codec: Codec, port: Any, pi: int, acc: list[float], e2e: bool,
                 frame_id: int | None = None) -> None:
        self.codec = codec
        fid = codec.frame_id if frame_id is None else frame_id
        self.prot = E2EProtector(E2EProfile.from_codec(codec, frame_id=fid)) if e2e else None
        self.msg = can.Message(arbitration_id=fid, is_extended_id=codec.is_extended,
                               data=bytearray(codec.length), is_fd=codec.is_fd,
                               bitrate_switch=codec.is_fd)
        self.vals: list[float] = [0.0] * len(codec.names)
        self.port, self.pi, self.acc = port, pi, acc
        self.wire = wire_seconds(codec, port.config)
        self.empty = len(codec.names) == 0

    def queue(self) -> bool:
        """Encode (counter and CRC included) and hand the frame to its port for this cycle's
        flush (``CanPort.queue``: sent at once on a transport without batching)."""
        if not self.empty:
            payload = self.codec.encode_seq(self.vals)
            self.msg.data = self.prot.protect(payload) if self.prot is not None else payload
        self.msg.timestamp = time.time()
        if self.port.queue(self.msg):
            self.acc[self.pi] += self.wire
            return True
        return False


def _choice(ref: Any, name: str, default: int) -> int:
    """The value of a named entry of the signal's value table (DBC VAL_), else ``default``."""
    sig = ref.message.get_signal_by_name(ref.signal) if ref.signal else None
    for value, label in ((sig.choices or {}) if sig is not None else {}).items():
        if str(label).lower() == name.lower():
            return int(value)
    return default


def fault_status_code(profile: str, status_ref: Any) -> int:
    """The drive_status value that means "fault" (exo_rt), -1 where Status does not say it."""
    return _choice(status_ref, "fault", EXO_STATUS_FAULT) if profile == "exo_rt" else -1


@dataclass
class _Joint:
    index: int
    frames: tuple[TxFrame, ...]


class ExoRtDrives:
    """Every ``exo_rt`` joint: Mode, Enable, Setpoint in one E2E-protected frame per cycle."""

    def __init__(self, joints: Sequence[int], frames: Sequence[TxFrame], refs: Sequence[dict[str, Any]]) -> None:
        self.joints = tuple(joints)
        self.frames = tuple(frames)
        self._idx = []
        self._scale = []
        for tx, r in zip(frames, refs):
            c = tx.codec
            self._idx.append((c.index[r["drive_mode"].signal], c.index[r["drive_enable"].signal],
                              c.index[r["command"].signal]))
            cmd = r["command"]
            self._scale.append(None if cmd.identity else (cmd.scale, cmd.offset))
        # DriveMode -> the DBC's Mode values, by their names in its value table
        self.modes = {v: _choice(refs[0]["drive_mode"], name, v) for name, v in EXO_MODES.items()} if refs else {}

    def encode(self, u: np.ndarray, mode: int, enable: bool, reset: bool, out: list[list[TxFrame]]) -> None:
        if not self.joints:  # a robot without exo_rt drives (hk4: all ODrive)
            return
        en = 1.0 if (enable or reset) else 0.0
        md = float(self.modes[0] if reset else self.modes[mode])
        for j, tx, (im, ie, isp), sc in zip(self.joints, self.frames, self._idx, self._scale):
            v = tx.vals
            v[im] = md
            v[ie] = en
            if not enable:
                v[isp] = 0.0
            elif sc is None:
                v[isp] = float(u[j])
            else:
                v[isp] = (float(u[j]) - sc[1]) / sc[0]
            out[tx.pi].append(tx)


class OdriveDrives:
    """Every ``odrive_cansimple`` joint (module docstring)."""

    def __init__(self, joints: Sequence[int], torque: Sequence[TxFrame], request: Sequence[TxFrame],
                 clear: Sequence[TxFrame], refs: Sequence[dict[str, Any]], rate_hz: float) -> None:
        self.joints = tuple(joints)
        self.torque, self.request, self.clear = tuple(torque), tuple(request), tuple(clear)
        self._i_tq = [tx.codec.index[r["command"].signal] for tx, r in zip(torque, refs)]
        self._i_rq = [tx.codec.index[r["drive_request"].signal] for tx, r in zip(request, refs)]
        self._scale = [None if r["command"].identity else (r["command"].scale, r["command"].offset) for r in refs]
        self.closed_loop = [_choice(r["drive_request"], "CLOSED_LOOP_CONTROL", ODRIVE_CLOSED_LOOP) for r in refs]
        self.idle = [_choice(r["drive_request"], "IDLE", ODRIVE_IDLE) for r in refs]
        self._wanted = [-1] * len(self.joints)  # the state last requested
        self._since = [0] * len(self.joints)  # cycles since it was sent
        self.resend = max(1, round(REQUEST_RESEND_MS * rate_hz / 1000.0))

    def encode(self, u: np.ndarray, enable: bool, reset: bool, state: np.ndarray,
               out: list[list[TxFrame]]) -> None:
        """``state``: the drives' reported Axis_State (drive_status), joint order."""
        for n, j in enumerate(self.joints):
            tq = self.torque[n]
            x = float(u[j]) if enable else 0.0
            sc = self._scale[n]
            tq.vals[self._i_tq[n]] = x if sc is None else (x - sc[1]) / sc[0]
            out[tq.pi].append(tq)
            want = self.closed_loop[n] if (enable and not reset) else self.idle[n]
            self._since[n] += 1
            if want != self._wanted[n] or (self._since[n] >= self.resend and int(state[j]) != want):
                rq = self.request[n]
                rq.vals[self._i_rq[n]] = float(want)
                out[rq.pi].append(rq)
                self._wanted[n], self._since[n] = want, 0
            if reset:
                out[self.clear[n].pi].append(self.clear[n])

