"""exo-rt replay: record a real daemon session (daemon + plant emulator + `exo-rt ctl enable`,
udp_multicast in a private namespace, CAN log on), replay it offline through the same daemon
code and get zero mismatches; a tampered log and a changed gain are reported as mismatches."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from daemon_peers import bench_plant_toml
from exo_rt.can.netns import NetnsSession

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.netns, pytest.mark.timeout(240)]

# the bench emulator (tests/daemon_peers.py: configs/plant-bench.toml), with watchdogs that
# tolerate the scheduling gaps of 2 cores shared with other test runs: this test is about
# reproducing the commands, not timing
PLANT_TOML = bench_plant_toml(watchdog_ms=1000.0, decimation=10)


def daemon_config(tmp: Path, kd: float = 100.0) -> Path:
    text = (ROOT / "exo_rt" / "data" / "configs" / "exo7-bench-fd.toml").read_text()
    text = text.replace('map = "../dbc/exo7_fd.map.toml"', f'map = "{ROOT / "exo_rt" / "data" / "dbc" / "exo7_fd.map.toml"}"')
    # the peer's heartbeat is the panel here: a lapse of it on the loaded 2 cores must not e-stop the run
    text = text.replace("panel_required = true", "panel_required = false")
    text = text.replace("heartbeat_timeout_cycles = 20", "heartbeat_timeout_cycles = 1000")
    text = re.sub(r"Kd = [0-9.]+", f"Kd = {kd}", text)
    text += f'\n[recording]\ncan_log = "{tmp / "run.blf"}"\n'
    path = tmp / f"daemon-kd{kd:g}.toml"
    path.write_text(text)
    return path


def wait_log(handle, text: str, timeout: float, must: bool = True) -> bool:
    deadline = time.monotonic() + timeout
    while text not in handle.errors():
        if handle.poll() is not None:
            raise AssertionError(f"{handle.name} exited before {text!r}:\n{handle.errors()[-3000:]}")
        if time.monotonic() > deadline:
            if not must:
                return False
            raise AssertionError(f"{text!r} not seen within {timeout} s:\n{handle.errors()[-3000:]}")
        time.sleep(0.05)
    return True


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("replay")
    plant_cfg = tmp / "plant.toml"
    plant_cfg.write_text(PLANT_TOML)
    cfg = daemon_config(tmp)
    cmd = tmp / "panel.cmd"
    cmd.write_text("")
    with NetnsSession() as ns:
        plant = ns.spawn([sys.executable, "-m", "plant_emulator.cli", "--config", str(plant_cfg)], name="plant")
        # the panel: one peer process whose buttons are lines appended to a file (tests/daemon_peers.py),
        # no `exo-rt ctl` start-up per press (seconds each on the loaded cores)
        panel = ns.spawn([sys.executable, str(ROOT / "tests" / "daemon_peers.py"), str(cfg), "--commands",
                          str(cmd), "--out", str(tmp / "listen.jsonl"), "--hold-frames", "10"],
                         name="panel", cwd=str(ROOT))
        plant.wait_for_output("READY", timeout=180)  # first start compiles the numba kernels
        panel.wait_for_output("READY", timeout=60)
        daemon = ns.spawn([sys.executable, "-m", "exo_rt.cli", "run", "--config", str(cfg)], name="daemon")
        wait_log(daemon, "-> ready", 180)
        # the drives may have latched their watchdog fault while the daemon started (or on a
        # scheduling gap of the shared cores): reset (ignored unless in FAULT), then enable, as an
        # operator would, until the daemon runs
        for _attempt in range(6):
            for button in ("reset", "enable"):
                with cmd.open("a") as fh:
                    fh.write(button + "\n")
                time.sleep(0.3)
            if wait_log(daemon, "-> running", 3, must=False):
                break
        else:
            raise AssertionError(f"daemon never reached running:\n{daemon.errors()[-3000:]}")
        time.sleep(1.0)  # walking with adaptation: the commands depend on every input
        os.kill(daemon.pid, signal.SIGTERM)  # same pid namespace: only the network is private
        assert daemon.wait(timeout=30) == 0, daemon.errors()[-3000:]
        plant.kill()
        panel.kill()
    return tmp, cfg


def replay_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "exo_rt.cli", "replay", *args], capture_output=True,
                          text=True, timeout=180)


def test_replay_reproduces_every_sent_frame(session: tuple[Path, Path]) -> None:
    tmp, cfg = session
    assert (tmp / "run-left.blf").is_file() and (tmp / "run-right.blf").is_file()
    res = replay_cli(str(tmp / "run.blf"), "--config", str(cfg), "--json")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    out = json.loads(res.stdout)
    print(f"replay: {out['cycles']} cycles, {out['frames_compared']} frames compared, "
          f"{out['mismatch_cycles']} mismatching cycles, stop inferred at {out['shutdown_cycle']}")
    assert out["mismatch_cycles"] == 0 and out["mismatches"] == []
    assert out["cycles"] > 200  # cycles that ran; overruns on the shared cores skip many
    assert out["frames_compared"] > 8 * out["cycles"]  # SYNC on both buses + 7 DriveCmd each cycle
    kinds = [(t[1], t[2]) for t in out["transitions"]]
    assert ("ready", "running") in kinds and ("running", "safe_stop") in kinds
    assert kinds[-1][1] == "stopped"
    assert out["shutdown_cycle"] is not None


def _tamper(src: Path, dst: Path) -> tuple[int, int]:
    """Copy ``src`` with one data byte of one sent DriveCmd changed while RUNNING; (cycle index, id)."""
    msgs = list(can.LogReader(str(src)))
    sync_seen = 0
    target = None
    for i, m in enumerate(msgs):
        if not m.is_rx and m.arbitration_id == 1:
            sync_seen += 1
        if not m.is_rx and m.arbitration_id == 104 and sync_seen > 0 and target is None:
            if (bytes(m.data)[1] & 0x0F) == 1 and i > len(msgs) // 2:  # Mode = force (running)
                target = i
    assert target is not None
    data = bytearray(msgs[target].data)
    data[-1] ^= 0x01
    msgs[target].data = data
    with can.Logger(str(dst)) as w:
        for m in msgs:
            w.on_message_received(m)
    return target, msgs[target].arbitration_id


def test_one_changed_command_byte_is_reported(session: tuple[Path, Path], tmp_path: Path) -> None:
    tmp, cfg = session
    _tamper(tmp / "run-left.blf", tmp_path / "t-left.blf")
    res = replay_cli(str(tmp_path / "t-left.blf"), str(tmp / "run-right.blf"), "--config", str(cfg))
    assert res.returncode == 1, res.stdout + res.stderr
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("cycle ")]
    assert len(lines) == 1, res.stdout
    assert "bus left" in lines[0] and "expected 0x068" in lines[0] and "got 0x068" in lines[0]
    assert "1 cycles with mismatches" in res.stdout


def test_a_changed_gain_is_reported(session: tuple[Path, Path], tmp_path: Path) -> None:
    tmp, _ = session
    res = replay_cli(str(tmp / "run.blf"), "--config", str(daemon_config(tmp_path, kd=101.0)), "--json")
    assert res.returncode == 1, res.stderr[-3000:]
    out = json.loads(res.stdout)
    assert out["mismatch_cycles"] > 10  # every RUNNING cycle after the first differs
    first = out["mismatches"][0]
    assert first["expected"] != first["got"] and first["expected_id"] == first["got_id"]


def test_bad_inputs_name_the_problem(session: tuple[Path, Path], tmp_path: Path) -> None:
    tmp, cfg = session
    res = replay_cli(str(tmp_path / "nothing.blf"), "--config", str(cfg))
    assert res.returncode == 2 and "nothing.blf: no such log, nor the per-bus files" in res.stderr
    res = replay_cli(str(tmp / "run-left.blf"), "--config", str(cfg))
    assert res.returncode == 2 and "no log for bus(es) ['right']" in res.stderr
    empty = tmp_path / "x-left.asc"
    with can.Logger(str(empty)) as w:
        w.on_message_received(can.Message(arbitration_id=0x49, data=bytes(8), is_rx=True))
    res = replay_cli(str(empty), str(tmp / "run-right.blf"), "--config", str(cfg))
    assert res.returncode == 2 and "no SYNC frame sent by the daemon" in res.stderr
