"""The vehicle side of offloading (SEO.md §7): decide, send without blocking, accept or fall back.

Per tick the daemon calls, from its loop thread (all non-blocking, microseconds):

    plan = scheduler.step(Δmax, offload_eta_ticks=client.eta_ticks, offload_ready=client.ready_now())
    OFFLOAD_START  → client.start(name, plan.window, feeds, deadline_s)   # deadline: start of tick last_i
    ACCEPT_OFFLOAD → outputs = client.accept(name)                        # the edge's reply
    FALLBACK       → reason = client.fallback(name); run the local model

`eta_ticks` is δ̂ in ticks: ⌈(bits/φ̂ + ŝ + r̂ + margin)/τ⌉ from moving averages (channel.py); None
while a model backs off after a failure (server down, timeout, error …) — the scheduler then gates
instead of offloading, and after `retry_after_ms` the next window probes the server again.

`start` only queues the request. A sender thread encodes it, holds it back by the emulated
transmission time T_tx = bits/φ (φ drawn per transmission; measured channel: no hold-back) and issues
an asynchronous `session.get` whose reply callback runs on Zenoh's thread. A reply is accepted only if
it decodes, carries this request's (vehicle, model, window, seq), has the model's output names, dtypes
and shapes, and arrives before the deadline; anything else is counted, logged (rate-limited) and
dropped. The Zenoh query stays open `late_grace_ms` past the deadline so that late replies are seen,
counted and feed the round-trip estimate, but they are never used.

Several edges (`offload.discovery: liveliness`, a fleet behind a Zenoh router): the client follows the
edges' liveliness tokens, polls their health keys for their load (asynchronously, every
`health_period_ms`), keeps δ̂ per edge (seod.offload.edges.EdgeBook) and addresses each request to the
edge expected to answer soonest (`<prefix>/<vehicle>/offload/<model>/<edge>`). An edge that answers
`would_miss`/`overloaded`/`expired` is full until its backlog drains: the model gates meanwhile (no
radio energy for a refused request). An edge whose token vanishes is dropped at once and its requests
in flight fail ("edge_lost") without waiting for a timeout; the model falls back at its fallback tick.
Each request carries its budget: the time left to the fallback tick after its transmission.

Energy: E_tx (uplink, at the drawn rate) and E_rx (the reply, downlink) go to the EnergyLedger via
`record_offload`, applied on the loop thread (the ledger is not thread-safe). The fallback's local
compute is charged by the daemon's `ledger.record(name, Decision.FALLBACK)`, not here.
"""

from __future__ import annotations

import contextlib
import functools
import heapq
import itertools
import json
import logging
import math
import threading
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import zenoh

from seod.clock import Clock
from seod.config import OffloadConfig
from seod.energy import EnergyLedger, WifiRadio
from seod.inference import TensorSpec
from seod.offload import codec
from seod.offload.channel import Channel, EmulatedChannel, MeasuredChannel, transmit_time_s
from seod.offload.codec import CodecError, Message
from seod.offload.edges import FULL_CODES, Choice, EdgeBook
from seod.offload.server import alive_key, edge_of_alive_key, health_key, offload_key
from seod.offload.session import direct_callback

log = logging.getLogger("seod.offload.client")

#: Why a model fell back to local inference at its fallback tick.
FALLBACK_REASONS = (
    "timeout",  # no reply by the deadline (the server is slow, or the reply was lost)
    "no_server",  # the query ended without any reply: nobody serves the key (server down)
    "denied",  # no reply although a queryable matched the key when it was sent: access control refused it
    "error_reply",  # the server answered with an error
    "malformed",  # the reply did not decode or did not match the model's outputs
    "wrong_window",  # the reply carried another request's tag
    "late",  # the reply arrived, but after the deadline
    "channel_too_slow",  # the emulated transmission would end after the deadline: not sent
    "send_failed",  # session.get raised
    "closed",  # the client was closed
    "not_sent",  # fallback() with nothing in flight (start() was never called for this window)
    "edge_full",  # the edge answered would_miss / overloaded / expired: it had no room in time
    "edge_lost",  # the edge's liveliness token vanished while the request was in flight
    "no_edge",  # no live edge to send to when the request was due
)


