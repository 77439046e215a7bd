"""Zenoh session settings from a TOML table (`[telemetry.zenoh]`), safe by default.

Defaults keep everything on the machine: multicast scouting off (the zenoh default would send
multicast out of every interface) and explicit loopback endpoints (the zenoh default peer listens
on all interfaces). A fleet or real network sets endpoints, TLS and access control explicitly.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any

import zenoh

DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)
MODES = ("peer", "client", "router")
PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")
TLS_FILE_KEYS = (
    "root_ca_certificate",
    "listen_certificate",
    "listen_private_key",
    "connect_certificate",
    "connect_private_key",
)
TLS_BOOL_KEYS = ("enable_mtls", "verify_name_on_connect")
KNOWN_KEYS = ("mode", "listen", "connect", "multicast_scouting", "tls", "access_control")


class ZenohConfigError(ValueError):
    """A bad `[telemetry.zenoh]` entry; the message names the key."""


@dataclass(frozen=True)
class ZenohSettings:
    mode: str = "peer"
    listen: tuple[str, ...] = DEFAULT_LISTEN
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    tls: dict[str, Any] = field(default_factory=dict)
    access_control: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(
        cls,
        table: dict[str, Any] | None,
        where: str = "telemetry.zenoh",
        default_listen: tuple[str, ...] = DEFAULT_LISTEN,
    ) -> "ZenohSettings":
        """Validate a TOML table; every error names `where.key`."""
        table = dict(table or {})
        unknown = sorted(set(table) - set(KNOWN_KEYS))
        if unknown:
            raise ZenohConfigError(
                f"{where}: unknown key(s) {unknown}; known: {list(KNOWN_KEYS)}"
            )
        mode = table.get("mode", "peer")
        if mode not in MODES:
            raise ZenohConfigError(f"{where}.mode = {mode!r}: must be one of {list(MODES)}")
        listen_default = default_listen if mode != "client" else ()
        listen = _endpoints(table.get("listen", listen_default), f"{where}.listen")
        connect = _endpoints(table.get("connect", ()), f"{where}.connect")
        if mode == "client" and not connect:
            raise ZenohConfigError(
                f"{where}.connect: client mode needs at least one endpoint (scouting is off)"
            )
        if mode == "client" and listen:
            raise ZenohConfigError(f"{where}.listen: a client does not listen; remove it")
        scouting = table.get("multicast_scouting", False)
        if not isinstance(scouting, bool):
            raise ZenohConfigError(f"{where}.multicast_scouting must be true or false")
        tls = _tls(table.get("tls", {}), f"{where}.tls")
        acl = table.get("access_control", {})
        if not isinstance(acl, dict):
            raise ZenohConfigError(f"{where}.access_control must be a table")
        return cls(mode, listen, connect, scouting, tls, dict(acl))

    def to_zenoh(self) -> zenoh.Config:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.tls:
            conf.insert_json5("transport/link/tls", json.dumps(self.tls))
        if self.access_control:
            conf.insert_json5("access_control", json.dumps(self.access_control))
        return conf

    def open(self) -> zenoh.Session:
        """Open a session; callers must close() it (an unclosed session can hang the exit)."""
        return zenoh.open(self.to_zenoh())


def _endpoints(value: Any, where: str) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        raise ZenohConfigError(f"{where} must be a list of endpoints like 'tcp/127.0.0.1:7447'")
    out = []
    for ep in value:
        if not isinstance(ep, str) or "/" not in ep:
            raise ZenohConfigError(f"{where}: {ep!r} is not an endpoint like 'tcp/127.0.0.1:7447'")
        proto, addr = ep.split("/", 1)
        if proto not in PROTOCOLS:
            raise ZenohConfigError(f"{where}: {ep!r} protocol {proto!r} not in {list(PROTOCOLS)}")
        if proto != "unixsock-stream" and ":" not in addr:
            raise ZenohConfigError(f"{where}: {ep!r} has no port")
        out.append(ep)
    return tuple(out)


def _tls(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ZenohConfigError(f"{where} must be a table")
    out: dict[str, Any] = {}
    for key, v in value.items():
        if key in TLS_FILE_KEYS:
            if not isinstance(v, str) or not os.path.isfile(v):
                raise ZenohConfigError(f"{where}.{key} = {v!r}: not a readable file")
            out[key] = v
        elif key in TLS_BOOL_KEYS:
            if not isinstance(v, bool):
                raise ZenohConfigError(f"{where}.{key} must be true or false")
            out[key] = v
        else:
            raise ZenohConfigError(
                f"{where}: unknown key {key!r}; known: {list(TLS_FILE_KEYS + TLS_BOOL_KEYS)}"
            )
    return out


def tool_settings(
    connect: list[str] | None, mode: str = "peer", listen: list[str] | None = None
) -> ZenohSettings:
    """Settings for a CLI tool: connect to the daemon, listen nowhere unless asked."""
    table: dict[str, Any] = {"mode": mode, "connect": connect or list(DEFAULT_LISTEN)}
    if listen is not None:
        table["listen"] = listen
    return ZenohSettings.from_dict(table, where="command line", default_listen=())
