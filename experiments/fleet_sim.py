"""Many vehicles and several edges in virtual time: how many vehicles an edge carries (SEO.md §7).

The real fleet (seo-fleet) runs a few vehicles on this machine; this model runs hundreds, on one
virtual clock, with the same code as the real processes where it decides:

- each vehicle runs the real `Scheduler` (Algorithm 1), `EnergyLedger` and the vehicle's offload
  policy (seod.offload.policy — the `OffloadClient`'s: δ̂ per edge in an `EdgeBook`, the soonest
  edge, gate while every edge is full, back-off, fallback reasons, radio charges) over a modelled
  link: its own seeded Rayleigh uplink (T_tx = bits/φ held back before the request leaves), the
  request's budget = time left to the fallback tick when it leaves, the query's timeout at the
  deadline + `late_grace_ms`, health polls every `health_period_ms`;
- each edge is the real edge admission (seod.offload.admission: EDF across vehicles, would_miss at
  once, quota, fairness, expiry) over one server whose service time is the platform's T_N;
- a network hop of `network_rtt_s / 2` each way; late outputs are counted by seod.due_outputs, as
  the loop counts them.

Drives: trace-driven (seod_experiments.fleet_drives), each vehicle replaying one from its own random
start; offloading and gating (`gain_gating`) see the *same* Δmax sequence, a paired comparison. An
output's age does not steer the drive here (it does a little in the real fleet).

Outputs per (vehicles, edges): acceptance (accepted offloads / offload opportunities — one per
model and window where the model is not done at once), gain and gain_gating (fleet-wide
1 − ΣE_SEO/ΣE_baseline), late_outputs, fairness (Jain's index over the vehicles' accepted offloads),
the edges' utilisation and refusals.
"""

from __future__ import annotations

import dataclasses
import functools
import heapq
import itertools
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from seod_experiments.fleet_drives import DriveTrace, offload_config
from seod_experiments.virtual_edge import Responder, play_answers

from seod.config import Config
from seod.due_outputs import DueOutputs, window_deadline
from seod.energy import EnergyLedger
from seod.offload.accounting import book_charges
from seod.offload.admission import EdgeAdmission, Refusal
from seod.offload.channel import EmulatedChannel, transmit_time_s
from seod.offload.edf import Job
from seod.offload.edges import EdgeBook, jain_index
from seod.offload.policy import Request, RequestState, VehiclePolicy
from seod.offload.replies import LinkReply, deliver
from seod.scheduler import Decision, Scheduler

ERROR_REPLY_BITS = 8 * 200  # a JSON error body and its header
_CONCLUDING = (Decision.COMPUTE, Decision.ACCEPT_OFFLOAD, Decision.FALLBACK)


@dataclass(frozen=True)
class FleetSpec:
    vehicles: int
    edges: int
    duration_s: float = 10.0
    seed: int = 0
    network_rtt_s: float = 0.002
    kill_edges: tuple[tuple[int, float], ...] = ()  # (edge index, time s): the edge dies then
    liveliness_delay_s: float = 0.005  # the router's notice of a dead edge reaching the vehicles
    aligned: bool = False  # vehicle i drives trace i from its start (as seo-fleet's vehicles do)


@dataclass
class _Vehicle:
    index: int
    trace: DriveTrace
    offset: int
    scheduler: Scheduler
    ledger: EnergyLedger
    gating_scheduler: Scheduler
    gating_ledger: EnergyLedger
    policy: VehiclePolicy
    channel: EmulatedChannel
    next_poll: float
    window: DueOutputs = field(default_factory=DueOutputs)
    opportunities: int = 0
    accepted: int = 0
    open_queries: set[int] = field(default_factory=set)  # seqs whose query is still open

    def delta_max_at(self, tick: int) -> float:
        values = self.trace.delta_max_s
        return values[(self.offset + tick) % len(values)]


@dataclass
class _Edge:
    index: int
    admission: EdgeAdmission[tuple[int, Request]]
    alive: bool = True
    refused: Counter[str] = field(default_factory=Counter)


