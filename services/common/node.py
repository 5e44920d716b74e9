"""The service runtime: one ``Node`` per process, wrapping a Zenoh session.

A node publishes and subscribes schema models on registry keys, serves
actions and its registry, publishes conditions and health, holds the
service's liveliness token, runs timers on its clock, and stops cleanly on
SIGINT or SIGTERM. A service's ``node.py`` builds one, declares what it
needs, and calls ``run()``.

Callbacks of subscribers run on Zenoh's receive threads: keep them short
and hand heavy work to a queue. Actions run one at a time on the node's own
worker thread, so a slow action never stalls message delivery.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import queue
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import FrameType, TracebackType
from typing import Any, Generic, TypeVar

import zenoh
from pydantic import BaseModel, JsonValue, ValidationError

from schemas import catalog, keys
from schemas.base import Header, Message, Model
from schemas.keys import Encoding, KeySpec
from schemas.messages import (
    ActionErrorCode,
    ActionReply,
    ActionRequest,
    ConditionEvent,
    Health,
    HealthStatus,
    RegistryEntry,
    RegistryReply,
)
from services.common.clock import NS_PER_S, Clock, SimClock, TimerSet, WallClock
from services.common.codec import Counters, DecodeError, decode, encode
from services.common.errors import ActionError
from services.common.session import open_session
from services.common.settings import CommonSettings
from services.common.systemd import Notifier

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Model)
P = TypeVar("P", bound=BaseModel)

VERSION = "0.1.0"
_ZENOH_ENCODING = {Encoding.JSON: zenoh.Encoding.APPLICATION_JSON, Encoding.JPEG: zenoh.Encoding.IMAGE_JPEG}


RESTART_STEP_S = 5.0
"""A sensor stamp this far behind the last one is the publisher's clock restarting, not a late message."""


class EmptyParams(BaseModel):
    """Parameters of an action that takes none."""

    model_config = {"extra": "forbid"}


@dataclass(frozen=True)
class Frame:
    """A camera frame: the header model from the attachment and the JPEG bytes."""

    header: Model
    jpeg: bytes


class Publisher(Generic[M]):
    """Publishes one model type on one concrete key, stamping the header's sequence number."""

    def __init__(self, node: Node, spec: KeySpec, key: str) -> None:
        self.spec, self.key = spec, key
        self._node = node
        self._pub = node.session.declare_publisher(
            key,
            encoding=_ZENOH_ENCODING[spec.encoding],
            congestion_control=zenoh.CongestionControl.BLOCK if spec.lossless else zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME if spec.urgent else zenoh.Priority.DATA,
            express=spec.urgent,
        )
        self._seq = itertools.count()  # next() is atomic under the GIL

    def _next_header(self, message: Model) -> None:
        if isinstance(message, Message):
            message.header.seq = next(self._seq)

    def put(self, message: M) -> None:
        """Publish ``message`` (its header's ``seq`` is set here)."""
        if self.spec.model is not None and not isinstance(message, self.spec.model):
            raise TypeError(f"{self.key} carries {self.spec.model.__name__}, not {type(message).__name__}")
        self._next_header(message)
        if self.spec.encoding is Encoding.JPEG:
            raise TypeError(f"{self.key} carries JPEG frames: use put_frame")
        self._pub.put(encode(message))
        self._node.counters.add(f"out.{self.spec.template}")

    def put_frame(self, header: M, jpeg: bytes) -> None:
        """Publish a JPEG payload with ``header`` in the attachment (camera keys)."""
        if self.spec.encoding is not Encoding.JPEG:
            raise TypeError(f"{self.key} carries JSON: use put")
        self._next_header(header)
        self._pub.put(jpeg, attachment=encode(header))
        self._node.counters.add(f"out.{self.spec.template}")

    def undeclare(self) -> None:
        """Release the publisher."""
        self._pub.undeclare()


