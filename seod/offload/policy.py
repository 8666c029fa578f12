"""The vehicle's offload policy (SEO.md §7), sans-I/O: what to offload, when a reply counts, why it fell back.

One state machine per vehicle, fed events with their time; it never sends, sleeps or reads a clock.
The real client (seod.offload.client: Zenoh transport, sender thread) and the modelled links — the
virtual edge of evaluation and replay, the virtual fleet — all wrap this same code, so a reply
timeline gives the same decisions, fallback reasons and energy everywhere (tests/test_offload_contract.py).

    eta_ticks(name, now)         δ̂ in ticks for Scheduler.step, or None (back-off, every edge full, no edge)
    start(name, window, deadline, now)                      → a Request (QUEUED, or FAILED: no_edge)
    transmit(request, wire_bits=, raw_bits=, rate_bps=, hold_s=, now=)  the encoded request's T_tx
    send(request, now)           it leaves; → the time left to its deadline (None: too late, charged)
    on_reply / on_error / on_done / edge_lost                        what the link reports
    accept(name) / fallback(name, now)                                      the loop's conclusions
    take_charges()               the radio energy of every exchange, as values for the ledger

A request: QUEUED → HOLDING (its transmission, T_tx = bits/φ) → SENT → ACCEPTED | FAILED, concluded by
the loop (accept or fallback). A reply is used only if it decodes, carries this request's tag, and
arrives while the request is SENT and before its deadline; δ̂ learns from every valid reply, late ones
too (seod.offload.edges.EdgeBook). A fallback for a fault (timeout, no server, error, malformed …)
backs the model off its edge for `retry_after_ms`; one for load or absence (`BACKOFF_EXEMPT`) does not.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import Enum, StrEnum
from typing import Any

import numpy as np

from seod.config import OffloadConfig
from seod.energy import WifiRadio
from seod.inference import TensorSpec
from seod.offload.accounting import Charge, OffloadStats
from seod.offload.edges import FULL_CODES, EdgeBook

Tensors = dict[str, np.ndarray]


class RequestState(Enum):
    QUEUED = "queued"  # waiting for the sender (encoding)
    HOLDING = "holding"  # its transmission time T_tx is running
    SENT = "sent"  # left; waiting for the reply
    ACCEPTED = "accepted"  # a valid reply came in time
    FAILED = "failed"  # no usable reply will come


IN_FLIGHT = frozenset({RequestState.QUEUED, RequestState.HOLDING, RequestState.SENT})


class FallbackReason(StrEnum):
    """Why a model fell back to local inference at its fallback tick (the summary's `fallback_reasons`)."""

    TIMEOUT = "timeout"  # no reply by the deadline (the server is slow, or the reply was lost)
    NO_SERVER = "no_server"  # the query ended without any reply: nobody serves the key (server down)
    DENIED = "denied"  # no reply although a queryable matched the key when it was sent: access control
    ERROR_REPLY = "error_reply"  # the server answered with an error
    MALFORMED = "malformed"  # the reply did not decode or did not match the model's outputs
    WRONG_WINDOW = "wrong_window"  # the reply carried another request's tag
    LATE = "late"  # the reply arrived, but after the deadline
    CHANNEL_TOO_SLOW = "channel_too_slow"  # the transmission would end after the deadline: not sent
    SEND_FAILED = "send_failed"  # the transport could not send it
    CLOSED = "closed"  # the client was closed
    NOT_SENT = "not_sent"  # fallback() with nothing in flight (start() was never called for this window)
    EDGE_FULL = "edge_full"  # the edge answered would_miss / overloaded / expired: no room in time
    EDGE_LOST = "edge_lost"  # the edge's liveliness token vanished while the request was in flight
    NO_EDGE = "no_edge"  # no live edge to send to when the request was due
    SUPERSEDED = "superseded"  # a new start() replaced it before the loop concluded it (not a fallback)


#: Fallbacks that do not back the model off its edge: late (δ̂ already learned the round trip), full
#: (gated until the backlog drains), lost / no edge (out of the book anyway), closed (nothing follows).
BACKOFF_EXEMPT = frozenset(
    {
        FallbackReason.LATE,
        FallbackReason.EDGE_FULL,
        FallbackReason.EDGE_LOST,
        FallbackReason.NO_EDGE,
        FallbackReason.CLOSED,
    }
)


def raw_bits(inputs: Sequence[TensorSpec]) -> int:
    """The raw size of a model's inputs in bits: δ̂'s size before the first request is encoded."""
    return 8 * sum(math.prod(d or 1 for d in s.shape) * s.dtype.itemsize for s in inputs)


def eta_ticks(eta_s: float, margin_s: float, tau_s: float) -> int:
    """δ̂ (seconds) plus the margin, in ticks rounded up; at least one tick."""
    return max(1, math.ceil((eta_s + margin_s) / tau_s - 1e-9))


@dataclass
class Request:
    name: str
    window: int
    seq: int
    deadline: float  # the fallback tick's start, on the vehicle's clock
    created: float
    edge: str | None = None  # the edge it is addressed to (None: the static edge, plain key)
    state: RequestState = RequestState.QUEUED
    concluded: bool = False
    problem: FallbackReason | None = None  # the first thing that went wrong (the fallback reason)
    no_reply: bool = False  # the query ended without any reply: denied or no_server, told at fallback
    matched: bool = False  # a queryable matched its key when it was sent (an empty answer is a denial)
    replies: int = 0
    rate_bps: float = 0.0
    tx_bits: int = 0
    sent_at: float | None = None
    outputs: Tensors | None = None
    server_ms: float | None = None
    round_trip_s: float | None = None

    @property
    def tag(self) -> tuple[int, int]:
        return (self.window, self.seq)

    def fail(self, problem: FallbackReason) -> None:
        self.problem = self.problem or problem
        self.state = RequestState.FAILED


@dataclass
class _Model:
    bits_hint: float  # bits of the last request sent (raw input size before the first)
    current: Request | None = None
    chosen: Any = None  # the edge choice eta_ticks made, for the start() that follows


class VehiclePolicy:
    """One vehicle's offload decisions over its `book` of edges; see the module docstring."""

    def __init__(
        self,
        models: Mapping[str, float],
        *,
        tau_s: float,
        config: OffloadConfig,
        book: EdgeBook,
        emulated: bool,
        radio: WifiRadio | None = None,
    ) -> None:
        if tau_s <= 0:
            raise ValueError("tau_s must be positive")
        self.tau_s = tau_s
        self.config = config
        self.book = book
        self.emulated = emulated
        self.radio = radio
        self.models = {name: _Model(bits_hint=float(bits)) for name, bits in models.items()}
        self.stats = OffloadStats()
        self._charges: list[Charge] = []
        self._seq = itertools.count()
        self.closed = False

    # --- the loop's side -----------------------------------------------------------------------------

    def eta_ticks(self, name: str, now: float) -> int | None:
        """δ̂ for `name` in ticks; None: do not offload now (counted in skipped_*)."""
        model = self.models.get(name)
        if model is None or self.closed:
            return None
        skipped = self.book.skipped
        before = (skipped.backoff, skipped.full, skipped.no_edge)
        choice = self.book.choose(name, model.bits_hint, now)
        model.chosen = choice
        if choice is None:
            self.stats.skipped_backoff += skipped.backoff - before[0]
            self.stats.skipped_full += skipped.full - before[1]
            self.stats.skipped_no_edge += skipped.no_edge - before[2]
            return None
        return eta_ticks(choice.eta_s, self.config.margin_ms / 1000.0, self.tau_s)

    def ready(self) -> frozenset[str]:
        """The models whose reply for their current window has been accepted."""
        return frozenset(
            name
            for name, m in self.models.items()
            if m.current is not None and m.current.state is RequestState.ACCEPTED and not m.current.concluded
        )

    def start(self, name: str, window: int, deadline: float, now: float) -> Request:
        """A new request of `name` for `window` (QUEUED; FAILED with no_edge when no edge is alive)."""
        model = self.models[name]
        old = model.current
        if old is not None and not old.concluded:
            # The loop moved on without concluding (e.g. the fail-safe restarted the window).
            self._conclude(old, FallbackReason.SUPERSEDED)
            self.stats.superseded += 1
        request = Request(name, window, next(self._seq), deadline, now)
        chosen = model.chosen
        if chosen is None or chosen.edge not in self.book.edges or not self.book.edges[chosen.edge].alive:
            chosen = self.book.choose(name, model.bits_hint, now)  # eta_ticks not asked, or the edge died
        model.chosen = None
        model.current = request
        self.stats.offloads += 1
        if chosen is None:
            request.fail(FallbackReason.NO_EDGE)
        else:
            request.edge = chosen.edge
        return request

    def accept(self, name: str) -> Tensors:
        """The accepted reply's outputs (at ACCEPT_OFFLOAD)."""
        request = self.current(name)
        if request.state is not RequestState.ACCEPTED or request.outputs is None:
            raise OffloadError(f"{name}: no accepted reply for window {request.window}")
        self._conclude(request, None)
        self.stats.accepted += 1
        return request.outputs

    def fallback(self, name: str, now: float, still_matched: Callable[[Request], bool]) -> FallbackReason:
        """Conclude `name`'s offload without a usable reply (at FALLBACK); the reason.

        `still_matched(request)`: for a query that ended without any reply, whether a server still
        covers its key now (at the fallback tick a vanished edge has left the routing tables): then
        access control dropped it ("denied"), else nobody serves it ("no_server")."""
        model = self.models.get(name)
        if model is None:
            raise OffloadError(f"{name}: not an offloadable model of this client")
        request = model.current
        if request is None or request.concluded:
            self.stats.fallbacks[FallbackReason.NOT_SENT] += 1
            return FallbackReason.NOT_SENT
        if request.state is RequestState.ACCEPTED:
            reason = FallbackReason.LATE  # arrived after the scheduler looked: too late for this tick
            self.stats.late_replies += 1
        elif request.no_reply and request.problem is None:
            denied = request.matched and still_matched(request)
            reason = request.problem = FallbackReason.DENIED if denied else FallbackReason.NO_SERVER
        else:
            reason = request.problem or FallbackReason.TIMEOUT
        self._conclude(request, reason)
        self.stats.fallbacks[reason] += 1
        if reason not in BACKOFF_EXEMPT:
            self.book.observe_failure(request.edge, name, now, self.config.retry_after_ms / 1000.0)
        return reason

    def current(self, name: str) -> Request:
        model = self.models.get(name)
        if model is None or model.current is None or model.current.concluded:
            raise OffloadError(f"{name}: no offload in flight")
        return model.current

    def in_flight(self) -> dict[str, str | None]:
        """Models with a request still waiting for its reply → the edge it is addressed to."""
        return {
            name: m.current.edge
            for name, m in self.models.items()
            if m.current is not None and not m.current.concluded and m.current.state in IN_FLIGHT
        }

    def close(self) -> None:
        self.closed = True
        for m in self.models.values():
            if m.current is not None and m.current.state in IN_FLIGHT:
                m.current.fail(FallbackReason.CLOSED)

    def take_charges(self) -> list[Charge]:
        charges, self._charges = self._charges, []
        return charges

    # --- the link's side -----------------------------------------------------------------------------

    def transmit(
        self, request: Request, *, wire_bits: int, raw_bits: int, rate_bps: float, hold_s: float, now: float
    ) -> bool:
        """The request is encoded (`wire_bits`) and its transmission takes `hold_s` at `rate_bps`.
        True: it is HOLDING until now + hold_s; False: it would end after the deadline (channel_too_slow;
        the radio was busy for nothing and that is charged)."""
        self.models[request.name].bits_hint = float(wire_bits)
        if self.emulated:
            self.book.observe_rate(request.name, rate_bps)  # the rate this transmission saw
        request.rate_bps = rate_bps
        request.tx_bits = wire_bits
        self.stats.raw_bits += raw_bits
        self.stats.tx_bits += wire_bits
        if now + hold_s >= request.deadline:
            self._charge(request.name, wire_bits, rate_bps, 0.0)
            request.fail(FallbackReason.CHANNEL_TOO_SLOW)
            return False
        request.state = RequestState.HOLDING
        return True

    def send(self, request: Request, now: float) -> float | None:
        """The transmission ended: the request leaves. The time left to its deadline; None if it
        does not leave (concluded meanwhile; or no time left: channel_too_slow, charged)."""
        if request.concluded or request.state is not RequestState.HOLDING:
            return None
        left = request.deadline - now
        self._charge(request.name, request.tx_bits, request.rate_bps, 0.0)
        if left <= 0:  # the hold-back (or a busy sender) ate the time left: the radio still sent
            request.fail(FallbackReason.CHANNEL_TOO_SLOW)
            return None
        request.sent_at = now
        request.state = RequestState.SENT
        self.stats.sent += 1
        self.book.observe_sent(request.edge)
        return left

    def send_failed(self, request: Request) -> None:
        request.fail(FallbackReason.SEND_FAILED)

    def on_reply(
        self,
        request: Request,
        now: float,
        *,
        rx_bits: int,
        outputs: Tensors | None,
        problem: FallbackReason | None = None,
        server_ms: float | None = None,
        queue_ms: float | None = None,
        backlog_ms: float | None = None,
    ) -> bool:
        """A reply of `rx_bits` came in: `outputs` decoded (None with `problem` malformed/wrong_window).
        True if it is accepted for its window."""
        self.stats.replies += 1
        request.replies += 1
        self.stats.rx_bits += rx_bits
        self._charge(request.name, 0.0, request.rate_bps, rx_bits)
        if problem is not None or outputs is None:
            if problem is FallbackReason.WRONG_WINDOW:
                self.stats.wrong_window_replies += 1
            else:
                self.stats.malformed_replies += 1
            if request.state is RequestState.SENT:
                request.problem = problem or FallbackReason.MALFORMED
            return False
        round_trip = now - (request.sent_at if request.sent_at is not None else now)
        in_time = not (request.concluded or request.state is not RequestState.SENT or now > request.deadline)
        self.book.observe_reply(
            request.edge, request.name, bits=request.tx_bits, round_trip_s=round_trip,
            server_s=(server_ms or 0.0) / 1000.0, queue_s=(queue_ms or 0.0) / 1000.0,
            backlog_s=None if backlog_ms is None else backlog_ms / 1000.0, now=now, accepted=in_time,
        )  # fmt: skip
        if not in_time:
            self.stats.late_replies += 1
            request.problem = request.problem or FallbackReason.LATE
            return False
        request.state = RequestState.ACCEPTED
        request.outputs = outputs
        request.server_ms = server_ms
        request.round_trip_s = round_trip
        return True

    def on_error(
        self,
        request: Request,
        now: float,
        code: str | None,
        *,
        rx_bits: int = 0,
        backlog_s: float | None = None,
        service_s: float | None = None,
    ) -> FallbackReason | None:
        """An error reply with `code` (None: the transport's own timeout, nothing received). Returns
        the problem it set, for the caller's log (None for a transport timeout)."""
        if code is None:
            self.stats.timeouts += 1
            if request.state is RequestState.SENT:
                request.problem = request.problem or FallbackReason.TIMEOUT
            return None
        self.stats.replies += 1
        self.stats.error_replies += 1
        self.stats.rx_bits += rx_bits
        self._charge(request.name, 0.0, request.rate_bps, rx_bits)
        problem = FallbackReason.ERROR_REPLY
        if code in FULL_CODES:  # load, not a fault: gate on this edge until its backlog drains
            self.book.observe_full(request.edge, backlog_s, now, request.name, service_s)
            problem = FallbackReason.EDGE_FULL
        if request.state is RequestState.SENT:
            request.problem = problem
        return problem

    def on_done(self, request: Request) -> None:
        """The query ended (every reply is in, or it timed out)."""
        if request.state is RequestState.SENT:
            request.state = RequestState.FAILED
            if request.problem is None:
                if request.replies == 0:
                    request.no_reply = True
                else:
                    request.problem = FallbackReason.TIMEOUT

    def edge_lost(self, edge: str) -> int:
        """The edge's liveliness vanished: drop it, fail its requests in flight; how many."""
        if not self.book.remove(edge):
            return 0
        self.stats.edges_lost += 1
        lost = 0
        for m in self.models.values():
            r = m.current
            if r is not None and r.edge == edge and not r.concluded and r.state in IN_FLIGHT:
                r.fail(FallbackReason.EDGE_LOST)
                r.problem = FallbackReason.EDGE_LOST
                lost += 1
        self.book.observe_lost(edge, lost)
        return lost

    # --- internals -----------------------------------------------------------------------------------

    def _conclude(self, request: Request, reason: FallbackReason | None) -> None:
        request.concluded = True
        if reason is not None and request.state is not RequestState.ACCEPTED:
            request.problem = request.problem or reason

    def _charge(self, name: str, tx_bits: float, rate_bps: float, rx_bits: float) -> None:
        if self.radio is not None:
            self.stats.tx_j += self.radio.tx_energy_j(tx_bits, rate_bps)
            self.stats.rx_j += self.radio.rx_energy_j(rx_bits, rate_bps)
        self._charges.append(Charge(name, tx_bits, rate_bps, rx_bits, rate_bps))


class OffloadError(RuntimeError):
    """The daemon asked for something the protocol does not allow (a programming error)."""
