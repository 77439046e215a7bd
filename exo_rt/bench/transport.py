"""Where the bench's buses live, and how its processes are started there.

The bench FD layout needs two buses (one per leg). With SocketCAN virtual links ``vcan0`` and
``vcan1`` present (CAN FD: mtu 72), the processes run in the machine's namespace on them. Without
them (this kernel has no CAN driver at all), they run inside one private network namespace
(``exo_rt.can.netns.NetnsSession``) on two multicast groups, and the namespace disappears with
the processes: by default through the project's ``exo_mcast`` interface (Cannelloni datagrams, a
cycle's frames in one datagram, ``exo_rt.can.mcast``), or python-can's ``udp_multicast`` (one
msgpack datagram per frame) with ``--transport netns-udp``, for comparison (docs/can-setup.md has
both measured). Either way Zenoh runs on tcp/127.0.0.1 with scouting off.
"""

from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, Sequence

VCAN_CHANNELS = ("vcan0", "vcan1")
CANFD_MTU = 72
MULTICAST_GROUPS = ("239.74.163.2", "239.74.163.3")
MULTICAST_PORTS = (43113, 43114)
NETNS_ZENOH_PORT = 7447  # the namespace's loopback is private: the default port cannot collide


@dataclass(frozen=True)
class Transport:
    """The bench bus: python-can tables for the two buses and the Zenoh endpoint."""

    kind: str  # "socketcan" (vcan), "exo_mcast" or "udp_multicast" (inside a private namespace)
    buses: tuple[dict[str, Any], ...]
    zenoh_port: int
    detail: str

    def to_report(self) -> dict[str, Any]:
        return {"kind": self.kind, "detail": self.detail, "zenoh": f"tcp/127.0.0.1:{self.zenoh_port}",
                "buses": [{k: v for k, v in b.items() if k != "dbc_bus"} for b in self.buses]}


def vcan_fd_ready(sys_class_net: Path = Path("/sys/class/net"),
                  channels: Sequence[str] = VCAN_CHANNELS) -> tuple[bool, str]:
    """(usable, why) for the vcan path: the links exist, are up and carry FD frames."""
    for ch in channels:
        d = sys_class_net / ch
        if not d.exists():
            return False, f"no {ch} (/sys/class/net/{ch} missing)"
        try:
            mtu = int((d / "mtu").read_text())
            up = int((d / "flags").read_text(), 16) & 0x1
        except (OSError, ValueError) as exc:
            return False, f"{ch}: cannot read its state: {exc}"
        if mtu < CANFD_MTU:
            return False, f"{ch}: mtu {mtu} carries no CAN FD frames (ip link set {ch} mtu 72)"
        if not up:
            return False, f"{ch}: link is down (ip link set {ch} up)"
    return _socketcan_opens(channels[0], channels)


def _socketcan_opens(channel: str, channels: Sequence[str] = VCAN_CHANNELS) -> tuple[bool, str]:
    # /sys can list a link the process may not open (no CAN_RAW in the kernel, seccomp, ...)
    try:
        s = socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError) as exc:
        return False, f"no SocketCAN raw sockets: {exc}"
    try:
        s.bind((channel,))
    except OSError as exc:
        return False, f"cannot bind a CAN_RAW socket to {channel}: {exc}"
    finally:
        s.close()
    return True, f"{', '.join(channels)} present (SocketCAN, CAN FD)"


# The exo7 bench's two FD leg buses; a robot's bench runs the buses of its daemon config
# (exo_rt.bench.configs.bus_tables: hk4 has two classic leg buses and an FD sensor bus).
DEFAULT_BUSES: tuple[dict[str, Any], ...] = tuple(
    {"name": n, "dbc_bus": n, "fd": True, "bitrate": 1000000, "data_bitrate": 5000000} for n in ("left", "right"))
_KEPT = ("name", "dbc_bus", "fd", "bitrate", "data_bitrate")  # of a config's bus: the rest is the transport's


