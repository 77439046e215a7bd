"""systemd service integration: sd_notify over ``$NOTIFY_SOCKET``, watchdog pacing, journald logs.

The notify protocol (sd_notify(3)) is one AF_UNIX datagram per notification, newline-separated
``KEY=VALUE`` assignments, sent to the socket named in ``$NOTIFY_SOCKET``: a filesystem path, or
an abstract name written with a leading ``@`` (the ``@`` stands for the NUL byte). It is small
enough that a dependency would cost more than it saves, so it is implemented here.

``Notifier.from_env()`` reads the environment once; without ``$NOTIFY_SOCKET`` (run from a shell,
in tests, in the bench) every method is a cheap no-op, so the daemon calls them unconditionally.
A failed send never raises into the loop: it is counted in ``send_failed`` and the last error is
kept in ``last_error``.

Watchdog: systemd sets ``WATCHDOG_USEC`` (and ``WATCHDOG_PID``, the process the watchdog is for)
when the unit has ``WatchdogSec=``. The control loop itself calls ``watchdog()`` every
``watchdog_every(cycle_hz)`` cycles, so a loop that stops cycling stops feeding and systemd kills
and restarts the service; a helper thread would keep feeding a stuck loop.

Logging: ``setup_logging()`` writes one line per record to stderr; under journald (detected by
``$JOURNAL_STREAM``) each line starts with the syslog priority ``<N>``, which journald turns into
the entry's PRIORITY and strips, and the timestamp is left out because journald adds its own.
"""

from __future__ import annotations

import logging
import os
import socket
import sys
from dataclasses import dataclass

__all__ = ["Notifier", "NotifyError", "parse_notify_address", "parse_watchdog", "setup_logging",
           "watchdog_cycles", "JournalFormatter", "WatchdogPacer"]

log = logging.getLogger("exo_rt.loop.systemd")


class NotifyError(ValueError):
    """``$NOTIFY_SOCKET`` / ``$WATCHDOG_USEC`` / ``$WATCHDOG_PID`` hold something unusable."""


def parse_notify_address(value: str) -> str | bytes:
    """Socket address for ``$NOTIFY_SOCKET``: a path (str) or an abstract name (bytes, NUL first)."""
    if not value:
        raise NotifyError("NOTIFY_SOCKET is empty")
    if value.startswith("@"):
        if len(value) < 2:
            raise NotifyError("NOTIFY_SOCKET '@' names no abstract socket")
        return b"\0" + value[1:].encode()
    if value.startswith("/"):
        return value
    # vsock: (systemd 254+, for VMs) and relative paths are not for a service on this host
    raise NotifyError(f"NOTIFY_SOCKET={value!r}: only absolute paths and '@abstract' names are supported")


def parse_watchdog(usec: str | None, pid: str | None, own_pid: int) -> float | None:
    """Watchdog interval in seconds, or None if there is none for this process.

    ``WATCHDOG_PID`` names the process the watchdog applies to; a child that inherited the
    environment of its parent must not feed the parent's watchdog.
    """
    if usec is None or usec == "":
        return None
    try:
        micros = int(usec)
    except ValueError:
        raise NotifyError(f"WATCHDOG_USEC={usec!r} is not an integer number of microseconds") from None
    if micros <= 0:
        raise NotifyError(f"WATCHDOG_USEC={usec!r} must be > 0")
    if pid not in (None, ""):
        try:
            target = int(pid)
        except ValueError:
            raise NotifyError(f"WATCHDOG_PID={pid!r} is not a process id") from None
        if target != own_pid:
            return None
    return micros / 1e6


class WatchdogPacer:
    """Which cycles feed the watchdog: the first cycle at least ``every`` cycle numbers after the
    last feed (0: never). Cycle numbers count the loop's periods on the wall clock, and an
    overrun skips numbers: ``k % every == 0`` skips the feed with them (measured: a lockstep loop
    waiting 3 periods a cycle fed every 300 periods instead of 100, past WatchdogSec)."""

    def __init__(self, every: int) -> None:
        if every < 0:
            raise NotifyError(f"watchdog pacing: every must be >= 0 cycles, got {every}")
        self.every = every
        self.last = -1

    def due(self, k: int) -> bool:
        if self.every == 0 or (self.last >= 0 and k - self.last < self.every):
            return False
        self.last = k
        return True


def watchdog_cycles(interval_s: float | None, cycle_hz: float, margin: float = 0.5) -> int:
    """Feed the watchdog every this many control cycles (0 = no watchdog).

    sd_watchdog_enabled(3) asks for a ping at half the interval; ``margin`` is that fraction.
    At least every cycle: an interval shorter than one cycle is fed every cycle.
    """
    if interval_s is None:
        return 0
    if cycle_hz <= 0:
        raise NotifyError(f"cycle rate {cycle_hz!r} Hz must be > 0")
    if not 0 < margin <= 1:
        raise NotifyError(f"watchdog margin {margin!r} must be in (0, 1]")
    return max(1, int(interval_s * margin * cycle_hz))