class ModelIO(Protocol):
    """What the client needs of a model: its declared inputs and outputs (an OnnxRunner has both)."""

    @property
    def inputs(self) -> Sequence[TensorSpec]: ...

    @property
    def outputs(self) -> Sequence[TensorSpec]: ...


@dataclass
class _Request:
    name: str
    window: int
    seq: int
    deadline: float
    created: float
    feeds: dict[str, np.ndarray] | None
    state: str = "queued"  # queued → holding (T_tx) → sent → accepted | failed; concluded by the loop
    concluded: bool = False
    problem: str | None = None  # the last thing that went wrong (the fallback reason)
    replies: int = 0
    rate_bps: float = 0.0
    tx_bits: int = 0
    sent_at: float | None = None
    outputs: dict[str, np.ndarray] | None = None
    server_ms: float | None = None
    round_trip_s: float | None = None
    edge: str | None = None  # the edge it is addressed to (None: the static edge, plain key)
    matched: bool = False  # a queryable matched its key when it was sent (an empty answer is then a denial)

    @property
    def tag(self) -> tuple[int, int]:
        return (self.window, self.seq)


@dataclass
class _Model:
    bits_hint: float = 0.0  # bits of the last request sent (raw input size before the first)
    current: _Request | None = None
    chosen: Choice | None = None  # the edge eta_ticks picked, for the start() that follows


@dataclass
class OffloadStats:
    offloads: int = 0  # start() calls
    sent: int = 0  # requests that left
    accepted: int = 0  # replies used as the model's output
    fallbacks: Counter[str] = field(default_factory=Counter)
    replies: int = 0  # every reply received, good or bad
    malformed_replies: int = 0
    wrong_window_replies: int = 0
    error_replies: int = 0
    late_replies: int = 0
    timeouts: int = 0
    skipped_backoff: int = 0  # eta_ticks said "not now" because the model is backing off
    skipped_full: int = 0  # … because every live edge is full
    skipped_no_edge: int = 0  # … because no edge is alive
    edges_lost: int = 0  # liveliness tokens that vanished
    superseded: int = 0  # a new start() replaced an offload that was never concluded
    tx_bits: int = 0
    raw_bits: int = 0
    rx_bits: int = 0
    tx_j: float = 0.0
    rx_j: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "offloads": self.offloads,
            "sent": self.sent,
            "accepted": self.accepted,
            "fallbacks": dict(self.fallbacks),
            "replies": self.replies,
            "malformed_replies": self.malformed_replies,
            "wrong_window_replies": self.wrong_window_replies,
            "error_replies": self.error_replies,
            "late_replies": self.late_replies,
            "timeouts": self.timeouts,
            "skipped_backoff": self.skipped_backoff,
            "skipped_full": self.skipped_full,
            "skipped_no_edge": self.skipped_no_edge,
            "edges_lost": self.edges_lost,
            "superseded": self.superseded,
            "tx_bits": self.tx_bits,
            "raw_bits": self.raw_bits,
            "rx_bits": self.rx_bits,
            "tx_j": self.tx_j,
            "rx_j": self.rx_j,
        }


