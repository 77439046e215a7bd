"""sd_notify over a real AF_UNIX datagram socket, received from a real subprocess."""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from exo_rt.loop.systemd import (JournalFormatter, Notifier, NotifyError, parse_notify_address,
                                 parse_watchdog, watchdog_cycles)

CHILD = textwrap.dedent("""
    import sys
    from exo_rt.loop.systemd import Notifier
    n = Notifier.from_env()
    every = n.watchdog_every(1000.0)
    print(every, flush=True)
    n.status("waiting for nodes\\nWATCHDOG=1")   # the newline must not inject an assignment
    n.ready("READY: 7 joints")
    for cycle in range(1, 501):                  # the loop feeds the watchdog every `every` cycles
        if every and cycle % every == 0:
            n.watchdog()
    n.stopping()
    sys.exit(0 if n.send_failed == 0 else 3)
""")


def _receive_all(sock: socket.socket) -> list[str]:
    out = []
    sock.settimeout(0.0)
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except BlockingIOError:
            return out


def _run_child(env_extra: dict[str, str]) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")}
    env.update(env_extra)
    return subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=60)


@pytest.fixture
def path_socket(tmp_path: Path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    addr = str(tmp_path / "notify.sock")
    sock.bind(addr)
    yield sock, addr
    sock.close()


def test_child_sends_ready_status_watchdog_stopping_to_path_socket(path_socket) -> None:
    sock, addr = path_socket
    res = _run_child({"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "200000"})  # 0.2 s -> every 100 cycles
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["100"]
    msgs = _receive_all(sock)
    assert msgs[0] == "STATUS=waiting for nodes WATCHDOG=1"
    assert msgs[1] == "READY=1\nSTATUS=READY: 7 joints"
    assert msgs[2:7] == ["WATCHDOG=1"] * 5
    assert msgs[7:] == ["STOPPING=1"]


def test_abstract_socket_name() -> None:
    name = f"exo-rt-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    try:
        res = _run_child({"NOTIFY_SOCKET": "@" + name})
        assert res.returncode == 0, res.stderr
        assert res.stdout.split() == ["0"]  # no WATCHDOG_USEC: no watchdog
        msgs = _receive_all(sock)
        assert "READY=1\nSTATUS=READY: 7 joints" in msgs
        assert "WATCHDOG=1" not in msgs
        assert msgs[-1] == "STOPPING=1"
    finally:
        sock.close()


def test_watchdog_for_another_pid_is_ignored(path_socket) -> None:
    sock, addr = path_socket
    res = _run_child({"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "200000", "WATCHDOG_PID": "1"})
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["0"]
    assert "WATCHDOG=1" not in _receive_all(sock)


def test_without_notify_socket_everything_is_a_noop() -> None:
    n = Notifier.from_env({})
    assert not n.enabled
    assert n.ready() is False and n.watchdog() is False and n.status("x") is False
    assert n.stopping() is False and n.sent == 0 and n.send_failed == 0


def test_missing_socket_is_counted_not_raised(tmp_path: Path) -> None:
    n = Notifier.from_env({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")})
    assert n.enabled
    assert n.ready() is False
    assert n.send_failed == 1 and "nobody-listens" in n.last_error
    n.close()


def test_from_env_unset_removes_variables(path_socket) -> None:
    _, addr = path_socket
    env = {"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "1000000", "OTHER": "x"}
    n = Notifier.from_env(env, unset=True)
    assert env == {"OTHER": "x"}
    assert n.enabled and n.watchdog_interval == 1.0
    n.close()


def test_parse_helpers_name_the_problem() -> None:
    assert parse_notify_address("/run/systemd/notify") == "/run/systemd/notify"
    assert parse_notify_address("@abc") == b"\0abc"
    with pytest.raises(NotifyError, match="vsock"):
        parse_notify_address("vsock:2:1234")
    with pytest.raises(NotifyError, match="empty"):
        parse_notify_address("")
    assert parse_watchdog("3000000", None, 42) == 3.0
    assert parse_watchdog("3000000", "42", 42) == 3.0
    assert parse_watchdog("3000000", "43", 42) is None
    assert parse_watchdog(None, None, 42) is None
    with pytest.raises(NotifyError, match="WATCHDOG_USEC='3s'"):
        parse_watchdog("3s", None, 42)
    with pytest.raises(NotifyError, match="WATCHDOG_USEC='0'"):
        parse_watchdog("0", None, 42)
    with pytest.raises(NotifyError, match="WATCHDOG_PID='me'"):
        parse_watchdog("1000", "me", 42)


def test_watchdog_cycles() -> None:
    assert watchdog_cycles(None, 1000.0) == 0
    assert watchdog_cycles(2.0, 1000.0) == 1000  # half of 2 s at 1 kHz
    assert watchdog_cycles(0.0001, 1000.0) == 1  # shorter than a cycle: every cycle
    with pytest.raises(NotifyError, match="cycle rate"):
        watchdog_cycles(1.0, 0.0)


def test_malformed_environment_disables_with_warning(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        n = Notifier.from_env({"NOTIFY_SOCKET": "relative/path", "WATCHDOG_USEC": "abc"})
    assert not n.enabled and n.watchdog_interval is None
    assert "relative/path" in caplog.text and "WATCHDOG_USEC='abc'" in caplog.text


def test_journal_formatter_prefixes_every_line_with_priority() -> None:
    fmt = JournalFormatter("%(name)s: %(message)s")
    rec = logging.LogRecord("exo_rt.loop", logging.ERROR, __file__, 1, "bus off\nsecond", None, None)
    assert fmt.format(rec) == "<3>exo_rt.loop: bus off\n<3>second"
    rec = logging.LogRecord("x", logging.WARNING, __file__, 1, "w", None, None)
    assert fmt.format(rec) == "<4>x: w"
    rec = logging.LogRecord("x", logging.DEBUG, __file__, 1, "d", None, None)
    assert fmt.format(rec) == "<7>x: d"
