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
    LockstepNote,
    RegistryEntry,
    RegistryReply,
    StepDone,
)
from services.common.client import ServiceClient
from services.common.clock import SimClock, TimerSet, TimeSource, WallClock
from services.common.codec import Counters, DecodeError, decode, encode
from services.common.errors import ActionError
from services.common.interface import EVERY_TOPIC, Interface
from services.common.kinematics import NS_PER_S
from services.common.lockstep import Inbox, KeyFilter, Signal, StepStats, merge_counts, settle, wait_for
from services.common.session import open_session
from services.common.settings import CommonSettings
from services.common.systemd import Notifier
from services.common.threads import name_callback_thread, name_this_thread

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Model)
P = TypeVar("P", bound=BaseModel)

VERSION = "0.1.0"
_ZENOH_ENCODING = {Encoding.JSON: zenoh.Encoding.APPLICATION_JSON, Encoding.JPEG: zenoh.Encoding.IMAGE_JPEG}


UNCOUNTED = frozenset({keys.SIM_CLOCK.template, keys.STEP_DONE.template, keys.HEALTH.template})
"""Keys lockstep does not wait for: its own bookkeeping, and health (on the wall clock)."""

FIRST_STEPS = 10
"""Lockstep steps that only take stock: what was sent before a node subscribed never comes, so these give up
at once (before the start is pressed at 1 s, nothing depends on it)."""

RESTART_STEP_S = 5.0
"""A sensor stamp this far behind the last one is the publisher's clock restarting, not a late message."""


class EmptyParams(BaseModel):
    """Parameters of an action that takes none."""

    model_config = {"extra": "forbid"}


@dataclass(frozen=True)
class CameraFrame:
    """A camera frame: the header model from the attachment and the JPEG bytes."""

    header: Model
    jpeg: bytes


def publisher_qos(spec: KeySpec) -> dict[str, Any]:
    """The Zenoh publisher options of ``spec``'s key: its encoding; lossless keys block rather than drop;
    urgent ones (setpoints, the e-stop) go at real-time priority and express, each message sent at once."""
    return {
        "encoding": _ZENOH_ENCODING[spec.encoding],
        "congestion_control": zenoh.CongestionControl.BLOCK if spec.lossless else zenoh.CongestionControl.DROP,
        "priority": zenoh.Priority.REAL_TIME if spec.urgent else zenoh.Priority.DATA,
        "express": spec.urgent,
    }


class Publisher(Generic[M]):
    """Publishes one model type on one concrete key, stamping the header's sequence number."""

    def __init__(self, node: Node, spec: KeySpec, key: str) -> None:
        self.spec, self.key = spec, key
        self._node = node
        self._pub = node.session.declare_publisher(key, **publisher_qos(spec))
        self._seq = itertools.count()  # next() is atomic under the GIL
        # what every put reads, looked up once
        self._model: type[Model] = spec.model or Model
        self._jpeg = spec.encoding is Encoding.JPEG
        self.counter = f"out.{spec.template}"
        """The node's counter of the messages this publisher sent."""

    def _next_header(self, message: Model) -> None:
        if isinstance(message, Message):
            message.header.seq = next(self._seq)

    def put(self, message: M) -> None:
        """Publish ``message`` (its header's ``seq`` is set here). The model is not validated again: the
        service built it, and pydantic validated it then; the serializer writes its JSON bytes directly."""
        if not isinstance(message, self._model):
            raise TypeError(f"{self.key} carries {self._model.__name__}, not {type(message).__name__}")
        if self._jpeg:
            raise TypeError(f"{self.key} carries JPEG frames: use put_frame")
        self._next_header(message)
        self._pub.put(encode(message))
        self._node.sent(self)

    def put_frame(self, header: M, jpeg: bytes) -> None:
        """Publish a JPEG payload with ``header`` in the attachment (camera keys)."""
        if not self._jpeg:
            raise TypeError(f"{self.key} carries JSON: use put")
        self._next_header(header)
        self._pub.put(jpeg, attachment=encode(header))
        self._node.sent(self)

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
    handler: Callable[[Any], Any]
    description: str
    spec: catalog.ActionSpec | None = None
    """The catalog entry (``serve``): the handler returns its result model and fails with its codes."""


