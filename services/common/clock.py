"""Clocks handed to every core and node: wall time on the robot, simulator time in simulation.

A clock tells the time in integer nanoseconds and lets a thread sleep until
a time on that clock. ``SimClock`` advances only when ``advance`` is called
(the node feeds it from ``sim/clock``), so a run can go faster than real time.
``TimerSet`` runs periodic callbacks against any clock.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from services.common.kinematics import NS_PER_S

log = logging.getLogger(__name__)

OVERRUN_LOG_PERIOD_S = 30.0
"""A late timer is logged at most this often (clock time)."""


class TimeSource(Protocol):
    """What a core or node may ask of time."""

    def now_ns(self) -> int:
        """Current time on this clock, ns."""
        ...

    def wait_until(self, deadline_ns: int, stop: threading.Event) -> bool:
        """Block until ``deadline_ns`` or ``stop``; True if the deadline was reached."""
        ...


class WallClock:
    """UNIX wall time (the robot)."""

    def now_ns(self) -> int:
        """Current wall time, ns."""
        return time.time_ns()

    def wait_until(self, deadline_ns: int, stop: threading.Event) -> bool:
        """Sleep until the wall time reaches ``deadline_ns``, or ``stop`` is set."""
        while not stop.is_set():
            remaining = (deadline_ns - time.time_ns()) / NS_PER_S
            if remaining <= 0:
                return True
            stop.wait(min(remaining, 0.1))
        return False


class SimClock:
    """Time that moves only when the simulator says so.

    Before the first ``advance`` the clock reads 0 and ``started`` is false.
    Time never goes backwards: an older stamp is ignored and counted.
    """

    def __init__(self) -> None:
        self._now_ns = 0
        self._started = False
        self._changed = threading.Condition()
        self._deadlines: list[int] = []
        """What each waiter waits for: an advance short of all of them wakes nobody."""
        self.backwards = 0

    @property
    def started(self) -> bool:
        """Whether a simulator time has arrived yet."""
        return self._started

    def advance(self, sim_time_ns: int) -> None:
        """Set the simulation time (from a ``sim/clock`` message)."""
        with self._changed:
            if sim_time_ns < self._now_ns:
                self.backwards += 1
                return
            self._now_ns = sim_time_ns
            self._started = True
            if self._deadlines and sim_time_ns >= min(self._deadlines):
                # only when some waiter's time has come: a timer waiting for its 1 s tick is not woken (and the
                # GIL not handed to it) at each 50 ms lockstep step
                self._changed.notify_all()

    def now_ns(self) -> int:
        """The last simulation time received, ns."""
        return self._now_ns

    def wait_until(self, deadline_ns: int, stop: threading.Event) -> bool:
        """Block until simulation time reaches ``deadline_ns``, or ``stop`` is set."""
        with self._changed:
            self._deadlines.append(deadline_ns)
            try:
                while self._now_ns < deadline_ns:
                    if stop.is_set():
                        return False
                    # Re-check stop every 0.1 s of wall time: a paused simulator must not hang shutdown.
                    self._changed.wait(timeout=0.1)
            finally:
                self._deadlines.remove(deadline_ns)
            return not stop.is_set()

    def notify(self) -> None:
        """Wake every waiter (used at shutdown)."""
        with self._changed:
            self._changed.notify_all()


@dataclass
class _Timer:
    period_ns: int
    callback: Callable[[int], None]
    name: str
    next_ns: int = 0
    overruns: int = 0
    reported: int = 0
    """Overruns already logged."""
    reported_at_ns: int = -(2**62)


@dataclass
class TimerSet:
    """Periodic callbacks driven by a clock, run on one thread.

    A callback gets the clock time of its tick. A callback that falls more
    than a period behind skips the missed ticks (counted as overruns) rather
    than firing in a burst, and says so in the log at most every
    ``OVERRUN_LOG_PERIOD_S`` of clock time per timer (a starved CPU degrades
    the service; the log says where).
    """

    clock: TimeSource
    timers: list[_Timer] = field(default_factory=list)
    errors: int = 0
    waiting_until_ns: int = -1
    """The deadline the thread sleeps towards; -1 while a callback runs (lockstep asks ``caught_up``)."""
    on_wait: Callable[[], None] | None = None
    """Called each time the thread goes back to sleeping towards the next deadline (caught up, maybe)."""

    def caught_up(self) -> bool:
        """Whether every timer due by the clock's present time has fired and its callback returned."""
        return self.waiting_until_ns > self.clock.now_ns()

    def add(self, period_s: float, callback: Callable[[int], None], *, name: str) -> None:
        """Call ``callback(now_ns)`` every ``period_s`` of clock time."""
        if period_s <= 0:
            raise ValueError(f"timer {name}: period must be positive, got {period_s}")
        self.timers.append(_Timer(int(period_s * NS_PER_S), callback, name))

    def run(self, stop: threading.Event) -> None:
        """Fire the timers until ``stop`` is set."""
        start = self.clock.now_ns()
        for timer in self.timers:
            timer.next_ns = start + timer.period_ns
        while not stop.is_set() and self.timers:
            due = min(self.timers, key=lambda t: t.next_ns)
            self.waiting_until_ns = due.next_ns
            if self.on_wait is not None:
                self.on_wait()
            if not self.clock.wait_until(due.next_ns, stop):
                return
            self.waiting_until_ns = -1
            now = self.clock.now_ns()
            try:
                due.callback(now)
            except Exception:
                self.errors += 1
                log.exception("timer %s failed", due.name)
            due.next_ns += due.period_ns
            if due.next_ns <= now:
                missed = (now - due.next_ns) // due.period_ns + 1
                due.overruns += missed
                due.next_ns += missed * due.period_ns
                if now - due.reported_at_ns >= OVERRUN_LOG_PERIOD_S * NS_PER_S:
                    log.warning("timer %s running late: %d tick(s) of %g ms skipped (%d since the last report)",
                                due.name, due.overruns, due.period_ns / 1e6, due.overruns - due.reported)  # fmt: skip
                    due.reported, due.reported_at_ns = due.overruns, now
        self.waiting_until_ns = 2**63 - 1
        stop.wait()
