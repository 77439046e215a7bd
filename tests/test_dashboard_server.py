"""`exo-telemetry serve` without a browser: static files, the vendored plotly.js, the SSE stream.

Real Zenoh publisher, real subprocess, real HTTP over loopback.
"""

from __future__ import annotations

import json
import socket
import subprocess
import threading
import time
import urllib.error
import urllib.request
from typing import Any, Iterator

import numpy as np
import pytest

from dashboards.webserver import plotly_js
from exo_rt.telemetry.publisher import TelemetryPublisher
from exo_rt.telemetry.testing import (cli_command, exo7_layout, free_port, loopback_config,
                                      running, wait_for_line)

DEVICE = "exo-srv"


def produce(pub: TelemetryPublisher, stop: threading.Event) -> None:
    z = np.zeros(7)
    seq = 0
    while not stop.wait(0.005):
        q = np.full(7, 0.001 * seq)
        pub.offer_state(seq, seq * 0.005, q, z, q, q, z, z, z, z)
        pub.offer_health(seq, seq * 0.005, "ARMED", 0)
        seq += 1


@pytest.fixture(scope="module")
def server() -> Iterator[str]:
    zport, http = free_port(), free_port()
    cfg = loopback_config(zport, rates={"state": 200, "health": 10, "adapt": 0, "timing": 0,
                                        "bus": 0})
    stop = threading.Event()
    with TelemetryPublisher(cfg, DEVICE, exo7_layout(), cycle_hz=200.0) as pub:
        th = threading.Thread(target=produce, args=(pub, stop), daemon=True)
        th.start()
        try:
            cmd = cli_command("serve", "--connect", f"tcp/127.0.0.1:{zport}", "--port", str(http),
                              "--rate", "20")
            with running(cmd) as proc:
                wait_for_line(proc, "ready")
                yield f"http://127.0.0.1:{http}"
        finally:
            stop.set()
            th.join(timeout=10)


def get(url: str) -> tuple[int, str, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return r.status, r.headers["Content-Type"], r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers["Content-Type"], e.read()


def sse_frames(url: str, n: int, timeout: float = 20.0) -> list[dict[str, Any]]:
    """Read `n` data frames that carry a state sample and the joint names.

    The names come from the device's info reply, which the server asks for once it has seen the
    device, so the first frames may still carry the header's placeholder names.
    """
    out: list[dict[str, Any]] = []
    deadline = time.monotonic() + timeout
    with urllib.request.urlopen(url, timeout=10) as r:
        assert r.headers["Content-Type"] == "text/event-stream"
        while len(out) < n and time.monotonic() < deadline:
            line = r.readline()
            if line.startswith(b"data: "):
                frame = json.loads(line[6:])
                lay = frame.get("layout") or {}
                if "state" in frame and lay.get("joint_names", [""])[0] == "torso":
                    out.append(frame)
    return out


def test_page_and_plotly_are_served_locally(server: str) -> None:
    status, ctype, body = get(server + "/")
    assert status == 200 and ctype.startswith("text/html")
    html = body.decode()
    assert 'src="/vendor/plotly.min.js"' in html
    assert "http://" not in html and "https://" not in html  # nothing fetched from elsewhere
    status, ctype, body = get(server + "/vendor/plotly.min.js")
    assert status == 200 and "javascript" in ctype
    assert body == plotly_js().read_bytes()  # the file of the installed plotly package
    assert get(server + "/nope")[0] == 404


def test_stream_carries_new_decimated_samples_and_counts(server: str) -> None:
    frames = sse_frames(server + "/stream", 10)
    assert len(frames) == 10
    seqs = [f["state"]["seq"] for f in frames]
    assert all(b > a for a, b in zip(seqs, seqs[1:])), seqs  # every frame carries a newer sample
    last = frames[-1]
    assert last["device"] == DEVICE
    assert last["layout"]["joint_names"][1] == "hip_l"  # names from the device's info reply
    assert last["state"]["q"][0] == pytest.approx(0.001 * last["state"]["seq"])
    c = last["counts"]
    # 200 Hz in, 20 frames/s out: most samples are skipped, and the counts add up
    assert c["skipped"]["state"] > 0
    assert c["received"]["state"] >= c["sent"]["state"] + c["skipped"]["state"] - 1
    assert c["decode_errors"] == 0
    status = json.loads(get(server + "/api/status")[2])
    assert status["device"] == DEVICE and status["received"]["state"] > 0


def test_serve_listens_on_loopback_only_by_default(server: str) -> None:
    port = int(server.rsplit(":", 1)[1])
    with socket.socket() as s:
        assert s.connect_ex(("127.0.0.1", port)) == 0
    # `ss` (iproute2, installed by scripts/bootstrap) lists every socket listening on the port
    out = subprocess.run(["ss", "-ltnH", f"sport = :{port}"], capture_output=True, text=True,
                         check=True)
    listening = [line.split()[3] for line in out.stdout.splitlines() if line.strip()]
    assert listening == [f"127.0.0.1:{port}"], listening


@pytest.mark.parametrize("args, message", [
    (["--port", "-1"], "outside 0..65535"),
    (["--rate", "0"], "must be in (0, 200]"),
    (["--rate", "fast"], "not a number"),
    (["--host", "localhost"], "not an IP address"),
])
def test_serve_rejects_bad_arguments(args: list[str], message: str) -> None:
    r = subprocess.run(cli_command("serve", *args), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and message in r.stderr, r.stderr


def test_serve_reports_a_busy_port() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run(cli_command("serve", "--port", str(port)), capture_output=True,
                           text=True, timeout=60)
    assert r.returncode == 2
    assert f"cannot listen on http://127.0.0.1:{port}/" in r.stderr, r.stderr
