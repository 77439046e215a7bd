"""Browser dashboard: static page + a Server-Sent Events stream of decoded telemetry.

The Zenoh subscriber callback only stores the latest sample per key (O(1), no queue), and each
browser connection samples that store at `rate_hz`. So a slow browser can never back up the
subscriber: samples in between are skipped and counted, not queued. The plotting library is
plotly.js served from the installed `plotly` PyPI package, so the page fetches nothing remote.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any

from exo_rt.telemetry.encoding import record_to_dict, to_json
from exo_rt.telemetry.schema import ALL_KEYS
from exo_rt.telemetry.subscriber import Message, TelemetrySubscriber, query_info
from exo_rt.telemetry.zenoh_config import ZenohSettings

WEB_DIR = Path(str(resources.files("dashboards") / "web"))  # package data
STATIC = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/index.html": ("index.html", "text/html; charset=utf-8"),
    "/app.js": ("app.js", "text/javascript; charset=utf-8"),
    "/style.css": ("style.css", "text/css; charset=utf-8"),
}
PLOTLY_PATH = "/vendor/plotly.min.js"
MAX_EVENTS_KEPT = 200  # recent events replayed to a new browser so the log is not empty


def plotly_js() -> Path:
    """plotly.min.js as shipped inside the installed plotly package (never fetched at run time)."""
    try:
        path = resources.files("plotly") / "package_data" / "plotly.min.js"
    except ModuleNotFoundError:
        raise FileNotFoundError("the `plotly` Python package is not installed "
                                "(scripts/bootstrap installs it)") from None
    p = Path(str(path))
    if not p.is_file():
        raise FileNotFoundError(f"plotly.min.js not found in the plotly package at {p}")
    return p


@dataclass
class Latest:
    """The newest sample of each key, with counters; written by the Zenoh thread."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    samples: dict[str, dict[str, Any]] = field(default_factory=dict)
    received: dict[str, int] = field(default_factory=lambda: {k: 0 for k in ALL_KEYS})
    events: list[dict[str, Any]] = field(default_factory=list)
    events_total: int = 0
    layout: dict[str, Any] | None = None
    device: str | None = None
    info: dict[str, Any] | None = None  # the device's info reply: carries the joint names

    def on_message(self, msg: Message) -> None:
        if msg.key == "events":
            assert msg.event is not None
            with self.lock:
                self.events.append(msg.event)
                del self.events[:-MAX_EVENTS_KEPT]
                self.events_total += 1
                self.received["events"] += 1
            return
        assert msg.records is not None and msg.header is not None
        n = len(msg.records)
        if n == 0:
            return
        # Only the last record of a batch can be shown; converting the others would be wasted.
        last = record_to_dict(msg.records[-1])
        with self.lock:
            self.samples[msg.key] = last
            self.received[msg.key] += n
            if self.layout is None:
                self.layout = msg.header.layout.to_dict()
                self.device = msg.device

    def snapshot(self) -> tuple[dict[str, dict[str, Any]], dict[str, int], int,
                                dict[str, Any] | None, str | None]:
        with self.lock:
            lay = self.layout
            if self.info is not None and isinstance(self.info.get("layout"), dict):
                lay = self.info["layout"]
            return dict(self.samples), dict(self.received), self.events_total, lay, self.device

    def events_since(self, total_seen: int) -> list[dict[str, Any]]:
        with self.lock:
            new = self.events_total - total_seen
            return list(self.events[-new:]) if new > 0 else []


@dataclass
class ClientCursor:
    """What one browser has been sent, so each frame carries only what is new."""

    last_seq: dict[str, int] = field(default_factory=dict)
    sent: dict[str, int] = field(default_factory=lambda: {k: 0 for k in ALL_KEYS})
    events_seen: int = 0
    frames: int = 0


def build_frame(latest: Latest, cur: ClientCursor, sub_stats: dict[str, int]) -> dict[str, Any]:
    """One SSE frame: new samples per key (latest only), new events, and delivery counts.

    `skipped` = received by the server but never shown to this browser (decimation), so the
    page can tell a quiet daemon from a decimated stream.
    """
    samples, received, ev_total, layout, device = latest.snapshot()
    frame: dict[str, Any] = {"frame": cur.frames, "device": device, "layout": layout}
    for key, d in samples.items():
        seq = int(d.get("seq", -1))
        if cur.last_seq.get(key) == seq:
            continue
        cur.last_seq[key] = seq
        cur.sent[key] += 1
        frame[key] = d
    events = latest.events_since(cur.events_seen)
    cur.events_seen = ev_total
    cur.sent["events"] += len(events)
    frame["events"] = events
    frame["counts"] = {
        "received": received,
        "sent": dict(cur.sent),
        "skipped": {k: max(0, received[k] - cur.sent[k]) for k in ALL_KEYS if k != "events"},
        **sub_stats,
    }
    cur.frames += 1
    return frame


