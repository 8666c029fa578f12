"""The edge's EDF queue and the vehicle's edge book, as pure policies on an injected clock."""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from seod.offload.edf import EdfLimits, EdfQueue, Job
from seod.offload.edges import EdgeBook, jain_index

SERVICE = 0.010


def job(
    vehicle: str, deadline: float, received: float = 0.0, service: float = SERVICE, model: str = "camera"
) -> Job[None]:
    return Job(vehicle, model, received, deadline, service, None)


def serve_all(q: EdfQueue[None], now: float = 0.0) -> tuple[list[tuple[float, Job[None]]], list[Job[None]]]:
    """Run the queue to empty with exact service times: (start, job) in service order, and the expired."""
    served: list[tuple[float, Job[None]]] = []
    expired: list[Job[None]] = []
    in_service: list[tuple[float, Job[None]]] = []
    while len(q) or in_service:
        while True:
            taken, dropped = q.take(now)
            expired += dropped
            if taken is None:
                break
            served.append((now, taken))
            in_service.append((now + taken.service_s, taken))
        if not in_service:
            break
        in_service.sort(key=lambda x: x[0])
        now, finished = in_service.pop(0)
        q.done(finished, now)
    return served, expired


def test_one_vehicle_is_served_earliest_deadline_first() -> None:
    q: EdfQueue[None] = EdfQueue(1)
    for d in (0.5, 0.1, 0.3, 0.2, 0.4):
        assert q.offer(job("a", d), 0.0).admitted
    served, expired = serve_all(q)
    assert [j.deadline for _, j in served] == [0.1, 0.2, 0.3, 0.4, 0.5] and not expired


def test_a_job_the_queue_cannot_serve_in_time_is_refused_at_once_with_the_backlog() -> None:
    q: EdfQueue[None] = EdfQueue(1)
    for _ in range(3):
        assert q.offer(job("a", 0.030), 0.0).admitted  # the third just fits: it finishes at 30 ms
    q.take(0.0)  # one in service until 10 ms, two queued: 30 ms of work ahead
    assert q.backlog_s(0.0) == pytest.approx(0.030)
    refused = q.offer(job("a", 0.035), 0.0)  # 30 ms wait + 10 ms service > 35 ms
    assert refused.verdict == "would_miss" and refused.backlog_s == pytest.approx(0.030)
    assert not refused.displaced and len(q) == 2  # nothing moved
    assert q.offer(job("a", 0.045), 0.0).admitted
    # An earlier deadline goes ahead of the queued ones: it only waits for the job in service.
    # (Admitting it may push a queued job past its deadline: that one is dropped at take, never served late.)
    early = q.offer(job("a", 0.021), 0.0)
    assert early.admitted and early.start_s == pytest.approx(0.010)
    assert q.stats.would_miss == 1


def test_a_vehicle_served_less_takes_the_place_of_one_served_more() -> None:
    q: EdfQueue[None] = EdfQueue(1)
    for _ in range(3):
        assert q.offer(job("a", 0.030), 0.0).admitted
    q.take(0.0)  # a has been served once; two of its jobs queued until 30 ms
    newcomer = q.offer(job("b", 0.035), 0.0)  # would miss behind a's jobs: one of them makes room
    assert newcomer.admitted and [j.vehicle for j in newcomer.displaced] == ["a"]
    assert sorted(j.vehicle for j in q.queued()) == ["a", "b"] and q.stats.displaced == 1
    assert [j.vehicle for j in q.offer(job("c", 0.036), 0.0).displaced] == ["a"]
    # a vehicle never displaces another served as little as itself: b and c stay, d is refused
    refused = q.offer(job("d", 0.037), 0.0)
    assert refused.verdict == "would_miss" and sorted(j.vehicle for j in q.queued()) == ["b", "c"]


