"""A python-can-remote hub on 127.0.0.1 that only serves clients knowing its per-run secret token.

    with CanHub() as hub:                       # a free port, a fresh token
        bus = can.Bus(interface="remote", channel=hub.url)   # ws://127.0.0.1:PORT/TOKEN

python-can-remote's own hub (``python -m can_remote``) authenticates nobody: any local process could
send actuator frames through it (issue 12 decoded steering 0.78 rad, throttle 1.0 from one), and its
trace web page reads files by URL path. This hub (``python -m seod_drivers.can_hub --port P``) binds a
loopback IP literal only, takes its token from ``$SEOD_CAN_HUB_TOKEN`` (never argv, which any local
user can read in /proc), accepts a websocket only on the path ``/TOKEN`` (compared in constant time)
and answers everything else 403. A client without the token in its URL gets the token from the same
variable (seod_drivers.can_bus.open_bus): seo-run generates one per run and hands it to its children.

This is a bench and test tool. A real vehicle uses SocketCAN (``interface: socketcan``), where the
kernel's permissions on the CAN interface decide who may send.
"""

from __future__ import annotations

import argparse
import hmac
import logging
import os
import secrets
import socket
import subprocess
import sys
import time
from types import TracebackType
from typing import Any

from seod.ports import free_port

TOKEN_ENV = "SEOD_CAN_HUB_TOKEN"

log = logging.getLogger(__name__)


def new_token() -> str:
    return secrets.token_urlsafe(24)


def serve(host: str, port: int, channel: str, token: str) -> None:
    """Run the hub until interrupted (the body of ``python -m seod_drivers.can_hub``)."""
    from can_remote.server import ClientRequestHandler, RemoteServer

    from seod.endpoints import loopback_problem

    problem = loopback_problem(host)
    if problem is not None:
        raise ValueError(f"CAN hub host {problem}; the hub is loopback only")
    if len(token) < 16:
        raise ValueError(f"${TOKEN_ENV} must hold a secret of at least 16 characters")
    expected = f"/{token}".encode()

    class TokenHandler(ClientRequestHandler):  # type: ignore[misc]
        def do_GET(self) -> None:
            upgrade = self.headers.get("Upgrade", "").lower() == "websocket"
            if upgrade and hmac.compare_digest(self.path.encode(), expected):
                self.start_websocket()
                return
            log.warning("refused a %s request from %s", "websocket" if upgrade else "web", self.client_address[0])
            self.send_error(403)

    class TokenServer(RemoteServer):  # type: ignore[misc]
        def __init__(self, **config: Any) -> None:
            super().__init__(host, port, **config)
            self.RequestHandlerClass = TokenHandler

    server = TokenServer(channel=channel, bustype="virtual")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m seod_drivers.can_hub", description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--channel", default="vbus", help="the virtual bus behind the hub")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="can-hub %(levelname)s: %(message)s")
    token = os.environ.get(TOKEN_ENV, "")
    try:
        serve(args.host, args.port, args.channel, token)
    except (ValueError, OSError) as exc:
        print(f"can-hub: {exc}", file=sys.stderr)
        return 2
    return 0


class CanHub:
    def __init__(
        self,
        port: int | None = None,
        channel: str = "vbus",
        startup_timeout_s: float = 10.0,
        token: str | None = None,
    ) -> None:
        self.port = port or free_port()
        self.channel = channel
        self.startup_timeout_s = startup_timeout_s
        self.token = token or new_token()
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/{self.token}"

    def command(self) -> list[str]:
        return [sys.executable, "-m", "seod_drivers.can_hub", "--port", str(self.port), "--channel", self.channel]

    def start(self) -> CanHub:
        self.process = subprocess.Popen(
            self.command(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env={**os.environ, TOKEN_ENV: self.token},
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


if __name__ == "__main__":
    raise SystemExit(main())
