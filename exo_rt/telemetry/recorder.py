"""Record telemetry to MCAP: one JSON-schema channel per exo/<device>/<key>, one message a sample.

JSON messages with JSON schemas are what generic robotics viewers (Foxglove, mcap CLI) open
without plugins. Floats are written with Python's shortest round-trip repr, so reading a
recording back gives the published float64 values exactly (NaN is written as null).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer

from .encoding import dict_to_record, to_json
from .schema import ALL_KEYS, BINARY_KEYS, Layout, dtype_for
from .subscriber import Message, TelemetrySubscriber, query_info
from .zenoh_config import ZenohSettings

QUIET_S = 0.3  # after Ctrl+C, keep draining until nothing arrived for this long
DRAIN_MAX_S = 3.0


def _json_type(base: np.dtype) -> dict[str, Any]:
    if base.kind == "f":
        return {"type": ["number", "null"]}
    if base.kind in "iu":
        return {"type": "integer"}
    return {"type": "string"}


def json_schema(key: str, lay: Layout | None) -> dict[str, Any]:
    """JSON schema of one sample of `key` (events: an open object with the fixed fields)."""
    if key not in BINARY_KEYS or lay is None:
        return {
            "title": f"exo.{key}", "type": "object",
            "properties": {"v": {"type": "integer"}, "seq": {"type": "integer"},
                           "t": {"type": "number"}, "kind": {"type": "string"}},
            "required": ["v", "seq", "t", "kind"],
        }
    dt = dtype_for(key, lay)
    props: dict[str, Any] = {}
    for name in dt.names:
        field = dt[name]
        item = _json_type(field.base)
        if field.shape:
            props[name] = {"type": "array", "items": item,
                           "minItems": field.shape[0], "maxItems": field.shape[0]}
        else:
            props[name] = item
    return {"title": f"exo.{key}", "type": "object", "properties": props,
            "required": list(dt.names)}


class McapRecorder:
    """Write decoded telemetry messages to an MCAP file; channels are created on first sight."""

    def __init__(self, stream: BinaryIO) -> None:
        self._stream = stream
        self._writer = Writer(stream)
        self._writer.start(profile="", library="exo-rt telemetry")
        self._channels: dict[str, int] = {}
        self._seen_devices: set[str] = set()
        self.samples = 0

    def channel(self, msg: Message) -> int:
        topic = f"exo/{msg.device}/{msg.key}"
        ch = self._channels.get(topic)
        if ch is None:
            lay = msg.header.layout if msg.header is not None else None
            schema = json_schema(msg.key, lay)
            sid = self._writer.register_schema(
                name=f"exo.{msg.key}", encoding="jsonschema", data=json.dumps(schema).encode()
            )
            meta = {"key": msg.key, "device": msg.device, "schema_version": "1"}
            if lay is not None:
                meta["layout"] = json.dumps(lay.to_dict())
            ch = self._writer.register_channel(topic=topic, message_encoding="json",
                                               schema_id=sid, metadata=meta)
            self._channels[topic] = ch
        return ch

    def write(self, msg: Message) -> None:
        ch = self.channel(msg)
        log_ns = time.time_ns()
        for d in msg.dicts():
            t = d.get("t")
            pub_ns = int(t * 1e9) if isinstance(t, float) and t >= 0 else log_ns
            self._writer.add_message(channel_id=ch, log_time=log_ns, publish_time=pub_ns,
                                     sequence=int(d.get("seq", 0)) & 0xFFFFFFFF,
                                     data=to_json(d).encode())
            self.samples += 1

    def new_device(self, device: str) -> bool:
        if device in self._seen_devices:
            return False
        self._seen_devices.add(device)
        return True

    def add_info(self, info: dict[str, Any]) -> None:
        name = f"exo_info/{info.get('device_id', 'unknown')}"
        self._writer.add_metadata(name=name, data={"json": to_json(info)})

    def finish(self) -> None:
        self._writer.finish()


def record(settings: ZenohSettings, device: str, path: Path, stop: Any,
           seconds: float | None = None) -> int:
    """Record until `stop` is truthy or `seconds` passed; drain in-flight samples; return count."""
    deadline = time.monotonic() + seconds if seconds else None
    tmp = path.with_suffix(path.suffix + ".part")
    with open(tmp, "wb") as f:
        rec = McapRecorder(f)
        with TelemetrySubscriber(settings, device, ALL_KEYS) as sub:
            for info in query_info(sub.session, device, timeout=1.0):
                rec.new_device(str(info.get("device_id")))
                rec.add_info(info)
            print("ready", file=sys.stderr, flush=True)
            while not stop and (deadline is None or time.monotonic() < deadline):
                msg = sub.get(timeout=0.1)
                if msg is not None:
                    _write(rec, sub, msg)
            _drain(rec, sub)
        rec.finish()
    tmp.replace(path)  # a complete file appears only once finished
    return rec.samples


def _write(rec: McapRecorder, sub: TelemetrySubscriber, msg: Message) -> None:
    if rec.new_device(msg.device):
        for info in sub.query_info(msg.device, timeout=1.0):
            rec.add_info(info)
    rec.write(msg)


def _drain(rec: McapRecorder, sub: TelemetrySubscriber) -> None:
    """Samples already on the wire when Ctrl+C came belong in the file too."""
    end = time.monotonic() + DRAIN_MAX_S
    while time.monotonic() < end:
        msg = sub.get(timeout=QUIET_S)
        if msg is None:
            return
        _write(rec, sub, msg)


def run_record(args: argparse.Namespace, settings: ZenohSettings, stop: Any) -> int:
    out = Path(args.output)
    if not out.parent.is_dir():
        raise FileNotFoundError(f"output folder {str(out.parent)!r} does not exist")
    n = record(settings, args.device, out, stop, args.seconds)
    print(f"recorded {n} samples to {out}", file=sys.stderr, flush=True)
    return 0


# ---- reading back ------------------------------------------------------------------------------


def read_samples(path: str | Path) -> dict[str, list[dict[str, Any]]]:
    """topic -> decoded samples (JSON dicts) in file order."""
    out: dict[str, list[dict[str, Any]]] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append(json.loads(message.data))
    return out


def read_info(path: str | Path) -> list[dict[str, Any]]:
    with open(path, "rb") as f:
        return [json.loads(m.metadata["json"]) for m in make_reader(f).iter_metadata()
                if m.name.startswith("exo_info/")]


def read_arrays(path: str | Path, device: str | None = None) -> tuple[str, dict[str, np.ndarray]]:
    """(device, key -> structured array) for one device's binary keys, rebuilt exactly."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError(f"{path}: MCAP file has no summary (was recording interrupted?)")
        channels = list(summary.channels.values())
        devices = sorted({c.metadata.get("device", "") for c in channels})
        if device is None:
            if len(devices) != 1:
                raise ValueError(f"{path}: holds devices {devices}; pass --device")
            device = devices[0]
        elif device not in devices:
            raise ValueError(f"{path}: device {device!r} not in {devices}")
        rows: dict[str, list[np.ndarray]] = {}
        dtypes: dict[str, np.dtype] = {}
        for c in channels:
            if c.metadata.get("device") == device and "layout" in c.metadata:
                lay_d = json.loads(c.metadata["layout"])
                lay = Layout(**{k: tuple(v) if isinstance(v, list) else v for k, v in lay_d.items()})
                dtypes[c.topic] = dtype_for(c.metadata["key"], lay)
        for _s, channel, message in reader.iter_messages(topics=list(dtypes)):
            rows.setdefault(channel.topic, []).append(
                dict_to_record(json.loads(message.data), dtypes[channel.topic])
            )
    arrays = {topic.rsplit("/", 1)[1]: np.concatenate(r) for topic, r in rows.items()}
    return device, arrays
