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
    edges: Any, runners: dict[str, OnnxRunner], test_pki: Any
) -> None:
    # Both edges hold each reply 120 ms (δmax·τ = 200 ms): a request is in flight most of the time, so
    # the kill catches some. Equal estimates: the tie goes to edge1, the one killed.
    edge1 = edges("edge1", "--fault-delay-ms", "120")
    edge2 = edges("edge2", "--fault-delay-ms", "120")
    session = open_session(VEHICLE_ZENOH, connect=[edge1.endpoint, edge2.endpoint], security=test_pki.vehicle("ego1"))
    seen: dict[str, Any] = {}
    try:
        with make_client(session, runners, discovery="liveliness", retry_after_ms=2000.0) as client:
            wait_alive(client, ["edge1", "edge2"])

            def between(k: int) -> None:
                if k == 45:
                    seen["before"] = client.counters()
                    seen["in_flight_before"] = client.in_flight()
                    seen["killed_at"] = time.monotonic()
                    edge1.kill()  # SIGKILL: no goodbye; the router/peer sees the link close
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
    assert before["accepted"] > 0 and "edge1" in used["used"]
    assert seen["alive_after"] == ["edge2"] and after["edges_lost"] == 1
    # nothing still waits on edge1 100 ms after the kill
    assert "edge1" not in seen["in_flight_after"].values()
    lost_now = sum(1 for e in seen["in_flight_before"].values() if e == "edge1")
    reasons = after["fallbacks"]
    if lost_now:  # what was in flight on edge1 fell back without a timeout
        assert reasons.get("edge_lost", 0) + reasons.get("no_server", 0) >= lost_now
        assert reasons.get("timeout", 0) == before["fallbacks"].get("timeout", 0)
    # after the kill every offload goes to edge2 and is accepted there
    assert counters["accepted"] > after["accepted"] and "edge2" in used["used"]
    assert used["per_edge"]["edge2"]["accepted"] == counters["accepted"] - used["per_edge"]["edge1"]["accepted"]


def test_every_edge_full_means_gating_not_radio_energy(
    edges: Any, runners: dict[str, OnnxRunner], test_pki: Any
) -> None:
    # One edge whose service takes 250 ms, longer than any window's budget (≤ 180 ms). It advertises
    # that on its health key and in each refusal (would_miss, at once): the vehicle gates.
    edge1 = edges("edge1", "--service-ms", "250")
    session = open_session(VEHICLE_ZENOH, connect=[edge1.endpoint], security=test_pki.vehicle("ego1"))
    try:
        with make_client(session, runners, discovery="liveliness") as client:
            wait_alive(client, ["edge1"])
            run = drive(client, runners, 100)
            counters = client.counters()
            health = edge1.health(session)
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


class Vehicles:
    """One authenticated session per vehicle id (the edge matches each request to its sender's
    certificate), and asynchronous camera requests from any of them."""

    def __init__(self, test_pki: Any, endpoint: str, names: list[str]) -> None:
        self.sessions = {
            v: open_session(VEHICLE_ZENOH, connect=[endpoint], security=test_pki.vehicle(v)) for v in names
        }
        self.queriers: list[Any] = []
        self.image = smooth_image(SIDES["camera"], seed=1)

    def ask(self, vehicle: str, budget_ms: float, results: list[tuple[str, float, str]]) -> None:
        """The outcome (vehicle, budget, "ok" or the error code) is appended to `results`."""
        m = codec.encode(
            "request", {"image": self.image}, vehicle=vehicle, model="camera", window=0, seq=0, budget_ms=budget_ms
        )

        def on_reply(reply: Any) -> None:
            code = "ok" if reply.ok is not None else json.loads(reply.err.payload.to_bytes())["error"]
            results.append((vehicle, budget_ms, code))

        querier = self.sessions[vehicle].declare_querier(offload_key("seo", vehicle, "camera"), timeout=8.0)
        self.queriers.append(querier)
        querier.get(
            zenoh.handlers.Callback(on_reply),
            payload=m.payload,
            attachment=m.attachment,
            source_info=zenoh.SourceInfo(querier.id, 0),
        )

    def close(self) -> None:
        for q in self.queriers:
            q.undeclare()
        for s in self.sessions.values():
            s.close()


