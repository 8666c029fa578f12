"""What a vehicle knows about its edges, and which one to ask (SEO.md §7, "many vehicles, several edges").

Pure and clock-free (the caller passes `now`): the real `OffloadClient` (under its lock) and the
virtual fleet (seod_experiments.fleet_sim) share it.

Per edge it keeps δ̂'s terms per model — the edge's service time ŝ and the network round trip r̂
(moving averages of what its replies reported) — and the edge's advertised backlog b (from its health
key, its replies and its `would_miss` answers; b drains as time passes). The uplink rate φ̂ belongs to
the vehicle's radio, so it is shared by every edge. For a request of `bits`:

    δ̂_e = bits/φ̂ + ŝ_e + r̂_e + b_e(now)

`choose` returns the edge with the smallest δ̂_e among those alive (liveliness), not full, and not
backing off for that model. An edge that answered `would_miss` / `overloaded` / `expired` is full
until its backlog has drained (at least `min_full_s`): meanwhile the vehicle gates instead of paying
radio energy for a request the edge would refuse. An edge whose liveliness token vanished is dropped at
once (`remove`); the caller fails its in-flight requests.

A *static* book holds one edge with no id (the single-edge setup of the plain key), always alive.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

from seod.offload.channel import MovingAverage, transmit_time_s

#: Error codes that mean "this edge is full now" rather than "this request is bad".
FULL_CODES = frozenset({"would_miss", "overloaded", "expired"})


@dataclass
class EdgeCounters:
    sent: int = 0
    accepted: int = 0
    full: int = 0  # would_miss / overloaded / expired answers
    failed: int = 0  # timeouts, no reply, bad replies
    lost: int = 0  # requests in flight when its liveliness vanished

    def as_dict(self) -> dict[str, int]:
        return {
            "sent": self.sent,
            "accepted": self.accepted,
            "full": self.full,
            "failed": self.failed,
            "lost": self.lost,
        }


@dataclass
class EdgeState:
    edge: str | None
    window: int
    alive: bool = True
    backlog_s: float = 0.0
    backlog_at: float = -math.inf
    full_until: float = -math.inf
    service: dict[str, MovingAverage] = field(default_factory=dict)
    network: dict[str, MovingAverage] = field(default_factory=dict)
    retry_at: dict[str, float] = field(default_factory=dict)
    counters: EdgeCounters = field(default_factory=EdgeCounters)

    def _avg(self, table: dict[str, MovingAverage], model: str) -> MovingAverage:
        if model not in table:
            table[model] = MovingAverage(self.window, 0.0)
        return table[model]

    def backlog_now(self, now: float) -> float:
        """The advertised backlog, drained by the time since it was learned."""
        return max(0.0, self.backlog_s - max(0.0, now - self.backlog_at))


@dataclass(frozen=True)
class Choice:
    edge: str | None
    eta_s: float
    transmit_s: float
    server_s: float
    network_s: float
    backlog_s: float


@dataclass
class Skipped:
    """Why `choose` found no edge (counted by the caller)."""

    backoff: int = 0
    full: int = 0
    no_edge: int = 0


class EdgeBook:
    """The vehicle's view of its edges; see the module docstring."""

    def __init__(
        self,
        *,
        prior_rate_bps: float,
        window: int = 8,
        transmit_in_round_trip: bool = False,
        static: bool = True,
        min_full_s: float = 0.02,
        max_full_s: float = 1.0,
    ) -> None:
        self.window = window
        self.prior_rate_bps = prior_rate_bps
        self.transmit_in_round_trip = transmit_in_round_trip
        self.static = static
        self.min_full_s = min_full_s
        self.max_full_s = max_full_s
        self._rate: dict[str, MovingAverage] = {}
        self.edges: dict[str | None, EdgeState] = {}
        self.used: set[str] = set()  # every edge that accepted at least one request of this vehicle
        self.skipped = Skipped()
        if static:
            self.edges[None] = EdgeState(None, window)

    # --- membership (liveliness) ------------------------------------------------------------------------

    def add(self, edge: str) -> None:
        state = self.edges.get(edge)
        if state is None:
            self.edges[edge] = EdgeState(edge, window=self.window)
        else:  # back after a restart: what it reported before no longer holds
            state.alive = True
            state.full_until = -math.inf
            state.backlog_s = 0.0
            state.retry_at.clear()

    def remove(self, edge: str) -> bool:
        """The edge's liveliness vanished; True if it was alive."""
        state = self.edges.get(edge)
        if state is None or not state.alive:
            return False
        state.alive = False
        return True

    def alive(self) -> list[str]:
        return sorted(e for e, s in self.edges.items() if e is not None and s.alive)

    # --- estimates ----------------------------------------------------------------------------------

    def rate(self, model: str) -> MovingAverage:
        if model not in self._rate:
            self._rate[model] = MovingAverage(self.window, self.prior_rate_bps)
        return self._rate[model]

    def estimate(self, edge: str | None, model: str, bits: float, now: float) -> Choice:
        state = self.edges[edge]
        rate = self.rate(model).value
        transmit = 0.0 if self.transmit_in_round_trip else transmit_time_s(bits, rate)
        server = state._avg(state.service, model).value
        network = state._avg(state.network, model).value
        backlog = state.backlog_now(now)
        return Choice(edge, transmit + server + network + backlog, transmit, server, network, backlog)

    def choose(self, model: str, bits: float, now: float) -> Choice | None:
        """The live, non-full edge expected to answer soonest; None: gate (see `skipped`)."""
        best: Choice | None = None
        blocked_full = blocked_backoff = False
        for edge, state in self.edges.items():
            if not state.alive:
                continue
            if now < state.full_until:
                blocked_full = True
                continue
            if now < state.retry_at.get(model, -math.inf):
                blocked_backoff = True
                continue
            choice = self.estimate(edge, model, bits, now)
            if (
                best is None
                or choice.eta_s < best.eta_s
                or (choice.eta_s == best.eta_s and _earlier(edge, best.edge))
            ):
                best = choice
        if best is None:
            if blocked_backoff:
                self.skipped.backoff += 1
            elif blocked_full:
                self.skipped.full += 1
            else:
                self.skipped.no_edge += 1
        return best

    # --- observations -------------------------------------------------------------------------------

    def observe_rate(self, model: str, rate_bps: float) -> None:
        self.rate(model).add(rate_bps)

    def observe_sent(self, edge: str | None) -> None:
        if edge in self.edges:
            self.edges[edge].counters.sent += 1

    def observe_reply(
        self,
        edge: str | None,
        model: str,
        *,
        bits: float,
        round_trip_s: float,
        server_s: float,
        queue_s: float,
        backlog_s: float | None,
        now: float,
        accepted: bool,
    ) -> None:
        """A valid reply: its service time, the bare network time, and the edge's backlog."""
        state = self.edges.get(edge)
        if state is None:
            return
        service = max(0.0, server_s - queue_s)
        network = max(0.0, round_trip_s - server_s)
        state._avg(state.service, model).add(service)
        state._avg(state.network, model).add(network)
        if self.transmit_in_round_trip and network > 0:
            self.rate(model).add(bits / network)
        if backlog_s is not None:
            self.observe_load(edge, backlog_s, now)
        if accepted:
            state.counters.accepted += 1
            if edge is not None:
                self.used.add(edge)

    def observe_load(self, edge: str | None, backlog_s: float, now: float) -> None:
        state = self.edges.get(edge)
        if state is not None and math.isfinite(backlog_s) and backlog_s >= 0:
            state.backlog_s = backlog_s
            state.backlog_at = now

    def observe_service(self, edge: str | None, model: str, service_s: float) -> None:
        """The edge's own figure for its service time of `model` (health key, refusals)."""
        state = self.edges.get(edge)
        if state is not None and math.isfinite(service_s) and service_s >= 0:
            state._avg(state.service, model).add(service_s)

    def observe_full(
        self,
        edge: str | None,
        backlog_s: float | None,
        now: float,
        model: str | None = None,
        service_s: float | None = None,
    ) -> None:
        """The edge refused a request for lack of room: gate on it until its backlog drains. Its
        service time (if given) goes into δ̂, so an edge too slow for the budget stops being asked."""
        state = self.edges.get(edge)
        if state is None:
            return
        state.counters.full += 1
        if backlog_s is not None:
            self.observe_load(edge, backlog_s, now)
        if model is not None and service_s is not None:
            self.observe_service(edge, model, service_s)
        hold = min(self.max_full_s, max(self.min_full_s, state.backlog_now(now)))
        state.full_until = now + hold

    def observe_failure(self, edge: str | None, model: str, now: float, retry_after_s: float) -> None:
        """A timeout, no reply, or a bad reply: this model backs off this edge for a while."""
        state = self.edges.get(edge)
        if state is None:
            return
        state.counters.failed += 1
        state.retry_at[model] = now + retry_after_s

    def observe_lost(self, edge: str | None, requests: int) -> None:
        state = self.edges.get(edge)
        if state is not None:
            state.counters.lost += requests

    def counters(self) -> dict[str, dict[str, int]]:
        return {(e if e is not None else "edge"): s.counters.as_dict() for e, s in self.edges.items()}


def _earlier(a: str | None, b: str | None) -> bool:
    return (a or "") < (b or "")


def jain_index(values: Iterable[float]) -> float:
    """Jain's fairness index (Σx)²/(n·Σx²): 1 when all equal, 1/n when one takes everything."""
    xs = [float(v) for v in values]
    if not xs:
        return math.nan
    square = sum(x * x for x in xs)
    if square == 0:
        return 1.0
    return sum(xs) ** 2 / (len(xs) * square)