def _bus(table: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    b = {k: table[k] for k in _KEPT if k in table}
    if not b.get("fd", False):
        b.pop("data_bitrate", None)
    return {**b, **extra}


def vcan_transport(tables: Sequence[dict[str, Any]] = DEFAULT_BUSES) -> Transport:
    chans = [f"vcan{i}" for i in range(len(tables))]
    buses = tuple(_bus(t, {"interface": "socketcan", "channel": ch}) for t, ch in zip(tables, chans))
    return Transport("socketcan", buses, free_tcp_port(),
                     ", ".join(f"{ch} ({t['name']})" for t, ch in zip(tables, chans)))


NETNS_INTERFACES = ("exo_mcast", "udp_multicast")


def _group(i: int) -> tuple[str, int]:
    # exo7's two buses keep their groups; further buses continue the range
    if i < len(MULTICAST_GROUPS):
        return MULTICAST_GROUPS[i], MULTICAST_PORTS[i]
    return f"239.74.163.{2 + i}", MULTICAST_PORTS[0] + i


def netns_transport(interface: str = "exo_mcast", tables: Sequence[dict[str, Any]] = DEFAULT_BUSES) -> Transport:
    if interface not in NETNS_INTERFACES:
        raise TransportError(f"netns transport: interface {interface!r}; known: {list(NETNS_INTERFACES)}")
    buses = tuple(_bus(t, {"interface": interface, "channel": _group(i)[0], "options": {"port": _group(i)[1]}})
                  for i, t in enumerate(tables))
    return Transport(interface, buses, NETNS_ZENOH_PORT,
                     f"{interface} inside a private network namespace (created and removed by the bench)")


def choose(requested: str, tables: Sequence[dict[str, Any]] = DEFAULT_BUSES) -> Transport:
    """``auto``: vcan if usable, else exo_mcast in a namespace; ``vcan``, ``netns`` (exo_mcast)
    and ``netns-udp`` (python-can's udp_multicast): forced. ``tables``: the buses to carry (the
    daemon config's [[bus]] tables; only names, dbc_bus, fd and bit rates are kept)."""
    if requested == "netns":
        return netns_transport(tables=tables)
    if requested == "netns-udp":
        return netns_transport("udp_multicast", tables)
    ok, why = vcan_fd_ready(channels=[f"vcan{i}" for i in range(len(tables))])
    if requested == "vcan" and not ok:
        raise TransportError(f"--transport vcan: {why}")
    if ok:
        return vcan_transport(tables)
    t = netns_transport(tables=tables)
    return Transport(t.kind, t.buses, t.zenoh_port, f"{t.detail}; {why}")


class TransportError(RuntimeError):
    """The requested bus cannot be used (the message says why)."""


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---- launchers ----------------------------------------------------------------------------------

class Child(Protocol):
    name: str
    pid: int
    stdout_path: Path
    stderr_path: Path

    def output(self) -> str: ...
    def errors(self) -> str: ...
    def poll(self) -> int | None: ...
    def wait(self, timeout: float) -> int: ...


class Launcher(Protocol):
    def spawn(self, argv: Sequence[str], name: str | None = None,
              env: dict[str, str] | None = None, cwd: str | None = None) -> Child: ...
    def close(self) -> None: ...
    def identity(self) -> dict[str, Any]: ...


class NetnsLauncher:
    """Children inside one private namespace (``NetnsSession``); close() removes it."""

    def __init__(self) -> None:
        from exo_rt.can.netns import NetnsSession

        self.session = NetnsSession()

    def spawn(self, argv: Sequence[str], name: str | None = None,
              env: dict[str, str] | None = None, cwd: str | None = None) -> Child:
        return self.session.spawn(argv, name=name, env=env, cwd=cwd)

    def close(self) -> None:
        self.session.close()

    def identity(self) -> dict[str, Any]:
        return {"netns_inode": self.session.netns_inode, "supervisor_pid": self.session._proc.pid}


def _pdeathsig() -> None:
    # a SIGKILLed bench must not leave a 1 kHz loop behind
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)


@dataclass
class LocalChild:
    name: str
    proc: subprocess.Popen
    stdout_path: Path
    stderr_path: Path
    pid: int = 0

    def __post_init__(self) -> None:
        self.pid = self.proc.pid

    def output(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    def errors(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def poll(self) -> int | None:
        return self.proc.poll()

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout=timeout)


@dataclass
class LocalLauncher:
    """Children in the machine's namespace (vcan path), each in its own session so a terminal's
    Ctrl+C reaches only the bench, which then stops them in order."""

    dir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="exo-rt-bench-")))
    children: list[LocalChild] = field(default_factory=list)

    def spawn(self, argv: Sequence[str], name: str | None = None,
              env: dict[str, str] | None = None, cwd: str | None = None) -> Child:
        name = name or Path(argv[0]).name
        idx = len(self.children)
        out, err = self.dir / f"{idx}-{name}.out", self.dir / f"{idx}-{name}.err"
        full_env = {**os.environ, **(env or {})}
        with out.open("w") as fo, err.open("w") as fe:
            proc = subprocess.Popen(list(argv), stdin=subprocess.DEVNULL, stdout=fo, stderr=fe,
                                    env=full_env, cwd=cwd, start_new_session=True,
                                    preexec_fn=_pdeathsig)
        child = LocalChild(name, proc, out, err)
        self.children.append(child)
        return child

    def close(self) -> None:
        for c in self.children:
            if c.proc.poll() is None:
                c.proc.terminate()
        for c in self.children:
            try:
                c.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                os.killpg(c.proc.pid, signal.SIGKILL)
                c.proc.wait()

    def identity(self) -> dict[str, Any]:
        return {"netns_inode": None, "supervisor_pid": None}


def launcher_for(t: Transport) -> Launcher:
    return NetnsLauncher() if t.kind in NETNS_INTERFACES else LocalLauncher()
