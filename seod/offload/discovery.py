"""Edge discovery for a fleet (`offload.discovery: liveliness`): who is alive, and how loaded.

The vehicle follows the edges' liveliness tokens (`<p>/edge/<id>/alive`; history: the edges already
alive are reported at once) and polls each live edge's health key for its load, asynchronously,
every `health_period_ms` (`?vehicle=ID`: the load as this vehicle will see it). A token that appears
adds the edge to the policy's book; one that vanishes drops it at once and fails its requests in
flight (`edge_lost`) without waiting for a timeout.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import threading
from collections.abc import Sequence
from typing import Any

import zenoh

from seod.clock import Clock
from seod.config import OffloadConfig
from seod.keyspace import KeySpace
from seod.offload.policy import VehiclePolicy
from seod.offload.ratelog import RateLimitedLog
from seod.offload.replies import seconds
from seod.offload.session import direct_callback

log = logging.getLogger("seod.offload.client")


class LivelinessDiscovery:
    """Keeps `policy`'s book of edges current; every policy call is made under `lock`."""

    def __init__(
        self,
        session: Any,
        policy: VehiclePolicy,
        lock: threading.Condition,
        settled: threading.Condition,
        *,
        vehicle: str,
        keys: KeySpace,
        config: OffloadConfig,
        clock: Clock,
        warn: RateLimitedLog,
    ) -> None:
        self.session = session
        self.policy = policy
        self._lock = lock
        self._settled = settled
        self.vehicle = vehicle
        self.keys = keys
        self.period_s = config.health_period_ms / 1000.0
        self.clock = clock
        self._warn = warn
        self._next_poll = -math.inf
        self._subscriber: Any = session.liveliness().declare_subscriber(
            keys.alive_any(), direct_callback(self._on_liveliness), history=True
        )

    def poll_due(self, now: float) -> float | None:
        """(Lock held.) None when a health poll is due now (and schedules the next); else the wait."""
        if now >= self._next_poll:
            self._next_poll = now + self.period_s
            return None
        return self._next_poll - now

    def poll(self) -> None:
        with self._lock:
            edges = self.policy.book.alive()
        self._poll_health(edges)

    def close(self) -> None:
        if self._subscriber is not None:
            try:
                self._subscriber.undeclare()
            except Exception:  # the session may be closed already
                log.debug("liveliness subscriber undeclare failed", exc_info=True)
            self._subscriber = None

    def _on_liveliness(self, sample: Any) -> None:
        """An edge's token appeared (PUT) or vanished (DELETE): add it, or drop it and fail its requests."""
        edge = self.keys.edge_of_alive(str(sample.key_expr))
        if edge is None:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.policy.book.add(edge)
                log.info("edge %s is alive", edge)
                return
            if edge not in self.policy.book.alive():
                return
            lost = self.policy.edge_lost(edge)
            self._settled.notify_all()
        log.warning("edge %s is gone (liveliness); %d request(s) in flight fall back", edge, lost)

    def _poll_health(self, edges: Sequence[str]) -> None:
        """Ask each live edge's health key for its load, asynchronously (the reply updates the book)."""
        for edge in edges:
            key = self.keys.health(edge)
            try:
                self.session.get(
                    f"{key}?vehicle={self.vehicle}",  # the edge's load as this vehicle will see it
                    direct_callback(functools.partial(self._on_health, edge)),
                    timeout=self.period_s,
                )
            except Exception as exc:  # a closing session: the next poll tries again
                with self._lock:
                    self._warn.warn("health", f"health query on {key} failed: {exc}")

    def _on_health(self, edge: str, reply: Any) -> None:
        if reply.ok is None:
            return
        try:
            body = json.loads(reply.ok.payload.to_bytes())
            load = body["load"]
            backlog_s = seconds(load["backlog_ms"])
            if backlog_s is None:
                raise TypeError("backlog_ms is not a number")
            service = load.get("service_ms", {})
            services = {m: seconds(v) for m, v in service.items()} if isinstance(service, dict) else {}
        except (ValueError, TypeError, KeyError, AttributeError, UnicodeDecodeError) as exc:
            with self._lock:
                self._warn.warn("health", f"edge {edge}: unreadable health answer: {exc}")
            return
        with self._lock:
            self.policy.book.observe_load(edge, backlog_s, self.clock.now())
            for model, value in services.items():
                if value is not None and model in self.policy.models:
                    self.policy.book.observe_service(edge, model, value)
