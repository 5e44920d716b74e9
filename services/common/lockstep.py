"""Lockstep: deterministic stepping of every service in a simulated run (Gazebo/PX4-style, over Zenoh).

In lockstep the simulator advances only when every service has consumed
the previous step, and every service sees the same messages at the same
simulated instant on every run, however loaded the machine is:

1. The simulator publishes the step's sensor messages, then ``sim/clock``
   with ``lockstep`` set and ``published``: how many messages every
   participant had published on each concrete key when it finished the
   previous step (the simulator's own counts included).
2. A service (``Stepper``) holds every message it receives instead of
   handing it to its callback. On the clock it waits until it has received
   at least ``published`` on every key it subscribes to (so nothing sent
   before the step is still in flight), hands the held messages to their
   callbacks in a fixed order (stamp, key, sequence number), waits until its
   own work is done (queues drained, workers idle), advances its clock (its
   timers fire), waits again, then publishes ``sim/step_done/<service>``
   with its own counts.
3. An action requested by a service in step ``t`` runs at the callee only
   once the callee has finished step ``t``; the reply's attachment carries
   the callee's counts after the action, and the caller adds them to its own
   ``step_done``, so what an action published is waited for like the rest.
4. The simulator waits for every participant's ``step_done`` of the step,
   merges the counts, waits for the commands counted there, applies them in
   the same fixed order, and steps the physics.

A message lost on the way (a key with drop congestion control under
overload) would stall the step: each wait is bounded (``step_timeout_s``),
the messages given up on are not waited for again (one that comes late
after all is still handed over, at the next step), and it is counted
(``lockstep.timeouts``). Such a run is no longer guaranteed to repeat;
nothing else is lost. Messages are matched to steps by their publisher's
sequence number on the key (``header.seq``), so a guess that was wrong never
lets a later message through early.

Written here because no library steps independent Zenoh processes
deterministically; the protocol follows Gazebo's lockstep with PX4 (the
simulator waits for the controller's reply to each step).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

log = logging.getLogger(__name__)

SortKey = tuple[int, str, int]
"""(stamp ns, concrete key, sequence number): the order held messages are delivered in."""

POLL_S = (0.00005, 0.0001, 0.0002, 0.0005, 0.001, 0.002)
"""Back-off of the waits' polls (the work a step waits for usually takes well under a millisecond)."""

SIGNALLED_POLL_S = (0.001, 0.002, 0.005)
"""Back-off of a wait that a ``Signal`` wakes: its polls only catch a change nobody signalled."""


def merge_counts(into: dict[str, int], other: dict[str, int]) -> None:
    """Element-wise maximum of two published-count maps (counts only grow)."""
    for key, count in other.items():
        if count > into.get(key, 0):
            into[key] = count


class Signal:
    """A count of changes a waiter can sleep on: whoever changes what a wait's predicate reads calls ``notify``,
    and the waiter wakes at once instead of at its next poll."""

    def __init__(self) -> None:
        self._changed = threading.Condition(threading.Lock())
        self.generation = 0

    def notify(self) -> None:
        """Something changed: wake every waiter."""
        with self._changed:
            self.generation += 1
            self._changed.notify_all()

    def wait_change(self, since: int, timeout_s: float) -> None:
        """Sleep until a change after ``since`` (a ``generation`` read earlier) or ``timeout_s``."""
        with self._changed:
            self._changed.wait_for(lambda: self.generation != since, timeout=timeout_s)


def wait_for(
    predicate: Callable[[], bool], *, timeout_s: float, stop: threading.Event, signal: Signal | None = None
) -> bool:
    """Wait until ``predicate`` holds (True), ``timeout_s`` passes or ``stop`` (False): polled with a short
    back-off, or, given the ``signal`` that whatever the predicate reads notifies, woken by it (and polled
    seldom, ``SIGNALLED_POLL_S``, for what nobody signals)."""
    since = signal.generation if signal is not None else 0
    if predicate():
        return True
    deadline = time.monotonic() + timeout_s
    polls = POLL_S if signal is None else SIGNALLED_POLL_S
    for attempt in range(1_000_000_000):
        if stop.is_set() or time.monotonic() > deadline:
            return False
        poll_s = polls[min(attempt, len(polls) - 1)]
        if signal is None:
            time.sleep(poll_s)
        else:
            signal.wait_change(since, poll_s)
            since = signal.generation
        if predicate():
            return True
    return False  # pragma: no cover (bounded by the deadline)