@dataclass
class FleetResult:
    vehicles: int
    edges: int
    acceptance: float
    gain: float
    gain_gating: float
    late_outputs: int
    fairness: float
    utilisation: float
    sent: int
    accepted: int
    opportunities: int
    would_miss: int
    expired: int
    overloaded: int
    saturated: bool
    per_vehicle: list[dict[str, Any]] = field(default_factory=list)
    per_edge: list[dict[str, Any]] = field(default_factory=list)

    def row(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data.pop("per_vehicle")
        data.pop("per_edge")
        return data


class VirtualFleet:
    """N vehicles, M edges, one virtual clock; `run()` returns a FleetResult."""

    def __init__(
        self,
        config: Config,
        traces: Sequence[DriveTrace],
        spec: FleetSpec,
        *,
        responder: Responder | None = None,
        record_decisions: bool = False,
    ) -> None:
        """`responder`: a scripted edge in place of the modelled ones (tests: tests/test_offload_contract.py);
        `record_decisions`: keep every vehicle's decisions per tick in `decisions`."""
        if spec.vehicles < 1 or spec.edges < 1:
            raise ValueError("a fleet needs at least one vehicle and one edge")
        if not traces:
            raise ValueError("no drive traces")
        self.config = config = offload_config(config)
        self.spec = spec
        self.tau = config.runtime.tau_s
        self.one_way = spec.network_rtt_s / 2
        cfg = config.offload
        rng = np.random.default_rng(spec.seed)
        names = [p.name for p in config.optimizable]
        self.service_s = {
            n: config.platform_profile.models[config.pipeline(n).power_entry].inference_s for n in names
        }
        self.edges = [_Edge(i, EdgeAdmission(1)) for i in range(spec.edges)]
        self.vehicles: list[_Vehicle] = []
        gating = config.with_optimization("gating")
        for v in range(spec.vehicles):
            trace = traces[v % len(traces)]
            channel = EmulatedChannel(cfg.rayleigh_scale_mbps * 1e6, seed=spec.seed * 100_003 + v)
            book = EdgeBook(
                prior_rate_bps=channel.mean_rate_bps,
                window=cfg.estimate_window,
                static=False,
                min_full_s=self.tau,
            )
            for e in range(spec.edges):
                book.add(str(e))
            ledger = EnergyLedger.from_config(config)
            first_bits = {n: trace.raw_bits.get(n, trace.request_bits[n]) for n in names}
            policy = VehiclePolicy(
                first_bits, tau_s=self.tau, config=cfg, book=book, emulated=True, radio=ledger.radio
            )
            self.vehicles.append(
                _Vehicle(
                    index=v,
                    trace=trace,
                    offset=0 if spec.aligned else int(rng.integers(len(trace.delta_max_s))),
                    scheduler=Scheduler.from_config(config),
                    ledger=ledger,
                    gating_scheduler=Scheduler.from_config(gating),
                    gating_ledger=EnergyLedger.from_config(gating),
                    policy=policy,
                    channel=channel,
                    next_poll=float(rng.uniform(0, cfg.health_period_ms / 1000.0)),
                )
            )
        self.responder = responder
        self.decisions: list[list[dict[str, str]]] | None = (
            [[] for _ in self.vehicles] if record_decisions else None
        )
        self._events: list[tuple[float, int, Callable[[float], None]]] = []
        self._seq = itertools.count()
        self._kills = sorted((t, e) for e, t in spec.kill_edges)

    # --- events -------------------------------------------------------------------------------------

    def _at(self, t: float, event: Callable[[float], None]) -> None:
        heapq.heappush(self._events, (t, next(self._seq), event))

    def _run_events(self, until: float) -> None:
        while self._kills and self._kills[0][0] <= until:
            t, e = self._kills.pop(0)
            self._kill(e, t)
        while self._events and self._events[0][0] <= until + 1e-12:
            t, _, event = heapq.heappop(self._events)
            event(t)

    # --- the edges ----------------------------------------------------------------------------------

    def _arrive(self, t: float, vehicle: _Vehicle, request: Request, budget_s: float) -> None:
        edge = self.edges[int(request.edge or 0)]
        if not edge.alive:
            return  # nobody there: the vehicle learns it from liveliness (or its query times out)
        admitted, refusals = edge.admission.offer(
            str(vehicle.index), request.name, t, budget_s * 1000.0, self.service_s[request.name],
            (vehicle.index, request),
        )  # fmt: skip
        for refusal in refusals:
            self._refuse(edge, refusal, t)
        if admitted:
            self._serve(edge, t)

    def _refuse(self, edge: _Edge, refusal: Refusal[tuple[int, Request]], t: float) -> None:
        edge.refused[refusal.code] += 1
        v, request = refusal.item
        self._at(t + self.one_way, lambda at: self._refused(self.vehicles[v], request, refusal, at))

    def _serve(self, edge: _Edge, t: float) -> None:
        while True:
            job, expired = edge.admission.take(t)
            for refusal in expired:
                self._refuse(edge, refusal, t)
            if job is None:
                return
            self._at(t + job.service_s, functools.partial(self._finish, edge, job))

    def _finish(self, edge: _Edge, job: Job[tuple[int, Request]], t: float) -> None:
        if not edge.alive:
            return
        edge.admission.done(job, t)
        started = job.started if job.started is not None else t
        v, request = job.item
        server_ms, queue_ms = 1000 * (t - job.received), 1000 * (started - job.received)
        backlog_ms = 1000 * edge.admission.backlog_s(t, job.vehicle)
        self._at(
            t + self.one_way,
            lambda at: self._replied(self.vehicles[v], request, server_ms, queue_ms, backlog_ms, at),
        )
        self._serve(edge, t)

    def _kill(self, e: int, t: float) -> None:
        edge = self.edges[e]
        if not edge.alive:
            return
        edge.alive = False
        edge.admission.queue.drain()
        self._at(t + self.spec.liveliness_delay_s, lambda at: self._lost(e))

    # --- the vehicles' side of the link ---------------------------------------------------------------

    def _replied(
        self,
        vehicle: _Vehicle,
        request: Request,
        server_ms: float,
        queue_ms: float,
        backlog_ms: float,
        t: float,
    ) -> None:
        reply = LinkReply(
            vehicle.trace.reply_bits[request.name], outputs={}, server_ms=server_ms, queue_ms=queue_ms,
            backlog_ms=backlog_ms,
        )  # fmt: skip
        self._answer(vehicle, request, reply, t)

    def _refused(self, vehicle: _Vehicle, request: Request, refusal: Refusal[Any], t: float) -> None:
        reply = LinkReply(
            ERROR_REPLY_BITS, code=refusal.code, detail=refusal.detail, backlog_s=refusal.backlog_s,
            service_s=refusal.service_s,
        )  # fmt: skip
        self._answer(vehicle, request, reply, t)

    def _answer(self, vehicle: _Vehicle, request: Request, reply: LinkReply | None, t: float) -> None:
        """The edge's one answer (None: the query's timeout) reaches the vehicle, if its query is open."""
        if request.seq not in vehicle.open_queries:
            return  # the query timed out: the reply reaches nobody
        vehicle.open_queries.discard(request.seq)
        deliver(vehicle.policy, request, t, reply)
        vehicle.policy.on_done(request)

    def _lost(self, e: int) -> None:
        for vehicle in self.vehicles:
            vehicle.policy.edge_lost(str(e))

    def _poll(self, vehicle: _Vehicle, t: float) -> None:
        if t < vehicle.next_poll or self.responder is not None:  # (a scripted edge has no health key)
            return
        vehicle.next_poll = t + self.config.offload.health_period_ms / 1000.0
        book = vehicle.policy.book
        for edge in self.edges:
            if edge.alive and str(edge.index) in book.alive():
                book.observe_load(str(edge.index), edge.admission.backlog_s(t, str(vehicle.index)), t)
                for model, service in self.service_s.items():
                    book.observe_service(str(edge.index), model, service)

    def _start_offload(self, vehicle: _Vehicle, name: str, window: int, deadline: float, t: float) -> None:
        request = vehicle.policy.start(name, window, deadline, t)
        if request.state is not RequestState.QUEUED:
            return
        rate = vehicle.channel.draw_rate_bps()
        bits = vehicle.trace.request_bits[name]
        hold = transmit_time_s(bits, rate)
        raw = vehicle.trace.raw_bits.get(name, bits)
        if vehicle.policy.transmit(request, wire_bits=bits, raw_bits=raw, rate_bps=rate, hold_s=hold, now=t):
            self._at(t + hold, lambda at: self._send(vehicle, request, at))

    def _send(self, vehicle: _Vehicle, request: Request, t: float) -> None:
        left = vehicle.policy.send(request, t)
        if left is None:
            return
        timeout = t + left + self.config.offload.late_grace_ms / 1000.0
        if self.responder is not None:  # a scripted edge (tests): its answers, as the virtual edge plays them
            play_answers(
                vehicle.policy, request, self.responder(request), sent_at=t, timeout_at=timeout,
                vehicle=self.config.vehicle, expect=None, at=self._at,
            )  # fmt: skip
            return
        vehicle.open_queries.add(request.seq)
        self._at(t + self.one_way, lambda at: self._arrive(at, vehicle, request, left))
        self._at(timeout, lambda at: self._answer(vehicle, request, None, at))

    def _step_vehicle(self, vehicle: _Vehicle, tick: int, t: float) -> None:
        self._poll(vehicle, t)
        delta = vehicle.delta_max_at(tick)
        policy = vehicle.policy
        plan = vehicle.scheduler.step(
            lambda: delta,
            offload_eta_ticks=lambda name: policy.eta_ticks(name, t),
            offload_ready=policy.ready(),
        )
        if plan.new_window:
            due = {n: last for n, last in plan.last_ticks.items() if last is not None}
            vehicle.window.open(due, window_deadline(t, delta, plan.delta_max, self.tau))
        for name, decision in plan.decisions.items():
            vehicle.ledger.record(name, decision)
            if decision in _CONCLUDING and vehicle.window.conclude(name):
                vehicle.opportunities += 1  # a due model's first concluding decision, as the loop counts
            if decision is Decision.OFFLOAD_START:
                last = plan.last_ticks[name]
                assert last is not None
                self._start_offload(vehicle, name, plan.window, t + (last - plan.window_tick) * self.tau, t)
            elif decision is Decision.ACCEPT_OFFLOAD:
                policy.accept(name)
                vehicle.accepted += 1
                vehicle.window.deliver(name, t)
            elif decision in (Decision.FALLBACK, Decision.COMPUTE):
                if decision is Decision.FALLBACK:
                    policy.fallback(name, t, lambda _request: True)
                vehicle.window.deliver(name, t + self.service_s[name])  # the local run ends then
        book_charges(vehicle.ledger, policy.take_charges())
        if self.decisions is not None:
            self.decisions[vehicle.index].append({n: d.value for n, d in plan.decisions.items()})
        # the same drive, gating
        gplan = vehicle.gating_scheduler.step(lambda: delta)
        for name, decision in gplan.decisions.items():
            vehicle.gating_ledger.record(name, decision)

    # --- run ----------------------------------------------------------------------------------------

    def run(self) -> FleetResult:
        ticks = max(1, round(self.spec.duration_s / self.tau))
        for tick in range(ticks):
            t = tick * self.tau
            self._run_events(t)
            for vehicle in self.vehicles:
                self._step_vehicle(vehicle, tick, t)
        # The last window may be cut by the end of the run: only its due outputs already past count.
        return self._result()

    def _result(self) -> FleetResult:
        vs = self.vehicles
        opportunities = sum(v.opportunities for v in vs)
        accepted = sum(v.accepted for v in vs)
        baseline = sum(v.ledger.baseline_j for v in vs)
        seo = sum(v.ledger.seo_j for v in vs)
        g_baseline = sum(v.gating_ledger.baseline_j for v in vs)
        g_seo = sum(v.gating_ledger.seo_j for v in vs)
        horizon = self.spec.duration_s
        utilisation = [min(1.0, e.admission.queue.stats.busy_s / horizon) for e in self.edges]
        refusals = Counter[str]()
        for e in self.edges:
            refusals.update(e.refused)
        sent = sum(v.policy.stats.sent for v in vs)
        mean_util = sum(utilisation) / len(utilisation)
        saturated = mean_util >= 0.8 or refusals["would_miss"] + refusals["expired"] > 0.01 * max(1, sent)
        return FleetResult(
            vehicles=len(vs),
            edges=len(self.edges),
            acceptance=accepted / opportunities if opportunities else 0.0,
            gain=1.0 - seo / baseline if baseline > 0 else 0.0,
            gain_gating=1.0 - g_seo / g_baseline if g_baseline > 0 else 0.0,
            late_outputs=sum(v.window.late for v in vs),
            fairness=jain_index(v.accepted for v in vs),
            utilisation=mean_util,
            sent=sent,
            accepted=accepted,
            opportunities=opportunities,
            would_miss=refusals["would_miss"],
            expired=refusals["expired"],
            overloaded=refusals["overloaded"],
            saturated=saturated,
            per_vehicle=[
                {
                    "vehicle": v.index,
                    "drive_seed": v.trace.seed,
                    "acceptance": v.accepted / v.opportunities if v.opportunities else 0.0,
                    "gain": v.ledger.gain,
                    "gain_gating": v.gating_ledger.gain,
                    "late_outputs": v.window.late,
                    "fallbacks": {str(k): n for k, n in v.policy.stats.fallbacks.items()},
                    "edges_used": sorted(int(e) for e in v.policy.book.used),
                }
                for v in vs
            ],
            per_edge=[
                {
                    "edge": e.index,
                    "served": e.admission.queue.stats.served,
                    "utilisation": u,
                    "would_miss": e.refused["would_miss"],
                    "expired": e.refused["expired"],
                    "overloaded": e.refused["overloaded"],
                }
                for e, u in zip(self.edges, utilisation, strict=True)
            ],
        )
