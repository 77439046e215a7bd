"""Run-time control channel: JSON datagrams over a local UNIX socket (``--control PATH``).

A path (not an abstract) socket, because abstract sockets belong to a network namespace and the
tests talk to an emulator inside a private namespace from outside it. One request per datagram,
one JSON reply to the sender's bound address:

    {"fault": "silent", "node": "drive_knee_l", "duration_ms": 50}     -> {"ok": true, "accepted": {...}}
    {"fault": "delay", "node": "imu_l", "delay_ms": 5, "start_ms": 10}
    {"cmd": "status"}   -> {"ok": true, "t": .., "step": .., "drives": {name: {status, fault}}, ...}
    {"cmd": "clear"}    (all faults; or {"cmd": "clear", "node": "..."})
    {"cmd": "stop"}     (graceful: truth is saved)
    bad request         -> {"ok": false, "error": "control: unknown fault kind 'x'; one of [...]"}

``start_ms`` counts from the emulator's physics time when the request arrives.
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
import threading
from pathlib import Path
from typing import Any, Callable

__all__ = ["ControlServer", "ControlError", "send_control"]

MAX_DATAGRAM = 65536


class ControlError(RuntimeError):
    """The control channel cannot be reached or answered with an error."""


class ControlServer:
    """Serves requests on ``path`` in a daemon thread; ``handler(dict) -> dict`` may raise ValueError."""

    def __init__(self, path: Path, handler: Callable[[dict[str, Any]], dict[str, Any]]) -> None:
        self.path = Path(path)
        if self.path.exists():
            if not self.path.is_socket():
                raise ControlError(f"control path {self.path} exists and is not a socket")
            self.path.unlink()  # stale socket of a killed emulator
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(str(self.path))
        self._sock.settimeout(0.2)
        self._handler = handler
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True, name="plant-control")
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except socket.timeout:
                continue
            except OSError:
                return
            reply = self._handle(data)
            if addr:
                try:
                    self._sock.sendto(json.dumps(reply).encode(), addr)
                except OSError:
                    pass  # the client gave up; nothing to tell

    def _handle(self, data: bytes) -> dict[str, Any]:
        try:
            req = json.loads(data.decode())
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            return {"ok": False, "error": f"control: request is not JSON: {e}"}
        if not isinstance(req, dict):
            return {"ok": False, "error": f"control: request must be a JSON object, got {type(req).__name__}"}
        try:
            return self._handler(req)
        except ValueError as e:
            return {"ok": False, "error": str(e)}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._sock.close()
        try:
            self.path.unlink()
        except OSError:
            pass


def send_control(path: str | Path, request: dict[str, Any], timeout: float = 5.0) -> dict[str, Any]:
    """Send one request and return the reply; raises ControlError if nobody answers."""
    tmpdir = tempfile.mkdtemp(prefix="exo-plant-ctl-")
    me = os.path.join(tmpdir, "c.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        sock.bind(me)
        sock.settimeout(timeout)
        try:
            sock.sendto(json.dumps(request).encode(), str(path))
            data = sock.recv(MAX_DATAGRAM)
        except FileNotFoundError:
            raise ControlError(f"control socket {path} does not exist (is exo-plant running with --control?)") from None
        except ConnectionRefusedError:
            raise ControlError(f"control socket {path}: nobody listening (emulator gone?)") from None
        except socket.timeout:
            raise ControlError(f"control socket {path}: no reply within {timeout} s") from None
        return json.loads(data.decode())
    finally:
        sock.close()
        try:
            os.unlink(me)
        except OSError:
            pass
        os.rmdir(tmpdir)
