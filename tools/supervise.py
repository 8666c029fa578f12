"""Start a group of processes and make sure every one of them stops: at the end, on error, on Ctrl-C."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path


class Supervisor:
    """Children in their own process groups, stopped with SIGTERM, then SIGKILL after a grace period."""

    def __init__(
        self, log_dir: Path | None = None, grace_s: float = 5.0, withhold: Sequence[str] = ()
    ) -> None:
        self.children: list[tuple[str, subprocess.Popen[bytes]]] = []
        self.log_dir = log_dir
        self.grace_s = grace_s
        self.withhold = set(withhold)  # environment variables no child inherits (it gets them by `env` only)

    def start(
        self, name: str, argv: Sequence[str], env: dict[str, str] | None = None
    ) -> subprocess.Popen[bytes]:
        out = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - owned by the child
        proc = subprocess.Popen(
            list(argv),
            stdout=out,
            stderr=subprocess.STDOUT if out is not None else None,
            stdin=subprocess.DEVNULL,
            env={**{k: v for k, v in os.environ.items() if k not in self.withhold}, **(env or {})},
            start_new_session=True,  # Ctrl-C reaches us only; we stop the children in order
        )
        self.children.append((name, proc))
        return proc

    def adopt(self, name: str, proc: subprocess.Popen[bytes]) -> None:
        """Watch and stop a child started elsewhere (in its own session, like ours)."""
        self.children.append((name, proc))

    def first_death(self, skip: Sequence[str] = (), may_finish: Sequence[str] = ()) -> tuple[str, int] | None:
        """The first child (not in `skip`) that has exited, with its code; a child in `may_finish`
        that exited with 0 has done its job and does not count."""
        for name, proc in self.children:
            code = proc.poll()
            if name in skip or code is None or (code == 0 and name in may_finish):
                continue
            return name, code
        return None

    def stop_all(self) -> None:
        for _, proc in reversed(self.children):
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + self.grace_s
        for _, proc in reversed(self.children):
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *_: object) -> None:
        self.stop_all()


def wait_for_port(
    host: str, port: int, timeout_s: float = 10.0, proc: subprocess.Popen[bytes] | None = None
) -> None:
    """Block until something accepts TCP connections on host:port (loopback only)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process exited with code {proc.returncode} before listening on {port}")
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listens on {host}:{port} after {timeout_s:g} s")


def bin_path(name: str) -> str:
    """A console script of this environment (next to the running interpreter)."""
    candidate = Path(sys.executable).parent / name
    return str(candidate) if candidate.exists() else name
