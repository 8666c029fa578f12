"""Several real seo-edge processes and one vehicle: edge choice, liveliness failover, EDF and fairness
at the edge (SEO.md §7, "many vehicles, several edges"). Real processes, real Zenoh sessions, loopback."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from test_inference_models import detector_model, smooth_image
from test_offload_client import SIDES, check_invariant, drive, make_client

from seod.inference import OnnxRunner
from seod.offload import codec
from seod.offload.process import EdgeProcess, free_port
from seod.offload.server import offload_key
from seod.offload.session import VEHICLE_ZENOH, open_session

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def model_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("fleet_models")
    return {
        name: detector_model(d / f"{name}.onnx", side=side, seed=i)
        for i, (name, side) in enumerate(SIDES.items())
    }


@pytest.fixture(scope="module")
def runners(model_files: dict[str, Path]) -> dict[str, OnnxRunner]:
    return {name: OnnxRunner(path, name=name) for name, path in model_files.items()}


@pytest.fixture
def edges(model_files: dict[str, Path]) -> Iterator[Any]:
    started: list[EdgeProcess] = []

    def start(edge_id: str, *extra: str) -> EdgeProcess:
        process = EdgeProcess(model_files, edge_id=edge_id, extra_args=list(extra)).start()
        started.append(process)
        return process

    try:
        yield start
    finally:
        for process in started:
            process.stop()


def wait_alive(client: Any, expected: list[str], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while client.edges()["alive"] != expected:
        assert time.monotonic() < deadline, f"edges alive: {client.edges()['alive']}, expected {expected}"
        time.sleep(0.02)


def test_an_edge_killed_mid_run_is_dropped_at_once_and_the_other_takes_over(
    edges: Any, runners: dict[str, OnnxRunner]
) -> None:
    # Both edges hold each reply 120 ms (δmax·τ = 200 ms): a request is in flight most of the time, so
    # the kill catches some. Equal estimates: the tie goes to e1, the one killed.
    e1 = edges("e1", "--fault-delay-ms", "120")
    e2 = edges("e2", "--fault-delay-ms", "120")
    session = open_session(VEHICLE_ZENOH, connect=[e1.endpoint, e2.endpoint])
    seen: dict[str, Any] = {}
    try:
        with make_client(session, runners, discovery="liveliness", retry_after_ms=2000.0) as client:
            wait_alive(client, ["e1", "e2"])

            def between(k: int) -> None:
                if k == 45:
                    seen["before"] = client.counters()
                    seen["in_flight_before"] = client.in_flight()
                    seen["killed_at"] = time.monotonic()
                    e1.kill()  # SIGKILL: no goodbye; the router/peer sees the link close
                elif k == 50:  # 100 ms later: far less than any timeout, less than one held reply
                    seen["in_flight_after"] = client.in_flight()
                    seen["alive_after"] = client.edges()["alive"]
                    seen["after"] = client.counters()

            run = drive(client, runners, 150, between=between)
            counters = client.counters()
            used = client.edges()
    finally:
        session.close()
    check_invariant(run)  # every window delivered by its deadline, before and after the kill
    before, after = seen["before"], seen["after"]
    assert before["accepted"] > 0 and "e1" in used["used"]
    assert seen["alive_after"] == ["e2"] and after["edges_lost"] == 1
    # nothing still waits on e1 100 ms after the kill
    assert "e1" not in seen["in_flight_after"].values()
    lost_now = sum(1 for e in seen["in_flight_before"].values() if e == "e1")
    reasons = after["fallbacks"]
    if lost_now:  # what was in flight on e1 fell back without a timeout
        assert reasons.get("edge_lost", 0) + reasons.get("no_server", 0) >= lost_now
        assert reasons.get("timeout", 0) == before["fallbacks"].get("timeout", 0)
    # after the kill every offload goes to e2 and is accepted there
    assert counters["accepted"] > after["accepted"] and "e2" in used["used"]
    assert used["per_edge"]["e2"]["accepted"] == counters["accepted"] - used["per_edge"]["e1"]["accepted"]


def test_every_edge_full_means_gating_not_radio_energy(edges: Any, runners: dict[str, OnnxRunner]) -> None:
    # One edge whose service takes 250 ms, longer than any window's budget (≤ 180 ms). It advertises
    # that on its health key and in each refusal (would_miss, at once): the vehicle gates.
    e1 = edges("e1", "--service-ms", "250")
    session = open_session(VEHICLE_ZENOH, connect=[e1.endpoint])
    try:
        with make_client(session, runners, discovery="liveliness") as client:
            wait_alive(client, ["e1"])
            run = drive(client, runners, 100)
            counters = client.counters()
            health = e1.health(session)
    finally:
        session.close()
    check_invariant(run)
    assert counters["accepted"] == 0
    assert health is not None and health["load"]["service_ms"]["camera"] >= 240
    assert health["served"] == 0 and health["would_miss"] == counters["sent"]  # no edge time wasted
    # the refusal taught the vehicle the edge's service time: δ̂ exceeds every window, so it gates
    windows = len(run.windows)
    assert windows >= 8 and counters["sent"] <= 2, (windows, counters)
    assert set(counters["fallbacks"]) <= {"edge_full"} and run.decisions["gate"] > 0


def _ask(session: Any, vehicle: str, budget_ms: float, results: list[tuple[str, float, str]]) -> None:
    """An asynchronous camera request; its outcome (vehicle, budget, "ok" or the error code) is appended."""
    image = smooth_image(SIDES["camera"], seed=1)
    m = codec.encode(
        "request", {"image": image}, vehicle=vehicle, model="camera", window=0, seq=0, budget_ms=budget_ms
    )

    def on_reply(reply: Any) -> None:
        code = "ok" if reply.ok is not None else json.loads(reply.err.payload.to_bytes())["error"]
        results.append((vehicle, budget_ms, code))

    key = offload_key("seo", vehicle, "camera")
    session.get(
        key, zenoh.handlers.Callback(on_reply), payload=m.payload, attachment=m.attachment, timeout=8.0
    )


def test_the_edge_serves_earliest_deadline_first_across_vehicles(edges: Any) -> None:
    e1 = edges("e1", "--service-ms", "300")  # long services: the queue forms even on a loaded machine
    session = open_session(VEHICLE_ZENOH, connect=[e1.endpoint])
    try:
        e1.wait_reachable(session)
        results: list[tuple[str, float, str]] = []
        _ask(session, "v0", 5000.0, results)  # occupies the server for 300 ms
        deadline = time.monotonic() + 8
        while (e1.health(session) or {}).get("load", {}).get("busy") != 1:
            assert time.monotonic() < deadline, "the first request never reached the server"
        # these queue behind it and must come out by deadline, not by arrival
        for vehicle, budget in [("v1", 4000.0), ("v2", 2500.0), ("v3", 3000.0), ("v4", 2000.0)]:
            _ask(session, vehicle, budget, results)
        _ask(session, "v5", 40.0, results)  # 300 ms in service ahead of it: cannot make 40 ms
        while len(results) < 6 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        session.close()
    assert len(results) == 6, results
    assert results[0] == ("v5", 40.0, "would_miss")  # refused at once, while v0 was still served
    order = [v for v, _, c in results if c == "ok"]
    assert order == ["v0", "v4", "v2", "v3", "v1"], results


def test_a_flooding_vehicle_does_not_starve_another(edges: Any) -> None:
    e1 = edges("e1", "--service-ms", "5")
    flood_session = open_session(VEHICLE_ZENOH, connect=[e1.endpoint])
    session = open_session(VEHICLE_ZENOH, connect=[e1.endpoint])
    stop = threading.Event()
    flood_results: list[tuple[str, float, str]] = []
    try:
        e1.wait_reachable(session)

        def flood() -> None:
            while not stop.is_set():
                _ask(flood_session, "flood", 60.0, flood_results)
                time.sleep(0.0005)

        flooder = threading.Thread(target=flood, daemon=True)
        flooder.start()
        time.sleep(0.2)
        mine: list[tuple[str, float, str]] = []
        for _ in range(30):  # a vehicle's pace: one request per 40 ms with a 60 ms budget
            _ask(session, "ego2", 60.0, mine)
            time.sleep(0.04)
        stop.set()
        flooder.join(2)
        time.sleep(0.2)
        health = e1.health(session)
    finally:
        session.close()
        flood_session.close()
    ok = sum(1 for _, _, c in mine if c == "ok")
    assert len(mine) == 30 and ok >= 0.95 * 30, mine
    assert health is not None and health["overloaded"] > 0  # the flood hit its quota
    assert health["served_by_vehicle"]["flood"] > health["served_by_vehicle"]["ego2"]  # it was served too


def test_with_no_edge_yet_the_vehicle_gates_then_offloads_once_one_appears(
    model_files: dict[str, Path], runners: dict[str, OnnxRunner]
) -> None:
    port = free_port()
    session = open_session(VEHICLE_ZENOH, connect=[f"tcp/127.0.0.1:{port}"])  # nobody there yet
    edge = EdgeProcess(model_files, port=port, edge_id="late1")
    try:
        with make_client(session, runners, discovery="liveliness") as client:
            seen: dict[str, Any] = {}

            def between(k: int) -> None:
                if k == 20:
                    seen["before"] = client.counters()
                    edge.start()  # the session reconnects; the token arrives by liveliness

            run = drive(client, runners, 220, between=between)
            counters = client.counters()
    finally:
        edge.stop()
        session.close()
    check_invariant(run)
    before = seen["before"]
    assert before["sent"] == 0 and before["skipped_no_edge"] > 0  # gated: nothing to send to
    assert counters["accepted"] > 0 and counters["edges_used"] == ["late1"]
