"""A TCP relay from 127.0.0.1 of the machine's namespace into 127.0.0.1 of the bench's private one.

The bench's processes (and its Zenoh endpoint) live in a network namespace that has nothing but a
loopback device, so a browser on the machine cannot reach a dashboard served there. ``Relay``
listens on ``127.0.0.1:port`` of the caller's namespace and, for each connection, opens one to
``127.0.0.1:target_port`` *inside* the bench's namespace: a socket belongs to the namespace its
creating thread was in, so the relay's thread enters the namespace (``setns(2)`` on
``/proc/PID/ns/net`` of a process in it) before it connects, while the listening socket was made
before, outside. Both ends are loopback: nothing leaves the machine. One thread, ``select``.
"""

from __future__ import annotations

import ctypes
import os
import select
import socket
import threading
from typing import Any

__all__ = ["Relay", "RelayError"]

CLONE_NEWNET = 0x40000000
_CHUNK = 65536


class RelayError(RuntimeError):
    """The relay cannot start (port taken, namespace gone, setns refused)."""


def _setns(fd: int) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.setns(fd, CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise RelayError(f"setns into the bench namespace: {os.strerror(err)}")


class Relay:
    def __init__(self, netns_pid: int, target_port: int, port: int = 0) -> None:
        try:
            self._ns_fd = os.open(f"/proc/{netns_pid}/ns/net", os.O_RDONLY)
        except OSError as exc:
            raise RelayError(f"bench namespace of pid {netns_pid}: {exc.strerror}") from exc
        self.target = ("127.0.0.1", target_port)
        self._lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._lsock.bind(("127.0.0.1", port))
        except OSError as exc:
            self._lsock.close()
            os.close(self._ns_fd)
            raise RelayError(f"cannot listen on 127.0.0.1:{port}: {exc.strerror}") from exc
        self._lsock.listen(16)
        self.port = int(self._lsock.getsockname()[1])
        self.connections = 0
        self.error: str | None = None
        self._stop_r, self._stop_w = os.pipe()
        self._thread = threading.Thread(target=self._run, name="dashboard-relay", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    def _run(self) -> None:
        try:
            _setns(self._ns_fd)  # this thread only: its new sockets are inside the bench namespace
        except RelayError as exc:
            self.error = str(exc)
            return
        peer: dict[socket.socket, socket.socket] = {}
        try:
            while True:
                r, _, _ = select.select([self._lsock, self._stop_r, *peer], [], [], 1.0)
                if self._stop_r in r:
                    return
                for s in r:
                    if s is self._lsock:
                        self._accept(peer)
                    elif s in peer:
                        self._pump(s, peer)
        except Exception as exc:  # the bench must not die of its dashboard
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            for s in list(peer):
                s.close()

    def _accept(self, peer: dict[socket.socket, socket.socket]) -> None:
        client, _ = self._lsock.accept()
        inner = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            inner.connect(self.target)
        except OSError:
            client.close()
            inner.close()
            return
        peer[client], peer[inner] = inner, client
        self.connections += 1

    @staticmethod
    def _pump(s: socket.socket, peer: dict[socket.socket, socket.socket]) -> None:
        other = peer[s]
        try:
            data = s.recv(_CHUNK)
            if data:
                other.sendall(data)
                return
        except OSError:
            pass
        for x in (s, other):
            peer.pop(x, None)
            x.close()

    def close(self) -> None:
        os.write(self._stop_w, b"x")
        self._thread.join(timeout=5.0)
        for fd in (self._stop_r, self._stop_w, self._ns_fd):
            os.close(fd)
        self._lsock.close()

    def __enter__(self) -> "Relay":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
