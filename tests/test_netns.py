"""The private namespace harness: detection, refusal outside, and that nothing outlives it."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from exo_rt.can import netns
from exo_rt.can.netns import NetnsError, NetnsSession, in_private_netns, run_in_netns

pytestmark = pytest.mark.netns

PROBE = ("import json,os; from exo_rt.can.netns import *; "
         "print(json.dumps({'private': in_private_netns(), 'devs': netns_devices(), "
         "'ino': current_netns_inode()}))")


def _netns_inodes_in_use() -> set[int]:
    inodes = set()
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                inodes.add(os.stat(p / "ns" / "net").st_ino)
            except OSError:
                pass
    return inodes


def _gone(pid: int, within_s: float = 5.0) -> bool:
    """True once pid no longer runs (absent or a zombie); SIGKILL delivery is asynchronous."""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            return True
        if state in ("Z", "X"):
            return True
        time.sleep(0.02)
    return False


def test_root_namespace_is_not_private_even_with_forged_marker() -> None:
    assert not in_private_netns()
    env = dict(os.environ, EXO_RT_NETNS="1", EXO_RT_NETNS_INO=str(netns.current_netns_inode()))
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True)
    assert '"private": false' in out.stdout, out.stderr


def test_setup_refuses_in_root_namespace() -> None:
    with pytest.raises(NetnsError, match="not a fresh private namespace"):
        netns.setup_loopback_multicast()
    rc = subprocess.run([sys.executable, "-m", "exo_rt.can.netns", "exec", "--", "true"],
                        capture_output=True, text=True)
    assert rc.returncode != 0 and "not a fresh private namespace" in rc.stderr


def test_run_in_netns_is_private_loopback_only() -> None:
    import json

    res = run_in_netns([sys.executable, "-c", PROBE], timeout=30)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info == {"private": True, "devs": ["lo"], "ino": info["ino"]}
    assert info["ino"] != netns.current_netns_inode()
    assert info["ino"] not in _netns_inodes_in_use()  # gone with its process


def test_run_in_netns_timeout_kills_the_process_tree() -> None:
    with pytest.raises(subprocess.TimeoutExpired):
        run_in_netns(["sh", "-c", "sleep 300 & sleep 300"], timeout=1.0)
    survivors = subprocess.run(["pgrep", "-f", "sleep 300 & sleep 300"], capture_output=True, text=True)
    assert survivors.stdout.strip() == ""


def test_session_children_share_one_namespace_and_die_on_close() -> None:
    with NetnsSession() as ns:
        a = ns.spawn([sys.executable, "-c", PROBE], name="a")
        b = ns.spawn([sys.executable, "-c", PROBE], name="b")
        sleeper = ns.spawn(["sleep", "300"], name="sleeper")
        assert a.wait(20) == 0 and b.wait(20) == 0, a.errors() + b.errors()
        assert f'"ino": {ns.netns_inode}' in a.output() and f'"ino": {ns.netns_inode}' in b.output()
        assert '"private": true' in a.output()
        assert sleeper.poll() is None
        pid, ino = sleeper.pid, ns.netns_inode
    assert _gone(pid)
    assert ino not in _netns_inodes_in_use()


def test_session_reports_a_child_that_dies_before_ready() -> None:
    with NetnsSession() as ns:
        bad = ns.spawn([sys.executable, "-c", "import sys; sys.exit('boom')"], name="bad")
        with pytest.raises(NetnsError, match="bad exited .* before printing 'READY'"):
            bad.wait_for_output("READY", timeout=10)
        with pytest.raises(NetnsError, match="refused spawn"):
            ns.spawn(["/nonexistent/program"], name="ghost")


def test_killing_the_session_group_ends_children() -> None:
    ns = NetnsSession()
    try:
        sleeper = ns.spawn(["sleep", "300"], name="sleeper")
        os.killpg(ns._proc.pid, 9)  # the harness's last resort, e.g. after a crash of the test
        ns._proc.wait()
    finally:
        ns.close()
    assert _gone(sleeper.pid)
