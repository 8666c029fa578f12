"""Many vehicles and several edges in virtual time: how many vehicles an edge carries (SEO.md §7).

The real fleet (seo-fleet) runs a few vehicles on this machine; this model runs hundreds, on one
virtual clock, with the same policies as the real processes:

- each vehicle runs the real `Scheduler` (Algorithm 1) and `EnergyLedger`, and a client that decides
  like `OffloadClient`: the same `EdgeBook` (δ̂ per edge, the soonest edge, gate while every edge is
  full, health polls every `health_period_ms`), its own seeded Rayleigh uplink (T_tx = bits/φ held
  back before the request leaves, E_tx charged for the bits actually sent), the request's budget =
  time left to the fallback tick after the transmission;
- each edge is the real `EdfQueue` (EDF across vehicles, would_miss at once, quota, fairness) over
  one server whose service time is the platform's T_N for the model;
- a network hop of `network_rtt_s / 2` each way.

Drives: trace-driven. A pool of drives, each exactly as a fleet vehicle drives it (the daemon over the
config's in-process simulator drivers, gating, real detectors, Ψ and the table T, on a virtual clock),
records Δmax at every tick; each vehicle replays one of them from its own random start, looping. Offloading and gating see the *same* Δmax sequence (`gain_gating`: the
same vehicles' drives with gating), so the comparison is paired. The small effect of an output's
age on the controller is not modelled: the drive does not depend on where its outputs came from.

Outputs per (vehicles, edges): acceptance (accepted offloads / offload opportunities — one per
model and window where the model is not done at once), gain and gain_gating (fleet-wide
1 − ΣE_SEO/ΣE_baseline), late_outputs (a window's output delivered after its deadline, or not at
all), fairness (Jain's index over the vehicles' acceptance), the edges' utilisation and refusals.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import math
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from seod import resources
from seod.clock import VirtualClock
from seod.config import Config, load_config
from seod.energy import EnergyLedger
from seod.offload import codec
from seod.offload.channel import EmulatedChannel, transmit_time_s
from seod.offload.edf import EdfLimits, EdfQueue, Job
from seod.offload.edges import FULL_CODES, EdgeBook, jain_index
from seod.scheduler import Decision, Scheduler

ERROR_REPLY_BITS = 8 * 200  # a JSON error body and its header
#: The fleet's vehicles drive the in-process simulator (as seo-fleet's daemons do).
FLEET_CONFIG = resources.shipped_config("inprocess.yaml")


# --- drives -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DriveTrace:
    """Δmax (seconds) at every tick of one closed-loop drive, and the bits of one exchange per model."""

    seed: int
    tau_s: float
    delta_max_s: tuple[float, ...]
    request_bits: Mapping[str, int]
    reply_bits: Mapping[str, int]


def offload_config(config: Config) -> Config:
    """Every optimizable pipeline offloads (the fleet's question); the rest of `config` as is."""
    pipelines = [
        dataclasses.replace(p, optimization="offload") if p.subset == "optimizable" else p
        for p in config.pipelines
    ]
    return config.replace(pipelines=pipelines)


def record_drive(config: Config, seed: int, max_s: float = 30.0) -> DriveTrace:
    """One drive exactly as a fleet vehicle drives it — the daemon (`Seod`) over the config's in-process
    simulator drivers with their seed, gating — on a virtual clock, with Δmax probed every tick."""
    from seod_sim.drivers import WORLD_KEY

    from seod.daemon import Seod
    from seod.runtime import build_drivers, build_loop

    def variant(p: Any) -> Any:
        if p.subset == "optimizable":
            p = dataclasses.replace(p, optimization="gating")
        if p.driver.startswith("sim_"):
            p = dataclasses.replace(p, driver_options={**p.driver_options, "seed": seed})
        return p

    not_sim = [p.name for p in config.pipelines if not p.driver.startswith("sim_")]
    if not_sim:
        raise ValueError(
            f"{config.source}: a fleet's drives need the in-process simulator drivers (sim_*), "
            f"not {', '.join(not_sim)}'s; e.g. {FLEET_CONFIG}"
        )
    gating = config.replace(pipelines=[variant(p) for p in config.pipelines])
    tau = gating.runtime.tau_s
    clock = VirtualClock()
    loop = build_loop(gating, clock)
    drivers = build_drivers(gating, clock)
    if drivers.context is None or WORLD_KEY not in drivers.context.shared:
        raise ValueError(f"{config.source}: the fleet's drives need the in-process simulator drivers (sim_*)")
    world = drivers.context.shared[WORLD_KEY]
    daemon = Seod.from_drivers(loop, drivers, clock)
    names = [p.name for p in gating.optimizable]
    trace: list[float] = []
    bits: dict[str, int] = {}
    reply_bits: dict[str, int] = {}
    try:
        while len(trace) * tau < max_s:
            daemon.step()
            trace.append(loop.delta_max_now())
            if not bits and len(trace) * tau >= 1.0:  # one exchange per model, from a frame 1 s into the drive
                for name in names:
                    detector = loop.detectors[name]
                    feeds = detector.prepare(world.sim.render(name))
                    request = codec.encode(
                        "request", feeds, vehicle=config.vehicle, model=name, window=0, seq=0,
                        encoding=config.offload.encoding, level=config.offload.zlib_level, budget_ms=100.0,
                    )  # fmt: skip
                    reply = codec.encode(
                        "reply", detector.infer(feeds), vehicle=config.vehicle, model=name, window=0, seq=0,
                        server_ms=16.0, queue_ms=0.0, backlog_ms=0.0,
                    )  # fmt: skip
                    bits[name] = request.wire_bits
                    reply_bits[name] = reply.wire_bits
            stats = daemon.stats
            if stats.finished or stats.collisions or stats.off_road:
                break
            clock.advance(tau)
    finally:
        daemon.close()
    if not bits:
        raise ValueError(f"drive {seed} ended before 1 s: no frame to size the requests with")
    return DriveTrace(seed, tau, tuple(trace), bits, reply_bits)


def record_drives(config: Config, seeds: Iterable[int]) -> list[DriveTrace]:
    return [record_drive(config, s) for s in seeds]


# --- the virtual fleet --------------------------------------------------------------------------------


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
class _Request:
    vehicle: int
    model: str
    window: int
    edge: int
    deadline: float  # vehicle clock: start of tick last_i
    sent_at: float
    rate_bps: float
    state: str = "sent"  # sent → accepted | failed
    problem: str | None = None
    concluded: bool = False


@dataclass
class _Vehicle:
    index: int
    trace: DriveTrace
    offset: int
    scheduler: Scheduler
    ledger: EnergyLedger
    gating_scheduler: Scheduler
    gating_ledger: EnergyLedger
    book: EdgeBook
    channel: EmulatedChannel
    next_poll: float
    bits_hint: dict[str, float]
    current: dict[str, _Request | None] = field(default_factory=dict)
    chosen: dict[str, int | None] = field(default_factory=dict)
    opportunities: int = 0
    accepted: int = 0
    sent: int = 0
    late_outputs: int = 0
    fallbacks: Counter[str] = field(default_factory=Counter)
    window_start_s: float = 0.0
    window_due: dict[str, int] = field(default_factory=dict)  # model → tick n of its output due
    window_delivered: set[str] = field(default_factory=set)
    delta_max: int = 0
    edges_used: set[int] = field(default_factory=set)

    def delta_max_at(self, tick: int) -> float:
        values = self.trace.delta_max_s
        return values[(self.offset + tick) % len(values)]


@dataclass
class _Edge:
    index: int
    queue: EdfQueue[_Request]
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

    def __init__(self, config: Config, traces: Sequence[DriveTrace], spec: FleetSpec) -> None:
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
        self.edges = [_Edge(i, EdfQueue(1, EdfLimits(reply_margin_s=0.001))) for i in range(spec.edges)]
        self.vehicles: list[_Vehicle] = []
        gating = config.replace(
            pipelines=[
                dataclasses.replace(p, optimization="gating") if p.subset == "optimizable" else p
                for p in config.pipelines
            ]
        )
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
            self.vehicles.append(
                _Vehicle(
                    index=v,
                    trace=trace,
                    offset=0 if spec.aligned else int(rng.integers(len(trace.delta_max_s))),
                    scheduler=Scheduler.from_config(config),
                    ledger=EnergyLedger.from_config(config),
                    gating_scheduler=Scheduler.from_config(gating),
                    gating_ledger=EnergyLedger.from_config(gating),
                    book=book,
                    channel=channel,
                    next_poll=float(rng.uniform(0, cfg.health_period_ms / 1000.0)),
                    bits_hint={n: float(trace.request_bits[n]) for n in names},
                    current=dict.fromkeys(names),
                    chosen=dict.fromkeys(names),
                )
            )
        self._events: list[tuple[float, int, str, Any]] = []
        self._seq = itertools.count()
        self._kills = sorted((t, e) for e, t in spec.kill_edges)

    # --- events -------------------------------------------------------------------------------------

    def _at(self, t: float, kind: str, data: Any) -> None:
        heapq.heappush(self._events, (t, next(self._seq), kind, data))

    def _run_events(self, until: float) -> None:
        while self._kills and self._kills[0][0] <= until:
            t, e = self._kills.pop(0)
            self._kill(e, t)
        while self._events and self._events[0][0] <= until + 1e-12:
            t, _, kind, data = heapq.heappop(self._events)
            if kind == "arrive":
                self._arrive(t, *data)
            elif kind == "finish":
                self._finish(t, *data)
            elif kind == "reply":
                self._reply(t, *data)
            elif kind == "refused":
                self._refused(t, *data)
            elif kind == "lost":
                self._lost(t, data)

    def _arrive(self, t: float, request: _Request, budget_s: float) -> None:
        edge = self.edges[request.edge]
        if not edge.alive:
            return  # nobody there: the vehicle learns it from liveliness
        job = Job(
            str(request.vehicle),
            request.model,
            t,
            t + budget_s - edge.queue.limits.reply_margin_s,
            self.service_s[request.model],
            request,
        )
        admission = edge.queue.offer(job, t)
        for old in admission.displaced:
            edge.refused["would_miss"] += 1
            self._at(
                t + self.one_way, "refused", (old.item, "would_miss", admission.backlog_s, old.service_s)
            )
        if admission.admitted:
            self._start(edge, t)
            return
        code = "overloaded" if admission.verdict == "quota" else admission.verdict
        edge.refused[code] += 1
        self._at(t + self.one_way, "refused", (request, code, admission.backlog_s, job.service_s))

    def _start(self, edge: _Edge, t: float) -> None:
        while True:
            job, expired = edge.queue.take(t)
            for old in expired:
                edge.refused["expired"] += 1
                self._at(
                    t + self.one_way,
                    "refused",
                    (old.item, "expired", edge.queue.backlog_s(t, old.vehicle), old.service_s),
                )
            if job is None:
                return
            self._at(t + job.service_s, "finish", (edge.index, job))

    def _finish(self, t: float, e: int, job: Job[_Request]) -> None:
        edge = self.edges[e]
        if not edge.alive:
            return
        edge.queue.done(job, t)
        started = job.started if job.started is not None else t
        self._at(
            t + self.one_way,
            "reply",
            (job.item, t - job.received, started - job.received, edge.queue.backlog_s(t, job.vehicle)),
        )
        self._start(edge, t)

    def _reply(self, t: float, request: _Request, server_s: float, queue_s: float, backlog_s: float) -> None:
        vehicle = self.vehicles[request.vehicle]
        rx_bits = vehicle.trace.reply_bits[request.model]
        vehicle.ledger.record_offload(request.model, 0.0, request.rate_bps, rx_bits, request.rate_bps)
        in_time = request.state == "sent" and not request.concluded and t <= request.deadline
        vehicle.book.observe_reply(
            str(request.edge), request.model, bits=vehicle.bits_hint[request.model],
            round_trip_s=t - request.sent_at, server_s=server_s, queue_s=queue_s, backlog_s=backlog_s,
            now=t, accepted=in_time,
        )  # fmt: skip
        if in_time:
            request.state = "accepted"
            vehicle.edges_used.add(request.edge)
        elif request.state == "sent":
            request.problem = "late"

    def _refused(self, t: float, request: _Request, code: str, backlog_s: float, service_s: float) -> None:
        vehicle = self.vehicles[request.vehicle]
        vehicle.ledger.record_offload(
            request.model, 0.0, request.rate_bps, ERROR_REPLY_BITS, request.rate_bps
        )
        assert code in FULL_CODES
        vehicle.book.observe_full(str(request.edge), backlog_s, t, request.model, service_s)
        if request.state == "sent":
            request.state = "failed"
            request.problem = "edge_full"

    def _kill(self, e: int, t: float) -> None:
        edge = self.edges[e]
        if not edge.alive:
            return
        edge.alive = False
        edge.queue.drain()
        self._at(t + self.spec.liveliness_delay_s, "lost", e)

    def _lost(self, t: float, e: int) -> None:
        for vehicle in self.vehicles:
            vehicle.book.remove(str(e))
            for request in vehicle.current.values():
                if request is not None and request.edge == e and request.state == "sent":
                    request.state = "failed"
                    request.problem = "edge_lost"

    # --- vehicles -----------------------------------------------------------------------------------

    def _eta(self, vehicle: _Vehicle, t: float) -> Callable[[str], int | None]:
        margin = self.config.offload.margin_ms / 1000.0

        def eta(name: str) -> int | None:
            choice = vehicle.book.choose(name, vehicle.bits_hint[name], t)
            vehicle.chosen[name] = None if choice is None else int(choice.edge or 0)
            if choice is None:
                return None
            return max(1, math.ceil((choice.eta_s + margin) / self.tau - 1e-9))

        return eta

    def _poll(self, vehicle: _Vehicle, t: float) -> None:
        if t < vehicle.next_poll:
            return
        vehicle.next_poll = t + self.config.offload.health_period_ms / 1000.0
        for edge in self.edges:
            if edge.alive and str(edge.index) in vehicle.book.alive():
                vehicle.book.observe_load(str(edge.index), edge.queue.backlog_s(t, str(vehicle.index)), t)
                for model, service in self.service_s.items():
                    vehicle.book.observe_service(str(edge.index), model, service)

    def _start_offload(self, vehicle: _Vehicle, name: str, window: int, deadline: float, t: float) -> None:
        edge = vehicle.chosen.get(name)
        rate = vehicle.channel.draw_rate_bps()
        bits = vehicle.bits_hint[name]
        hold = transmit_time_s(bits, rate)
        vehicle.book.observe_rate(name, rate)
        vehicle.ledger.record_offload(name, bits, rate)  # the radio sends whatever happens next
        request = _Request(
            vehicle.index, name, window, edge if edge is not None else -1, deadline, t + hold, rate
        )
        vehicle.current[name] = request
        if edge is None:
            request.state, request.problem = "failed", "no_edge"
            return
        if t + hold >= deadline:
            request.state, request.problem = "failed", "channel_too_slow"
            return
        vehicle.sent += 1
        vehicle.book.observe_sent(str(edge))
        self._at(t + hold + self.one_way, "arrive", (request, deadline - (t + hold)))

    def _step_vehicle(self, vehicle: _Vehicle, tick: int, t: float) -> None:
        self._poll(vehicle, t)
        delta = vehicle.delta_max_at(tick)
        ready = frozenset(
            n
            for n, r in vehicle.current.items()
            if r is not None and r.state == "accepted" and not r.concluded
        )
        plan = vehicle.scheduler.step(
            lambda: delta, offload_eta_ticks=self._eta(vehicle, t), offload_ready=ready
        )
        if plan.new_window:
            self._close_window(vehicle)
            vehicle.window_start_s = t
            vehicle.delta_max = plan.delta_max
            vehicle.window_due = {n: last for n, last in plan.last_ticks.items() if last is not None}
            vehicle.window_delivered = set()
        for name, decision in plan.decisions.items():
            vehicle.ledger.record(name, decision)
            n = plan.window_tick
            if decision is not Decision.IDLE and vehicle.window_due.get(name) == n:
                vehicle.opportunities += 1  # counted at the due tick, as the loop does
            if decision is Decision.OFFLOAD_START:
                last = plan.last_ticks[name]
                assert last is not None
                self._start_offload(vehicle, name, plan.window, t + (last - n) * self.tau, t)
            elif decision is Decision.ACCEPT_OFFLOAD:
                request = vehicle.current[name]
                assert request is not None and request.state == "accepted"
                request.concluded = True
                vehicle.accepted += 1
                self._deliver(vehicle, name, t)
            elif decision is Decision.FALLBACK:
                request = vehicle.current[name]
                reason = "not_sent" if request is None else (request.problem or "timeout")
                if request is not None:
                    request.concluded = True
                    if reason not in ("edge_full", "edge_lost", "no_edge", "late"):
                        vehicle.book.observe_failure(
                            str(request.edge), name, t, self.config.offload.retry_after_ms / 1000.0
                        )
                vehicle.fallbacks[reason] += 1
                self._deliver(vehicle, name, t + self.service_s[name])
            elif (
                decision is Decision.COMPUTE
                and name in vehicle.window_due
                and plan.window_tick == vehicle.window_due[name]
            ):
                self._deliver(vehicle, name, t + self.service_s[name])
        # the same drive, gating
        gplan = vehicle.gating_scheduler.step(lambda: delta)
        for name, decision in gplan.decisions.items():
            vehicle.gating_ledger.record(name, decision)

    def _deliver(self, vehicle: _Vehicle, name: str, at: float) -> None:
        deadline = vehicle.window_start_s + vehicle.delta_max * self.tau
        if at > deadline + 1e-9:
            vehicle.late_outputs += 1
        vehicle.window_delivered.add(name)

    def _close_window(self, vehicle: _Vehicle) -> None:
        """A window ended: every model that owed an output and delivered none is late."""
        vehicle.late_outputs += len(set(vehicle.window_due) - vehicle.window_delivered)
        vehicle.window_due = {}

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
        utilisation = [min(1.0, e.queue.stats.busy_s / horizon) for e in self.edges]
        refusals = Counter[str]()
        for e in self.edges:
            refusals.update(e.refused)
        sent = sum(v.sent for v in vs)
        mean_util = sum(utilisation) / len(utilisation)
        saturated = mean_util >= 0.8 or refusals["would_miss"] + refusals["expired"] > 0.01 * max(1, sent)
        return FleetResult(
            vehicles=len(vs),
            edges=len(self.edges),
            acceptance=accepted / opportunities if opportunities else 0.0,
            gain=1.0 - seo / baseline if baseline > 0 else 0.0,
            gain_gating=1.0 - g_seo / g_baseline if g_baseline > 0 else 0.0,
            late_outputs=sum(v.late_outputs for v in vs),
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
                    "late_outputs": v.late_outputs,
                    "fallbacks": dict(v.fallbacks),
                    "edges_used": sorted(v.edges_used),
                }
                for v in vs
            ],
            per_edge=[
                {
                    "edge": e.index,
                    "served": e.queue.stats.served,
                    "utilisation": u,
                    "would_miss": e.refused["would_miss"],
                    "expired": e.refused["expired"],
                    "overloaded": e.refused["overloaded"],
                }
                for e, u in zip(self.edges, utilisation, strict=True)
            ],
        )


