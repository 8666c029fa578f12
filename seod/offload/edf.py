"""The edge's queue: earliest deadline first across vehicles, admission by deadline, per-vehicle fairness.

Pure and clock-free (the caller passes `now`), so the real `seo-edge` (seod.offload.server, under its
own lock) and the virtual fleet (seod_experiments.fleet_sim, on a virtual clock) run the same policy:

- **Admission** (`offer`): a request carries its budget; its deadline at the edge is `received +
  budget − reply margin`. The queue simulates its servers (list scheduling of the jobs that EDF would
  serve first) to predict when the new job would start; if `start + service > deadline` it is refused
  at once as `would_miss`, so no edge time goes to a reply nobody can use and the vehicle learns that
  the edge is full before it waits. A full queue answers `overloaded`; a vehicle already holding
  `vehicle_quota` queued jobs answers `quota` (a flood fills only its own share).
- **Fairness**: each vehicle's *share* is its count of services, decaying with time constant
  `fair_horizon_s`. At `take`, a vehicle whose share is above 1.25× the mean of the backlogged
  vehicles' (+1) goes after the others: under a flood every backlogged vehicle keeps most of its fair
  share; with even load the order is EDF. At `offer`, when the queue is full in time, a request from a
  vehicle served less takes the place of queued requests of vehicles served more (share ≥ its own + 1);
  those are handed back in `Admission.displaced` to be refused at once, still before their deadlines.
  Saturated, the edge thus serves its vehicles in turn instead of whoever happens to ask first.
- **Expiry**: a job whose deadline can no longer be met when a server frees up is handed back by
  `take` in `expired` instead of being served.
- **Load figure** (`backlog_s`): the wait a new request would see now — what the edge advertises on its
  health key and in its replies.

Service times are estimates per model (`service_s`), updated by the caller from measured runs.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Generic, Literal, TypeVar

T = TypeVar("T")

Verdict = Literal["admitted", "would_miss", "overloaded", "quota"]


@dataclass(frozen=True)
class EdfLimits:
    capacity: int = 64  # queued jobs, all vehicles
    vehicle_quota: int = 8  # queued jobs per vehicle
    fair_horizon_s: float = 10.0  # time constant of the decaying service counts (shares)
    reply_margin_s: float = 0.001  # the reply's trip back: it must leave this long before the deadline

    def __post_init__(self) -> None:
        if self.capacity < 1 or self.vehicle_quota < 1:
            raise ValueError("capacity and vehicle_quota must be >= 1")
        if not (self.fair_horizon_s > 0 and math.isfinite(self.fair_horizon_s)):
            raise ValueError("fair_horizon_s must be a positive number")
        if not (self.reply_margin_s >= 0 and math.isfinite(self.reply_margin_s)):
            raise ValueError("reply_margin_s must be a finite number >= 0")


@dataclass(order=False)
class Job(Generic[T]):
    vehicle: str
    model: str
    received: float
    deadline: float  # latest time the job may *finish* (its reply leaves) at the edge
    service_s: float  # estimated service time
    item: T
    seq: int = 0
    started: float | None = None

    @property
    def slack_s(self) -> float:
        return self.deadline - self.received


@dataclass
class Admission:
    verdict: Verdict
    backlog_s: float  # the wait a new request sees now (load figure)
    start_s: float = math.nan  # predicted wait before this job starts (admitted / would_miss)
    displaced: list[Any] = field(default_factory=list)  # queued jobs it replaced: refuse them now

    @property
    def admitted(self) -> bool:
        return self.verdict == "admitted"


@dataclass
class EdfStats:
    admitted: int = 0
    would_miss: int = 0
    overloaded: int = 0
    quota: int = 0
    expired: int = 0
    displaced: int = 0
    served: int = 0
    busy_s: float = 0.0  # server time spent serving
    served_by_vehicle: Counter[str] = field(default_factory=Counter)


class EdfQueue(Generic[T]):
    """EDF over `servers` identical servers; see the module docstring."""

    def __init__(self, servers: int, limits: EdfLimits = EdfLimits()) -> None:
        if servers < 1:
            raise ValueError("servers must be >= 1")
        self.servers = servers
        self.limits = limits
        self._heap: list[tuple[float, int, Job[T]]] = []  # (deadline, seq, job)
        self._seq = itertools.count()
        self._queued_by: Counter[str] = Counter()
        self._busy: dict[int, Job[T]] = {}  # seq → job in service
        self._share: dict[str, tuple[float, float]] = {}  # vehicle → (decayed services, as of time)
        self.stats = EdfStats()

    # --- state ----------------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._heap)

    @property
    def busy(self) -> int:
        return len(self._busy)

    def queued(self) -> Iterator[Job[T]]:
        return (job for _, _, job in self._heap)

    def _free_times(self, now: float) -> list[float]:
        """When each server is free (0 s from now if idle), as a heap of waits."""
        waits = [max(0.0, (j.started or now) + j.service_s - now) for j in self._busy.values()]
        waits += [0.0] * (self.servers - len(waits))
        heapq.heapify(waits)
        return waits

    def wait_s(self, now: float, deadline: float = math.inf, vehicle: str | None = None) -> float:
        """Predicted wait before a new job with `deadline` starts: the queued jobs EDF serves first
        (deadline ≤ `deadline`) are list-scheduled on the servers after the jobs in service. For
        `vehicle`, the queued jobs it would displace (of vehicles served more) do not count."""
        free = self._free_times(now)
        floor = self.share(vehicle, now) + 1.0 if vehicle is not None else math.inf
        for d, _, job in sorted(self._heap):
            if d > deadline:
                break
            if self.share(job.vehicle, now) >= floor:
                continue
            heapq.heappush(free, heapq.heappop(free) + job.service_s)
        return free[0]

    def backlog_s(self, now: float, vehicle: str | None = None) -> float:
        """The load figure: the wait a request with no deadline pressure would see now (from
        `vehicle`: given its fair share, see `wait_s`)."""
        return self.wait_s(now, vehicle=vehicle)

    # --- admission ------------------------------------------------------------------------------------

    def offer(self, job: Job[T], now: float) -> Admission:
        """Admit `job` or say why not (at once; nothing is queued when the verdict is not "admitted")."""
        if self._queued_by[job.vehicle] >= self.limits.vehicle_quota:
            self.stats.quota += 1
            return Admission("quota", self.backlog_s(now, job.vehicle))
        full = len(self._heap) >= self.limits.capacity
        wait = self.wait_s(now, job.deadline)
        displaced: list[Job[T]] = []
        if full or now + wait + job.service_s > job.deadline:
            room = self._make_room(job, now)
            if room is None:
                if full:
                    self.stats.overloaded += 1
                    return Admission("overloaded", self.backlog_s(now, job.vehicle))
                self.stats.would_miss += 1
                return Admission("would_miss", self.backlog_s(now, job.vehicle), wait)
            displaced = room
            wait = self.wait_s(now, job.deadline)
        job.seq = next(self._seq)
        heapq.heappush(self._heap, (job.deadline, job.seq, job))
        self._queued_by[job.vehicle] += 1
        self.stats.admitted += 1
        self.stats.displaced += len(displaced)
        return Admission("admitted", self.backlog_s(now), wait, displaced)

    def _make_room(self, job: Job[T], now: float) -> list[Job[T]] | None:
        """Queued jobs of vehicles served more than `job`'s whose removal lets `job` in (a free slot,
        its deadline met), most served first; None if there are none such (nothing is removed then)."""
        mine = self.share(job.vehicle, now)
        victims = sorted(
            (j for _, _, j in self._heap if self.share(j.vehicle, now) >= mine + 1.0),
            key=lambda j: (-self.share(j.vehicle, now), -j.deadline),
        )
        if not victims:
            return None
        kept = list(self._heap)
        removed: list[Job[T]] = []
        for victim in victims:
            removed.append(victim)
            gone = {j.seq for j in removed}
            self._heap = [entry for entry in kept if entry[1] not in gone]
            heapq.heapify(self._heap)
            fits = now + self.wait_s(now, job.deadline) + job.service_s <= job.deadline
            if fits and len(self._heap) < self.limits.capacity:
                for j in removed:
                    self._queued_by[j.vehicle] -= 1
                    if self._queued_by[j.vehicle] <= 0:
                        del self._queued_by[j.vehicle]
                return removed
        self._heap = kept  # no room even so: leave the queue as it was
        heapq.heapify(self._heap)
        return None

    def share(self, vehicle: str, now: float) -> float:
        """The vehicle's services, decayed with time constant `fair_horizon_s`."""
        value, at = self._share.get(vehicle, (0.0, now))
        return value * math.exp(-max(0.0, now - at) / self.limits.fair_horizon_s)

    # --- service --------------------------------------------------------------------------------------

    def _over_share(self, now: float) -> set[str]:
        backlogged = [v for v, n in self._queued_by.items() if n > 0]
        if len(backlogged) < 2:
            return set()
        shares = {v: self.share(v, now) for v in backlogged}
        limit = 1.25 * sum(shares.values()) / len(shares) + 1.0
        return {v for v, x in shares.items() if x > limit}

    def take(self, now: float) -> tuple[Job[T] | None, list[Job[T]]]:
        """The next job to serve (None: nothing servable or every server busy), and the jobs dropped
        because their deadline can no longer be met (answer them; they were never served)."""
        expired: list[Job[T]] = []
        if len(self._busy) >= self.servers:
            return None, expired
        while self._heap:
            over = self._over_share(now)
            chosen_index = 0
            if over:
                ordered = sorted(range(len(self._heap)), key=lambda i: self._heap[i][:2])
                chosen_index = next((i for i in ordered if self._heap[i][2].vehicle not in over), ordered[0])
            else:
                chosen_index = 0  # the heap's root: earliest deadline
            _, _, job = self._heap[chosen_index]
            self._remove(chosen_index)
            if now + job.service_s > job.deadline:
                self.stats.expired += 1
                expired.append(job)
                continue
            job.started = now
            self._busy[job.seq] = job
            self._served(job.vehicle, now)
            return job, expired
        return None, expired

    def done(self, job: Job[T], now: float) -> None:
        """`job` finished (whatever its outcome): its server is free."""
        if self._busy.pop(job.seq, None) is not None and job.started is not None:
            self.stats.busy_s += max(0.0, now - job.started)
            self.stats.served += 1

    def drain(self) -> list[Job[T]]:
        """Remove and return every queued job (the server is stopping: answer them)."""
        jobs = [job for _, _, job in sorted(self._heap)]
        self._heap.clear()
        self._queued_by.clear()
        return jobs

    def _remove(self, index: int) -> None:
        job = self._heap[index][2]
        last = self._heap.pop()
        if index < len(self._heap):
            self._heap[index] = last
            heapq.heapify(self._heap)  # small queues (≤ capacity): simplicity over a sift
        self._queued_by[job.vehicle] -= 1
        if self._queued_by[job.vehicle] <= 0:
            del self._queued_by[job.vehicle]

    def _served(self, vehicle: str, now: float) -> None:
        self._share[vehicle] = (self.share(vehicle, now) + 1.0, now)
        if len(self._share) > 4 * self.limits.capacity:  # forget vehicles whose share has decayed away
            self._share = {v: (x, t) for v, (x, t) in self._share.items() if self.share(v, now) > 0.01}
        self.stats.served_by_vehicle[vehicle] += 1
