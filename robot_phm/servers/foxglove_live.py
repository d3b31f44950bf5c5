"""The health topics live in Foxglove, over the foxglove-sdk WebSocket server.

Foxglove opens the recorded MCAP bags directly (config/foxglove_layout.json arranges them);
this serves the same topics live, as JSON, to a Foxglove app that connects to
ws://host:port: /diagnostics (the DiagnosticArray as ROS field names), /phm/joint_health
({labels, data}) and /phm/assessment (the record). Loopback by default.
"""

from __future__ import annotations

import json
import math

import foxglove

from ..io import topics

# JSON schemas, so that Foxglove's plot and table panels know the fields.
_SCHEMAS = {
    topics.DIAGNOSTICS: {"type": "object", "properties": {
        "header": {"type": "object"},
        "status": {"type": "array", "items": {"type": "object", "properties": {
            "level": {"type": "integer"}, "name": {"type": "string"},
            "message": {"type": "string"}, "hardware_id": {"type": "string"},
            "values": {"type": "array", "items": {"type": "object", "properties": {
                "key": {"type": "string"}, "value": {"type": "string"}}}}}}}}},
    topics.JOINT_HEALTH: {"type": "object", "properties": {
        "labels": {"type": "array", "items": {"type": "string"}},
        "data": {"type": "array", "items": {"type": "number"}}}},
    topics.ASSESSMENT: {"type": "object"},
}


class FoxgloveLive:
    """A foxglove-sdk WebSocket server with one JSON channel per health topic."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "robot_phm", *,
                 tls_cert: bytes | None = None, tls_key: bytes | None = None):
        """tls_cert, tls_key (PEM; the key PKCS#8): wss:// only (encrypted; the SDK has no
        client authentication: whoever reaches the port reads the topics)."""
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port,
                                            context=self.context, tls_cert=tls_cert,
                                            tls_key=tls_key)
        self.channels = {
            topic: foxglove.Channel(topic, message_encoding="json", context=self.context,
                                    schema=foxglove.Schema(name=topic.strip("/").replace("/", "_"),
                                                           encoding="jsonschema",
                                                           data=json.dumps(schema).encode()))
            for topic, schema in _SCHEMAS.items()}

    @property
    def port(self) -> int:
        return self.server.port

    def log(self, topic: str, message: dict, log_time_ns: int | None = None) -> None:
        """Send one message; nan and inf become null (JSON has no such numbers)."""
        self.channels[topic].log(json.dumps(_finite(message), allow_nan=False),
                                 log_time=log_time_ns)

    def stop(self) -> None:
        self.server.stop()


def _finite(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value