class OffloadError(RuntimeError):
    """The daemon asked for something the protocol does not allow (a programming error)."""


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
        self._outputs = {name: {s.name: s for s in io.outputs} for name, io in models.items()}
        self._models: dict[str, _Model] = {}
        for name, io in models.items():
            raw_bits = 8 * sum(math.prod(d or 1 for d in s.shape) * s.dtype.itemsize for s in io.inputs)
            self._models[name] = _Model(bits_hint=float(raw_bits))
        self.fleet = config.discovery == "liveliness"
        self.book = EdgeBook(
            prior_rate_bps=_mean_rate(channel),
            window=config.estimate_window,
            transmit_in_round_trip=not channel.emulated,
            static=not self.fleet,
            min_full_s=tau_s,
        )
        self.stats = OffloadStats()
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)  # the sender thread waits on it
        self._settled = threading.Condition(self._lock)  # wait_ready() waits on it
        self._heap: list[tuple[float, int, _Request]] = []  # (due time, seq, request)
        self._seq = itertools.count()
        self._charges: list[tuple[str, float, float, float, float]] = []  # (name, tx bits, up, rx bits, down)
        self._warned: Counter[str] = Counter()
        self._message_for: dict[int, Message] = {}  # seq → encoded request, between encoding and sending
        self._closed = False
        # One querier per model, never used to query: its id goes into each request's source info (the
        # edge matches it to our certificate) and its matching status tells a denial from no server.
        # (A querier matches the queryables that cover its exact key: one per request key, made on first use.)
        self._matchers: dict[str, Any] = {}
        self._matcher_lock = threading.Lock()
        for name in models:
            self._matcher(offload_key(config.key_prefix, vehicle, name))
        self._source_id = next((q.id for q in self._matchers.values() if q is not None), None)
        self._next_poll = -math.inf
        self._liveliness: Any = None
        if self.fleet:
            # history=True: the edges already alive are reported at once.
            self._liveliness = session.liveliness().declare_subscriber(
                alive_key(config.key_prefix, "*"), direct_callback(self._on_liveliness), history=True
            )
        self._sender = threading.Thread(target=self._send_loop, name="offload-sender", daemon=True)
        self._sender.start()

    # --- the loop thread's API (non-blocking) ------------------------------------------------------------

    def eta_ticks(self, name: str) -> int | None:
        """δ̂ for `name` in ticks (for Scheduler.step's offload_eta_ticks); None: do not offload now."""
        model = self._models.get(name)
        if model is None or self._closed:
            return None
        now = self.clock.now()
        with self._lock:
            skipped = self.book.skipped
            before = (skipped.backoff, skipped.full, skipped.no_edge)
            choice = self.book.choose(name, model.bits_hint, now)
            model.chosen = choice
            if choice is None:
                self.stats.skipped_backoff += skipped.backoff - before[0]
                self.stats.skipped_full += skipped.full - before[1]
                self.stats.skipped_no_edge += skipped.no_edge - before[2]
                return None
        seconds = choice.eta_s + self.config.margin_ms / 1000.0
        return max(1, math.ceil(seconds / self.tau_s - 1e-9))

    def ready_now(self) -> frozenset[str]:
        """The models whose reply for their current window has been accepted (for offload_ready)."""
        with self._lock:
            self._flush_charges()
            return frozenset(
                name
                for name, m in self._models.items()
                if m.current is not None and m.current.state == "accepted" and not m.current.concluded
            )

    def start(self, name: str, window: int, feeds: Mapping[str, np.ndarray], deadline_s: float) -> None:
        """Offload `feeds` of `name` for `window`; the reply must arrive by `deadline_s` (clock time)."""
        model = self._models.get(name)
        if model is None:
            raise OffloadError(f"{name}: not an offloadable model of this client")
        copies = {k: np.array(v, copy=True) for k, v in feeds.items()}  # the caller may reuse its buffers
        now = self.clock.now()
        with self._wake:
            old = model.current
            if old is not None and not old.concluded:
                # The daemon moved on without concluding (e.g. the fail-safe restarted the window).
                self._conclude(old, "superseded")
                self.stats.superseded += 1
            request = _Request(name, window, next(self._seq), deadline_s, now, copies)
            chosen = model.chosen
            if chosen is None or chosen.edge not in self.book.edges or not self.book.edges[chosen.edge].alive:
                chosen = self.book.choose(name, model.bits_hint, now)  # eta_ticks not asked, or the edge died
            model.chosen = None
            model.current = request
            self.stats.offloads += 1
            if chosen is None:
                self._fail(request, "no_edge")
                return
            request.edge = chosen.edge
            heapq.heappush(self._heap, (now, request.seq, request))
            self._wake.notify()

    def accept(self, name: str) -> dict[str, np.ndarray]:
        """The edge's outputs for `name`'s current window (call at ACCEPT_OFFLOAD)."""
        with self._lock:
            request = self._current(name)
            if request.state != "accepted" or request.outputs is None:
                raise OffloadError(f"{name}: no accepted reply for window {request.window}")
            self._conclude(request, None)
            self.stats.accepted += 1
            self._flush_charges()
            return request.outputs

    def fallback(self, name: str) -> str:
        """Conclude `name`'s offload without a usable reply (call at FALLBACK); returns the reason.

        Never raises for a known model: with nothing in flight (the daemon had no frame to send at
        OFFLOAD_START) the reason is "not_sent".
        """
        with self._lock:
            model = self._models.get(name)
            if model is None:
                raise OffloadError(f"{name}: not an offloadable model of this client")
            request = model.current
            if request is None or request.concluded:
                self.stats.fallbacks["not_sent"] += 1
                return "not_sent"
            if request.state == "accepted":
                reason = "late"  # arrived after the scheduler looked: too late for this tick
                self.stats.late_replies += 1
            elif request.problem == _EMPTY:
                reason = request.problem = self._empty_reason(request)
            elif request.problem is not None:
                reason = request.problem
            else:
                reason = "timeout"
            self._conclude(request, reason)
            self.stats.fallbacks[reason] += 1
            self._back_off(request, reason)
            self._flush_charges()
            return reason

    def wait_ready(self, name: str, timeout_s: float) -> bool:
        """Block until `name`'s current offload is accepted (True) or has failed / timed out (False).

        For tests and benchmarks only: the daemon never blocks, it polls `ready_now()` each tick.
        """
        with self._settled:
            request = self._current(name)
            self._settled.wait_for(lambda: request.state in ("accepted", "failed"), timeout_s)
            return request.state == "accepted"

    def edge_health(self, timeout_s: float = 0.5) -> dict[str, Any] | None:
        """The edge's health counters (`<prefix>/edge/<edge_id>/health`), None if it does not answer.

        Blocking (up to `timeout_s`): for start-up checks and status pages, never inside the loop.
        """
        key = health_key(self.config.key_prefix, self.config.edge_id)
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
            return self.stats.as_dict()

    def estimate(self, name: str, edge: str | None = None) -> dict[str, float]:
        """The current δ̂ terms of `name` in seconds on `edge` (default: the static edge, else the
        first live one), for logs and the benchmark."""
        with self._lock:
            model = self._models[name]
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
            return {
                name: m.current.edge
                for name, m in self._models.items()
                if m.current is not None
                and not m.current.concluded
                and m.current.state in ("queued", "holding", "sent")
            }

    def edges(self) -> dict[str, Any]:
        """Per-edge counters and which edges are alive and used (fleet), for summaries."""
        with self._lock:
            return {
                "alive": self.book.alive(),
                "used": sorted(self.book.used),
                "per_edge": self.book.counters(),
            }

    def close(self) -> None:
        if self._liveliness is not None:
            try:
                self._liveliness.undeclare()
            except Exception:  # the session may be closed already
                log.debug("liveliness subscriber undeclare failed", exc_info=True)
            self._liveliness = None
        with self._wake:
            self._closed = True
            for m in self._models.values():
                if m.current is not None and m.current.state in ("queued", "holding", "sent"):
                    self._fail(m.current, "closed")
            self._wake.notify()
        self._sender.join(timeout=2.0)
        for querier in self._matchers.values():
            if querier is not None:
                with contextlib.suppress(Exception):
                    querier.undeclare()
        self._matchers.clear()

    def __enter__(self) -> OffloadClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- internals (call with the lock held) --------------------------------------------------------------

    def _current(self, name: str) -> _Request:
        model = self._models.get(name)
        if model is None or model.current is None or model.current.concluded:
            raise OffloadError(f"{name}: no offload in flight")
        return model.current

    def _conclude(self, request: _Request, reason: str | None) -> None:
        request.concluded = True
        request.feeds = None
        if reason is not None and request.state != "accepted":
            request.problem = request.problem or reason

    def _fail(self, request: _Request, problem: str) -> None:
        request.problem = request.problem or problem
        request.state = "failed"
        self._settled.notify_all()

    def _back_off(self, request: _Request, reason: str) -> None:
        if reason in ("late", "edge_full", "edge_lost", "no_edge", "closed"):
            # late: the estimate already learned its round trip; full: gated until the backlog
            # drains; lost / none: the edge is out of the book anyway
            return
        self.book.observe_failure(
            request.edge, request.name, self.clock.now(), self.config.retry_after_ms / 1000.0
        )

    def _charge(self, name: str, tx_bits: float, up_bps: float, rx_bits: float, down_bps: float) -> None:
        if self.radio is not None:
            self.stats.tx_j += self.radio.tx_energy_j(tx_bits, up_bps)
            self.stats.rx_j += self.radio.rx_energy_j(rx_bits, down_bps)
        if self.ledger is not None:
            self._charges.append((name, tx_bits, up_bps, rx_bits, down_bps))

    def _flush_charges(self) -> None:
        # Loop thread only: the ledger is not thread-safe, so Zenoh's thread just queues charges.
        if self.ledger is None or not self._charges:
            return
        for name, tx_bits, up, rx_bits, down in self._charges:
            if tx_bits > 0:
                self.ledger.record_offload(name, tx_bits, up)
            if rx_bits > 0:
                self.ledger.record_offload(name, 0.0, up, rx_bits, down)
        self._charges.clear()

    def _warn(self, code: str, message: str) -> None:
        self._warned[code] += 1
        n = self._warned[code]
        if n <= 5 or n % 1000 == 0:
            log.warning("%s (%s #%d)", message, code, n)

    # --- the sender thread ----------------------------------------------------------------------------------

    def _send_loop(self) -> None:
        while True:
            poll: list[str] = []
            with self._wake:
                while not self._closed:
                    now = self.clock.now()
                    if self.fleet and now >= self._next_poll:
                        self._next_poll = now + self.config.health_period_ms / 1000.0
                        poll = self.book.alive()
                        break
                    if self._heap and self._heap[0][0] <= now:
                        break
                    waits = [self._heap[0][0] - now] if self._heap else []
                    if self.fleet:
                        waits.append(self._next_poll - now)
                    self._wake.wait(timeout=min(waits) if waits else None)
                if self._closed:
                    return
                if not poll:
                    _, _, request = heapq.heappop(self._heap)
                    if request.concluded or request.state not in ("queued", "holding"):
                        self._message_for.pop(request.seq, None)
                        continue
                    feeds, request.feeds = request.feeds, None
            if poll:
                self._poll_health(poll)
                continue
            if request.state == "queued" and feeds is not None:
                self._prepare(request, feeds)  # encode (off the lock), then hold back by T_tx
            else:
                self._send(request)

    def _prepare(self, request: _Request, feeds: dict[str, np.ndarray]) -> None:
        try:
            message = codec.encode(
                "request",
                feeds,
                vehicle=self.vehicle,
                model=request.name,
                window=request.window,
                seq=request.seq,
                encoding=self.config.encoding,
                level=self.config.zlib_level,
            )
        except ValueError as exc:
            with self._lock:
                self._warn("encode", f"{request.name}: cannot encode the request: {exc}")
                self._fail(request, "send_failed")
            return
        if self.channel.emulated:
            rate = self.channel.draw_rate_bps()
            hold = transmit_time_s(message.wire_bits, rate)
        else:  # a real link: no hold-back; E_tx at the effective rate measured from recent round trips
            with self._lock:
                rate = self.book.rate(request.name).value
            hold = 0.0
        now = self.clock.now()
        # The server drops a request that waited in its queue past the time the vehicle still waits.
        message = codec.with_budget(message, max(0.0, (request.deadline - now - hold) * 1000.0))
        with self._wake:
            model = self._models[request.name]
            model.bits_hint = float(message.wire_bits)
            if self.channel.emulated:
                self.book.observe_rate(request.name, rate)  # the rate this transmission saw: an observation
            request.rate_bps = rate
            request.tx_bits = message.wire_bits
            self.stats.raw_bits += 8 * message.raw_bytes
            self.stats.tx_bits += message.wire_bits
            self._message_for[request.seq] = message
            if now + hold >= request.deadline:
                # The transmission itself would end after the deadline: the radio was busy for nothing.
                self._charge(request.name, message.wire_bits, rate, 0.0, rate)
                self._fail(request, "channel_too_slow")
                self._message_for.pop(request.seq, None)
                return
            request.state = "holding"
            if hold > 0:
                heapq.heappush(self._heap, (now + hold, request.seq, request))
                return
        self._send(request)  # nothing to wait for (measured channel): send at once

    def _send(self, request: _Request) -> None:
        with self._lock:
            message = self._message_for.pop(request.seq, None)
            if message is None or request.concluded:
                return
            now = self.clock.now()
            left = request.deadline - now
            if left <= 0:  # the hold-back (or a busy sender) ate the time left: the radio still sent
                self._charge(request.name, message.wire_bits, request.rate_bps, 0.0, request.rate_bps)
                self._fail(request, "channel_too_slow")
                return
            request.sent_at = now
            request.state = "sent"
            self.stats.sent += 1
            self.book.observe_sent(request.edge)
            self._charge(request.name, message.wire_bits, request.rate_bps, 0.0, request.rate_bps)
        key = offload_key(self.config.key_prefix, self.vehicle, request.name, request.edge)
        request.matched = self._matching(key)
        try:
            self.session.get(
                key,
                direct_callback(  # on Zenoh's thread: the callback is short and never blocks
                    lambda reply: self._on_reply(request, message, reply), lambda: self._on_done(request)
                ),
                payload=message.payload,
                attachment=message.attachment,
                encoding=codec.ZENOH_ENCODING,
                timeout=left + self.config.late_grace_ms / 1000.0,
                express=True,
                **self._source_info(request.seq),
            )
        except Exception as exc:  # a closed session, a transport error: fall back, never crash the sender
            with self._lock:
                self._warn("send", f"{request.name}: session.get failed: {exc}")
                self._fail(request, "send_failed")

    # --- Zenoh's threads: replies -------------------------------------------------------------------------

    def _on_reply(self, request: _Request, sent: Message, reply: Any) -> None:
        now = self.clock.now()
        ok = reply.ok
        if ok is None:
            self._on_error_reply(request, reply.err)
            return
        payload = ok.payload.to_bytes()
        attachment = ok.attachment.to_bytes() if ok.attachment is not None else None
        rx_bits = 8 * (len(payload) + (len(attachment) if attachment else 0))
        problem: str | None = None
        outputs: dict[str, np.ndarray] | None = None
        header = None
        detail = ""
        try:
            header, outputs = codec.decode(
                attachment, payload, kind="reply", expect=self._outputs.get(request.name)
            )
        except CodecError as exc:
            problem = "malformed"
            detail = str(exc)
        if header is not None and (header.vehicle, header.model, header.seq) != (
            self.vehicle,
            request.name,
            request.seq,
        ):
            problem, detail = "malformed", f"reply tag {header.tag} is not this request's"
        elif header is not None and header.window != request.window:
            problem, detail = (
                "wrong_window",
                f"reply for window {header.window}, request window {request.window}",
            )
        with self._lock:
            self.stats.replies += 1
            request.replies += 1
            self.stats.rx_bits += rx_bits
            self._charge(request.name, 0.0, request.rate_bps, rx_bits, request.rate_bps)
            if problem is not None:
                if problem == "malformed":
                    self.stats.malformed_replies += 1
                else:
                    self.stats.wrong_window_replies += 1
                self._warn(problem, f"{request.name}: dropped a reply: {detail}")
                if request.state == "sent":
                    request.problem = problem
                return
            assert header is not None and outputs is not None
            round_trip = now - (request.sent_at or now)
            in_time = not (request.concluded or request.state != "sent" or now > request.deadline)
            self.book.observe_reply(
                request.edge,
                request.name,
                bits=sent.wire_bits,
                round_trip_s=round_trip,
                server_s=(header.server_ms or 0.0) / 1000.0,
                queue_s=(header.queue_ms or 0.0) / 1000.0,
                backlog_s=None if header.backlog_ms is None else header.backlog_ms / 1000.0,
                now=now,
                accepted=in_time,
            )
            if not in_time:
                self.stats.late_replies += 1
                request.problem = request.problem or "late"
                self._warn(
                    "late", f"{request.name}: dropped a reply {1000 * (now - request.deadline):.1f} ms late"
                )
                return
            request.state = "accepted"
            request.outputs = {k: v.copy() for k, v in outputs.items()}
            request.server_ms = header.server_ms
            request.round_trip_s = round_trip
            self._settled.notify_all()

    def _on_error_reply(self, request: _Request, err: Any) -> None:
        text = err.payload.to_bytes() if err is not None else b""
        try:
            body = json.loads(text)
            code = str(body["error"])[:64] if isinstance(body, dict) and "error" in body else None
            detail = str(body.get("detail", ""))[:200] if code is not None else ""
        except (ValueError, RecursionError):  # (UnicodeDecodeError is a ValueError; so is str(10**5000))
            code, detail = None, ""
        with self._lock:
            if code is None:
                # Zenoh's own "Timeout" (the query outlived its timeout) or another transport error.
                self.stats.timeouts += 1
                if request.state == "sent":
                    request.problem = request.problem or "timeout"
                return
            self.stats.replies += 1
            self.stats.error_replies += 1
            if code in FULL_CODES:  # load, not a fault: gate on this edge until its backlog drains
                self.book.observe_full(
                    request.edge,
                    _seconds(body.get("backlog_ms")),
                    self.clock.now(),
                    request.name,
                    _seconds(body.get("service_ms")),
                )
                if request.state == "sent":
                    request.problem = "edge_full"
                return
            self._warn("error_reply", f"{request.name}: the edge answered {code}: {detail}")
            if request.state == "sent":
                request.problem = "error_reply"

    def _on_liveliness(self, sample: Any) -> None:
        """An edge's token appeared (PUT) or vanished (DELETE): add it, or drop it and fail its requests."""
        edge = edge_of_alive_key(self.config.key_prefix, str(sample.key_expr))
        if edge is None:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.book.add(edge)
                log.info("edge %s is alive", edge)
                return
            if not self.book.remove(edge):
                return
            self.stats.edges_lost += 1
            lost = 0
            for m in self._models.values():
                r = m.current
                if (
                    r is not None
                    and r.edge == edge
                    and not r.concluded
                    and r.state in ("queued", "holding", "sent")
                ):
                    self._fail(r, "edge_lost")
                    r.problem = "edge_lost"
                    lost += 1
            self.book.observe_lost(edge, lost)
        log.warning("edge %s is gone (liveliness); %d request(s) in flight fall back", edge, lost)

    def _poll_health(self, edges: Sequence[str]) -> None:
        """Ask each live edge's health key for its load, asynchronously (the reply updates the book)."""
        for edge in edges:
            key = health_key(self.config.key_prefix, edge)
            try:
                self.session.get(
                    f"{key}?vehicle={self.vehicle}",  # the edge's load as this vehicle will see it
                    direct_callback(functools.partial(self._on_health, edge)),
                    timeout=self.config.health_period_ms / 1000.0,
                )
            except Exception as exc:  # a closing session: the next poll tries again
                with self._lock:
                    self._warn("health", f"health query on {key} failed: {exc}")

    def _on_health(self, edge: str, reply: Any) -> None:
        if reply.ok is None:
            return
        try:
            body = json.loads(reply.ok.payload.to_bytes())
            load = body["load"]
            backlog_s = _seconds(load["backlog_ms"])
            if backlog_s is None:
                raise TypeError("backlog_ms is not a number")
            service = load.get("service_ms", {})
            services = {m: _seconds(v) for m, v in service.items()} if isinstance(service, dict) else {}
        except (ValueError, TypeError, KeyError, AttributeError, UnicodeDecodeError) as exc:
            with self._lock:
                self._warn("health", f"edge {edge}: unreadable health answer: {exc}")
            return
        with self._lock:
            self.book.observe_load(edge, backlog_s, self.clock.now())
            for model, seconds in services.items():
                if seconds is not None and model in self._models:
                    self.book.observe_service(edge, model, seconds)

    def _on_done(self, request: _Request) -> None:
        with self._lock:
            if request.state == "sent":
                request.state = "failed"
                if request.problem is None:
                    # No reply at all: "denied" or "no_server", decided at fallback() (see _empty_reason)
                    request.problem = _EMPTY if request.replies == 0 else "timeout"
                self._settled.notify_all()

    def _empty_reason(self, request: _Request) -> str:
        """A query that ended without any reply: if a queryable covered its key when it was sent and
        still does (now, at the fallback tick, when a vanished edge has left the routing tables), the
        server is there and access control dropped the request or its answer: "denied". Else "no_server"."""
        key = offload_key(self.config.key_prefix, self.vehicle, request.name, request.edge)
        return "denied" if request.matched and self._matching(key) else "no_server"

    def _matcher(self, key: str) -> Any:
        with self._matcher_lock:
            if key not in self._matchers and not self._closed:
                self._matchers[key] = _querier(self.session, key)
            return self._matchers.get(key)

    def _matching(self, key: str) -> bool:
        """Whether a queryable covers `key` now (False when Zenoh cannot tell)."""
        querier = self._matcher(key)
        try:
            if querier is None:
                return False
            status = querier.matching_status  # a MatchingStatus (older versions: a bool)
            return bool(getattr(status, "matching", status))
        except Exception:  # a closing session
            return False

    def _source_info(self, seq: int) -> dict[str, Any]:
        """Who sends (this session's querier id): the edge matches it to our certificate."""
        if self._source_id is None:
            return {}
        return {"source_info": zenoh.SourceInfo(self._source_id, seq)}



def fallback_deadline(tick_start_s: float, window_tick: int, last_tick: int | None, tau_s: float) -> float:
    """The clock time of tick last_i, given the current tick's start and n (TickPlan.window_tick)."""
    if last_tick is None:
        raise OffloadError("a model that is done at once has no fallback tick")
    return tick_start_s + (last_tick - window_tick) * tau_s


_EMPTY = "<no reply>"  # internal: resolved to "denied" or "no_server" by OffloadClient._empty_reason


def _querier(session: Any, key: str) -> Any:
    """A querier on `key` (None where the session has none: an older Zenoh, a test double)."""
    try:
        return session.declare_querier(key)
    except Exception:
        return None


def _seconds(ms: Any) -> float | None:
    """A non-negative finite number of milliseconds from a peer's JSON, in seconds; None otherwise."""
    if isinstance(ms, bool) or not isinstance(ms, (int, float)):
        return None
    if isinstance(ms, int) and not 0 <= ms <= 10**12:  # (math.isfinite(10**400) raises OverflowError)
        return None
    if not math.isfinite(ms) or ms < 0:
        return None
    return float(ms) / 1000.0


def _mean_rate(channel: Channel) -> float:
    return float(getattr(channel, "mean_rate_bps", 20e6))
