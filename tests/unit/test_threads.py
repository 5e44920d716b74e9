"""Thread names in the operating system, and the launcher's CPU per thread name read back from /proc."""

from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path

import pytest

from services.common.threads import CALLBACK_THREAD, name_callback_thread, name_this_thread
from services.launch.launcher import thread_cpu_s

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="thread names are read from /proc")


def _spin_named(name: str, seconds: float, tids: list[int], *, callback: bool = False) -> None:
    if callback:
        name_callback_thread()
        name_callback_thread()  # a second call on the same thread changes nothing
    else:
        name_this_thread(name)
    tids.append(threading.get_native_id())
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


def test_a_thread_names_itself_and_the_launcher_counts_its_cpu_under_that_name() -> None:
    tids: list[int] = []
    workers = [
        threading.Thread(target=_spin_named, args=("a-long-role-name-cut", 0.3, tids)),
        threading.Thread(target=_spin_named, args=("", 0.1, tids), kwargs={"callback": True}),
    ]
    for worker in workers:
        worker.start()
    deadline = time.monotonic() + 10
    while len(tids) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    names = {Path(f"/proc/self/task/{tid}/comm").read_text().strip() for tid in tids}
    assert names == {"a-long-role-nam", CALLBACK_THREAD}, "Linux keeps 15 characters"
    for worker in workers:
        worker.join(timeout=10)
    # counted while alive: a thread that spun 0.3 s of CPU and now waits
    spun, release = threading.Event(), threading.Event()

    def spin_then_wait() -> None:
        _spin_named("spinner", 0.3, [])
        spun.set()
        release.wait(timeout=30)

    alive = threading.Thread(target=spin_then_wait)
    alive.start()
    try:
        assert spun.wait(timeout=30)
        figures = thread_cpu_s(os.getpid())
    finally:
        release.set()
        alive.join(timeout=10)
    assert figures["main"] > 0.0, figures
    assert 0.28 <= figures["spinner"] <= 1.0, figures
