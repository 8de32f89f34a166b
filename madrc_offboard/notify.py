"""sd_notify(3), by hand: READY=1, STATUS=…, WATCHDOG=1, STOPPING=1 to $NOTIFY_SOCKET.

A no-op outside systemd. The watchdog is pinged from the control loop's own ticks,
and only while every vehicle's loop is ticking, so systemd restarts a hung loop —
not merely a hung process.
"""

from __future__ import annotations

import os
import socket
import time


class Notifier:
    def __init__(self) -> None:
        address = os.environ.get("NOTIFY_SOCKET", "")
        self.address = "\0" + address[1:] if address.startswith("@") else address
        micros = os.environ.get("WATCHDOG_USEC", "")
        self.watchdog_s = int(micros) / 1e6 if micros.isdigit() and int(micros) > 0 else None
        self._socket = None
        if self.address:
            self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        self._last_status = None
        self._last_ping = 0.0
        self._ticks: dict[str, float] = {}

    @property
    def enabled(self) -> bool:
        return self._socket is not None

    def send(self, *assignments: str) -> None:
        if self._socket is None:
            return
        try:
            self._socket.sendto("\n".join(assignments).encode(), self.address)
        except OSError:
            pass  # systemd went away; nothing to tell

    def ready(self, status: str) -> None:
        self._last_status = status
        self.send("READY=1", f"STATUS={status}")

    def status(self, status: str) -> None:
        if status != self._last_status:
            self._last_status = status
            self.send(f"STATUS={status}")

    def stopping(self, status: str) -> None:
        self._last_status = status  # the next tick's line, the same, is not sent again
        self.send("STOPPING=1", f"STATUS={status}")

    def forget(self, loop_name: str) -> None:
        """A loop that is gone for good or for now (a dead worker): not waited for."""
        self._ticks.pop(loop_name, None)

    def tick(self, loop_name: str, expected: int) -> None:
        """Called by every control loop each tick: ping when all ``expected`` loops tick."""
        if self.watchdog_s is None:
            return
        now = time.monotonic()
        self._ticks[loop_name] = now
        interval = self.watchdog_s / 4.0
        if now - self._last_ping < interval or len(self._ticks) < expected:
            return
        if all(now - t < interval for t in self._ticks.values()):
            self._last_ping = now
            self.send("WATCHDOG=1")