@dataclass
class Notifier:
    """Sends sd_notify messages; a no-op when ``address`` is None."""

    address: str | bytes | None = None
    watchdog_interval: float | None = None  # seconds, from WATCHDOG_USEC (None: no watchdog)
    sent: int = 0
    send_failed: int = 0
    last_error: str = ""

    def __post_init__(self) -> None:
        self._sock: socket.socket | None = None
        if self.address is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            # the loop calls watchdog() from its cycle; a full receive queue must not stall it
            self._sock.setblocking(False)

    @classmethod
    def from_env(cls, environ: dict[str, str] | None = None, unset: bool = False) -> "Notifier":
        """Notifier for ``$NOTIFY_SOCKET``; ``unset`` removes the variables (children won't inherit).

        A malformed variable is logged as a warning and leaves that part disabled: the service
        must still run (systemd then times out the start, which names the problem in the journal).
        """
        env = os.environ if environ is None else environ
        address: str | bytes | None = None
        interval: float | None = None
        raw = env.get("NOTIFY_SOCKET")
        if raw is not None:
            try:
                address = parse_notify_address(raw)
            except NotifyError as exc:
                log.warning("systemd notify disabled: %s", exc)
        try:
            interval = parse_watchdog(env.get("WATCHDOG_USEC"), env.get("WATCHDOG_PID"), os.getpid())
        except NotifyError as exc:
            log.warning("systemd watchdog disabled: %s", exc)
        if unset:
            for key in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
                env.pop(key, None)
        return cls(address, interval if address is not None else None)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def watchdog_every(self, cycle_hz: float) -> int:
        """Cycles between ``watchdog()`` calls (0: the unit has no watchdog)."""
        return watchdog_cycles(self.watchdog_interval, cycle_hz)

    def notify(self, text: str) -> bool:
        """Send one raw notification (``KEY=VALUE`` lines); False if disabled or it failed."""
        if self._sock is None or self.address is None:
            return False
        try:
            self._sock.sendto(text.encode(), self.address)
        except OSError as exc:
            self.send_failed += 1
            self.last_error = f"sd_notify to {self.address!r}: {exc}"
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        """Start-up finished (Type=notify units are 'active' only after this)."""
        msg = "READY=1" if status is None else f"READY=1\nSTATUS={_one_line(status)}"
        return self.notify(msg)

    def watchdog(self, cycle: int | None = None) -> bool:
        """Feed the watchdog; ``cycle`` rides along as ``X_CYCLE=`` (sd_notify(3): the state may
        carry any assignment, systemd acts on the well-known ones), so a listener can tell which
        loop cycle fed it."""
        return self.notify("WATCHDOG=1" if cycle is None else f"WATCHDOG=1\nX_CYCLE={int(cycle)}")

    def status(self, text: str) -> bool:
        """Free-form status shown by ``systemctl status`` (one line)."""
        return self.notify(f"STATUS={_one_line(text)}")

    def stopping(self, status: str | None = None) -> bool:
        msg = "STOPPING=1" if status is None else f"STOPPING=1\nSTATUS={_one_line(status)}"
        return self.notify(msg)

    def reloading(self) -> bool:
        return self.notify("RELOADING=1")

    def extend_timeout(self, seconds: float) -> bool:
        """Ask for more start/stop time (model loading, a slow bus) than TimeoutStartSec."""
        return self.notify(f"EXTEND_TIMEOUT_USEC={max(1, int(seconds * 1e6))}")

    def errno(self, code: int) -> bool:
        """Report the errno-style reason of a failure (shown by ``systemctl status``)."""
        return self.notify(f"ERRNO={int(code)}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> "Notifier":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def _one_line(text: str) -> str:
    # a newline would start a new assignment, letting a status string inject e.g. WATCHDOG=1
    return " ".join(str(text).split())


# ---- logging --------------------------------------------------------------------------------

_SYSLOG_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3,
                    logging.CRITICAL: 2}


def _priority(levelno: int) -> int:
    for level in (logging.CRITICAL, logging.ERROR, logging.WARNING, logging.INFO):
        if levelno >= level:
            return _SYSLOG_PRIORITY[level]
    return 7


class JournalFormatter(logging.Formatter):
    """``<prio>logger: message``: journald reads the prefix as the priority (sd-daemon(3))."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        prefix = f"<{_priority(record.levelno)}>"
        # a multi-line message (traceback) stays one journal entry per line, each with the priority
        return "\n".join(prefix + line for line in text.splitlines() or [""])


def under_journald(stream: object = None) -> bool:
    """True if ``stream`` (stderr) is the journal stream systemd connected (``$JOURNAL_STREAM``)."""
    value = os.environ.get("JOURNAL_STREAM", "")
    if ":" not in value:
        return False
    stream = sys.stderr if stream is None else stream
    try:
        st = os.fstat(stream.fileno())  # type: ignore[attr-defined]
    except (AttributeError, OSError, ValueError):
        return False
    dev, _, ino = value.partition(":")
    return dev == str(st.st_dev) and ino == str(st.st_ino)


def setup_logging(level: int | str = logging.INFO, journal: bool | None = None) -> logging.Handler:
    """One stderr handler on the root logger; journald format when under journald (or asked)."""
    handler = logging.StreamHandler(sys.stderr)
    if journal is None:
        journal = under_journald(sys.stderr)
    if journal:
        handler.setFormatter(JournalFormatter("%(name)s: %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(level)
    return handler