@dataclass
class Inbox:
    """What a node has received per concrete key, and the messages held for the steps to come.

    Every message carries its publisher's sequence number on its key (``header.seq``, from 0), and a
    step's ``published`` counts say how many each publisher had sent when the step began: a step hands
    over exactly the held messages numbered below that count. One that a peer sent during this very step
    (and that happened to arrive early) waits for the next, so what a step sees never depends on how fast
    the peers were. A key no participant declares (a person's Zenoh CLI, say) is handed over at once.
    """

    received: dict[str, int] = field(default_factory=dict)
    last_seq: dict[str, int] = field(default_factory=dict)
    given_up: dict[str, int] = field(default_factory=dict)
    """Per key: messages numbered below this are not waited for (lost, or sent before this node subscribed)."""
    held: dict[str, deque[tuple[int, SortKey, Callable[[], None] | None]]] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def arrived(
        self, key: str, deliver: Callable[[], None] | None, order: SortKey, *, hold: bool, seq: int | None = None
    ) -> None:
        """Count a sample on ``key`` numbered ``seq`` (None: unreadable); with ``hold``, keep ``deliver``
        (None: refused) for the step that counts it."""
        with self.lock:
            self.received[key] = self.received.get(key, 0) + 1
            if seq is None:
                return
            self.last_seq[key] = max(seq, self.last_seq.get(key, -1))
            if hold:
                self.held.setdefault(key, deque()).append((seq, order, deliver))

    def shortfall(self, published: dict[str, int], wanted: Callable[[str], bool]) -> dict[str, int]:
        """Per key this node subscribes to: how many of the published messages it still waits for."""
        with self.lock:
            return {
                key: count - 1 - self.last_seq.get(key, -1)
                for key, count in published.items()
                if count > self.given_up.get(key, 0) and self.last_seq.get(key, -1) < count - 1 and wanted(key)
            }

    def give_up(self, published: dict[str, int], missing: dict[str, int]) -> None:
        """Stop waiting for the ``missing`` messages of ``published`` (a late one is still handed over)."""
        with self.lock:
            for key in missing:
                self.given_up[key] = max(self.given_up.get(key, 0), published[key])

    def take(self, published: dict[str, int], *, listed_only: bool = False) -> list[Callable[[], None]]:
        """The deliveries this step makes (see the class), in their fixed order; ``listed_only``: only on the
        keys ``published`` names (what an action's reply reports its callee sent)."""
        chosen: list[tuple[SortKey, Callable[[], None]]] = []
        with self.lock:
            for key, waiting in self.held.items():
                limit = published.get(key)
                if limit is None and listed_only:
                    continue
                keep: deque[tuple[int, SortKey, Callable[[], None] | None]] = deque()
                for seq, order, deliver in waiting:
                    if limit is not None and seq >= limit:
                        keep.append((seq, order, deliver))
                    elif deliver is not None:
                        chosen.append((order, deliver))
                self.held[key] = keep
        chosen.sort(key=lambda item: item[0])
        return [deliver for _order, deliver in chosen]


class KeyFilter:
    """Which concrete keys a node's subscriptions match (cached per key)."""

    def __init__(self) -> None:
        self.expressions: list[zenoh.KeyExpr] = []
        self._cache: dict[str, bool] = {}

    def add(self, expression: str) -> None:
        self.expressions.append(zenoh.KeyExpr(expression))
        self._cache.clear()

    def __call__(self, key: str) -> bool:
        known = self._cache.get(key)
        if known is None:
            concrete = zenoh.KeyExpr(key)
            known = any(expression.intersects(concrete) for expression in self.expressions)
            self._cache[key] = known
        return known


@dataclass
class StepStats:
    """What lockstep cost and how often it gave up waiting (mirrored into the node's health counters)."""

    steps: int = 0
    timeouts: int = 0
    waited_s: float = 0.0


def settle(
    inbox: Inbox,
    published: dict[str, int],
    wanted: Callable[[str], bool],
    *,
    timeout_s: float,
    stop: threading.Event,
    stats: StepStats,
    what: str,
    quiet: bool = False,
) -> None:
    """Wait until every message counted in ``published`` that ``wanted`` selects has arrived (bounded);
    ``quiet``: giving up is expected (the first step), neither logged nor counted."""
    began = time.monotonic()
    if not wait_for(lambda: not inbox.shortfall(published, wanted), timeout_s=timeout_s, stop=stop):
        missing = inbox.shortfall(published, wanted)
        if missing and quiet:
            inbox.give_up(published, missing)
        elif missing and not stop.is_set():
            stats.timeouts += 1
            log.warning("lockstep %s: gave up waiting for %s", what, ", ".join(f"{k} x{n}" for k, n in missing.items()))
            inbox.give_up(published, missing)
    stats.waited_s += time.monotonic() - began
