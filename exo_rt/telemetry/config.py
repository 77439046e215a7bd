"""`[telemetry]` config table: enable, per-key rates, buffer bounds, Zenoh settings."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .schema import BINARY_KEYS
from .zenoh_config import ZenohSettings

DEFAULT_RATES_HZ: dict[str, float] = {
    "state": 1000.0,
    "adapt": 100.0,
    "timing": 100.0,
    "bus": 10.0,
    "health": 2.0,
}
KNOWN_KEYS = ("enabled", "rates", "buffer", "events_capacity", "flush_ms", "max_batch", "zenoh")


class TelemetryConfigError(ValueError):
    """A bad `[telemetry]` entry; the message names the key."""


@dataclass(frozen=True)
class TelemetryConfig:
    enabled: bool = True
    rates: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))
    buffer: int = 4096  # samples per key ring: 4 s of full-rate state at 1 kHz
    events_capacity: int = 4096
    flush_ms: float = 2.0  # batching period of the publisher thread (latency vs put cost)
    max_batch: int = 64  # samples per Zenoh message at most
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)

    @classmethod
    def from_dict(cls, table: dict[str, Any] | None, where: str = "telemetry") -> "TelemetryConfig":
        table = dict(table or {})
        unknown = sorted(set(table) - set(KNOWN_KEYS))
        if unknown:
            raise TelemetryConfigError(f"{where}: unknown key(s) {unknown}; known: {list(KNOWN_KEYS)}")
        enabled = table.get("enabled", True)
        if not isinstance(enabled, bool):
            raise TelemetryConfigError(f"{where}.enabled must be true or false, got {enabled!r}")
        rates = dict(DEFAULT_RATES_HZ)
        given = table.get("rates", {})
        if not isinstance(given, dict):
            raise TelemetryConfigError(f"{where}.rates must be a table of key = Hz")
        for key, hz in given.items():
            if key not in BINARY_KEYS:
                raise TelemetryConfigError(
                    f"{where}.rates.{key}: unknown key; known: {list(BINARY_KEYS)} "
                    "(events are never rate-limited)"
                )
            if isinstance(hz, bool) or not isinstance(hz, (int, float)) or hz < 0:
                raise TelemetryConfigError(f"{where}.rates.{key} = {hz!r}: must be a number >= 0 Hz")
            rates[key] = float(hz)
        buffer = _pos_int(table.get("buffer", 4096), f"{where}.buffer")
        if buffer & (buffer - 1):
            raise TelemetryConfigError(f"{where}.buffer = {buffer}: must be a power of two")
        events_capacity = _pos_int(table.get("events_capacity", 4096), f"{where}.events_capacity")
        max_batch = _pos_int(table.get("max_batch", 64), f"{where}.max_batch")
        flush_ms = table.get("flush_ms", 2.0)
        if isinstance(flush_ms, bool) or not isinstance(flush_ms, (int, float)) or not 0 < flush_ms <= 1000:
            raise TelemetryConfigError(f"{where}.flush_ms = {flush_ms!r}: must be in (0, 1000]")
        zenoh = ZenohSettings.from_dict(table.get("zenoh"), where=f"{where}.zenoh")
        return cls(enabled, rates, buffer, events_capacity, float(flush_ms), max_batch, zenoh)

    def decimation(self, key: str, cycle_hz: float) -> int:
        """Offer every Nth cycle for `key`; 0 means the key is off."""
        hz = self.rates[key]
        if hz == 0:
            return 0
        if hz > cycle_hz * (1 + 1e-9):
            raise TelemetryConfigError(
                f"telemetry.rates.{key} = {hz} Hz exceeds the control rate {cycle_hz} Hz"
            )
        return max(1, round(cycle_hz / hz))


def _pos_int(v: Any, where: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
        raise TelemetryConfigError(f"{where} = {v!r}: must be a positive integer")
    return v
