"""The bridge service: the running robot live in Foxglove, and the buttons a person presses at the field.

A Foxglove WebSocket server (foxglove-sdk) on ``[bridge] host:port``
(``ws://ROBOT:8765``). Every key of the robot is a channel, named by the key,
JSON with its model's JSON Schema; beside them the views Foxglove's panels
draw (camera, map fix, poses and transforms, route, sonar, cone, cost map:
``services/bridge/views.py``). Each key is thinned to ``max_rate_hz`` (the
camera to ``camera_rate_hz``, ``rates_hz`` per key) by Zenoh itself, the
session's ingress downsampling (``BridgeSettings``), so that what is not
streamed never reaches Python; a check per concrete key in the callback
keeps the limit where one expression covers several publishers. Samples then
wait in a bounded queue for one worker thread (full: dropped and counted), so
a slow WebSocket client never blocks a Zenoh thread. A channel nobody subscribes to costs no encoding. The last route,
cost map and FSM state go out again every ``resend_s`` and whenever a
client subscribes, so a laptop that joins late sees them.

Foxglove services (the Service Call panel, the layout's buttons) run the
same Zenoh actions the CLI reaches, through this service's own Zenoh
session: what the bridge may do is what its Zenoh login may do. In the
secure profile the bridge logs in as ``operator`` (start, stop, e-stop,
resume, plan again) or as ``viewer`` (watch only: the router refuses its
action queries, and the call fails with that sentence).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import foxglove
import zenoh
from foxglove.websocket import Capability, ChannelView, Client, ServerListener, ServiceRequest, WebSocketServer

from schemas import keys
from schemas.catalog import ActionSpec, action
from schemas.keys import KeySpec
from services.bridge import INTERFACE
from services.bridge.settings import LATCHED, BridgeSettings, BridgeTable
from services.bridge.views import View, Views, model_schema
from services.common.errors import ActionFailed, ActionUnavailable, StartupError
from services.common.kinematics import NS_PER_S
from services.common.node import Node
from services.common.service import Flag, service_main

NAME = "bridge"
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Button:
    """A Foxglove service: the Zenoh action it runs."""

    name: str
    action: ActionSpec
    description: str


BUTTONS = (
    Button("start", action("orchestrator", "start"), "Start the mission (the start button)."),
    Button("stop", action("orchestrator", "stop"), "The stop button: a safe stop, left with resume."),
    Button("estop", action("orchestrator", "safe_stop"), "E-stop: safe stop now, the motors held at zero."),
    Button("resume", action("orchestrator", "resume"), "Leave the safe stop, where the mission was."),
    Button("replan", action("planner", "replan"), "Plan again to the current goal with the obstacles met."),
)


class Listener(ServerListener):
    """The server's callbacks: a client that subscribes to a latched topic is sent its last message at once."""

    def __init__(self, bridge: Bridge) -> None:
        self.bridge = bridge

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        # not on the server's thread: logging from inside its callback would wait for itself
        threading.Thread(target=self.bridge.resend, args=(channel.topic,), daemon=True).start()


