"""Clocks and timers: simulation time drives timers deterministically."""

from __future__ import annotations

import threading
import time

import pytest

from services.common.clock import SimClock, TimerSet, WallClock
from services.common.kinematics import NS_PER_S


def test_sim_clock_only_moves_forward() -> None:
    clock = SimClock()
    assert (clock.started, clock.now_ns()) == (False, 0)
    clock.advance(5 * NS_PER_S)
    clock.advance(3 * NS_PER_S)
    assert clock.started and clock.now_ns() == 5 * NS_PER_S
    assert clock.backwards == 1


def test_sim_clock_wait_until_returns_when_time_arrives() -> None:
    clock, stop = SimClock(), threading.Event()
    reached: list[bool] = []
    waiter = threading.Thread(target=lambda: reached.append(clock.wait_until(2 * NS_PER_S, stop)))
    waiter.start()
    clock.advance(1 * NS_PER_S)
    time.sleep(0.05)
    assert reached == []
    clock.advance(2 * NS_PER_S)
    waiter.join(timeout=2)
    assert reached == [True]


class CountingCondition(threading.Condition):
    """A condition that counts its wake-ups."""

    notified = 0

    def notify_all(self) -> None:
        self.notified += 1
        super().notify_all()


def test_an_advance_short_of_every_waiters_deadline_wakes_nobody() -> None:
    clock, stop = SimClock(), threading.Event()
    clock._changed = changed = CountingCondition()  # the wake-ups are what is tested
    reached: list[bool] = []
    waiter = threading.Thread(target=lambda: reached.append(clock.wait_until(2 * NS_PER_S, stop)))
    waiter.start()
    deadline = time.monotonic() + 5
    while not clock._deadlines and time.monotonic() < deadline:
        time.sleep(0.001)
    for step in range(1, 20):  # 50 ms steps short of 2 s: the waiter sleeps on
        clock.advance(step * NS_PER_S // 20)
    assert changed.notified == 0 and reached == []
    clock.advance(2 * NS_PER_S)
    waiter.join(timeout=5)
    assert reached == [True] and changed.notified == 1
    assert clock._deadlines == []
    clock.advance(3 * NS_PER_S)
    assert changed.notified == 1, "nobody waits"


def test_sim_clock_wait_stops_on_stop_event() -> None:
    clock, stop = SimClock(), threading.Event()
    stop.set()
    assert clock.wait_until(10 * NS_PER_S, stop) is False


def test_timers_follow_sim_time_and_skip_missed_ticks(caplog: pytest.LogCaptureFixture) -> None:
    clock, stop = SimClock(), threading.Event()
    clock.advance(0)
    timers = TimerSet(clock)
    fast: list[int] = []
    slow: list[int] = []
    timers.add(0.1, fast.append, name="fast")
    timers.add(0.25, slow.append, name="slow")
    runner = threading.Thread(target=timers.run, args=(stop,))
    runner.start()
    for step in range(1, 11):  # 1 s of sim time in 0.1 s steps
        clock.advance(step * NS_PER_S // 10)
        deadline = time.monotonic() + 2
        while len(fast) < step and time.monotonic() < deadline:
            time.sleep(0.001)
    clock.advance(3 * NS_PER_S)  # a jump of 2 s: missed ticks are skipped, not burst
    time.sleep(0.1)
    stop.set()
    clock.notify()
    runner.join(timeout=2)
    assert fast[:10] == [step * NS_PER_S // 10 for step in range(1, 11)]
    assert len(fast) == 11
    assert timers.timers[0].overruns == 19
    # the skipped ticks are said in the log (once: the next report waits 30 s of clock time)
    late = [r.getMessage() for r in caplog.records if "running late" in r.getMessage()]
    assert late[0].startswith("timer fast running late: 19 tick(s) of 100 ms skipped"), late
    assert any(m.startswith("timer slow running late") for m in late) and len(late) == 2, late
    # a tick reports the clock time at which it fired: deadlines 0.25, 0.5, 0.75, 1.0 s fall at 0.3, 0.5, 0.8, 1.0 s
    assert slow[:4] == [3 * NS_PER_S // 10, 5 * NS_PER_S // 10, 8 * NS_PER_S // 10, NS_PER_S]


def test_a_failing_timer_is_counted_and_the_others_go_on() -> None:
    clock, stop = SimClock(), threading.Event()
    clock.advance(0)
    timers = TimerSet(clock)
    good: list[int] = []

    def bad(_now: int) -> None:
        raise RuntimeError("boom")

    timers.add(0.1, bad, name="bad")
    timers.add(0.1, good.append, name="good")
    runner = threading.Thread(target=timers.run, args=(stop,))
    runner.start()
    for step in range(1, 4):
        clock.advance(step * NS_PER_S // 10)
        time.sleep(0.02)
    stop.set()
    clock.notify()
    runner.join(timeout=2)
    assert timers.errors == 3 and len(good) == 3


def test_wall_clock_waits_in_wall_time() -> None:
    clock, stop = WallClock(), threading.Event()
    start = clock.now_ns()
    assert clock.wait_until(start + NS_PER_S // 20, stop)
    assert clock.now_ns() - start >= NS_PER_S // 20
