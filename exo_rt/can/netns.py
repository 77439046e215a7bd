"""Private network namespace harness: the only place the project puts ``udp_multicast`` frames.

This kernel has no CAN driver, so processes exchange CAN frames through python-can's
``udp_multicast`` interface. Multicast in the machine's own namespace would leave the machine
(hop limit 1 still reaches the LAN, and joining a group sends membership reports), so the
project's harness runs every such process inside a fresh network namespace that holds nothing but
a loopback device with a multicast route.

How "private" is detected (``in_private_netns``)
    All of these must hold:

    * ``EXO_RT_NETNS=1`` and ``EXO_RT_NETNS_INO`` equal to the inode of ``/proc/self/ns/net``.
      The harness exports both after it set the namespace up; the inode makes a marker inherited
      by a process that later left the namespace useless.
    * ``/proc/net/dev`` (per namespace) lists no device but ``lo``: even if the marker were forged,
      a namespace without a physical or virtual link cannot reach another machine.
    * if ``/proc/1/ns/net`` is readable, its inode differs from ours. On this machine it is not
      readable (pid 1 is the VM's init), and inside ``unshare --net`` without ``--pid`` pid 1 is
      the host's init anyway, so this check alone could never be trusted.

Launchers
    ``netns_argv(cmd)``
        argv that runs ``cmd`` in a fresh namespace: ``unshare --net --fork --kill-child``, then
        ``python -m exo_rt.can.netns exec -- cmd`` which sets up loopback multicast, exports the
        markers and execs ``cmd``. ``--kill-child`` makes the namespace vanish with its processes.
    ``run_in_netns(cmd, timeout=...)``
        ``subprocess.run`` of the above in its own process group; the whole group is killed on
        timeout, error or KeyboardInterrupt.
    ``NetnsSession``
        one namespace shared by many processes (emulator, daemon, telemetry, test peers): a
        supervisor process inside the namespace spawns commands on request (JSON lines over its
        stdin/stdout) and returns their pids. Children get ``PR_SET_PDEATHSIG=SIGKILL`` and stay in
        the session's process group, so ``close()`` (or the supervisor's death, or a SIGKILL of
        the group) ends all of them, and with them the namespace. Use it as a context manager::

            with NetnsSession() as ns:
                rx = ns.spawn([sys.executable, "receiver.py"], name="rx")
                rx.wait_for_output("READY", timeout=10)
                tx = ns.spawn([sys.executable, "sender.py"], name="tx")
                assert tx.wait(timeout=30) == 0
                print(rx.output())

        Each child's stdout and stderr go to files in the session's directory (``handle.output()``,
        ``handle.errors()``), readable from outside the namespace.
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

NETNS_ENV = "EXO_RT_NETNS"
NETNS_INO_ENV = "EXO_RT_NETNS_INO"
MULTICAST_GROUP_V4 = "239.74.163.2"
_PR_SET_PDEATHSIG = 1


class NetnsError(RuntimeError):
    """The namespace harness cannot do what was asked (missing tool, not private, child failed)."""


def current_netns_inode() -> int:
    return os.stat("/proc/self/ns/net").st_ino


def netns_devices() -> list[str]:
    """Network devices of the calling process's namespace (``/proc/net/dev`` is per namespace)."""
    lines = Path("/proc/net/dev").read_text().splitlines()[2:]
    return [line.split(":", 1)[0].strip() for line in lines if ":" in line]


def _pid1_netns_inode() -> int | None:
    try:
        return os.stat("/proc/1/ns/net").st_ino
    except OSError:
        return None


def in_private_netns() -> bool:
    """True only inside a namespace made by this harness that cannot reach another machine."""
    if os.environ.get(NETNS_ENV) != "1":
        return False
    ino = current_netns_inode()
    if os.environ.get(NETNS_INO_ENV) != str(ino):
        return False
    if any(dev != "lo" for dev in netns_devices()):
        return False
    return _pid1_netns_inode() != ino


def _ip(*args: str) -> None:
    ip = shutil.which("ip") or "/sbin/ip"
    res = subprocess.run([ip, *args], capture_output=True, text=True)
    if res.returncode != 0:
        raise NetnsError(f"`ip {' '.join(args)}` failed: {res.stderr.strip()}")