class Node:
    """One service's presence on the Zenoh network. Use as a context manager, then ``run()``."""

    def __init__(  # noqa: PLR0915  # the node's whole state, declared in one place
        self,
        name: str,
        settings: CommonSettings,
        *,
        session: zenoh.Session | None = None,
        interface: Interface | None = None,
    ) -> None:
        if name not in keys.SERVICES and not name.isidentifier():
            raise ValueError(f"{name!r} is not a service name")
        if interface is not None and interface.name != name:
            raise ValueError(f"the interface of {interface.name} does not belong to {name}")
        self.name = name
        self.interface = interface
        """The service's declared use of the keys (None for tools and tests: not checked)."""
        self.settings = settings
        self.robot = settings.robot
        self.counters = Counters()
        self.stop_event = threading.Event()
        self._own_session = session is None
        self.session = session if session is not None else open_session(settings.zenoh)
        self.clock: TimeSource = SimClock() if settings.clock.source == "sim" else WallClock()
        self._idle_signal = Signal()
        """Notified when work ends (an action, a timer's tick, a worker's input): what ``_wait_idle`` sleeps on."""
        self.timers = TimerSet(self.clock, on_wait=self.notify_idle)
        self._health_timers = TimerSet(WallClock())
        self._started_ns = time.monotonic_ns()
        self._declared: list[Any] = []
        self._actions: dict[str, _Action] = {}
        self._conditions: dict[str, RegistryEntry] = {}
        self._condition_publishers: list[ConditionPublisher] = []
        self._order_lock = threading.Lock()
        self._publishes: set[str] = set()
        self._uncounted: set[str] = set()
        self._subscribes: set[str] = set()
        self._last_warning: dict[str, float] = {}
        self._last_error: str | None = None
        self._status = HealthStatus.OK
        self._action_queue: queue.Queue[zenoh.Query | None] = queue.Queue(maxsize=64)
        self._threads: list[threading.Thread] = []
        self._workers: list[tuple[str, Callable[[threading.Event], None]]] = []
        self._header_seq = 0
        # lockstep (services/common/lockstep.py): off until a lockstep clock arrives (or the simulator sets it)
        self.lockstep = settings.clock.lockstep and settings.clock.source == "sim"
        self.inbox = Inbox()
        self.subscribed = KeyFilter()
        self.step_stats = StepStats()
        self.step_timeout_s = 5.0
        """Longest wait for the messages of a step before giving up on them (counted)."""
        self.current_step_ns: int | None = None
        """The lockstep step being processed (what this node's action requests carry)."""
        self.completed_ns = -1
        self._completed = threading.Condition()
        self._sent_lock = threading.Lock()
        self._sent: dict[str, int] = {}
        self._learned: dict[str, int] = {}
        self._step_lock = threading.RLock()
        self._steps: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._idle_probes: list[Callable[[], bool]] = []
        self._actions_running = 0
        self._step_done: Publisher[StepDone] | None = None
        self.systemd = Notifier()
        self._health = self.publisher(keys.HEALTH, service=name)
        self._declared.append(
            self.session.declare_queryable(keys.REGISTRY.key(robot=self.robot, service=name), self._on_registry_query)
        )
        self._token: zenoh.LivelinessToken | None = None
        if isinstance(self.clock, SimClock):
            self.subscribe(keys.SIM_CLOCK, self._advance_sim, immediate=True)
            self._step_done = self.publisher(keys.STEP_DONE, service=name)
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
        if self.interface is not None and not self.interface.owns(spec):
            raise ValueError(f"{self.name} does not publish {spec.template} (its publisher is {spec.publisher})")
        publisher: Publisher[Any] = Publisher(self, spec, self.key(spec, **parts))
        self._declared.append(publisher)
        self._publishes.add(publisher.key)
        if spec.template in UNCOUNTED:
            self._uncounted.add(publisher.key)
        return publisher

    def subscribe(  # noqa: PLR0915  # one subscription's closures: ordering, lockstep, validation, counting
        self,
        spec: KeySpec,
        callback: Callable[[Any], None],
        *,
        in_order: bool = False,
        immediate: bool = False,
        settle_after: bool = False,
        **parts: str,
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
        In lockstep a message is held for the next step unless ``immediate``; ``settle_after``: once it is
        handed over, the step waits until the node is idle before handing over the next one (a callback whose
        worker reads state that later messages of the same step change).
        """
        if spec.kind is not keys.KeyKind.TOPIC or spec.model is None:
            raise ValueError(f"{spec.template} is not a topic with a model")
        if self.interface is not None and not self.interface.may_subscribe(spec):
            raise ValueError(f"{self.name} does not declare {spec.template} among its subscriptions")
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

        counted = spec.template not in UNCOUNTED

        jpeg = spec.encoding is Encoding.JPEG

        def on_sample(sample: zenoh.Sample) -> None:
            name_callback_thread()
            key = str(sample.key_expr)
            deliver: Callable[[], None] | None = None
            order: tuple[int, str, int] | None = None
            try:
                deliver, order = accept(sample, key)
            finally:
                hold = self.lockstep and not immediate
                if counted:
                    self.inbox.arrived(key, deliver, order or (0, key, 0), hold=hold,
                                       seq=order[2] if order is not None else None)  # fmt: skip
            if deliver is not None and not hold:
                deliver()

        def deliver_to(message: Any, key: str) -> Callable[[], None]:
            def call() -> None:
                try:
                    callback(message)
                except Exception as error:
                    self.counters.add("errors.callback")
                    self._last_error = f"callback on {spec.template}: {error!r}"
                    log.exception("callback for %s failed", key)
                if settle_after and self.lockstep and self.current_step_ns is not None:
                    self._wait_idle(self.current_step_ns)

            return call

        def accept(sample: zenoh.Sample, key: str) -> tuple[Callable[[], None] | None, tuple[int, str, int] | None]:
            """The delivery of a sample (None if refused) and its order (None if it could not be read)."""
            self.counters.add(counter_in)
            try:
                if jpeg:
                    if sample.attachment is None:
                        raise DecodeError("camera frame without a header attachment")
                    message: Any = CameraFrame(decode(sample.attachment.to_bytes(), model), sample.payload.to_bytes())
                else:
                    message = decode(sample.payload.to_bytes(), model)
            except DecodeError as error:
                self.counters.add(counter_rej)
                self._warn_rejected(spec.template, str(error))
                return None, None
            stamped: Any = message.header if isinstance(message, CameraFrame) else message
            header = getattr(stamped, "header", None)
            stamp: int = header.stamp_ns if header is not None else 0
            if in_order:
                with self._order_lock:
                    stale = out_of_order(key, stamp)
                if stale:
                    self.counters.add(counter_rej)
                    self.counters.add(f"out_of_order.{spec.template}")
                    self._warn_rejected(spec.template, f"stamp {stamp} is older than the last one accepted")
                    return None, (stamp, key, header.seq if header is not None else 0)
            return deliver_to(message, key), (stamp, key, header.seq if header is not None else 0)

        self._declared.append(self.session.declare_subscriber(expression, on_sample))
        self._subscribes.add(expression)
        if counted:
            self.subscribed.add(expression)

    def tap(self, callback: Callable[[zenoh.Sample], None]) -> None:
        """Every sample on the robot's keys, raw and unvalidated, to ``callback`` on Zenoh's thread (an observer
        such as the bridge, which forwards payloads as they are). The interface must declare every topic."""
        if self.interface is not None:
            missing = [spec.template for spec in EVERY_TOPIC if not self.interface.may_subscribe(spec)]
            if missing:
                raise ValueError(f"{self.name} taps every key but does not declare {', '.join(missing)}")

        def on_sample(sample: zenoh.Sample) -> None:
            name_callback_thread()
            callback(sample)

        self._declared.append(self.session.declare_subscriber(f"{keys.ROOT}/{self.robot}/**", on_sample))
        self._subscribes.update(spec.pattern(robot=self.robot) for spec in EVERY_TOPIC)

    def watch(self, spec: KeySpec, callback: Callable[[zenoh.Sample], None], **parts: str) -> None:
        """Follow the liveliness tokens of ``spec`` (missing parts are wildcards): PUT when one appears, DELETE
        when it goes."""
        if spec.kind is not keys.KeyKind.LIVELINESS:
            raise ValueError(f"{spec.template} is not a liveliness token")
        if self.interface is not None and spec not in self.interface.watches:
            raise ValueError(f"{self.name} does not declare {spec.template} among the tokens it watches")
        expression = spec.pattern(robot=self.robot, **parts)
        self._declared.append(self.session.liveliness().declare_subscriber(expression, callback))

    def _advance_sim(self, message: Any) -> None:
        assert isinstance(self.clock, SimClock)
        if message.lockstep:
            self.lockstep = True
            self._steps.put(message)
        else:
            self.clock.advance(message.sim_time_ns)

    # ------------------------------------------------------------------ lockstep (services/common/lockstep.py)

    def sent(self, publisher: Publisher[Any]) -> None:
        """Count a message ``publisher`` sent: in its ``out.`` counter and, unless its key is uncounted, in what
        lockstep peers wait for."""
        self.counters.add(publisher.counter)
        if publisher.key in self._uncounted:
            return
        with self._sent_lock:
            self._sent[publisher.key] = self._sent.get(publisher.key, 0) + 1

    def published_counts(self) -> dict[str, int]:
        """Messages sent per concrete key, with what the replies of this node's action requests reported."""
        with self._sent_lock:
            counts = dict.fromkeys(self._publishes - self._uncounted, 0)  # declared keys, even before a message
            merge_counts(counts, self._learned)
            merge_counts(counts, self._sent)
        return counts

    def learn(self, counts: dict[str, int], *, absorb: bool = False) -> None:
        """Counts another service reported in an action reply (published before this node's step ends);
        ``absorb``: hand over at once what the callee published before replying (on the calling thread)."""
        with self._sent_lock:
            merge_counts(self._learned, counts)
        if absorb and self.lockstep:
            self._absorb(counts, "an action's reply")

    def _absorb(self, counts: dict[str, int], what: str) -> None:
        """Hand over now the held messages ``counts`` says were sent (an action's causes or effects)."""
        early = self.step_stats.steps < FIRST_STEPS  # before the start: what was sent before we subscribed
        settle(self.inbox, counts, self.subscribed, timeout_s=0.2 if early else self.step_timeout_s,
               stop=self.stop_event, stats=self.step_stats, what=what, quiet=early)  # fmt: skip
        with self._step_lock:
            for deliver in self.inbox.take(counts, listed_only=True):
                deliver()

    def step_guard(self) -> contextlib.AbstractContextManager[Any]:
        """Hold while a worker handles one input: in lockstep, a step's inputs are then all handed over before
        any is handled, so what the worker sees queued never depends on timing (a no-op otherwise)."""
        return self._step_lock if self.lockstep else contextlib.nullcontext()

    def idle_when(self, probe: Callable[[], bool]) -> None:
        """Declare a worker's idleness: lockstep ends a step only when every probe says idle. The worker calls
        ``notify_idle`` when it finishes a piece of work, so the step goes on at once (a probe that changes
        unannounced is still seen, within a few milliseconds)."""
        self._idle_probes.append(probe)

    def notify_idle(self) -> None:
        """A worker finished a piece of work: a lockstep step waiting for the node to be idle looks again now."""
        self._idle_signal.notify()

    def idle(self) -> bool:
        """Whether this node has finished all the work it has been handed (lockstep)."""
        return self._actions_running == 0 and self.timers.caught_up() and all(probe() for probe in self._idle_probes)

    def _stepper(self) -> None:
        """The lockstep thread: one clock message, one step (see services/common/lockstep.py)."""
        assert isinstance(self.clock, SimClock) and self._step_done is not None
        while not self.stop_event.is_set():
            try:
                clock = self._steps.get(timeout=0.2)
            except queue.Empty:
                continue
            t = clock.sim_time_ns
            first = self.step_stats.steps < FIRST_STEPS
            self.current_step_ns = t
            # the first step only takes stock: what was sent before this node subscribed never comes
            settle(self.inbox, clock.published, self.subscribed, timeout_s=0.2 if first else self.step_timeout_s,
                   stop=self.stop_event, stats=self.step_stats, what=f"step {t / NS_PER_S:.2f} s",
                   quiet=first)  # fmt: skip
            with self._step_lock:
                for deliver in self.inbox.take(clock.published):
                    deliver()
            self._wait_idle(t)
            with self._step_lock:
                self.clock.advance(t)
            self._wait_idle(t)
            with self._completed:
                self.completed_ns = t
                self._completed.notify_all()
            self.step_stats.steps += 1
            self._step_done.put(
                StepDone(header=self.header(), service=self.name, sim_time_ns=t, published=self.published_counts())
            )

    def _wait_idle(self, t: int) -> None:
        done = wait_for(self.idle, timeout_s=self.step_timeout_s, stop=self.stop_event, signal=self._idle_signal)
        if not done and not self.stop_event.is_set():
            self.step_stats.timeouts += 1
            log.warning("lockstep step %.2f s: still busy after %g s; going on", t / NS_PER_S, self.step_timeout_s)

    def _wait_for_step(self, step_ns: int) -> None:
        """An action requested in step ``step_ns`` runs once this node has finished that step."""
        with self._completed:
            self._completed.wait_for(
                lambda: self.completed_ns >= step_ns or self.stop_event.is_set(), timeout=self.step_timeout_s
            )

    def client(self, caller: str | None = None, *, absorb: bool = False) -> ServiceClient:
        """A client for other services' actions whose requests take part in lockstep (``absorb``: see
        ``ServiceClient``)."""
        return ServiceClient(self.session, robot=self.robot, caller=caller or self.name, stepper=self, absorb=absorb)

    # ------------------------------------------------------------------ actions and conditions

    def action(
        self,
        name: str,
        handler: Callable[[Any], Any],
        *,
        params: type[BaseModel] = EmptyParams,
        description: str,
        spec: catalog.ActionSpec | None = None,
    ) -> None:
        """Serve ``<service>/action/<name>``: ``handler(params)`` returns a result dict (with ``spec``: the catalog's
        result model) or raises ActionError."""
        if name in self._actions:
            raise ValueError(f"action {name} declared twice")
        key = self.key(keys.ACTION, service=self.name, name=name)
        self._actions[name] = _Action(name, params, handler, description, spec)
        self._declared.append(self.session.declare_queryable(key, self._enqueue_query))

    def serve(self, name: str, handler: Callable[[Any], catalog.Result]) -> None:
        """Serve this module's catalog action ``name``: its parameters, description, result model and error codes
        from ``schemas.catalog``. ``handler`` returns the result model; it fails with one of the action's codes."""
        spec = catalog.action(self.name, name)
        self.action(name, handler, params=spec.params, description=spec.description, spec=spec)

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
        # on its own key, not the query's: replies to a wildcard query (``*/registry``) on one key would be
        # consolidated into one, and a caller would hear from a single service
        own = keys.REGISTRY.key(robot=self.robot, service=self.name)
        query.reply(own, encode(self.registry()), encoding=zenoh.Encoding.APPLICATION_JSON)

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
        note = encode(LockstepNote(published=self.published_counts())) if self.lockstep else None
        if reply.ok or note is not None:
            # in lockstep a failure too goes as a reply (``ok`` false inside): an error reply has no attachment;
            # on the action's own key (a wildcard query's replies on one key would be consolidated into one)
            own = self.key(keys.ACTION, service=self.name, name=reply.action)
            query.reply(own, payload, encoding=zenoh.Encoding.APPLICATION_JSON, attachment=note)
        else:
            query.reply_err(payload, encoding=zenoh.Encoding.APPLICATION_JSON)

    def _note_of(self, query: zenoh.Query) -> LockstepNote | None:
        if query.attachment is None:
            return None
        try:
            return decode(query.attachment.to_bytes(), LockstepNote)
        except DecodeError:
            self.counters.add("rejected.action_attachment")
            return None

    def _serve_actions(self) -> None:
        while True:
            query = self._action_queue.get()
            if query is None:
                return
            note = self._note_of(query)
            if self.lockstep and note is not None and note.step_ns is not None:
                self._wait_for_step(note.step_ns)
                # what the caller had seen when it asked (a route it was told of) is seen here before the action
                self._absorb(note.published, f"the request for {str(query.key_expr).rsplit('/', 1)[-1]}")
            try:
                with self.step_guard():
                    self._actions_running += 1
                    try:
                        reply = self._run_action(query)
                    finally:
                        self._actions_running -= 1
                        self.notify_idle()
                self._reply(query, reply)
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
            result = self._result(action, action.handler(params))
        except ActionError as error:
            if action.spec is not None and not _declared(action.spec, error.code):
                self.counters.add(f"actions.{name}.undeclared_code")
                log.error("action %s failed with %s, which the catalog does not declare for it", name, error.code)
            return fail(error.code, str(error))
        except Exception as error:
            log.exception("action %s failed", name)
            self._last_error = f"action {name}: {error!r}"
            return fail(ActionErrorCode.FAILED.value, f"internal error: {error!r}")
        self.counters.add(f"actions.{name}.ok")
        return ActionReply(service=self.name, action=name, ok=True, result=result)

    @staticmethod
    def _result(action: _Action, result: Any) -> dict[str, JsonValue]:
        if action.spec is None:
            return result or {}
        if not isinstance(result, action.spec.result):
            raise TypeError(f"{action.name} returned {type(result).__name__}, not {action.spec.result.__name__}")
        dumped: dict[str, JsonValue] = result.model_dump(mode="json")
        return dumped

    # ------------------------------------------------------------------ health and running

    def _publish_health(self, _now: int) -> None:
        counters = self.counters.snapshot()
        counters["timer_overruns"] = sum(t.overruns for t in self.timers.timers)
        counters["timer_errors"] = self.timers.errors
        if self.lockstep:
            stats = self.step_stats
            counters.update({"lockstep.steps": stats.steps, "lockstep.timeouts": stats.timeouts,
                             "lockstep.waited_ms": round(stats.waited_s * 1000)})  # fmt: skip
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
        if not self.lockstep:  # in lockstep every subscriber was there from the first step, and the time is sim time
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
        def named() -> None:
            name_this_thread(name)  # its role: the process already says which service it is
            target()

        thread = threading.Thread(target=named, name=f"{self.name}-{name}", daemon=True)
        thread.start()
        self._threads.append(thread)

    def run(self, *, install_signals: bool = True) -> int:
        """Serve until SIGINT, SIGTERM or ``stop()``; returns the process exit code (0; 1 if a worker died)."""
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
        if isinstance(self.clock, SimClock):
            self._start_thread(self._stepper, "lockstep")
        self._start_thread(lambda: self._health_timers.run(self.stop_event), "health")
        for name, target in self._workers:
            self._start_thread(self._guarded(name, target), name)
        # Alive means ready: everything is declared and the loops run.
        self._token = self.session.liveliness().declare_token(keys.ALIVE.key(robot=self.robot, service=self.name))
        log.info("running (robot %s, clock %s)", self.robot, self.settings.clock.source)
        self.systemd.ready(f"serving as {self.name} of {self.robot}")
        self.timers.run(self.stop_event)
        self.systemd.stopping()
        failed = [name for name in self.counters.snapshot() if name.startswith("errors.worker.")]
        return 1 if failed else 0  # a worker that died is a failure the launcher or systemd must see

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


def _declared(spec: catalog.ActionSpec, code: str) -> bool:
    """Whether an action may fail with ``code``: one of its catalog codes, or a generic one."""
    return code in spec.errors or code in {c.value for c in ActionErrorCode}


def _safe_name(name: str) -> str:
    cleaned = "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in name.lower())[:64]
    return cleaned if cleaned[:1].isalpha() else "unknown"


def _sentence(error: Exception) -> str:
    if isinstance(error, ValidationError):
        first = error.errors()[0]
        where = ".".join(str(part) for part in first["loc"]) or "params"
        return f"{where}: {first['msg']}"
    return str(error)