# --- sweeps -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepCell:
    vehicles: int
    edges: int
    duration_s: float
    seed: int
    config_path: str
    drives: int = 8


_TRACES: dict[tuple[str, int, int], list[DriveTrace]] = {}


def traces_for(config_path: str | Path, drives: int, seed: int) -> list[DriveTrace]:
    """The pool of drives (cached per process: each worker of a sweep records it once)."""
    key = (str(config_path), drives, seed)
    if key not in _TRACES:
        config = offload_config(load_config(config_path))
        _TRACES[key] = record_drives(config, range(seed, seed + drives))
    return _TRACES[key]


def run_cell(cell: SweepCell, traces: Sequence[DriveTrace] | None = None) -> FleetResult:
    """One (vehicles, edges) cell; a module-level function, so process and Dask workers can run it."""
    if traces is None:
        traces = traces_for(cell.config_path, cell.drives, cell.seed)
    config = load_config(cell.config_path)
    spec = FleetSpec(cell.vehicles, cell.edges, duration_s=cell.duration_s, seed=cell.seed)
    return VirtualFleet(config, traces, spec).run()


Mapper = Callable[[Callable[[SweepCell], FleetResult], list[SweepCell]], Iterable[FleetResult]]


def sweep(
    vehicles: Sequence[int],
    edges: Sequence[int],
    *,
    duration_s: float = 10.0,
    seed: int = 0,
    drives: int = 8,
    config_path: str | Path = FLEET_CONFIG,
    mapper: Mapper | None = None,
) -> list[FleetResult]:
    """One FleetResult per (vehicles, edges), vehicles-major. `mapper(fn, cells)` spreads the cells
    (serial when None; a process or Dask map for large sweeps); each worker records the drives once."""
    cells = [SweepCell(n, m, duration_s, seed, str(config_path), drives) for n in vehicles for m in edges]
    return list(mapper(run_cell, cells) if mapper is not None else map(run_cell, cells))
