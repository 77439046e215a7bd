"""`exo-telemetry foxglove`: a real Foxglove WebSocket client receives the samples; MCAP reads back.

Protocol foxglove.sdk.v1 spoken by hand in the test (JSON ops as text frames, messageData as
binary frames: opcode 0x01, u32 subscription id, u64 log time ns, payload), so the test checks the
wire a Foxglove app would see, not the SDK's own view of it.
"""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import websocket  # websocket-client
from mcap.reader import make_reader

from dashboards.foxglove_bridge import topic_for
from exo_rt.telemetry.publisher import TelemetryPublisher
from exo_rt.telemetry.testing import (StateSource, cli_command, exo7_layout, free_port,
                                      loopback_config, running, wait_for_line)

DEVICE = "exo-fox"
MESSAGE_DATA = 0x01
WANT = 40  # state samples the client must receive in order


def produce(pub: TelemetryPublisher, stop: threading.Event) -> None:
    src = StateSource(pub.layout)
    z = np.zeros(7)
    seq = 0
    t0 = time.monotonic()
    while not stop.is_set():
        delay = t0 + seq / 200.0 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        src.fill(seq)
        pub.offer_state(seq, seq / 200.0, src.q, src.v, src.q0, src.q_d, src.e, src.f, src.u_d,
                        src.u_a)
        pub.offer_adapt(seq, seq / 200.0, np.full(4, 2.0), np.ones(4), z, np.nan,
                        np.array([50.0, 1.0, 16.0, 5.12]))
        pub.offer_timing(seq, seq / 200.0, 5e-3, 1e-5, 3e-4, 0)
        seq += 1


def recv_json_op(ws: websocket.WebSocket, op: str, deadline: float) -> dict[str, Any]:
    while time.monotonic() < deadline:
        frame = ws.recv()
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg.get("op") == op:
                return msg
    raise TimeoutError(f"no {op!r} from the bridge")


def advertised(ws: websocket.WebSocket, topic: str, deadline: float) -> dict[str, Any]:
    """Channels are advertised when the bridge first sees each key, so keep reading advertise ops."""
    while time.monotonic() < deadline:
        for ch in recv_json_op(ws, "advertise", deadline)["channels"]:
            if ch["topic"] == topic:
                return ch
    raise TimeoutError(f"{topic} never advertised")


def receive_samples(ws: websocket.WebSocket, sub_id: int, n: int,
                    deadline: float) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    while len(out) < n and time.monotonic() < deadline:
        frame = ws.recv()
        if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
            sid, _log_ns = struct.unpack_from("<IQ", frame, 1)
            assert sid == sub_id
            out.append(json.loads(frame[13:]))
    return out


def test_foxglove_client_receives_samples_and_mcap_reads_back(tmp_path: Path) -> None:
    zport, wport = free_port(), free_port()
    mcap_path = tmp_path / "bridge.mcap"
    cfg = loopback_config(zport, rates={"state": 200, "adapt": 50, "timing": 50, "bus": 0,
                                        "health": 0})
    stop = threading.Event()
    src = StateSource(exo7_layout())
    with TelemetryPublisher(cfg, DEVICE, exo7_layout(), cycle_hz=200.0) as pub:
        th = threading.Thread(target=produce, args=(pub, stop), daemon=True)
        th.start()
        try:
            cmd = cli_command("foxglove", "--connect", f"tcp/127.0.0.1:{zport}", "--port",
                              str(wport), "--mcap", str(mcap_path), "--device", DEVICE)
            with running(cmd) as proc:
                wait_for_line(proc, "ready")
                deadline = time.monotonic() + 30
                ws = websocket.create_connection(f"ws://127.0.0.1:{wport}", timeout=10,
                                                 subprotocols=["foxglove.sdk.v1"])
                try:
                    assert ws.subprotocol == "foxglove.sdk.v1"
                    info = recv_json_op(ws, "serverInfo", deadline)
                    ch = advertised(ws, topic_for(DEVICE, "state"), deadline)
                    ws.send(json.dumps({"op": "subscribe",
                                        "subscriptions": [{"id": 7, "channelId": ch["id"]}]}))
                    samples = receive_samples(ws, 7, WANT, deadline)
                finally:
                    ws.close()
                proc.send_signal(signal.SIGINT)
                assert proc.wait(timeout=20) == 0
        finally:
            stop.set()
            th.join(timeout=10)

    assert info["name"] == "exo-rt"
    assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
    schema = json.loads(ch["schema"])
    assert schema["properties"]["q"]["maxItems"] == 7
    assert len(samples) == WANT
    seqs = [s["seq"] for s in samples]
    assert all(b > a for a, b in zip(seqs, seqs[1:])), seqs  # advancing, in order
    for s in samples[:: WANT // 4]:  # the values are the published ones, field by field
        assert s["q"] == src.expected(s["seq"])["q"]
        assert s["f"] == src.expected(s["seq"])["f"]

    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        by_topic: dict[str, list[int]] = {}
        encodings = set()
        for schema_rec, channel, message in reader.iter_messages():
            by_topic.setdefault(channel.topic, []).append(json.loads(message.data)["seq"])
            encodings.add((channel.message_encoding, schema_rec.encoding))
    assert encodings == {("json", "jsonschema")}
    state = by_topic[topic_for(DEVICE, "state")]
    assert len(state) >= WANT and all(b > a for a, b in zip(state, state[1:]))
    assert set(samples[0].keys()) >= {"seq", "t", "q", "q_d", "f"}
    assert topic_for(DEVICE, "adapt") in by_topic and topic_for(DEVICE, "timing") in by_topic


def test_bridge_refuses_an_existing_mcap(tmp_path: Path) -> None:
    existing = tmp_path / "old.mcap"
    existing.write_bytes(b"keep me")
    r = subprocess.run(cli_command("foxglove", "--port", "0", "--mcap", str(existing)),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "already exists" in r.stderr and str(existing) in r.stderr
    assert existing.read_bytes() == b"keep me"


@pytest.mark.parametrize("args, message", [
    (["--port", "70000"], "outside 0..65535"),
    (["--host", "example.org"], "not an IP address"),
    (["--port", "x"], "not a port number"),
])
def test_bridge_cli_rejects_bad_arguments(args: list[str], message: str) -> None:
    r = subprocess.run(cli_command("foxglove", *args), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and message in r.stderr
