"""Record every message on a robot's keys to an MCAP file that Foxglove opens and renders.

Each key is a channel with ``message_encoding = "json"`` and the JSON Schema
of its model (``schemas.keys``). Beside the project's own messages, three
channels in Foxglove's schemas make the standard panels work: the camera as
``foxglove.CompressedImage`` (on the camera key itself, with the frame's
``CameraFrameHeader`` kept as ``magellan_header`` for replay), the GPS as
``foxglove.LocationFix`` (``<gps key>/foxglove``, for the Map panel) and the
pose as ``foxglove.PoseInFrame`` (``<pose key>/foxglove``, for the 3D panel).
Samples are queued from Zenoh's threads and written by one writer thread;
``counts`` says what was seen per key, ``dropped`` what could not be written,
and ``missing()`` compares what was seen with what each publisher says it
sent in its health counters (``out.<key>``).
"""

from __future__ import annotations

import base64
import json
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh
from mcap.writer import Writer

from schemas import keys
from schemas.keys import ROOT as KEY_ROOT

TIME_SCHEMA = {
    "type": "object",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
}
FOXGLOVE: dict[str, dict[str, Any]] = {
    "foxglove.CompressedImage": {
        "title": "foxglove.CompressedImage",
        "type": "object",
        "properties": {
            "timestamp": TIME_SCHEMA,
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string"},
            "magellan_header": {"type": "object", "description": "The frame's CameraFrameHeader (for replay)."},
        },
    },
    "foxglove.LocationFix": {
        "title": "foxglove.LocationFix",
        "type": "object",
        "properties": {
            "timestamp": TIME_SCHEMA,
            "frame_id": {"type": "string"},
            "latitude": {"type": "number"},
            "longitude": {"type": "number"},
            "altitude": {"type": "number"},
            "position_covariance": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9},
            "position_covariance_type": {"type": "integer"},
        },
    },
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame",
        "type": "object",
        "properties": {
            "timestamp": TIME_SCHEMA,
            "frame_id": {"type": "string"},
            "pose": {
                "type": "object",
                "properties": {
                    "position": {"type": "object", "properties": {a: {"type": "number"} for a in "xyz"}},
                    "orientation": {"type": "object", "properties": {a: {"type": "number"} for a in "xyzw"}},
                },
            },
        },
    },
}


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


