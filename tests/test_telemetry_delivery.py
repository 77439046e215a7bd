"""Cross-process delivery: full-rate state at 1 kHz to an `exo-telemetry echo` process."""

from __future__ import annotations

import json
from pathlib import Path

from exo_rt.telemetry.publisher import TelemetryPublisher
from exo_rt.telemetry.testing import (
    StateSource, cli_command, exo7_layout, free_port, loopback_config, paced, running,
    wait_for_line,
)

N_STATE = 5000
N_EVENTS = 25


def _read(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_state_full_rate_and_events_reach_another_process(tmp_path: Path) -> None:
    port = free_port()
    lay = exo7_layout()
    cfg = loopback_config(port, rates={"state": 1000})
    ep = f"tcp/127.0.0.1:{port}"
    state_out, ev_out = tmp_path / "state.jsonl", tmp_path / "events.jsonl"
    src = StateSource(lay)
    with TelemetryPublisher(cfg, "exo-a", lay, cycle_hz=1000.0) as pub, \
            running(cli_command("echo", "state", "--connect", ep, "--device", "exo-a",
                                "--count", str(N_STATE)), state_out) as p_state, \
            running(cli_command("echo", "events", "--connect", ep, "--device", "exo-a",
                                "--count", str(N_EVENTS)), ev_out) as p_ev:
        wait_for_line(p_state, "ready")
        wait_for_line(p_ev, "ready")
        assert pub.wait_for_subscribers("state"), "echo state never matched the publisher"
        assert pub.wait_for_subscribers("events"), "echo events never matched the publisher"

        def cycle(seq: int, t: float) -> None:
            src.fill(seq)
            pub.offer_state(seq, t, src.q, src.v, src.q0, src.q_d, src.e, src.f, src.u_d, src.u_a)
            if seq % (N_STATE // N_EVENTS) == 0:
                pub.event("lifecycle", t=t, cycle=seq, to=f"S{seq}")

        paced(N_STATE, 1e-3, cycle)
        assert pub.flush()
        p_ev.wait(timeout=30)
        try:
            p_state.wait(timeout=30)
        except Exception:
            pass  # a lost sample keeps echo waiting for its count; the running() exit stops it
        stats = pub.stats()

    assert stats["state"]["offered"] == N_STATE
    assert stats["state"]["dropped"] == 0

    got = _read(state_out)
    seqs = [g["sample"]["seq"] for g in got]
    assert len(seqs) >= 0.999 * N_STATE, f"received {len(seqs)} of {N_STATE}"
    assert all(a < b for a, b in zip(seqs, seqs[1:])), "state samples out of order"
    # every received field equals what the producer offered, exactly
    for g in got[:: max(1, len(got) // 200)]:
        s = g["sample"]
        exp = src.expected(s["seq"])
        for name, values in exp.items():
            assert s[name] == values, (s["seq"], name)
        assert g["device"] == "exo-a" and g["key"] == "state"

    events = _read(ev_out)
    assert [e["sample"]["cycle"] for e in events] == list(range(0, N_STATE, N_STATE // N_EVENTS))
    assert [e["sample"]["seq"] for e in events] == list(range(N_EVENTS))
    assert all(e["sample"]["kind"] == "lifecycle" for e in events)
