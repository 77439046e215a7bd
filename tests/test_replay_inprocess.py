"""exo-rt replay on a session recorded in this process: the scripted session of
tests/frame_pin.py (virtual buses, the daemon's own CAN log) replays through ``Daemon.step`` with
zero mismatches, and a changed gain shows that the comparison can fail. (tests/test_replay.py
does the same with real processes in a private namespace.)"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import frame_pin  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory):
    log = tmp_path_factory.mktemp("rec") / "run.blf"
    cfg = frame_pin._config(ROOT, "fd", log)
    frame_pin.run(ROOT, "fd", cfg=cfg)
    return cfg, log


def test_the_recording_replays_bit_for_bit(recorded) -> None:
    from exo_rt.loop.replay import replay

    cfg, log = recorded
    res = replay(cfg, [log])
    assert res.cycles == frame_pin.CYCLES
    assert res.mismatch_cycles == 0 and res.mismatches == [], [str(m) for m in res.mismatches[:3]]
    assert res.frames_compared > 9 * res.cycles  # SYNC on both buses + 7 commands a cycle
    kinds = [(a, b) for _, a, b, _ in res.transitions]
    assert ("ready", "running") in kinds and ("running", "safe_stop") in kinds


def test_a_changed_gain_is_a_mismatch(recorded) -> None:
    from exo_rt.loop.replay import replay

    cfg, log = recorded
    imp = dict(cfg.controller.impedance, Kd=101.0)
    other = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, impedance=imp))
    res = replay(other, [log])
    assert res.mismatch_cycles > 10
    first = res.mismatches[0]
    assert first.cycle >= 40 and first.expected != first.got and first.expected_id == first.got_id