class Recorder:
    """Subscribes to ``magellan/<robot>/**`` on a session and writes an MCAP file until ``close``."""

    def __init__(self, session: zenoh.Session, path: Path, *, robot: str = "bruce") -> None:
        self.path = path
        self.stream = path.open("wb")
        self.writer = Writer(self.stream)
        self.writer.start(profile="", library="magellan")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.counts: Counter[str] = Counter()
        self.specs: dict[str, keys.KeySpec | None] = {}
        self.health: dict[str, tuple[dict[str, int], Counter[str]]] = {}
        """Per service: its last Health counters, and what had been recorded when it arrived."""
        self.dropped = 0
        self.inbox: queue.Queue[tuple[str, bytes, bytes | None, int] | None] = queue.Queue(maxsize=200_000)
        self.thread = threading.Thread(target=self._write, name="mcap-writer", daemon=True)
        self.thread.start()
        self.subscriber = session.declare_subscriber(f"{KEY_ROOT}/{robot}/**", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        try:
            self.inbox.put_nowait((str(sample.key_expr), sample.payload.to_bytes(), attachment, time.time_ns()))
        except queue.Full:
            self.dropped += 1

    def _schema(self, name: str, schema: dict[str, Any]) -> int:
        if name not in self.schemas:
            self.schemas[name] = self.writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
        return self.schemas[name]

    def _channel(self, topic: str, schema_name: str, schema: Callable[[], dict[str, Any]]) -> int:
        channel = self.channels.get(topic)
        if channel is None:
            channel = self.writer.register_channel(topic, "json", self._schema(schema_name, schema()))
            self.channels[topic] = channel
        return channel

    def _write(self) -> None:
        sequence = 0
        while True:
            item = self.inbox.get()
            if item is None:
                return
            key, payload, attachment, received_ns = item
            if key not in self.specs:
                self.specs[key] = keys.find_spec(key)
            spec = self.specs[key]
            self.counts[spec.template if spec else key] += 1
            sequence += 1
            try:
                self._record(key, spec, payload, attachment, received_ns, sequence)
            except (ValueError, KeyError, TypeError):
                self.dropped += 1

    def _record(
        self, key: str, spec: keys.KeySpec | None, payload: bytes, attachment: bytes | None, log_ns: int, seq: int
    ) -> None:
        if spec is keys.CAMERA and attachment is not None:
            header = json.loads(attachment)
            stamp = int(header["header"]["stamp_ns"])
            image = {"timestamp": _stamp(stamp), "frame_id": "camera", "format": "jpeg",
                     "data": base64.b64encode(payload).decode(), "magellan_header": header}  # fmt: skip
            channel = self._channel(key, "foxglove.CompressedImage", lambda: FOXGLOVE["foxglove.CompressedImage"])
            self.writer.add_message(channel, log_ns, json.dumps(image).encode(), stamp, seq)
            return
        if spec is None or spec.model is None:
            channel = self._channel(key, "bytes", lambda: {"type": "object"})
            data = payload if payload[:1] in (b"{", b"[") else json.dumps({"bytes": payload.hex()}).encode()
            self.writer.add_message(channel, log_ns, data, log_ns, seq)
            return
        message = json.loads(payload) if payload else {}
        stamp = int(message.get("header", {}).get("stamp_ns", log_ns)) if isinstance(message, dict) else log_ns
        if spec is keys.HEALTH and isinstance(message, dict) and "service" in message:
            self.health[message["service"]] = (dict(message.get("counters", {})), Counter(self.counts))
        model = spec.model
        channel = self._channel(key, model.__name__, model.model_json_schema)
        self.writer.add_message(channel, log_ns, payload or b"{}", stamp, seq)
        if spec is keys.GPS:
            fix = {"timestamp": _stamp(stamp), "frame_id": "wgs84", "latitude": message["latitude_deg"],
                   "longitude": message["longitude_deg"], "altitude": message.get("altitude_m", 0.0),
                   "position_covariance": message.get("position_covariance_m2", [0.0] * 9),
                   "position_covariance_type": 3}  # fmt: skip
            extra = self._channel(f"{key}/foxglove", "foxglove.LocationFix", lambda: FOXGLOVE["foxglove.LocationFix"])
            self.writer.add_message(extra, log_ns, json.dumps(fix).encode(), stamp, seq)
        elif spec is keys.POSE:
            p, q = message["position_m"], message["orientation"]
            pose = {"timestamp": _stamp(stamp), "frame_id": "enu",
                    "pose": {"position": p, "orientation": {a: q[a] for a in "xyzw"}}}  # fmt: skip
            extra = self._channel(f"{key}/foxglove", "foxglove.PoseInFrame", lambda: FOXGLOVE["foxglove.PoseInFrame"])
            self.writer.add_message(extra, log_ns, json.dumps(pose).encode(), stamp, seq)

    def missing(self) -> dict[str, int]:
        """Per key with one publisher: what its publisher said it sent (its last health report) that was not
        recorded by the time that report arrived. Empty: nothing lost."""
        out: dict[str, int] = {}
        for spec in keys.REGISTRY_KEYS:
            owner = spec.publisher
            if owner == keys.EXECUTIVE:
                owner = next((name for name in ("simulator", "gateway") if name in self.health), owner)
            if set(spec.fields) - {"robot"} or owner not in self.health:
                continue
            counters, seen = self.health[owner]
            sent = counters.get(f"out.{spec.template}", 0)
            lost = sent - seen.get(spec.template, 0)
            if lost > 0:
                out[spec.template] = lost
        return out

    def close(self) -> None:
        """Stop listening, write what is queued, finish the file."""
        self.subscriber.undeclare()
        self.inbox.put(None)
        self.thread.join(timeout=60)
        self.writer.finish()  # type: ignore[no-untyped-call]
        self.stream.close()
