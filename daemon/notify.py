"""systemd notification protocol (sd_notify(3)) over a plain AF_UNIX datagram socket.

No dependency: the protocol is one datagram of ``KEY=VALUE`` lines sent to ``$NOTIFY_SOCKET``
(a path, or ``@name`` for the abstract namespace). Outside systemd ``NOTIFY_SOCKET`` is unset and
every call is a no-op, so the same code runs under ``phenorig acquire`` and in tests.

The watchdog is fed by :class:`WatchdogFeeder.tick`, called from the daemon's main loop itself —
never from a helper thread — so a stuck loop stops feeding and systemd restarts the service
(``WatchdogSec=``, sd_watchdog_enabled(3): feed at half the interval).
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable, Mapping


class Notifier:
    """Sends sd_notify messages; silently does nothing when not started by systemd."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self.address: str = addr
        self._sock: socket.socket | None = None
        self.sent: list[str] = []  # last messages, for `status` and tests
        if addr:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        self.watchdog_interval_s = watchdog_interval_s(env)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, **fields: str | int) -> bool:
        """Send ``KEY=VALUE`` lines (``ready=1`` becomes ``READY=1``); False when nobody listens."""
        payload = "\n".join(f"{k.upper()}={v}" for k, v in fields.items())
        self.sent = [*self.sent[-19:], payload]
        if self._sock is None:
            return False
        target = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:
            self._sock.sendto(payload.encode(), target)
        except OSError:
            # systemd went away (or the test's listener closed): notification is best effort
            return False
        return True

    def ready(self, status: str = "") -> bool:
        fields: dict[str, str | int] = {"READY": 1, "MAINPID": os.getpid()}
        if status:
            fields["STATUS"] = status
        return self.notify(**fields)

    def status(self, text: str) -> bool:
        return self.notify(STATUS=text.replace("\n", " "))

    def watchdog(self) -> bool:
        return self.notify(WATCHDOG=1)

    def reloading(self) -> bool:
        return self.notify(RELOADING=1, MONOTONIC_USEC=time.monotonic_ns() // 1000)

    def stopping(self, status: str = "") -> bool:
        fields: dict[str, str | int] = {"STOPPING": 1}
        if status:
            fields["STATUS"] = status
        return self.notify(**fields)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def watchdog_interval_s(environ: Mapping[str, str] | None = None) -> float:
    """``WATCHDOG_USEC`` in seconds, 0 when the watchdog is off or meant for another process."""
    env = os.environ if environ is None else environ
    usec = env.get("WATCHDOG_USEC", "")
    pid = env.get("WATCHDOG_PID", "")
    if not usec.isdigit() or int(usec) == 0:
        return 0.0
    if pid and pid.isdigit() and int(pid) != os.getpid():
        return 0.0
    return int(usec) / 1e6


class WatchdogFeeder:
    """Feeds ``WATCHDOG=1`` at half the interval, only when ``healthy()`` says the loop is sound."""

    def __init__(self, notifier: Notifier, healthy: Callable[[], bool] = lambda: True) -> None:
        self.notifier = notifier
        self.healthy = healthy
        self.period_s = notifier.watchdog_interval_s / 2
        self._last = 0.0
        self.fed = 0
        self.withheld = 0

    @property
    def enabled(self) -> bool:
        return self.period_s > 0 and self.notifier.enabled

    def tick(self, now: float | None = None) -> bool:
        """Call once per main-loop iteration; returns True when a WATCHDOG=1 was sent."""
        if not self.enabled:
            return False
        now = time.monotonic() if now is None else now
        if now - self._last < self.period_s:
            return False
        if not self.healthy():
            self.withheld += 1
            return False
        self._last = now
        self.fed += 1
        return self.notifier.watchdog()
