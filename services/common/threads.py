"""Operating-system names for a service's threads, so that CPU can be told apart per thread.

CPython names its threads for itself only: ``top -H`` and ``/proc/<pid>/task/*/comm`` show every one of
them as ``python``. Each of a node's threads names itself after its role (``fusion``, ``lockstep``,
``actions``) and each Zenoh callback thread ``zenoh-callback``; Zenoh's own threads already carry their
runtime's names (``rx-0``, ``tx-0``, ``net-0``). The launcher reads the figures per name
(``launcher.thread_cpu_s``) and ``tests/bench/bench_main.py`` prints where each service's CPU goes.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
import threading

OS_NAME_MAX = 15
"""Linux keeps 15 characters of a thread's name."""
CALLBACK_THREAD = "zenoh-callback"
_PR_SET_NAME = 15
_libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True) if sys.platform.startswith("linux") else None
_named = threading.local()


def name_this_thread(name: str) -> None:
    """Give the calling thread ``name`` (its first 15 characters) in the operating system (Linux; no-op
    elsewhere)."""
    if _libc is not None:
        _libc.prctl(_PR_SET_NAME, name.encode()[:OS_NAME_MAX], 0, 0, 0)


def name_callback_thread() -> None:
    """Name the calling Zenoh callback thread, once per thread (cheap after the first call)."""
    if not getattr(_named, "done", False):
        name_this_thread(CALLBACK_THREAD)
        _named.done = True
