"""The edge's admission, sans-I/O: a request's budget → EDF queue → served, or refused with a reason.

One module for the real edge (seod.offload.server, under its lock, Zenoh queries as items) and the
virtual fleet (modelled requests as items, on a virtual clock): the deadline a budget gives, the
per-vehicle quota, `would_miss` at once, displacement by a vehicle served less, expiry in the queue —
and what each refusal says (its code, a detail, the edge's backlog and service time, so the vehicle's
δ̂ learns how full the edge is). The queue itself is seod.offload.edf.EdfQueue.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, Literal, TypeVar

from seod.offload import codec
from seod.offload.edf import EdfLimits, EdfQueue, Job

T = TypeVar("T")

RefusalCode = Literal["would_miss", "overloaded", "expired"]


@dataclass(frozen=True)
class ServerLimits:
    max_bytes: int = codec.DEFAULT_MAX_BYTES  # largest payload accepted
    queue_size: int = 64  # queued requests, all vehicles and models; beyond it, "overloaded"
    vehicle_quota: int = 8  # queued requests per vehicle; beyond it, "quota"
    default_budget_ms: float = 1000.0  # a request without a budget (an older client)
    reply_margin_ms: float = 1.0  # a reply must leave this long before the request's deadline


@dataclass(frozen=True)
class Refusal(Generic[T]):
    """A request the edge answers at once with an error, without serving it."""

    item: T
    model: str
    code: RefusalCode
    detail: str
    backlog_s: float
    service_s: float


class EdgeAdmission(Generic[T]):
    """An EDF queue over `workers` servers with the edge's admission rules."""

    def __init__(self, workers: int, limits: ServerLimits = ServerLimits()) -> None:
        self.limits = limits
        self.queue: EdfQueue[T] = EdfQueue(
            workers,
            EdfLimits(
                capacity=limits.queue_size,
                vehicle_quota=limits.vehicle_quota,
                reply_margin_s=limits.reply_margin_ms / 1000.0,
            ),
        )

    def offer(
        self, vehicle: str, model: str, received: float, budget_ms: float | None, service_s: float, item: T
    ) -> tuple[bool, list[Refusal[T]]]:
        """Admit a request received at `received` with `budget_ms` left to its vehicle's fallback tick.
        (admitted, refusals): the refusals are this request's (if not admitted) and those of queued
        requests it displaced — answer them now."""
        budget_s = (budget_ms if budget_ms is not None else self.limits.default_budget_ms) / 1000.0
        job = Job(
            vehicle, model, received, received + budget_s - self.queue.limits.reply_margin_s, service_s, item
        )
        admission = self.queue.offer(job, received)
        refusals = [
            Refusal(
                old.item,
                old.model,
                "would_miss",
                "displaced by a vehicle served less (fair share)",
                admission.backlog_s,
                old.service_s,
            )
            for old in admission.displaced
        ]
        if admission.admitted:
            return True, refusals
        verdict = admission.verdict
        code: RefusalCode = "overloaded" if verdict in ("quota", "overloaded") else "would_miss"
        if verdict == "would_miss":
            detail = (
                f"the queue needs {1000 * (admission.start_s + service_s):.1f} ms, "
                f"the budget is {1000 * budget_s:.1f} ms"
            )
        elif verdict == "quota":
            detail = f"vehicle {vehicle} already has {self.limits.vehicle_quota} requests queued"
        else:
            detail = f"more than {self.limits.queue_size} queued"
        refusals.append(Refusal(item, model, code, detail, admission.backlog_s, service_s))
        return False, refusals

    def take(self, now: float) -> tuple[Job[T] | None, list[Refusal[T]]]:
        """The next job to serve (None: nothing), and the queued ones whose deadline passed."""
        job, expired = self.queue.take(now)
        refusals = [
            Refusal(
                old.item,
                old.model,
                "expired",
                "its deadline passed while it was queued",
                self.queue.backlog_s(now, old.vehicle),
                old.service_s,
            )
            for old in expired
        ]
        return job, refusals

    def done(self, job: Job[T], now: float) -> None:
        self.queue.done(job, now)

    def backlog_s(self, now: float, vehicle: str | None = None) -> float:
        return self.queue.backlog_s(now, vehicle)