def setup_loopback_multicast() -> None:
    """Bring lo up with multicast and route 224.0.0.0/4 to it; refuses outside a bare namespace.

    Run inside a fresh namespace only: in the machine's namespace the route would redirect the
    host's multicast, so any device besides ``lo`` makes this refuse before touching anything.
    """
    others = [dev for dev in netns_devices() if dev != "lo"]
    if others:
        raise NetnsError(
            "setup_loopback_multicast: this namespace has devices "
            f"{others}; it is not a fresh private namespace (run it via netns_argv/NetnsSession)"
        )
    _ip("link", "set", "lo", "up")
    _ip("link", "set", "lo", "multicast", "on")
    _ip("route", "replace", "224.0.0.0/4", "dev", "lo")
    os.environ[NETNS_ENV] = "1"
    os.environ[NETNS_INO_ENV] = str(current_netns_inode())


def _unshare_prefix() -> list[str]:
    unshare = shutil.which("unshare")
    if unshare is None:
        raise NetnsError("`unshare` (util-linux) not found; scripts/bootstrap installs it")
    return [unshare, "--net", "--fork", "--kill-child"]


def netns_argv(cmd: Sequence[str]) -> list[str]:
    """argv running ``cmd`` inside a fresh private namespace set up for loopback multicast."""
    if not cmd:
        raise NetnsError("netns_argv: empty command")
    return [*_unshare_prefix(), sys.executable, "-m", "exo_rt.can.netns", "exec", "--", *cmd]


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def run_in_netns(
    cmd: Sequence[str], timeout: float, env: dict[str, str] | None = None, cwd: str | None = None
) -> subprocess.CompletedProcess[str]:
    """Run ``cmd`` in a fresh namespace and return its output; the process group dies on timeout."""
    proc = subprocess.Popen(
        netns_argv(cmd), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=env, cwd=cwd, start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=timeout)
    except BaseException:
        _kill_group(proc)
        raise
    _kill_group(proc)  # stragglers the command left behind in the group
    return subprocess.CompletedProcess(list(cmd), proc.returncode, out, err)


@dataclass
class ChildHandle:
    """A process the supervisor started inside the session's namespace."""

    session: "NetnsSession"
    name: str
    pid: int
    stdout_path: Path
    stderr_path: Path

    def output(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    def errors(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def wait(self, timeout: float) -> int:
        """Exit status (negative: signal); raises NetnsError naming the child on timeout."""
        return self.session._request({"op": "wait", "pid": self.pid, "timeout": timeout},
                                     timeout + 5.0, what=f"wait for {self.name}")["returncode"]

    def poll(self) -> int | None:
        return self.session._request({"op": "poll", "pid": self.pid}, 5.0, what="poll")["returncode"]

    def kill(self) -> None:
        self.session._request({"op": "kill", "pid": self.pid}, 5.0, what=f"kill {self.name}")

    def wait_for_output(self, text: str, timeout: float) -> None:
        """Block until ``text`` appears in the child's stdout (a readiness line)."""
        deadline = time.monotonic() + timeout
        while text not in self.output():
            rc = self.poll()
            if rc is not None:
                raise NetnsError(
                    f"{self.name} exited ({rc}) before printing {text!r}; stderr:\n{self.errors()}"
                )
            if time.monotonic() > deadline:
                raise NetnsError(f"{self.name} did not print {text!r} within {timeout} s")
            time.sleep(0.02)


class NetnsSession:
    """One private namespace, a supervisor in it, and any number of children (see module doc)."""

    def __init__(self, start_timeout: float = 15.0, keep_dir: bool = False) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="exo-rt-netns-"))
        self._keep_dir = keep_dir  # children's output files; removed on close unless kept
        self._proc = subprocess.Popen(
            netns_argv([sys.executable, "-m", "exo_rt.can.netns", "supervise"]),
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=(self.dir / "supervisor.err").open("w"),
            text=True, bufsize=1, start_new_session=True,
        )
        self._children: list[ChildHandle] = []
        try:
            hello = self._read_reply(start_timeout, "supervisor start")
            self.netns_inode: int = int(hello["netns_inode"])
        except BaseException:
            self.close()
            raise

    def _read_reply(self, timeout: float, what: str) -> dict:
        import select

        assert self._proc.stdout is not None
        ready, _, _ = select.select([self._proc.stdout], [], [], timeout)
        line = self._proc.stdout.readline() if ready else ""
        if not line:
            err = (self.dir / "supervisor.err").read_text(errors="replace")
            raise NetnsError(f"netns supervisor gave no reply to {what} within {timeout} s: {err}")
        reply = json.loads(line)
        if not reply.get("ok"):
            raise NetnsError(f"netns supervisor refused {what}: {reply.get('error')}")
        return reply

    def _request(self, req: dict, timeout: float, what: str) -> dict:
        if self._proc.poll() is not None:
            raise NetnsError(f"netns supervisor is gone (exit {self._proc.returncode}); cannot {what}")
        assert self._proc.stdin is not None
        self._proc.stdin.write(json.dumps(req) + "\n")
        self._proc.stdin.flush()
        return self._read_reply(timeout, what)

    def spawn(self, argv: Sequence[str], name: str | None = None,
              env: dict[str, str] | None = None, cwd: str | None = None) -> ChildHandle:
        """Start ``argv`` inside the namespace; stdout/stderr go to files in ``self.dir``."""
        name = name or Path(argv[0]).name
        idx = len(self._children)
        out, err = self.dir / f"{idx}-{name}.out", self.dir / f"{idx}-{name}.err"
        reply = self._request({"op": "spawn", "argv": list(argv), "env": env, "cwd": cwd,
                               "stdout": str(out), "stderr": str(err)}, 15.0, what=f"spawn {name}")
        handle = ChildHandle(self, name, int(reply["pid"]), out, err)
        self._children.append(handle)
        return handle

    def close(self) -> None:
        """End every child and the supervisor; the namespace disappears with them."""
        if self._proc.poll() is None and self._proc.stdin is not None:
            try:
                self._proc.stdin.close()  # supervisor: EOF means terminate children and exit
                self._proc.wait(timeout=5.0)
            except (OSError, subprocess.TimeoutExpired):
                pass
        _kill_group(self._proc)
        if self._proc.stdout is not None:
            self._proc.stdout.close()
        if not self._keep_dir:
            shutil.rmtree(self.dir, ignore_errors=True)

    def __enter__(self) -> "NetnsSession":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---- inside the namespace ------------------------------------------------------------------

