"""Start and stop a `seo-edge` process on a free loopback port (tests, benchmarks, the demo).

with EdgeProcess({"camera": path}) as edge:     # returns once the server printed "ready"
    session = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=vehicle_security)
    edge.wait_reachable(session)                # its health key answers through this session

The child finds its certificate and the fleet roster as seo-edge does: the config's `security`
section, or $SEOD_PKI / $SEOD_ROSTER (the tests' PKI fixture sets both).
# leaving the block sends SIGTERM (then SIGKILL after a grace period)
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from seod.offload.server import health_key
from seod.ports import free_port


class EdgeProcess:
    """A `seo-edge` child process serving `models` (name → ONNX file) on tcp/127.0.0.1:`port`."""

    def __init__(
        self,
        models: Mapping[str, Path],
        *,
        port: int | None = None,
        edge_id: str = "edge0",
        extra_args: Sequence[str] = (),
        startup_timeout_s: float = 20.0,
        env: Mapping[str, str] | None = None,
        plaintext: bool = False,
    ) -> None:
        self.models = dict(models)
        self.plaintext = plaintext  # benchmarks only: tcp/, no TLS, no access control
        self.port = port or free_port()
        self.edge_id = edge_id
        self.extra_args = list(extra_args)
        self.startup_timeout_s = startup_timeout_s
        self.env = dict(env) if env is not None else None  # None: inherit this process's environment
        self.lines: list[str] = []
        self._ready = threading.Event()
        self._proc: subprocess.Popen[str] | None = None
        self._reader: threading.Thread | None = None

    @property
    def endpoint(self) -> str:
        return f"{'tcp' if self.plaintext else 'tls'}/127.0.0.1:{self.port}"

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc else None

    def command(self) -> list[str]:
        cmd = [sys.executable, "-m", "seod_tools.edge", "--zenoh-listen", self.endpoint, "--id", self.edge_id]
        if self.plaintext:
            cmd.append("--allow-plaintext")
        for name, path in self.models.items():
            cmd += ["--model", f"{name}={path}"]
        return cmd + self.extra_args

    def start(self) -> EdgeProcess:
        self._ready.clear()
        self.lines.clear()
        self._proc = subprocess.Popen(
            self.command(),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            env=self.env,
        )
        self._reader = threading.Thread(target=self._read, args=(self._proc,), daemon=True)
        self._reader.start()
        deadline = time.monotonic() + self.startup_timeout_s
        while not self._ready.wait(0.05):
            if self._proc.poll() is not None or time.monotonic() > deadline:
                output = "\n".join(self.lines[-20:])
                self.stop()
                raise RuntimeError(f"seo-edge did not become ready:\n{output}")
        return self

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self.lines.append(line.rstrip("\n"))
            if line.startswith("seo-edge: ready"):
                self._ready.set()

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def wait_reachable(self, session: Any, timeout_s: float = 10.0) -> dict[str, Any]:
        """Query the health key through `session` until it answers; returns the counters."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            health = self.health(session, timeout_s=0.5)
            if health is not None:
                return health
            time.sleep(0.05)
        raise TimeoutError(f"seo-edge on {self.endpoint} did not answer its health key in {timeout_s} s")

    def health(self, session: Any, timeout_s: float = 1.0) -> dict[str, Any] | None:
        """The health reply as `session`'s vehicle sees it (its source info names it to the edge)."""
        from seod.offload.session import get_as_self

        for reply in get_as_self(session, health_key("seo", self.edge_id), timeout=timeout_s):
            if reply.ok is not None:
                body: dict[str, Any] = json.loads(reply.ok.payload.to_bytes())
                return body
        return None

    def terminate(self, timeout_s: float = 10.0) -> int:
        """SIGTERM and wait; returns the exit code."""
        assert self._proc is not None
        self._proc.send_signal(signal.SIGTERM)
        return self._proc.wait(timeout_s)

    def kill(self) -> None:
        """SIGKILL: the server dies without closing anything (a crash)."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait(5.0)

    def stop(self, grace_s: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after `grace_s`; returns the exit code."""
        proc = self._proc
        if proc is None:
            return None
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5.0)
        if self._reader is not None:
            self._reader.join(2.0)
        return proc.returncode

    def __enter__(self) -> EdgeProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