class DashboardServer:
    """HTTP server on `host:port` (loopback by default) fed by a TelemetrySubscriber."""

    def __init__(self, settings: ZenohSettings, device: str = "*", host: str = "127.0.0.1",
                 port: int = 8080, rate_hz: float = 30.0) -> None:
        if not 0 < rate_hz <= 200:
            raise ValueError(f"rate_hz must be in (0, 200], got {rate_hz}")
        self.rate_hz = rate_hz
        self.latest = Latest()
        self.stop_event = threading.Event()
        self._plotly = plotly_js()
        try:
            self._httpd = ThreadingHTTPServer((host, port), self._handler_class())
        except OSError as exc:
            raise OSError(f"cannot listen on http://{host}:{port}/: {exc.strerror}") from exc
        self._httpd.daemon_threads = True
        try:
            self.subscriber = TelemetrySubscriber(settings, device, ALL_KEYS,
                                                  callback=self.latest.on_message)
        except Exception:
            self._httpd.server_close()
            raise
        self.device = device
        self._thread: threading.Thread | None = None
        self._info_thread: threading.Thread | None = None

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._httpd.server_address[:2]
        return str(host), int(port)

    @property
    def url(self) -> str:
        host, port = self.address
        return f"http://{host}:{port}/"

    def sub_stats(self) -> dict[str, int]:
        return {"decode_errors": self.subscriber.decode_errors}

    def start(self) -> None:
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="dashboard-http",
                                        kwargs={"poll_interval": 0.2}, daemon=True)
        self._thread.start()
        self._info_thread = threading.Thread(target=self._fetch_info, name="dashboard-info",
                                             daemon=True)
        self._info_thread.start()

    def _fetch_info(self) -> None:
        """Binary headers carry only sizes; joint and link names come from exo/<id>/info."""
        while not self.stop_event.is_set():
            device = self.latest.device
            if device is not None:
                try:
                    replies = query_info(self.subscriber.session, device, timeout=1.0)
                except Exception:  # session closing under us at shutdown
                    return
                if replies:
                    with self.latest.lock:
                        self.latest.info = replies[0]
                    return
            self.stop_event.wait(0.5)

    def close(self) -> None:
        self.stop_event.set()  # ends the SSE loops and the info thread
        if self._info_thread is not None:
            self._info_thread.join(timeout=5)
        self._httpd.shutdown()
        self._httpd.server_close()
        self.subscriber.close()

    def _handler_class(self) -> type[BaseHTTPRequestHandler]:
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, fmt: str, *args: Any) -> None:
                pass  # one line per request would drown the tool's own output

            def do_GET(self) -> None:  # noqa: N802 (http.server naming)
                path = self.path.split("?", 1)[0]
                if path in STATIC:
                    name, ctype = STATIC[path]
                    self._send_file(WEB_DIR / name, ctype)
                elif path == PLOTLY_PATH:
                    self._send_file(server._plotly, "text/javascript; charset=utf-8")
                elif path == "/stream":
                    self._stream()
                elif path == "/api/status":
                    self._send_json(server.status())
                else:
                    self.send_error(HTTPStatus.NOT_FOUND, f"no such page {path}")

            def _send_file(self, path: Path, ctype: str) -> None:
                body = path.read_bytes()
                self.send_response(HTTPStatus.OK)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-cache")
                self.end_headers()
                self.wfile.write(body)

            def _send_json(self, obj: dict[str, Any]) -> None:
                body = to_json(obj).encode()
                self.send_response(HTTPStatus.OK)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def _stream(self) -> None:
                self.send_response(HTTPStatus.OK)
                self.send_header("Content-Type", "text/event-stream")
                self.send_header("Cache-Control", "no-cache")
                self.send_header("Connection", "close")
                self.end_headers()
                self.close_connection = True
                server.stream_to(self.wfile)

        return Handler

    def status(self) -> dict[str, Any]:
        _, received, ev_total, layout, device = self.latest.snapshot()
        return {"device": device, "layout": layout, "received": received,
                "events": ev_total, **self.sub_stats()}

    def stream_to(self, wfile: Any) -> None:
        """Write SSE frames on absolute deadlines until the client leaves or the server stops."""
        cur = ClientCursor()
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        try:
            wfile.write(b"retry: 1000\n\n")
            while not self.stop_event.is_set():
                frame = build_frame(self.latest, cur, self.sub_stats())
                wfile.write(b"data: " + to_json(frame).encode() + b"\n\n")
                wfile.flush()
                next_t += period
                delay = next_t - time.monotonic()
                if delay < 0:  # fell behind (browser slow): skip frames rather than burst
                    next_t = time.monotonic()
                    delay = 0.0
                self.stop_event.wait(delay)
        except (BrokenPipeError, ConnectionResetError):
            return


def serve(settings: ZenohSettings, device: str, host: str, port: int, rate_hz: float,
          stop: Any, seconds: float | None = None) -> int:
    """Run the dashboard until `stop` is truthy (SIGINT/SIGTERM) or `seconds` passed."""
    srv = DashboardServer(settings, device, host, port, rate_hz)
    try:
        srv.start()
        print(f"dashboard on {srv.url} (device {device}, {rate_hz:g} Hz to the browser)",
              file=sys.stderr, flush=True)
        print("ready", file=sys.stderr, flush=True)
        deadline = time.monotonic() + seconds if seconds else None
        while not stop and (deadline is None or time.monotonic() < deadline):
            time.sleep(0.1)
    finally:
        srv.close()
    return 0

