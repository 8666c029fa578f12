"""The edge's health probe: a fresh mutual-TLS Zenoh session to the edge's listener, as a vehicle opens one.

A running edge can still be unreachable: its TLS acceptor wedged, its descriptors used up by half-open
connections (issue 23: 1,024 sockets in CLOSE-WAIT, no new session for minutes). Counters and worker
threads look fine from inside; only a new session shows it. `probe()` opens one (peer mode, listening
nowhere, loopback or an opted-in endpoint), waits until the edge is its peer and, for a vehicle
identity, until the edge's health key answers. `seo-service probe` runs it once (the unit's
ExecStartPost=); `HealthProbe` runs it periodically inside seo-edge, which stops petting the systemd
watchdog after `failures` misses in a row so that systemd restarts it.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from seod.config import Config
from seod.offload.session import VEHICLE_ZENOH, node_security, open_session

log = logging.getLogger("seod.probe")


@dataclass(frozen=True)
class ProbeResult:
    ok: bool
    what: str  # one line: what was reached, or what was not
    seconds: float


def listen_endpoints(
    config_file: Any, listen: list[str] | None, remote: list[str], section: str = "listen"
) -> list[str]:
    """The endpoints an edge listens on: `--zenoh-listen`, else its Zenoh file's (`section`: or the
    endpoints a vehicle's file dials)."""
    if listen:
        return list(listen)
    import zenoh

    from seod.endpoints import check_endpoint

    try:  # parsed only, never opened; the session that dials is checked again by the loader
        zconfig = zenoh.Config.from_json5(Path(config_file).read_text(encoding="utf-8"))
    except (OSError, zenoh.ZError) as exc:
        raise ValueError(f"{config_file}: {exc}") from None
    raw = json.loads(zconfig.get_json(f"{section}/endpoints") or "[]") or []
    if isinstance(raw, dict):
        raw = [e for v in raw.values() for e in (v or [])]
    endpoints = [str(e) for e in raw]
    for endpoint in endpoints:
        check_endpoint(endpoint, remote)
    return endpoints


def probe_target(endpoints: list[str]) -> str:
    """Which listen endpoint to dial: the first loopback one, else the first (port 0 cannot be dialled)."""
    from seod.endpoints import loopback_problem, parse_locator

    usable = [e for e in endpoints if parse_locator(e).port != 0]
    if not usable:
        raise ValueError(f"no endpoint to probe among {endpoints} (port 0 is chosen at start-up)")
    loopback = [e for e in usable if loopback_problem(parse_locator(e).host) is None]
    return (loopback or usable)[0]


def probe(
    config: Config, *, role: str, name: str, endpoint: str, timeout_s: float, health_key: str | None = None
) -> ProbeResult:
    """Open a fresh session as `name` (`role`) to `endpoint`; ok when the edge is a peer within
    `timeout_s` (and, with `health_key`, when it answers there)."""
    start = time.monotonic()
    deadline = start + timeout_s

    def result(ok: bool, what: str) -> ProbeResult:
        return ProbeResult(ok, what, time.monotonic() - start)

    try:
        session = open_session(
            VEHICLE_ZENOH,
            listen=[],
            connect=[endpoint],
            security=node_security(config, role, name),
            remote=config.security.remote_endpoints,
        )
    except Exception as exc:  # descriptors exhausted, a config that does not load: the probe fails
        return result(False, f"cannot open a session: {exc}")
    try:
        while not list(session.info.peers_zid()):
            if time.monotonic() >= deadline:
                return result(False, f"no session with {endpoint} within {timeout_s:g} s")
            time.sleep(0.05)
        if health_key is None:
            return result(True, f"a new session with {endpoint} opened")
        remaining = max(0.1, deadline - time.monotonic())
        replies = list(session.get(health_key, timeout=remaining))
        if any(r.ok is not None for r in replies):
            return result(True, f"{health_key} answered over a new session with {endpoint}")
        return result(False, f"{health_key} did not answer within {timeout_s:g} s")
    finally:
        session.close()


class HealthProbe:
    """`probe` every `period_s` on a thread of its own; unhealthy after `failures` misses in a row."""

    def __init__(self, run: Any, *, period_s: float, failures: int = 3) -> None:
        self._run = run  # () -> ProbeResult
        self.period_s = period_s
        self.failures = failures
        self.misses = 0
        self.last: ProbeResult | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="seo-edge-probe", daemon=True)

    def start(self) -> HealthProbe:
        self._thread.start()
        return self

    def healthy(self) -> bool:
        return self.misses < self.failures

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=self.period_s + 15.0)

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                res = self._run()
            except Exception as exc:
                res = ProbeResult(False, f"probe raised {type(exc).__name__}: {exc}", 0.0)
            self.last = res
            if res.ok:
                if self.misses:
                    log.info("health probe ok again after %d misses: %s", self.misses, res.what)
                self.misses = 0
            else:
                self.misses += 1
                level = logging.ERROR if self.misses >= self.failures else logging.WARNING
                log.log(level, "health probe missed (%d of %d): %s", self.misses, self.failures, res.what)