class ConditionPublisher:
    """Raises and clears one condition of this module on its condition key.

    The last state is published again with every health message, so a
    subscriber that joins late (an orchestrator restarted, or started after
    the sensors on the robot) learns every condition within one health period.
    """

    def __init__(self, node: Node, name: str) -> None:
        self.name = name
        self._node = node
        self._pub: Publisher[ConditionEvent] = node.publisher(keys.CONDITION, service=node.name, name=name)
        self.active: bool | None = None
        self._last: tuple[dict[str, float | int | bool | str], str] = ({}, "")
        self._lock = threading.Lock()

    def publish(
        self, active: bool, *, values: dict[str, float | int | bool | str] | None = None, detail: str = ""
    ) -> None:
        """Publish the condition's state now."""
        with self._lock:
            self.active, self._last = active, (values or {}, detail)
            self._put()

    def refresh(self) -> None:
        """Publish the last state again (nothing before the first)."""
        with self._lock:
            if self.active is not None:
                self._put()

    def _put(self) -> None:
        values, detail = self._last
        self._pub.put(
            ConditionEvent(
                header=self._node.header(), condition=self.name, active=bool(self.active), values=values, detail=detail
            )
        )

    def update(self, active: bool, **kwargs: Any) -> bool:
        """Publish only if ``active`` differs from the last state; True if it published."""
        if active == self.active:
            return False
        self.publish(active, **kwargs)
        return True


@dataclass
class _Action:
    name: str
    params_model: type[BaseModel]
    handler: Callable[[Any], dict[str, JsonValue] | None]
    description: str


