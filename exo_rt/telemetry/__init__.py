"""Zenoh telemetry: off-thread publisher, subscriber, MCAP recorder, `exo-telemetry` (docs/telemetry.md)."""

from .config import TelemetryConfig, TelemetryConfigError
from .publisher import TelemetryPublisher, file_identity, text_identity
from .schema import SCHEMA_VERSION, Layout
from .zenoh_config import ZenohConfigError, ZenohSettings

__all__ = [
    "SCHEMA_VERSION", "Layout", "TelemetryConfig", "TelemetryConfigError", "TelemetryPublisher",
    "ZenohConfigError", "ZenohSettings", "file_identity", "text_identity",
]