def test_capacity_and_per_vehicle_quota() -> None:
    q: EdfQueue[None] = EdfQueue(1, EdfLimits(capacity=4, vehicle_quota=2))
    assert [q.offer(job("a", 10.0), 0.0).verdict for _ in range(3)] == ["admitted", "admitted", "quota"]
    assert [q.offer(job(v, 10.0), 0.0).verdict for v in ("b", "c", "d")] == [
        "admitted",
        "admitted",
        "overloaded",
    ]


def test_a_job_whose_deadline_passed_in_the_queue_is_dropped_not_served() -> None:
    q: EdfQueue[None] = EdfQueue(1)
    assert q.offer(job("a", 1.0), 0.0).admitted
    assert q.offer(job("b", 0.025), 0.0).admitted  # fits: waits at most 10 ms behind a
    first, _ = q.take(0.0)
    assert first is not None and first.vehicle == "b"  # EDF
    assert q.offer(job("c", 0.030), 0.0).admitted  # fits behind b
    q.done(first, 0.025)  # b overran its estimate: c can no longer make 30 ms
    taken, expired = q.take(0.025)
    assert [j.vehicle for j in expired] == ["c"] and taken is not None and taken.vehicle == "a"
    assert q.stats.expired == 1


@settings(max_examples=200, deadline=None)
@given(
    jobs=st.lists(
        st.tuples(
            st.sampled_from(["a", "b", "c", "d"]),
            st.floats(0.0, 0.2),  # arrival
            st.floats(0.001, 0.3),  # budget
            st.floats(0.001, 0.03),  # service
        ),
        max_size=40,
    ),
    servers=st.integers(1, 3),
)
# found by hypothesis: b displaces a's queued job, which is answered (refused) at once
@example(jobs=[("a", 0.0, 0.25, 0.01171875), ("a", 0.0, 0.015625, 0.00390625), ("b", 0.0, 0.015625, 0.00390625)], servers=1)
def test_property_no_job_is_ever_served_past_its_deadline(
    jobs: list[tuple[str, float, float, float]], servers: int
) -> None:
    """Whatever arrives when, a served job finishes by its deadline; every job is answered exactly once."""
    q: EdfQueue[None] = EdfQueue(servers, EdfLimits(capacity=16, vehicle_quota=6))
    events = sorted((t, i) for i, (_, t, _, _) in enumerate(jobs))
    in_service: list[tuple[float, Job[None]]] = []
    answered = 0
    finished_late = 0

    def run_until(t: float) -> None:
        nonlocal answered, finished_late
        now = 0.0
        while True:
            # start whatever can start, then finish the next job due before t
            while True:
                taken, dropped = q.take(now)
                answered += len(dropped)
                if taken is None:
                    break
                end = now + taken.service_s
                finished_late += end > taken.deadline + 1e-12
                in_service.append((end, taken))
            in_service.sort(key=lambda x: x[0])
            if not in_service or in_service[0][0] > t:
                return
            now, done = in_service.pop(0)
            q.done(done, now)
            answered += 1

    clock = 0.0
    for t, i in events:
        vehicle, _, budget, service = jobs[i]
        clock = t
        run_until(clock)
        verdict = q.offer(job(vehicle, t + budget, t, service), clock)
        answered += (not verdict.admitted) + len(verdict.displaced)  # the server refuses displaced jobs at once
    run_until(math.inf)
    assert finished_late == 0
    assert answered == len(jobs)


def test_a_flooding_vehicle_cannot_starve_the_others() -> None:
    """One vehicle keeps the queue full, three others keep one request each queued: each of the three
    gets at least half its fair share of the services."""
    q: EdfQueue[None] = EdfQueue(1, EdfLimits(capacity=64, vehicle_quota=8))
    now = 0.0
    for _ in range(600):
        # the flood: tight deadlines, always at its quota
        while q.offer(job("flood", now + 0.05, now), now).admitted:
            pass
        for v in ("v1", "v2", "v3"):
            if not any(j.vehicle == v for j in q.queued()):
                q.offer(job(v, now + 0.5, now), now)
        taken, _ = q.take(now)
        assert taken is not None
        now += SERVICE
        q.done(taken, now)
    served = q.stats.served_by_vehicle
    fair = sum(served.values()) / 4
    for v in ("v1", "v2", "v3"):
        assert served[v] >= fair / 2, dict(served)