class Bridge:
    """Zenoh samples in, Foxglove channels out; Foxglove service calls in, Zenoh actions out."""

    def __init__(self, node: Node, table: BridgeTable, views: Views) -> None:
        self.node, self.table, self.views = node, table, views
        self.context = foxglove.Context()
        self.channels: dict[str, foxglove.Channel] = {}
        self.latched: dict[str, View] = {}
        self.derived: dict[str, tuple[str, ...]] = {}
        """Per key: the topics of the views it has given (what a client may be watching)."""
        self.specs: dict[str, tuple[KeySpec, int] | None] = {}
        """Per key heard: its spec and streaming interval (worked out once, off the per-sample path)."""
        self.accepted_ns: dict[str, int] = {}
        self.inbox: queue.Queue[tuple[KeySpec, str, bytes, bytes | None] | None] = queue.Queue(table.queue_length)
        self.client = node.client(NAME)
        self.lock = threading.Lock()
        self.server: WebSocketServer | None = None

    # ------------------------------------------------------------------ in (Zenoh's threads)

    def _learn(self, key: str) -> tuple[KeySpec, int] | None:
        """A key's spec and the least time between two of its samples that are both streamed, ns (0: every
        one); None for what is not a topic of the registry."""
        spec = keys.find_spec(key)
        if spec is None or spec.kind is not keys.KeyKind.TOPIC:
            return None
        rate = self.table.rate_hz(spec)
        return spec, 0 if rate is None else int(NS_PER_S / rate)

    def on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if key not in self.specs:
            self.specs[key] = self._learn(key)
        known = self.specs[key]
        if known is None or sample.kind != zenoh.SampleKind.PUT:
            return
        spec, interval_ns = known
        now = time.monotonic_ns()
        if now - self.accepted_ns.get(key, -(1 << 62)) < interval_ns:
            self.node.counters.add("bridge.thinned")
            return
        self.accepted_ns[key] = now
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        try:
            self.inbox.put_nowait((spec, key, sample.payload.to_bytes(), attachment))
        except queue.Full:
            self.node.counters.add("bridge.dropped")

    # ------------------------------------------------------------------ out (the worker)

    def channel(self, topic: str, schema_name: str, schema: Callable[[], dict[str, Any]]) -> foxglove.Channel:
        with self.lock:  # the worker and a resend for a new subscriber may both ask first
            return self._channel(topic, schema_name, schema)

    def _channel(self, topic: str, schema_name: str, schema: Callable[[], dict[str, Any]]) -> foxglove.Channel:
        channel = self.channels.get(topic)
        if channel is None:
            described = foxglove.Schema(name=schema_name, encoding="jsonschema", data=json.dumps(schema()).encode())
            channel = foxglove.Channel(topic, schema=described, message_encoding="json", context=self.context)
            self.channels[topic] = channel
        return channel

    def send(self, view: View) -> None:
        channel = self.channel(view.topic, view.schema_name, view.schema)
        if channel.has_sinks():
            channel.log(view.data, log_time=self.node.clock.now_ns())
            self.node.counters.add("bridge.sent")

    def watched(self, topics: Sequence[str]) -> bool:
        """Whether a client subscribes to one of ``topics`` (a topic without a channel yet counts as watched:
        its first message makes the channel, which advertises it)."""
        return any(topic not in self.channels or self.channels[topic].has_sinks() for topic in topics)

    def forward(self, spec: KeySpec, key: str, payload: bytes, attachment: bytes | None) -> None:
        """One sample: its own channel, then its views (derived only when somebody watches one of them)."""
        out: list[View] = []
        if spec is not keys.CAMERA and spec.model is not None:
            out.append(View(key, spec.model.__name__, payload or b"{}", 0))
        derived = self.derived.get(key)
        if derived is None or spec in LATCHED or self.watched(derived):
            views = self.views.derive(spec, key, payload, attachment)
            self.derived[key] = tuple({*(derived or ()), *(view.topic for view in views)})
            out += views
        if spec in LATCHED:
            with self.lock:
                self.latched.update((view.topic, view) for view in out)
        for view in out:
            self.send(view)

    def resend(self, topic: str | None = None) -> None:
        """The latched messages again (only ``topic``'s, for a client that just subscribed to it)."""
        with self.lock:
            views = [v for t, v in self.latched.items() if topic is None or t == topic]
        for view in views:
            self.send(view)

    def loop(self, stop: threading.Event) -> None:
        last_resend = time.monotonic()
        while not stop.is_set():
            try:
                item = self.inbox.get(timeout=0.2)
            except queue.Empty:
                item = None
            if item is not None:
                try:
                    self.forward(*item)
                except Exception as error:  # noqa: BLE001  # a bad sample is counted and logged, the bridge goes on
                    self.node.counters.add("bridge.errors")
                    log.warning("could not forward %s: %s", item[1], error)
            if time.monotonic() - last_resend >= self.table.resend_s:
                last_resend = time.monotonic()
                self.resend()

    # ------------------------------------------------------------------ Foxglove's side

    def service(self, button: Button) -> foxglove.Service:
        spec = button.action
        request = foxglove.MessageSchema(
            encoding="json",
            schema=foxglove.Schema(name=spec.params.__name__, encoding="jsonschema",
                                   data=json.dumps(model_schema(spec.params)).encode()),
        )  # fmt: skip
        response = foxglove.MessageSchema(
            encoding="json",
            schema=foxglove.Schema(name=spec.result.__name__, encoding="jsonschema",
                                   data=json.dumps(model_schema(spec.result)).encode()),
        )  # fmt: skip
        schema = foxglove.ServiceSchema(name=f"magellan.{button.name}", request=request, response=response)

        def handler(call: ServiceRequest) -> bytes:
            return self.call(button, call.payload)

        return foxglove.Service(button.name, schema=schema, handler=handler)

    def call(self, button: Button, payload: bytes) -> bytes:
        """Run the button's action; its result as JSON, or an exception whose sentence Foxglove shows."""
        spec = button.action
        self.node.counters.add(f"bridge.calls.{button.name}")
        try:
            params = spec.params.model_validate_json(payload or b"{}")
        except ValueError as error:
            raise ValueError(f"{button.name}: bad request: {error}") from None
        try:
            reply = self.client.call(spec.service, spec.name, params, timeout_s=self.table.action_timeout_s)
        except ActionFailed as error:
            self.node.counters.add(f"bridge.refused.{button.name}")
            raise RuntimeError(f"{button.name}: {error}") from None
        except ActionUnavailable:
            self.node.counters.add(f"bridge.refused.{button.name}")
            raise RuntimeError(
                f"{button.name}: no answer from {spec.service}/{spec.name} within {self.table.action_timeout_s:g} s: "
                f"it is not running, or this bridge's Zenoh login may not request actions (a viewer)"
            ) from None
        log.info("%s from Foxglove: %s/%s ok", button.name, spec.service, spec.name)
        return json.dumps(reply.result).encode()

    def start_server(self) -> WebSocketServer:
        try:
            server = foxglove.start_server(
                name=f"magellan {self.node.robot}", host=self.table.host, port=self.table.port,
                capabilities=[Capability.Services], supported_encodings=["json"],
                services=[self.service(b) for b in BUTTONS], server_listener=Listener(self), context=self.context,
            )  # fmt: skip
        except RuntimeError as error:
            raise StartupError(f"cannot serve Foxglove on {self.table.host}:{self.table.port}: {error}") from None
        self.server = server
        return server


def build(node: Node, settings: BridgeSettings) -> None:
    """Declare the bridge on ``node`` and start its WebSocket server."""
    bridge = Bridge(node, settings.bridge, Views(settings.rover))
    server = bridge.start_server()
    log.info("Foxglove: ws://%s:%d (open connection in the Foxglove app; layout deploy/foxglove/magellan.json)",
             settings.bridge.host, server.port)  # fmt: skip
    node.tap(bridge.on_sample)

    def serve(stop: threading.Event) -> None:
        try:
            bridge.loop(stop)
        finally:
            server.stop()

    node.worker(serve, name="bridge")


FLAGS = {
    "--port": Flag("bridge.port", int, "WebSocket port (default 8765; 0: a free one)"),
    "--host": Flag("bridge.host", str, "address to bind (default 127.0.0.1; 0.0.0.0 on the robot)"),
}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the bridge service."""
    return service_main(NAME, BridgeSettings, build, argv, description=__doc__ or "", flags=FLAGS,
                        interface=INTERFACE)  # fmt: skip
