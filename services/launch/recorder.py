"""Record every message on a robot's keys to an MCAP file that Foxglove opens and renders.

Each key is a channel with ``message_encoding = "json"`` and the JSON Schema
of its model (``schemas.keys``); beside them, the same Foxglove views the live
bridge streams, from the same code (``services/bridge/views.py``: the camera
as ``foxglove.CompressedImage`` on the camera key itself, with the frame's
``CameraFrameHeader`` kept as ``magellan_header`` for replay; the map fix,
poses, transforms, route, sonar, cone and cost map below their keys), so a
layout made live works on a recording and back.
Log time is the simulated clock in a simulated run (``clock="sim"``: the last
``sim/clock`` heard, 0 before the first; a 6 minute simulated run plays back
as 6 minutes, whatever speed it ran at), the wall clock otherwise (the robot).
Samples are queued from Zenoh's threads and written by one writer thread;
``counts`` says what was seen per key, ``dropped`` what could not be written,
and ``missing()`` compares what was seen with what each publisher says it
sent in its health counters (``out.<key>``).
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import zenoh
from mcap.writer import Writer

from schemas import keys
from schemas.keys import ROOT as KEY_ROOT
from schemas.messages import Clock
from schemas.robot import RobotDescription
from services.bridge.views import View, Views


class Recorder:
    """Subscribes to ``magellan/<robot>/**`` on a session and writes an MCAP file until ``close``."""

    def __init__(
        self,
        session: zenoh.Session,
        path: Path,
        *,
        robot: str = "bruce",
        rover: RobotDescription | None = None,
        clock: Literal["sim", "wall"] = "wall",
    ) -> None:
        """``rover``: the robot description the views draw with (default: the simulated rover's); ``clock``:
        the log time, the wall clock or the simulated one (``sim/clock``; 0 until it is first heard)."""
        self.path = path
        self.views = Views(rover or RobotDescription())
        self.sim_ns: int | None = 0 if clock == "sim" else None
        """The simulated time last heard on ``sim/clock`` (the log time), None on the wall clock."""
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
        self, key: str, spec: keys.KeySpec | None, payload: bytes, attachment: bytes | None, received_ns: int, seq: int
    ) -> None:
        if spec is keys.SIM_CLOCK and self.sim_ns is not None:
            self.sim_ns = max(self.sim_ns, Clock.model_validate_json(payload).sim_time_ns)
        log_ns = received_ns if self.sim_ns is None else self.sim_ns
        if spec is None or spec.model is None:
            channel = self._channel(key, "bytes", lambda: {"type": "object"})
            data = payload if payload[:1] in (b"{", b"[") else json.dumps({"bytes": payload.hex()}).encode()
            self.writer.add_message(channel, log_ns, data, log_ns, seq)
            return
        views = self.views.derive(spec, key, payload, attachment)
        if spec is not keys.CAMERA:
            if spec is keys.HEALTH:
                message = json.loads(payload)
                if isinstance(message, dict) and "service" in message:
                    self.health[message["service"]] = (dict(message.get("counters", {})), Counter(self.counts))
            views.insert(0, View(key, spec.model.__name__, payload or b"{}", log_ns))
        for view in views:
            channel = self._channel(view.topic, view.schema_name, view.schema)
            self.writer.add_message(channel, log_ns, view.data, view.stamp_ns or log_ns, seq)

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
