"""Two real processes exchange frames over udp_multicast inside one private namespace."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

HELPERS = str(Path(__file__).with_name("netns_helpers.py"))

pytestmark = pytest.mark.netns


def test_1khz_22_frames_per_cycle_zero_loss_in_order(netns_session) -> None:
    cycles, per_cycle = 3000, 22  # 3 s at 1 kHz, 66,000 frames
    rx = netns_session.spawn([sys.executable, HELPERS, "receiver", "--cycles", str(cycles),
                              "--per-cycle", str(per_cycle)], name="rx")
    rx.wait_for_output("READY", timeout=15)
    tx = netns_session.spawn([sys.executable, HELPERS, "sender", "--cycles", str(cycles),
                              "--per-cycle", str(per_cycle)], name="tx")
    assert tx.wait(timeout=60) == 0, tx.errors()
    assert rx.wait(timeout=30) == 0, rx.errors()
    sent = json.loads(tx.output().splitlines()[-1])
    got = json.loads(rx.output().splitlines()[-1])
    assert sent["send_failed"] == 0
    assert sent["sent"] == cycles * per_cycle + 3
    assert got["ended"], got
    assert got["received"] == cycles * per_cycle, got
    assert got["lost"] == 0 and got["out_of_order"] == 0, got
    assert got["last_seq"] == cycles * per_cycle - 1