def test_even_load_is_plain_edf() -> None:
    q: EdfQueue[None] = EdfQueue(1)
    for i, v in enumerate(["a", "b", "c", "d"] * 3):
        assert q.offer(job(v, 1.0 + i * 0.01), 0.0).admitted
    served, _ = serve_all(q)
    assert [j.deadline for _, j in served] == sorted(j.deadline for _, j in served)


# --- the vehicle's edge book ---------------------------------------------------------------------------


def book(**kw: object) -> EdgeBook:
    b = EdgeBook(prior_rate_bps=20e6, static=False, **kw)  # type: ignore[arg-type]
    b.add("e1")
    b.add("e2")
    return b


def test_the_edge_expected_to_answer_soonest_is_chosen() -> None:
    b = book()
    for _ in range(3):
        b.observe_reply(
            "e1",
            "camera",
            bits=1e5,
            round_trip_s=0.012,
            server_s=0.010,
            queue_s=0.0,
            backlog_s=0.0,
            now=0.0,
            accepted=True,
        )
        b.observe_reply(
            "e2",
            "camera",
            bits=1e5,
            round_trip_s=0.006,
            server_s=0.004,
            queue_s=0.0,
            backlog_s=0.0,
            now=0.0,
            accepted=True,
        )
    choice = b.choose("camera", 1e5, 0.0)
    assert choice is not None and choice.edge == "e2"
    assert choice.eta_s == pytest.approx(1e5 / 20e6 + 0.004 + 0.002)
    b.observe_load("e2", 0.050, 0.0)  # e2 advertises a 50 ms backlog: e1 is sooner now …
    assert b.choose("camera", 1e5, 0.0).edge == "e1"  # type: ignore[union-attr]
    assert b.choose("camera", 1e5, 0.049).edge == "e2"  # type: ignore[union-attr]  # … until it drained


def test_a_full_edge_is_skipped_until_its_backlog_drains_and_every_edge_full_means_gate() -> None:
    b = book(min_full_s=0.02)
    b.observe_full("e1", 0.100, 0.0)
    assert b.choose("camera", 1e5, 0.0).edge == "e2"  # type: ignore[union-attr]
    b.observe_full("e2", None, 0.0)  # no backlog given: held for the minimum
    assert b.choose("camera", 1e5, 0.01) is None and b.skipped.full == 1
    assert b.choose("camera", 1e5, 0.03).edge == "e2"  # type: ignore[union-attr]
    assert b.choose("camera", 1e5, 0.101).edge == "e1"  # type: ignore[union-attr]


def test_a_vanished_edge_is_never_chosen_and_comes_back_clean() -> None:
    b = book()
    assert b.remove("e1") and not b.remove("e1")
    assert b.alive() == ["e2"] and b.choose("camera", 1e5, 0.0).edge == "e2"  # type: ignore[union-attr]
    b.remove("e2")
    assert b.choose("camera", 1e5, 0.0) is None and b.skipped.no_edge == 1
    b.add("e1")
    assert b.choose("camera", 1e5, 0.0).edge == "e1"  # type: ignore[union-attr]


def test_a_static_book_has_one_anonymous_edge_that_is_always_there() -> None:
    b = EdgeBook(prior_rate_bps=20e6)
    choice = b.choose("camera", 1e5, 0.0)
    assert choice is not None and choice.edge is None
    b.observe_failure(None, "camera", 0.0, retry_after_s=1.0)
    assert b.choose("camera", 1e5, 0.5) is None and b.skipped.backoff == 1
    assert b.choose("lidar", 1e5, 0.5) is not None  # the back-off is per model


def test_jain_index() -> None:
    assert jain_index([1, 1, 1, 1]) == pytest.approx(1.0)
    assert jain_index([1, 0, 0, 0]) == pytest.approx(0.25)
    assert jain_index([0, 0]) == 1.0 and math.isnan(jain_index([]))
