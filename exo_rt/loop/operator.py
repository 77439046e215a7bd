"""Operator panel frames: encode button presses exactly as the DBC says, with E2E counter and CRC.

The panel message (``Panel``, id 0x23 in the exo7 DBCs; found through the signal map's
``panel_*`` roles when a lab brings its own DBC) carries four buttons: Enable, Disable, Reset
(edge-triggered: the daemon acts on 0 -> 1) and EStop (level: 1 while pressed), plus a rolling
counter and a CRC-8 (exo_rt.can.e2e). Any CAN tool that builds the same bytes does the same.

A press is sent ``repeats`` times with the counter advancing, so one lost frame changes nothing:
the first frame that arrives is the edge, the others repeat the level. Edge buttons are then
released with one all-zero frame so the next press is an edge again; an e-stop is never released
by this module (the e-stop is reset with Reset, which is sent with EStop = 0).

The receiver drops a frame only if its counter equals the last one accepted (a repetition). When
a panel is already on the bus (``last_counter``), ctl's frames interleave with its heartbeat, so
ctl jumps half the counter range ahead of it: the panel's next frames (c+1, c+2, ...) then never
carry the counter of ctl's last frame, and every frame of both senders is accepted (a jump is
"skipped", usable). Without a panel the counter starts at a random value, so two ``ctl`` runs in
a row do not start with the counter the daemon saw last.
"""

from __future__ import annotations

import enum
import secrets
import time
from collections.abc import Iterable
from dataclasses import dataclass

import can
from cantools.database.can import Database, Message

from exo_rt.can.bus import CanPort
from exo_rt.can.codec import Codec
from exo_rt.can.e2e import E2EProfile, E2EProtector

__all__ = ["Button", "PanelError", "PanelEncoder", "PressReport", "last_counter", "send_press"]

PANEL_MESSAGE = "Panel"


class PanelError(ValueError):
    """The DBC has no usable panel message (names what is missing)."""


class Button(enum.Enum):
    ENABLE = "Enable"
    DISABLE = "Disable"
    RESET = "Reset"
    ESTOP = "EStop"

    @property
    def is_edge(self) -> bool:
        return self is not Button.ESTOP


class PanelEncoder:
    """Builds protected panel payloads: button signals + counter + CRC."""

    def __init__(self, message: Message, signals: dict[Button, str] | None = None,
                 first_counter: int | None = None) -> None:
        self.message = message
        self.codec = Codec(message)
        self.signals = signals or {b: b.value for b in Button}
        missing = [s for s in self.signals.values() if s not in self.codec.index]
        if missing:
            raise PanelError(f"message {message.name} (0x{message.frame_id:x}): no signal(s) {missing} "
                             f"(has {list(self.codec.names)})")
        self.profile = E2EProfile.from_codec(self.codec)
        start = secrets.randbelow(self.profile.counter.mask + 1) if first_counter is None else first_counter
        self.protector = E2EProtector(self.profile, start)

    @classmethod
    def from_db(cls, db: Database, first_counter: int | None = None) -> "PanelEncoder":
        """The panel message of a DBC: the one named ``Panel``, else the one with all four buttons."""
        try:
            return cls(db.get_message_by_name(PANEL_MESSAGE), first_counter=first_counter)
        except KeyError:
            pass
        names = {b.value for b in Button}
        for m in db.messages:
            if names <= {s.name for s in m.signals}:
                return cls(m, first_counter=first_counter)
        raise PanelError(f"DBC has no message {PANEL_MESSAGE!r} and none with signals {sorted(names)}")

    @classmethod
    def from_signalmap(cls, smap: object, first_counter: int | None = None) -> "PanelEncoder":
        """From the signal map's ``system.panel_*`` roles (a lab's own DBC and signal names)."""
        refs = {b: smap.get(f"panel_{b.name.lower()}", "system") for b in Button}  # type: ignore[attr-defined]
        messages = {r.message.name for r in refs.values()}
        if len(messages) != 1:
            raise PanelError(f"signal map: the panel roles must share one message, got {sorted(messages)}")
        return cls(next(iter(refs.values())).message, {b: r.signal for b, r in refs.items()}, first_counter)

    @property
    def frame_id(self) -> int:
        return self.message.frame_id

    def continue_after(self, counter: int) -> None:
        """Next frame jumps half the counter range past a live panel's ``counter`` (module doc)."""
        mask = self.profile.counter.mask
        self.protector.counter = (counter + 1 + mask // 2) & mask

    def payload(self, pressed: Iterable[Button] = ()) -> bytes:
        """One protected payload with ``pressed`` buttons at 1; advances the counter."""
        values = {n: 0 for n in self.codec.names}
        for b in pressed:
            values[self.signals[b]] = 1
        return self.protector.protect(self.codec.encode(values))

    def press(self, button: Button, repeats: int) -> list[bytes]:
        """The frames of one press: ``repeats`` with the button held, then a release for edges."""
        if repeats < 1:
            raise PanelError(f"repeats must be >= 1, got {repeats}")
        frames = [self.payload([button]) for _ in range(repeats)]
        if button.is_edge:
            frames.append(self.payload())
        return frames

    def message_for(self, payload: bytes) -> can.Message:
        return can.Message(arbitration_id=self.frame_id, data=payload, is_extended_id=self.frame_id > 0x7FF,
                           is_fd=bool(self.message.is_fd), bitrate_switch=bool(self.message.is_fd))


def last_counter(port: CanPort, encoder: PanelEncoder, listen_s: float) -> int | None:
    """Counter of the last intact panel frame heard within ``listen_s`` (None: no panel on the bus)."""
    deadline = time.monotonic() + listen_s
    found: int | None = None
    p = encoder.profile
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return found
        msg = port.recv(timeout=left)
        if msg is None:
            continue
        data = bytes(msg.data)
        if msg.arbitration_id == p.frame_id and len(data) == p.length and p.crc.get(data) == p.compute_crc(data):
            found = p.counter.get(data)


@dataclass
class PressReport:
    sent: int
    failed: int
    counters: list[int]


def send_press(port: CanPort, encoder: PanelEncoder, button: Button, repeats: int,
               period_s: float) -> PressReport:
    """Send one press paced at ``period_s`` (the panel's DBC cycle time by default in ctl)."""
    report = PressReport(0, 0, [])
    for i, payload in enumerate(encoder.press(button, repeats)):
        if i:
            time.sleep(period_s)
        ok = port.send(encoder.message_for(payload))
        report.sent += ok
        report.failed += not ok
        report.counters.append(encoder.profile.counter.get(payload))
    return report
