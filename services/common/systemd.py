"""systemd's service notification protocol (sd_notify, via sdnotify): READY, watchdog pings, STOPPING.

Under a ``Type=notify`` unit systemd sets ``NOTIFY_SOCKET``; with
``WatchdogSec=`` it also sets ``WATCHDOG_USEC`` (and ``WATCHDOG_PID``). A
service says READY once it serves (its liveliness token is declared), then
pings at half the watchdog period from its own main loop, so a loop that
hangs (a deadlock, a SIGSTOP) stops the pings and systemd restarts the
service. Outside systemd every call is a no-op.
"""

from __future__ import annotations

import logging
import os

import sdnotify

log = logging.getLogger(__name__)


class Notifier:
    """The service's end of sd_notify."""

    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self.enabled = bool(env.get("NOTIFY_SOCKET"))
        self._notifier = sdnotify.SystemdNotifier() if self.enabled else None
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        mine = not pid or pid == str(os.getpid())
        self.watchdog_period_s = int(usec) / 2e6 if self.enabled and usec.isdigit() and int(usec) > 0 and mine else None
        """Half the unit's ``WatchdogSec`` (None without a watchdog)."""

    def _send(self, text: str) -> None:
        if self._notifier is not None:
            self._notifier.notify(text)

    def ready(self, status: str = "") -> None:
        """The service is up."""
        self._send("READY=1" + (f"\nSTATUS={status}" if status else ""))
        if self.enabled:
            log.info("told systemd READY%s", f" (watchdog ping every {self.watchdog_period_s:g} s)"
                     if self.watchdog_period_s else "")  # fmt: skip

    def ping(self) -> None:
        """The main loop is alive."""
        self._send("WATCHDOG=1")

    def status(self, text: str) -> None:
        """A one-line status for ``systemctl status``."""
        self._send(f"STATUS={text}")

    def stopping(self) -> None:
        """The service is shutting down."""
        self._send("STOPPING=1")