class Node:
    """One service's presence on the Zenoh network. Use as a context manager, then ``run()``."""

    def __init__(self, name: str, settings: CommonSettings, *, session: zenoh.Session | None = None) -> None:
        if name not in keys.SERVICES and not name.isidentifier():
            raise ValueError(f"{name!r} is not a service name")
        self.name = name
        self.settings = settings
        self.robot = settings.robot
        self.counters = Counters()
        self.stop_event = threading.Event()
        self._own_session = session is None
        self.session = session if session is not None else open_session(settings.zenoh)
        self.clock: Clock = SimClock() if settings.clock.source == "sim" else WallClock()
        self.timers = TimerSet(self.clock)
        self._health_timers = TimerSet(WallClock())
        self._started_ns = time.monotonic_ns()
        self._declared: list[Any] = []
        self._actions: dict[str, _Action] = {}
        self._conditions: dict[str, RegistryEntry] = {}
        self._condition_publishers: list[ConditionPublisher] = []
        self._order_lock = threading.Lock()
        self._publishes: set[str] = set()
        self._subscribes: set[str] = set()
        self._last_warning: dict[str, float] = {}
        self._last_error: str | None = None
        self._status = HealthStatus.OK
        self._action_queue: queue.Queue[zenoh.Query | None] = queue.Queue(maxsize=64)
        self._threads: list[threading.Thread] = []
        self._workers: list[tuple[str, Callable[[threading.Event], None]]] = []
        self._header_seq = 0
        self.systemd = Notifier()
        self._health = self.publisher(keys.HEALTH, service=name)
        self._declared.append(
            self.session.declare_queryable(keys.REGISTRY.key(robot=self.robot, service=name), self._on_registry_query)
        )
        self._token: zenoh.LivelinessToken | None = None
        if isinstance(self.clock, SimClock):
            self.subscribe(keys.SIM_CLOCK, self._advance_sim)
        self._health_timers.add(settings.health_period_s, self._publish_health, name="health")

    # ------------------------------------------------------------------ context

    def __enter__(self) -> Node:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # ------------------------------------------------------------------ helpers

    def header(self, *, frame_id: str = "enu", stamp_ns: int | None = None) -> Header:
        """A header stamped now on the node's clock (``seq`` is set by the publisher)."""
        return Header(stamp_ns=self.clock.now_ns() if stamp_ns is None else stamp_ns, frame_id=frame_id)

    def key(self, spec: KeySpec, **parts: str) -> str:
        """The concrete key of ``spec`` for this robot."""
        return spec.key(robot=self.robot, **parts)

    def set_status(self, status: HealthStatus, error: str | None = None) -> None:
        """Report the service's own judgement of its health on the next health message."""
        self._status = status
        if error:
            self._last_error = error

    def _warn_rejected(self, key: str, reason: str) -> None:
        now = time.monotonic()
        if now - self._last_warning.get(key, -1e9) >= self.settings.log.rejected_log_period_s:
            self._last_warning[key] = now
            total = self.counters.get(f"rejected.{key}")
            log.warning("refused payload on %s (%d so far): %s", key, total, reason)
        self._last_error = f"{key}: {reason}"

    # ------------------------------------------------------------------ pub/sub

    def publisher(self, spec: KeySpec, **parts: str) -> Publisher[Any]:
        """Declare a publisher of ``spec``'s model on its concrete key."""
        if spec.kind is not keys.KeyKind.TOPIC:
            raise ValueError(f"{spec.template} is a {spec.kind.value}, not a topic")
        publisher: Publisher[Any] = Publisher(self, spec, self.key(spec, **parts))
        self._declared.append(publisher)
        self._publishes.add(publisher.key)
        return publisher

    def subscribe(
        self, spec: KeySpec, callback: Callable[[Any], None], *, in_order: bool = False, **parts: str
    ) -> None:
        """Subscribe to ``spec`` and call ``callback`` with each valid message.

        Missing key parts become wildcards (``service`` of a condition, say).
        A payload that does not validate is counted under ``rejected.<key>``
        and logged at most once per period; it never reaches ``callback``.
        An exception in ``callback`` is counted and logged, never propagated.
        ``in_order`` (for a sensor stream with one publisher): a message stamped
        before the last one accepted is refused the same way (a filter fed an
        older measurement would step back in time); a stamp more than
        ``RESTART_STEP_S`` back is the publisher's clock restarting, and accepted.
        """
        if spec.kind is not keys.KeyKind.TOPIC or spec.model is None:
            raise ValueError(f"{spec.template} is not a topic with a model")
        model = spec.model
        expression = spec.pattern(robot=self.robot, **parts)
        counter_in, counter_rej = f"in.{spec.template}", f"rejected.{spec.template}"
        last_stamp: dict[str, int] = {}

        def out_of_order(key: str, stamp: int) -> bool:
            previous = last_stamp.get(key)
            if previous is not None and stamp < previous and previous - stamp <= RESTART_STEP_S * NS_PER_S:
                return True
            last_stamp[key] = stamp
            return False

        def on_sample(sample: zenoh.Sample) -> None:
            self.counters.add(counter_in)
            try:
                if spec.encoding is Encoding.JPEG:
                    if sample.attachment is None:
                        raise DecodeError("camera frame without a header attachment")
                    message: Any = Frame(decode(sample.attachment.to_bytes(), model), sample.payload.to_bytes())
                else:
                    message = decode(sample.payload.to_bytes(), model)
            except DecodeError as error:
                self.counters.add(counter_rej)
                self._warn_rejected(spec.template, str(error))
                return
            if in_order:
                key = str(sample.key_expr)
                stamped: Any = message.header if isinstance(message, Frame) else message
                stamp: int = stamped.header.stamp_ns
                with self._order_lock:
                    stale = out_of_order(key, stamp)
                if stale:
                    self.counters.add(counter_rej)
                    self.counters.add(f"out_of_order.{spec.template}")
                    self._warn_rejected(spec.template, f"stamp {stamp} is older than the last one accepted")
                    return
            try:
                callback(message)
            except Exception as error:
                self.counters.add("errors.callback")
                self._last_error = f"callback on {spec.template}: {error!r}"
                log.exception("callback for %s failed", str(sample.key_expr))

        self._declared.append(self.session.declare_subscriber(expression, on_sample))
        self._subscribes.add(expression)

    def watch(self, expression: str, callback: Callable[[zenoh.Sample], None]) -> None:
        """Follow the liveliness tokens on ``expression`` (PUT when one appears, DELETE when it goes)."""
        self._declared.append(self.session.liveliness().declare_subscriber(expression, callback))

    def _advance_sim(self, message: Any) -> None:
        assert isinstance(self.clock, SimClock)
        self.clock.advance(message.sim_time_ns)

    # ------------------------------------------------------------------ actions and conditions

    def action(
        self,
        name: str,
        handler: Callable[[Any], dict[str, JsonValue] | None],
        *,
        params: type[BaseModel] = EmptyParams,
        description: str,
    ) -> None:
        """Serve ``<service>/action/<name>``: ``handler(params)`` returns a result dict or raises ActionError."""
        if name in self._actions:
            raise ValueError(f"action {name} declared twice")
        key = self.key(keys.ACTION, service=self.name, name=name)
        self._actions[name] = _Action(name, params, handler, description)
        self._declared.append(self.session.declare_queryable(key, self._enqueue_query))

    def serve(self, name: str, handler: Callable[[Any], dict[str, JsonValue] | None]) -> None:
        """Serve this module's catalog action ``name`` (its parameters and description from ``schemas.catalog``)."""
        spec = catalog.action(self.name, name)
        self.action(name, handler, params=spec.params, description=spec.description)

    def raises(self, name: str) -> ConditionPublisher:
        """Declare this module's catalog condition ``name``."""
        spec = catalog.condition(self.name, name)
        params = None if spec.params is catalog.NoParams else spec.params
        return self.condition(name, description=spec.description, params=params)

    def condition(self, name: str, *, description: str, params: type[BaseModel] | None = None) -> ConditionPublisher:
        """Declare a condition of this module; the returned publisher raises and clears it."""
        if name in self._conditions:
            raise ValueError(f"condition {name} declared twice")
        schema = params.model_json_schema() if params is not None else {}
        self._conditions[name] = RegistryEntry(
            name=name, kind="condition", description=description, params_schema=schema
        )
        publisher = ConditionPublisher(self, name)
        self._condition_publishers.append(publisher)
        return publisher

    def registry(self) -> RegistryReply:
        """What this service declares, as its registry query answers it."""
        actions = [
            RegistryEntry(
                name=a.name, kind="action", description=a.description, params_schema=a.params_model.model_json_schema()
            )
            for a in self._actions.values()
        ]
        return RegistryReply(
            service=self.name,
            version=VERSION,
            actions=actions,
            conditions=list(self._conditions.values()),
            publishes=sorted(self._publishes),
            subscribes=sorted(self._subscribes),
        )

    def _on_registry_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, encode(self.registry()), encoding=zenoh.Encoding.APPLICATION_JSON)

    def _enqueue_query(self, query: zenoh.Query) -> None:
        try:
            self._action_queue.put_nowait(query)
        except queue.Full:
            self.counters.add("rejected.action_queue_full")
            name = str(query.key_expr).rsplit("/", 1)[-1]
            self._reply(
                query,
                ActionReply(
                    service=self.name,
                    action=_safe_name(name),
                    ok=False,
                    code=ActionErrorCode.UNAVAILABLE.value,
                    message="the service is busy: too many actions queued",
                ),
            )

    def _reply(self, query: zenoh.Query, reply: ActionReply) -> None:
        payload = encode(reply)
        if reply.ok:
            query.reply(query.key_expr, payload, encoding=zenoh.Encoding.APPLICATION_JSON)
        else:
            query.reply_err(payload, encoding=zenoh.Encoding.APPLICATION_JSON)

    def _serve_actions(self) -> None:
        while True:
            query = self._action_queue.get()
            if query is None:
                return
            try:
                self._reply(query, self._run_action(query))
            except Exception:
                self.counters.add("errors.action_reply")
                log.exception("could not reply to %s", str(query.key_expr))
            finally:
                query.drop()

    def _run_action(self, query: zenoh.Query) -> ActionReply:
        name = str(query.key_expr).rsplit("/", 1)[-1]
        action = self._actions.get(name)

        def fail(code: str, message: str) -> ActionReply:
            self.counters.add(f"actions.{name}.{code}" if action else "actions.unknown")
            return ActionReply(service=self.name, action=_safe_name(name), ok=False, code=code, message=message)

        if action is None:
            return fail(ActionErrorCode.UNKNOWN_ACTION.value, f"{self.name} has no action {name!r}")
        raw = query.payload.to_bytes() if query.payload is not None else b""
        try:
            request = decode(raw, ActionRequest) if raw.strip() else ActionRequest()
            params = action.params_model.model_validate(request.params)
        except (DecodeError, ValidationError) as error:
            self.counters.add(f"rejected.action.{name}")
            return fail(ActionErrorCode.INVALID_PARAMS.value, _sentence(error))
        try:
            result = action.handler(params) or {}
        except ActionError as error:
            return fail(error.code, str(error))
        except Exception as error:
            log.exception("action %s failed", name)
            self._last_error = f"action {name}: {error!r}"
            return fail(ActionErrorCode.FAILED.value, f"internal error: {error!r}")
        self.counters.add(f"actions.{name}.ok")
        return ActionReply(service=self.name, action=name, ok=True, result=result)

    # ------------------------------------------------------------------ health and running

    def _publish_health(self, _now: int) -> None:
        counters = self.counters.snapshot()
        counters["timer_overruns"] = sum(t.overruns for t in self.timers.timers)
        counters["timer_errors"] = self.timers.errors
        self._health.put(
            Health(
                header=self.header(),
                service=self.name,
                status=self._status,
                uptime_s=(time.monotonic_ns() - self._started_ns) / NS_PER_S,
                counters=dict(sorted(counters.items())[:256]),
                last_error=self._last_error[:1024] if self._last_error else None,
            )
        )
        for condition in self._condition_publishers:
            condition.refresh()

    def every(self, period_s: float, callback: Callable[[int], None], *, name: str) -> None:
        """Call ``callback(now_ns)`` every ``period_s`` of the node's clock (sim time in simulation)."""
        self.timers.add(period_s, callback, name=name)

    def worker(self, target: Callable[[threading.Event], None], *, name: str) -> None:
        """Run ``target(stop_event)`` on its own thread from ``run()`` until the node stops.

        For a service's own loop (the simulator's physics, a serial reader).
        If the target raises, the error is logged and counted and the node stops.
        """
        self._workers.append((name, target))

    def _guarded(self, name: str, target: Callable[[threading.Event], None]) -> Callable[[], None]:
        def body() -> None:
            try:
                target(self.stop_event)
            except Exception as error:
                self.counters.add(f"errors.worker.{name}")
                self._last_error = f"worker {name}: {error!r}"
                log.exception("worker %s failed; stopping", name)
                self.stop()

        return body

    def stop(self) -> None:
        """Ask ``run()`` to return."""
        self.stop_event.set()
        if isinstance(self.clock, SimClock):
            self.clock.notify()

    def _start_thread(self, target: Callable[[], None], name: str) -> None:
        thread = threading.Thread(target=target, name=f"{self.name}-{name}", daemon=True)
        thread.start()
        self._threads.append(thread)

    def run(self, *, install_signals: bool = True) -> int:
        """Serve until SIGINT, SIGTERM or ``stop()``; returns the process exit code (0)."""
        if install_signals:

            def handle(signum: int, _frame: FrameType | None) -> None:
                log.info("%s received, stopping", signal.Signals(signum).name)
                self.stop()

            signal.signal(signal.SIGINT, handle)
            signal.signal(signal.SIGTERM, handle)
        if self.systemd.watchdog_period_s:
            # pinged from the main loop on the robot's wall clock (the health thread's in simulation, where the
            # main loop waits on sim time), and only while every worker thread is alive
            timers = self._health_timers if isinstance(self.clock, SimClock) else self.timers
            timers.add(self.systemd.watchdog_period_s, self._watchdog_ping, name="systemd-watchdog")
        self._start_thread(self._serve_actions, "actions")
        self._start_thread(lambda: self._health_timers.run(self.stop_event), "health")
        for name, target in self._workers:
            self._start_thread(self._guarded(name, target), name)
        # Alive means ready: everything is declared and the loops run.
        self._token = self.session.liveliness().declare_token(keys.ALIVE.key(robot=self.robot, service=self.name))
        log.info("running (robot %s, clock %s)", self.robot, self.settings.clock.source)
        self.systemd.ready(f"serving as {self.name} of {self.robot}")
        self.timers.run(self.stop_event)
        self.systemd.stopping()
        return 0

    def _watchdog_ping(self, _now: int) -> None:
        if all(thread.is_alive() for thread in self._threads):
            self.systemd.ping()

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        self.stop()
        if self._action_queue is not None:
            with contextlib.suppress(queue.Full):
                self._action_queue.put_nowait(None)
        deadline = time.monotonic() + self.settings.shutdown_timeout_s / 2
        for thread in self._threads:
            thread.join(timeout=max(0.0, deadline - time.monotonic()))
        self._threads.clear()
        if self.session.is_closed():
            return
        try:
            if self._token is not None:
                self._token.undeclare()
            for item in reversed(self._declared):
                item.undeclare()
        except zenoh.ZError as error:
            log.debug("undeclare at shutdown: %s", error)
        self._declared.clear()
        if self._own_session:
            self.session.close()


def _safe_name(name: str) -> str:
    cleaned = "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in name.lower())[:64]
    return cleaned if cleaned[:1].isalpha() else "unknown"


def _sentence(error: Exception) -> str:
    if isinstance(error, ValidationError):
        first = error.errors()[0]
        where = ".".join(str(part) for part in first["loc"]) or "params"
        return f"{where}: {first['msg']}"
    return str(error)
