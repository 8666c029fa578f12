"""Running as a systemd service: sd_notify (READY, WATCHDOG, STATUS, STOPPING) and signal flags.

The notifier connects to $NOTIFY_SOCKET when it is constructed, so create it after the environment is
final; without the variable every call is a no-op (a daemon run by hand behaves the same).
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from types import FrameType

import sdnotify

log = logging.getLogger(__name__)


class ServiceNotifier:
    """sd_notify messages, with the watchdog petted at half the interval systemd asks for."""

    def __init__(self) -> None:
        self._notifier = sdnotify.SystemdNotifier()
        sock = getattr(self._notifier, "socket", None)
        if sock is not None:
            # A full receive buffer must never stall the loop: a message that cannot go now is dropped.
            sock.setblocking(False)
        usec = os.environ.get("WATCHDOG_USEC", "")
        self.watchdog_interval_s = int(usec) / 2e6 if usec.isdigit() and int(usec) > 0 else None
        self._last_pet = float("-inf")

    def notify(self, message: str) -> None:
        # sdnotify encodes with latin-1 and silently drops what does not fit (a "τ" in STATUS lost
        # READY); the protocol is UTF-8, so hand it the UTF-8 bytes spelled as latin-1 characters.
        self._notifier.notify(message.encode("utf-8").decode("latin-1"))

    def ready(self, status: str = "") -> None:
        self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def status(self, text: str) -> None:
        self.notify(f"STATUS={text}")

    def stopping(self) -> None:
        self.notify("STOPPING=1")

    def reloading(self) -> None:
        self.notify("RELOADING=1")

    def watchdog(self, now: float) -> bool:
        """Pet the watchdog if it is due (now: any monotonic time); returns whether it was sent."""
        interval = self.watchdog_interval_s if self.watchdog_interval_s is not None else 1.0
        if now - self._last_pet < interval:
            return False
        self._last_pet = now
        self.notify("WATCHDOG=1")
        return True


class SignalFlags:
    """SIGTERM/SIGINT ask the loop to stop after the current tick; SIGHUP asks it to reload; SIGUSR1
    opens the start gate (`seod --start-gate`: several vehicles start their drives together)."""

    def __init__(self) -> None:
        self.stop = threading.Event()
        self.reload = threading.Event()
        self.start = threading.Event()

    def install(self) -> SignalFlags:
        signal.signal(signal.SIGTERM, self._on_stop)
        signal.signal(signal.SIGINT, self._on_stop)
        signal.signal(signal.SIGHUP, self._on_reload)
        signal.signal(signal.SIGUSR1, self._on_start)  # without a gate: nothing waits for it
        return self

    def _on_stop(self, signum: int, _frame: FrameType | None) -> None:
        log.info("signal %s: stopping after this tick", signal.Signals(signum).name)
        self.stop.set()

    def _on_reload(self, _signum: int, _frame: FrameType | None) -> None:
        self.reload.set()

    def _on_start(self, _signum: int, _frame: FrameType | None) -> None:
        self.start.set()
