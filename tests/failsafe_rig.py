"""The bench for the fail-safe process tests (tests/test_failsafe_*.py): emulator with its truth
record, the panel/listener peer, daemons started and killed by the tests, in one namespace.

Built on tests/test_daemon_bench.py's ``Bench`` and tests/test_reliability_fuzz.py's start-up
priorities (helpers start at SCHED_FIFO 5, the emulator runs at 20 like the daemon, the listener
at 30 above both). Differences: the emulator's drive watchdog is the test's (``watchdog_ms``),
and every emulator this rig starts writes its truth (``Rig.stop_plant`` returns it), because the
tests assert on what the plant really did: the drives' outputs and states step by step.

Emulator time: the truth has one row per physics step (decimation 1), so rows are steps; the
drive watchdog counts steps (plant_emulator/nodes/drive.py). While held (``start = "on_enable"``)
the plant's t stands still, so milliseconds of emulator time are taken as steps x dt.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from daemon_peers import bench_plant_toml  # noqa: E402
from test_daemon_bench import (DAEMON_CFG, ROOT, Bench, JsonlTail, _rt_prefix, _wait_log,  # noqa: E402
                               daemon_config)
from test_reliability_fuzz import (LISTENER_PRIO, PLANT_PRIO, STARTUP_PRIO, check_commands,  # noqa: E402
                                   press_and_wait, set_rt, start_daemon, stop_all, wait_listener)

__all__ = ["DAEMON_CFG", "ROOT", "Rig", "_wait_log", "check_commands", "daemon_config", "drive_codes",
           "JsonlTail", "press_and_wait", "rig_session", "start_daemon", "wait_listener"]


# A press (panel frames with the button at 1) is an edge for the daemon only if one of its cycles
# reads a frame of it: a cycle that spans the whole press and its release misses it (measured on
# the loaded 2 cores: cycle period p99 36 ms, max 2 s, and three 30 ms presses in a row lost).
HOLD_FRAMES = 10


def drive_codes() -> tuple[int, int]:
    """(Status code of "fault", Fault code of "watchdog") from the reference DBC's value tables."""
    from exo_rt.can.dbcload import load_dbc

    msg = load_dbc(ROOT / "exo_rt" / "data" / "dbc" / "exo7_fd.dbc").get_message_by_name("DriveFb_knee_l")
    by = {s.name: {str(v): int(k) for k, v in (s.choices or {}).items()} for s in msg.signals}
    return by["Status"]["fault"], by["Fault"]["watchdog"]


@dataclass
class Rig(Bench):
    watchdog_ms: float = 250.0
    free_run_after: float = 200.0  # lockstep: periods without SYNC before it steps on its own clock
    clock: str = "lockstep"  # or "free": the emulator's physics on the wall clock (real time)
    dt: float = 0.001

    def spawn_plant(self, name: str) -> Any:
        """A fresh emulator (held at the user's initial posture) writing ``self.truth``."""
        from plant_emulator.faults.control import send_control

        self.truth = self.tmp / f"truth-{self.plants_started}.npz"
        self.plants_started += 1
        cfg = self.tmp / f"plant-{name}.toml"
        cfg.write_text(bench_plant_toml(watchdog_ms=self.watchdog_ms, free_run_after_periods=self.free_run_after,
                                        decimation=1, clock=self.clock))
        plant = self.ns.spawn([*_rt_prefix(STARTUP_PRIO), sys.executable, "-m", "plant_emulator.cli",
                               "--config", str(cfg), "--control", str(self.sock), "--truth", str(self.truth)],
                              name=name, cwd=str(ROOT))
        plant.wait_for_output("READY", timeout=60)
        ready = json.loads(plant.output().split("READY ", 1)[1].splitlines()[0])
        self.dt = float(ready["dt"])
        assert ready["watchdog_steps"] == round(self.watchdog_ms * 1e-3 / self.dt), ready
        end = time.monotonic() + 10  # the control socket is bound after READY is printed
        while True:
            try:
                if send_control(self.sock, {"cmd": "status"})["ok"]:
                    break
            except Exception:
                assert time.monotonic() < end and plant.poll() is None, plant.errors()[-2000:]
                time.sleep(0.05)
        set_rt(plant.pid, PLANT_PRIO)
        self.plant = plant
        return plant

    def stop_plant(self) -> dict[str, np.ndarray]:
        """SIGTERM the emulator (it saves its truth) and load that truth."""
        from plant_emulator.truth import load_truth

        if self.plant.poll() is None:
            os.kill(self.plant.pid, signal.SIGTERM)
        assert self.plant.wait(timeout=30) == 0, self.plant.errors()[-2000:]
        return load_truth(self.truth)

    def arm(self, d: Any, pos: int = 0) -> int:
        """Bench.arm after a start-up that may take minutes: imports, the model and the compiled
        kernels' cache, at SCHED_FIFO 5 under two cores' worth of other benches (seen: > 60 s)."""
        _wait_log(d, "-> ready", 300, pos)
        return super().arm(d, pos)

    def all_enabled(self) -> bool:
        drives = self.control({"cmd": "status"})["drives"]
        return all(v["status"] == "enabled" for v in drives.values())


def rig_session(tmp: Path, watchdog_ms: float, free_run_after: float = 200.0,
                peer_args: tuple[str, ...] = (), clock: str = "lockstep") -> Iterator[Rig]:
    """Namespace, listener peer and a first emulator; everything stopped and removed at the end."""
    from exo_rt.can.netns import NetnsSession

    if shutil.which("unshare") is None:
        raise AssertionError("unshare (util-linux) is missing; run scripts/bootstrap")
    cmd = tmp / "panel.cmd"
    cmd.write_text("")
    ns = NetnsSession()
    try:
        prio = ["--rt-priority", str(LISTENER_PRIO)] if _rt_prefix() else []
        peer = ns.spawn([*_rt_prefix(STARTUP_PRIO), sys.executable, str(ROOT / "tests" / "daemon_peers.py"),
                         str(DAEMON_CFG), "--commands", str(cmd), "--out", str(tmp / "listen.jsonl"), *prio,
                         "--hold-frames", str(HOLD_FRAMES), *peer_args],
                        name="peer", cwd=str(ROOT))
        peer.wait_for_output("READY", timeout=60)
        rig = Rig(ns, tmp, None, peer, tmp / "plant.sock", cmd, tmp / "listen.jsonl",  # type: ignore[arg-type]
                  tmp / "truth-0.npz", watchdog_ms=watchdog_ms, free_run_after=free_run_after,
                  clock=clock)
        rig.spawn_plant("plant")
        yield rig
    finally:
        stop_all(ns)
