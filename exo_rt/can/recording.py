"""CAN traffic recording in python-can's own log formats (.asc, .blf), off the control thread.

``CanRecorder.put(msg)`` copies the frame into a bounded queue and returns at once (a full queue
counts a drop instead of blocking the 1 kHz loop). A writer thread feeds python-can's
``can.Logger`` writer, so the files are exactly what ``python -m can.player``, ``can.viewer`` and
``can.logconvert`` expect. ``close()`` drains the queue, then stops (flushes and closes) the writer,
so nothing that was accepted is lost.

``read_log(path)`` reads any python-can log back through ``can.LogReader``.
"""

from __future__ import annotations

import queue
import threading
import time
from pathlib import Path
from typing import Iterator

import can

SUPPORTED_SUFFIXES = (".asc", ".blf")
_STOP = object()


class RecordingError(RuntimeError):
    """A recording cannot be opened or its writer failed."""


def copy_message(msg: can.Message, is_rx: bool, timestamp: float | None = None) -> can.Message:
    """Snapshot of ``msg``: callers reuse preallocated messages, the writer runs later."""
    return can.Message(
        timestamp=msg.timestamp if timestamp is None else timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame,
        channel=msg.channel,
        dlc=msg.dlc,
        data=bytes(msg.data),
        is_fd=msg.is_fd,
        is_rx=is_rx,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
        check=False,
    )


class CanRecorder:
    """Bounded-queue recorder writing one .asc or .blf file from a background thread."""

    def __init__(self, path: str | Path, queue_size: int = 65536, channel: str | int | None = None) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() not in SUPPORTED_SUFFIXES:
            raise RecordingError(
                f"recording {self.path}: suffix {self.path.suffix!r} not supported, "
                f"use one of {SUPPORTED_SUFFIXES}"
            )
        if queue_size < 1:
            raise RecordingError(f"recording {self.path}: queue_size must be >= 1, got {queue_size}")
        self.channel = channel
        self.recorded = 0
        self.dropped = 0
        self.error: BaseException | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._writer = can.Logger(str(self.path))
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"can-recorder:{self.path.name}",
                                        daemon=True)
        self._thread.start()

    def put(self, msg: can.Message, is_rx: bool = True) -> bool:
        """Queue a copy of ``msg`` (timestamped now if it has none); False if dropped."""
        if self._closed:
            self.dropped += 1
            return False
        ts = msg.timestamp if msg.timestamp else time.time()
        snap = copy_message(msg, is_rx, ts)
        if self.channel is not None:
            snap.channel = self.channel
        try:
            self._queue.put_nowait(snap)
        except queue.Full:
            self.dropped += 1
            return False
        return True

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            try:
                self._writer.on_message_received(item)
                self.recorded += 1
            except Exception as exc:  # keep draining so put() never blocks; report on close
                self.error = exc
                self.dropped += 1

    def close(self) -> None:
        """Write everything queued, then flush and close the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(_STOP)  # blocking put: the writer is draining, so space frees up
        self._thread.join()
        self._writer.stop()
        if self.error is not None:
            raise RecordingError(f"recording {self.path}: writer failed: {self.error}") from self.error

    def __enter__(self) -> "CanRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_log(path: str | Path) -> Iterator[can.Message]:
    """Frames of a python-can log file, in file order."""
    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"read_log: no such file {p}")
    yield from can.LogReader(str(p))
