"""A python-can-remote hub on 127.0.0.1 as a child process: CAN across processes without SocketCAN.

    with CanHub() as hub:                       # picks a free port
        bus = can.Bus(interface="remote", channel=hub.url)

Equivalent to ``python -m can_remote -i virtual -c vbus -H 127.0.0.1 -p PORT``.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from types import TracebackType

from seod.ports import free_port


class CanHub:
    def __init__(
        self, port: int | None = None, channel: str = "vbus", startup_timeout_s: float = 10.0
    ) -> None:
        self.port = port or free_port()
        self.channel = channel
        self.startup_timeout_s = startup_timeout_s
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/"

    @staticmethod
    def command(port: int, channel: str = "vbus") -> list[str]:
        """The hub's command line: the one way every starter (tests, seo-run) runs it, on loopback."""
        return [
            sys.executable,
            "-m",
            "can_remote",
            "-i",
            "virtual",
            "-c",
            channel,
            "-H",
            "127.0.0.1",
            "-p",
            str(port),
        ]

    def start(self) -> CanHub:
        self.process = subprocess.Popen(
            self.command(self.port, self.channel), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        deadline = time.monotonic() + self.startup_timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                err = self.process.stderr.read().decode(errors="replace") if self.process.stderr else ""
                raise RuntimeError(f"CAN hub exited with {self.process.returncode}: {err.strip()}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return self
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise RuntimeError(
            f"CAN hub did not listen on 127.0.0.1:{self.port} within {self.startup_timeout_s} s"
        )

    def stop(self) -> None:
        if self.process is None:
            return
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self.process.stderr:
            self.process.stderr.close()
        self.process = None

    def __enter__(self) -> CanHub:
        return self.start()

    def __exit__(self, *exc: object | TracebackType) -> None:
        self.stop()
