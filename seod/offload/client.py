"""The vehicle side of offloading (SEO.md §7): decide, send without blocking, accept or fall back.

Per tick the daemon calls, from its loop thread (all non-blocking, microseconds):

    plan = scheduler.step(Δmax, offload_eta_ticks=client.eta_ticks, offload_ready=client.ready_now())
    OFFLOAD_START  → client.start(name, plan.window, feeds, deadline_s)   # deadline: start of tick last_i
    ACCEPT_OFFLOAD → outputs = client.accept(name)                        # the edge's reply
    FALLBACK       → reason = client.fallback(name); run the local model

`OffloadClient` is the `OffloadPort` of the real vehicle: the one offload policy (seod.offload.policy:
δ̂ → ticks, back-off, acceptance, fallback reasons, energy charges) over the Zenoh transport
(seod.offload.transport: the sender thread, T_tx hold-back, queries, reply checks) and, with
`offload.discovery: liveliness` (a fleet behind a Zenoh router), edge discovery
(seod.offload.discovery: liveliness tokens, health polls; δ̂ per edge in seod.offload.edges.EdgeBook,
each request addressed to the edge expected to answer soonest, `<prefix>/<vehicle>/offload/<model>/<edge>`).

`eta_ticks` is δ̂ in ticks: ⌈(bits/φ̂ + ŝ + r̂ + b + margin)/τ⌉; None while a model backs off after a
failure, while every edge is full, or with no live edge — the scheduler then gates instead of offloading.

Energy: E_tx (uplink, at the drawn rate) and E_rx (replies, downlink) are the policy's charges, booked
on the EnergyLedger on the loop thread (the ledger is not thread-safe). The fallback's local compute
is charged by the daemon's `ledger.record(name, Decision.FALLBACK)`, not here.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from seod.clock import Clock
from seod.config import OffloadConfig
from seod.energy import EnergyLedger, WifiRadio
from seod.inference import TensorSpec
from seod.keyspace import KeySpace
from seod.offload.accounting import OffloadStats, book_charges
from seod.offload.channel import Channel, EmulatedChannel, MeasuredChannel
from seod.offload.discovery import LivelinessDiscovery
from seod.offload.edges import EdgeBook
from seod.offload.policy import OffloadError, RequestState, VehiclePolicy, raw_bits
from seod.offload.ratelog import RateLimitedLog
from seod.offload.transport import ZenohTransport

log = logging.getLogger("seod.offload.client")

__all__ = ["ModelIO", "OffloadClient", "OffloadError", "OffloadStats", "fallback_deadline", "raw_bits"]


class ModelIO(Protocol):
    """What the client needs of a model: its declared inputs and outputs (an OnnxRunner has both)."""

    @property
    def inputs(self) -> Sequence[TensorSpec]: ...

    @property
    def outputs(self) -> Sequence[TensorSpec]: ...


class OffloadClient:
    """Offloads models of one vehicle to seo-edge over an open Zenoh `session`."""

    def __init__(
        self,
        session: Any,
        *,
        vehicle: str,
        tau_s: float,
        clock: Clock,
        models: Mapping[str, ModelIO],
        config: OffloadConfig | None = None,
        radio: WifiRadio | None = None,
        ledger: EnergyLedger | None = None,
        channel: Channel | None = None,
    ) -> None:
        if tau_s <= 0:
            raise ValueError("tau_s must be positive")
        self.session = session
        self.vehicle = vehicle
        self.tau_s = tau_s
        self.clock = clock
        self.config = config = config if config is not None else OffloadConfig()
        self.radio = radio
        self.ledger = ledger
        if channel is None:
            scale = config.rayleigh_scale_mbps * 1e6
            channel = (
                EmulatedChannel(scale, config.seed)
                if config.channel == "emulated"
                else MeasuredChannel(scale)
            )
        self.channel = channel
        self.keys = KeySpace(config.key_prefix)
        self.fleet = config.discovery == "liveliness"
        self.book = EdgeBook(
            prior_rate_bps=float(getattr(channel, "mean_rate_bps", 20e6)),
            window=config.estimate_window,
            transmit_in_round_trip=not channel.emulated,
            static=not self.fleet,
            min_full_s=tau_s,
        )
        self.policy = VehiclePolicy(
            {name: raw_bits(io.inputs) for name, io in models.items()},
            tau_s=tau_s, config=config, book=self.book, emulated=channel.emulated, radio=radio,
        )  # fmt: skip
        self.stats = self.policy.stats
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)  # the sender thread waits on it
        self._settled = threading.Condition(self._lock)  # wait_ready() waits on it
        self._warn = RateLimitedLog(log)
        common: dict[str, Any] = {"vehicle": vehicle, "keys": self.keys, "config": config, "clock": clock}
        self._discovery = (
            LivelinessDiscovery(session, self.policy, self._wake, self._settled, warn=self._warn, **common)
            if self.fleet
            else None
        )
        self._transport = ZenohTransport(
            session, self.policy, self._wake, self._settled, channel=channel, warn=self._warn,
            outputs={name: {s.name: s for s in io.outputs} for name, io in models.items()},
            poll_due=self._discovery.poll_due if self._discovery is not None else None, **common,
        )  # fmt: skip
        if self._discovery is not None:
            self._transport.on_poll = self._discovery.poll

    # --- the loop thread's API (non-blocking) ------------------------------------------------------------

    def eta_ticks(self, name: str) -> int | None:
        """δ̂ for `name` in ticks (for Scheduler.step's offload_eta_ticks); None: do not offload now."""
        now = self.clock.now()
        with self._lock:
            return self.policy.eta_ticks(name, now)

    def ready_now(self) -> frozenset[str]:
        """The models whose reply for their current window has been accepted (for offload_ready)."""
        with self._lock:
            self._flush_charges()
            return self.policy.ready()

    def start(self, name: str, window: int, feeds: Mapping[str, np.ndarray], deadline_s: float) -> None:
        """Offload `feeds` of `name` for `window`; the reply must arrive by `deadline_s` (clock time)."""
        if name not in self.policy.models:
            raise OffloadError(f"{name}: not an offloadable model of this client")
        copies = {k: np.array(v, copy=True) for k, v in feeds.items()}  # the caller may reuse its buffers
        now = self.clock.now()
        with self._wake:
            request = self.policy.start(name, window, deadline_s, now)
            if request.state is RequestState.QUEUED:
                self._transport.enqueue(request, copies, now)
            else:
                self._settled.notify_all()

    def accept(self, name: str) -> dict[str, np.ndarray]:
        """The edge's outputs for `name`'s current window (call at ACCEPT_OFFLOAD)."""
        with self._lock:
            outputs = self.policy.accept(name)
            self._flush_charges()
            return outputs

    def fallback(self, name: str) -> str:
        """Conclude `name`'s offload without a usable reply (call at FALLBACK); returns the reason.

        Never raises for a known model: with nothing in flight (the daemon had no frame to send at
        OFFLOAD_START) the reason is "not_sent".
        """
        now = self.clock.now()
        with self._lock:
            reason = self.policy.fallback(name, now, self._transport.still_matched)
            self._flush_charges()
            return str(reason)

    def wait_ready(self, name: str, timeout_s: float) -> bool:
        """Block until `name`'s current offload is accepted (True) or has failed / timed out (False).

        For tests and benchmarks only: the daemon never blocks, it polls `ready_now()` each tick.
        """
        with self._settled:
            request = self.policy.current(name)
            done = (RequestState.ACCEPTED, RequestState.FAILED)
            self._settled.wait_for(lambda: request.state in done, timeout_s)
            return request.state is RequestState.ACCEPTED

    def edge_health(self, timeout_s: float = 0.5) -> dict[str, Any] | None:
        """The edge's health counters (`<prefix>/edge/<edge_id>/health`), None if it does not answer.

        Blocking (up to `timeout_s`): for start-up checks and status pages, never inside the loop.
        """
        key = self.keys.health(self.config.edge_id)
        try:
            for reply in self.session.get(key, timeout=timeout_s):
                if reply.ok is not None:
                    body = json.loads(reply.ok.payload.to_bytes())
                    return body if isinstance(body, dict) else None
        except Exception as exc:  # a closed session or a garbled answer: no health to report
            log.warning("edge health query on %s failed: %s", key, exc)
        return None

    def counters(self) -> dict[str, Any]:
        with self._lock:
            self._flush_charges()
            return self.stats.as_dict() | {
                "edges_used": sorted(self.book.used),
                "per_edge": self.book.counters(),
            }

    def estimate(self, name: str, edge: str | None = None) -> dict[str, float]:
        """The current δ̂ terms of `name` in seconds on `edge` (default: the static edge, else the
        first live one), for logs and the benchmark."""
        with self._lock:
            model = self.policy.models[name]
            if edge is None and self.fleet:
                alive = self.book.alive()
                edge = alive[0] if alive else None
            if edge not in self.book.edges:
                raise KeyError(f"no edge {edge!r}")
            e = self.book.estimate(edge, name, model.bits_hint, self.clock.now())
            return {
                "rate_bps": self.book.rate(name).value,
                "transmit_s": e.transmit_s,
                "server_s": e.server_s,
                "network_s": e.network_s,
                "backlog_s": e.backlog_s,
            }

    def in_flight(self) -> dict[str, str | None]:
        """Models with a request still waiting for its reply → the edge it is addressed to."""
        with self._lock:
            return self.policy.in_flight()

    def edges(self) -> dict[str, Any]:
        """Per-edge counters and which edges are alive and used (fleet), for summaries."""
        with self._lock:
            return {
                "alive": self.book.alive(),
                "used": sorted(self.book.used),
                "per_edge": self.book.counters(),
            }

    def close(self) -> None:
        if self._discovery is not None:
            self._discovery.close()
        with self._wake:
            self.policy.close()
            self._settled.notify_all()
        self._transport.close()

    def __enter__(self) -> OffloadClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _flush_charges(self) -> None:
        # Loop thread only (lock held): the ledger is not thread-safe, so the other threads only queue.
        charges = self.policy.take_charges()
        if self.ledger is not None:
            book_charges(self.ledger, charges)


def fallback_deadline(tick_start_s: float, window_tick: int, last_tick: int | None, tau_s: float) -> float:
    """The clock time of tick last_i, given the current tick's start and n (TickPlan.window_tick)."""
    if last_tick is None:
        raise OffloadError("a model that is done at once has no fallback tick")
    return tick_start_s + (last_tick - window_tick) * tau_s
