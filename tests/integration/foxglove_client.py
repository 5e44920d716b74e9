"""A Foxglove WebSocket client for the tests and the bench: the protocol the Foxglove app speaks, with
``websockets``, independent of foxglove-sdk (which serves it).

Subprotocol ``foxglove.sdk.v1``. Text frames are JSON (``serverInfo``,
``advertise``, ``advertiseServices``, ``serviceCallFailure``, ...); binary
frames start with an opcode: 1 message data (u32 subscription id, u64 log
time, payload), 3 service call response (u32 service id, u32 call id, u32
encoding length, encoding, payload). The client sends ``subscribe`` as JSON
and a service call as binary opcode 2 (u32 service id, u32 call id, u32
encoding length, encoding, payload). All integers little-endian.
"""

from __future__ import annotations

import json
import struct
import time
from dataclasses import dataclass, field
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA, SERVICE_RESPONSE, SERVICE_REQUEST = 1, 3, 2


@dataclass
class Message:
    topic: str
    log_time_ns: int
    data: bytes
    received_ns: int
    """When the frame was read, monotonic ns."""
    received_wall_ns: int
    """The same on the wall clock (to compare with a wall-clock stamp in the payload)."""

    def json(self) -> Any:
        return json.loads(self.data)


@dataclass
class FoxgloveClient:
    """One connection; ``pump`` reads frames into the fields below."""

    url: str
    ws: ClientConnection = field(init=False)
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    """Advertised channels by id (topic, encoding, schemaName, schema, schemaEncoding)."""
    services: dict[str, dict[str, Any]] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    responses: dict[int, tuple[bool, Any]] = field(default_factory=dict)
    """Per call id: (ok, the decoded JSON response or the failure's message)."""
    _subscriptions: dict[int, int] = field(default_factory=dict)
    _next_id: int = 1

    def __post_init__(self) -> None:
        opened = connect(self.url, subprotocols=[SUBPROTOCOL], open_timeout=10, max_size=64 << 20)  # type: ignore[list-item]
        self.ws = opened.__enter__()  # closed by close()

    def close(self) -> None:
        self.ws.close()

    def pump(self, seconds: float) -> None:
        """Read frames for ``seconds``."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            except ConnectionClosed:
                return
            self._handle(frame)

    def _handle(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            message = json.loads(frame)
            op = message.get("op")
            if op == "serverInfo":
                self.server_info = message
            elif op == "advertise":
                self.channels.update({c["id"]: c for c in message["channels"]})
            elif op == "unadvertise":
                for channel_id in message["channelIds"]:
                    self.channels.pop(channel_id, None)
            elif op == "advertiseServices":
                self.services.update({s["name"]: s for s in message["services"]})
            elif op == "serviceCallFailure":
                self.responses[message["callId"]] = (False, message["message"])
            return
        opcode = frame[0]
        if opcode == MESSAGE_DATA:
            subscription, log_time = struct.unpack_from("<IQ", frame, 1)
            channel = self.channels.get(self._subscriptions.get(subscription, -1), {})
            self.messages.append(Message(channel.get("topic", "?"), log_time, bytes(frame[13:]), time.monotonic_ns(),
                                         time.time_ns()))  # fmt: skip
        elif opcode == SERVICE_RESPONSE:
            _service, call, length = struct.unpack_from("<III", frame, 1)
            self.responses[call] = (True, json.loads(bytes(frame[13 + length :]) or b"null"))

    def wait_for(self, predicate: Any, timeout_s: float, what: str, missing: Any = None) -> None:
        """Pump until ``predicate()``; ``missing()`` says what was not there when it times out."""
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                detail = f": missing {sorted(missing())}" if missing is not None else ""
                raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}{detail}")
            self.pump(0.2)

    def topics(self) -> dict[str, dict[str, Any]]:
        return {c["topic"]: c for c in self.channels.values()}

    def subscribe(self, *topics: str) -> None:
        subscriptions = []
        by_topic = self.topics()
        for topic in topics:
            sub_id = self._next_id
            self._next_id += 1
            self._subscriptions[sub_id] = by_topic[topic]["id"]
            subscriptions.append({"id": sub_id, "channelId": by_topic[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def call(self, service: str, request: dict[str, Any] | None = None) -> int:
        """Send a service call; its call id (the answer lands in ``responses``)."""
        call_id = self._next_id
        self._next_id += 1
        encoding = b"json"
        payload = json.dumps(request or {}).encode()
        header = struct.pack("<BIII", SERVICE_REQUEST, self.services[service]["id"], call_id, len(encoding))
        self.ws.send(header + encoding + payload)
        return call_id

    def answer(self, call_id: int, timeout_s: float = 20.0) -> tuple[bool, Any]:
        self.wait_for(lambda: call_id in self.responses, timeout_s, f"the answer to call {call_id}")
        return self.responses[call_id]
