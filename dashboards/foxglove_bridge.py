"""Foxglove bridge: telemetry re-published through the Foxglove SDK's WebSocket server and MCAP.

One Foxglove channel per `/exo/<device>/<key>`, JSON messages with the same JSON schemas as
`exo-telemetry record`, so Foxglove's plot panels can address fields (`.q[2]`, `.p_hat[0]`).
Both sinks (WebSocket server, MCAP file) hang off one private foxglove.Context, so a bridge in
a process never mixes with other SDK users there.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import foxglove

from exo_rt.telemetry.encoding import to_json
from exo_rt.telemetry.recorder import json_schema
from exo_rt.telemetry.schema import ALL_KEYS
from exo_rt.telemetry.subscriber import Message, TelemetrySubscriber
from exo_rt.telemetry.zenoh_config import ZenohSettings


def topic_for(device: str, key: str) -> str:
    """Foxglove topics start with '/', like ROS names, which its panels expect."""
    return f"/exo/{device}/{key}"


class FoxgloveBridge:
    """Zenoh telemetry -> foxglove.Channel.log, to a WebSocket server and optionally an MCAP."""

    def __init__(self, settings: ZenohSettings, device: str = "*", host: str = "127.0.0.1",
                 port: int = 8765, mcap: Path | None = None) -> None:
        self.context = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        self.samples = 0
        self._mcap: Any = None
        self.server = foxglove.start_server(name="exo-rt", host=host, port=port,
                                            context=self.context)
        try:
            if mcap is not None:
                # allow_overwrite stays False: a restarted bridge must not erase the last run
                self._mcap = foxglove.open_mcap(str(mcap), context=self.context)
            self.subscriber = TelemetrySubscriber(settings, device, ALL_KEYS)
        except Exception:
            self._close_sinks()
            raise

    @property
    def port(self) -> int:
        return int(self.server.port)

    def channel(self, msg: Message) -> foxglove.Channel:
        topic = topic_for(msg.device, msg.key)
        ch = self._channels.get(topic)
        if ch is None:
            lay = msg.header.layout if msg.header is not None else None
            meta = {"key": msg.key, "device": msg.device, "schema_version": "1"}
            if lay is not None:
                meta["layout"] = json.dumps(lay.to_dict())
            ch = foxglove.Channel(topic, schema=json_schema(msg.key, lay), context=self.context,
                                  metadata=meta)
            self._channels[topic] = ch
        return ch

    def forward(self, msg: Message) -> None:
        ch = self.channel(msg)
        for d in msg.dicts():
            # to_json, not the SDK's json.dumps: NaN must become null for strict JSON readers
            ch.log(to_json(d).encode(), log_time=time.time_ns())
            self.samples += 1

    def pump(self, timeout: float = 0.1) -> int:
        """Forward what arrived within `timeout`; returns the number of messages forwarded."""
        n = 0
        msg = self.subscriber.get(timeout=timeout)
        while msg is not None:
            self.forward(msg)
            n += 1
            msg = self.subscriber.get_nowait()
        return n

    def _close_sinks(self) -> None:
        if self._mcap is not None:
            self._mcap.close()
            self._mcap = None
        self.server.stop()

    def close(self) -> None:
        self.subscriber.close()
        while self.pump(timeout=0.0):
            pass  # what was queued before the session closed still belongs in the file
        self._close_sinks()


def run_bridge(settings: ZenohSettings, device: str, host: str, port: int,
               mcap: Path | None, stop: Any, seconds: float | None = None) -> int:
    if mcap is not None and mcap.exists():
        raise ValueError(f"{mcap} already exists; choose another --mcap path")
    if mcap is not None and not mcap.parent.is_dir():
        raise FileNotFoundError(f"--mcap folder {mcap.parent} does not exist")
    bridge = FoxgloveBridge(settings, device, host, port, mcap)
    try:
        print(f"foxglove server on ws://{host}:{bridge.port} (protocol foxglove.sdk.v1)"
              + (f", writing {mcap}" if mcap else ""), file=sys.stderr, flush=True)
        print("ready", file=sys.stderr, flush=True)
        deadline = time.monotonic() + seconds if seconds else None
        while not stop and (deadline is None or time.monotonic() < deadline):
            bridge.pump(timeout=0.1)
    finally:
        bridge.close()
    print(f"forwarded {bridge.samples} samples", file=sys.stderr, flush=True)
    return 0