def _set_pdeathsig() -> None:
    # Children must not outlive a SIGKILLed supervisor: they would keep the namespace alive.
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def _supervise() -> int:
    setup_loopback_multicast()
    children: dict[int, subprocess.Popen] = {}

    def reply(**kw: object) -> None:
        sys.stdout.write(json.dumps({"ok": True, **kw}) + "\n")
        sys.stdout.flush()

    reply(netns_inode=current_netns_inode())
    for line in sys.stdin:
        req = json.loads(line)
        try:
            op = req["op"]
            if op == "spawn":
                env = dict(os.environ)
                env.update(req.get("env") or {})
                proc = subprocess.Popen(
                    req["argv"], stdin=subprocess.DEVNULL, stdout=open(req["stdout"], "w"),
                    stderr=open(req["stderr"], "w"), env=env, cwd=req.get("cwd"),
                    preexec_fn=_set_pdeathsig,
                )
                children[proc.pid] = proc
                reply(pid=proc.pid)
            elif op == "wait":
                try:
                    rc = children[req["pid"]].wait(timeout=req["timeout"])
                except subprocess.TimeoutExpired:
                    raise NetnsError(f"pid {req['pid']} still running after {req['timeout']} s")
                reply(returncode=rc)
            elif op == "poll":
                reply(returncode=children[req["pid"]].poll())
            elif op == "kill":
                children[req["pid"]].kill()
                children[req["pid"]].wait()
                reply()
            else:
                raise NetnsError(f"unknown op {op!r}")
        except Exception as exc:  # a bad request must not kill the supervisor and its children
            sys.stdout.write(json.dumps({"ok": False, "error": f"{type(exc).__name__}: {exc}"}) + "\n")
            sys.stdout.flush()
    for proc in children.values():
        if proc.poll() is None:
            proc.terminate()
    for proc in children.values():
        try:
            proc.wait(timeout=3.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return 0


def _main(argv: list[str]) -> int:
    if argv[:1] == ["exec"]:
        cmd = argv[2:] if argv[1:2] == ["--"] else argv[1:]
        setup_loopback_multicast()
        os.execvp(cmd[0], cmd)
    if argv[:1] == ["supervise"]:
        return _supervise()
    print("usage: python -m exo_rt.can.netns exec -- CMD... | supervise  (inside unshare --net)",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