def test_the_edge_serves_earliest_deadline_first_across_vehicles(edges: Any, test_pki: Any) -> None:
    edge1 = edges("edge1", "--service-ms", "300")  # long services: the queue forms even on a loaded machine
    names = ["ego1", "ego2", "ego3", "fz", "bench", "truck-7"]
    fleet = Vehicles(test_pki, edge1.endpoint, names)
    try:
        probe = fleet.sessions["ego1"]
        edge1.wait_reachable(probe)
        results: list[tuple[str, float, str]] = []
        fleet.ask("ego1", 5000.0, results)  # occupies the server for 300 ms
        deadline = time.monotonic() + 8
        while (edge1.health(probe) or {}).get("load", {}).get("busy") != 1:
            assert time.monotonic() < deadline, "the first request never reached the server"
        # these queue behind it and must come out by deadline, not by arrival
        for vehicle, budget in [("ego2", 4000.0), ("ego3", 2500.0), ("fz", 3000.0), ("bench", 2000.0)]:
            fleet.ask(vehicle, budget, results)
        fleet.ask("truck-7", 40.0, results)  # 300 ms in service ahead of it: cannot make 40 ms
        while len(results) < 6 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        fleet.close()
    assert len(results) == 6, results
    assert results[0] == ("truck-7", 40.0, "would_miss")  # refused at once, while ego1 was still served
    order = [v for v, _, c in results if c == "ok"]
    assert order == ["ego1", "bench", "ego3", "fz", "ego2"], results


def test_a_flooding_vehicle_does_not_starve_another(edges: Any, test_pki: Any) -> None:
    edge1 = edges("edge1", "--service-ms", "5")
    fleet = Vehicles(test_pki, edge1.endpoint, ["fz", "ego2"])
    stop = threading.Event()
    flood_results: list[tuple[str, float, str]] = []
    try:
        edge1.wait_reachable(fleet.sessions["ego2"])

        def flood() -> None:
            while not stop.is_set():
                fleet.ask("fz", 60.0, flood_results)
                time.sleep(0.0005)

        flooder = threading.Thread(target=flood, daemon=True)
        flooder.start()
        time.sleep(0.2)
        mine: list[tuple[str, float, str]] = []
        for _ in range(30):  # a vehicle's pace: one request per 40 ms with a 60 ms budget
            fleet.ask("ego2", 60.0, mine)
            time.sleep(0.04)
        stop.set()
        flooder.join(2)
        time.sleep(0.3)
        health = edge1.health(fleet.sessions["ego2"])
        flooder_health = edge1.health(fleet.sessions["fz"])  # each vehicle sees its own count only (issue 23)
    finally:
        fleet.close()
    ok = sum(1 for _, _, c in mine if c == "ok")
    assert len(mine) == 30 and ok >= 0.95 * 30, mine
    assert health is not None and health["overloaded"] > 0  # the flood hit its quota
    assert flooder_health is not None and flooder_health["served_to_you"] > health["served_to_you"]  # served too


def test_with_no_edge_yet_the_vehicle_gates_then_offloads_once_one_appears(
    model_files: dict[str, Path], runners: dict[str, OnnxRunner], test_pki: Any
) -> None:
    port = free_port()
    session = open_session(VEHICLE_ZENOH, connect=[f"tls/127.0.0.1:{port}"], security=test_pki.vehicle("ego1"))
    edge = EdgeProcess(model_files, port=port, edge_id="edge0")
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
    assert counters["accepted"] > 0 and counters["edges_used"] == ["edge0"]
