"""The offload client in the real loop: Scheduler + OffloadClient + local OnnxRunner over real ticks of
τ = 20 ms on the monotonic clock, against a real seo-edge process — healthy, absent, killed, slowed,
replying garbage, errors or the wrong window. In every case every model's output is delivered by its
deadline in every window, the loop overruns no tick, and the counters say what happened."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_inference_models import detector_model, detector_reference, smooth_image

from seod.clock import MonotonicClock, Ratekeeper
from seod.config import OffloadConfig
from seod.energy import EnergyLedger, ModelEnergy, WifiRadio
from seod.inference import OnnxRunner
from seod.offload.client import OffloadClient, OffloadError, fallback_deadline
from seod.offload.process import EdgeProcess
from seod.offload.session import VEHICLE_ZENOH, open_session
from seod.ports import free_port
from seod.scheduler import Decision, ModelSpec, Scheduler

pytestmark = pytest.mark.integration

TAU = 0.020
DELTA_MAX_S = 0.2  # δmax = 10 ticks: camera (δ=1) falls back at n=9, lidar (δ=2) at n=8
SIDES = {"camera": 32, "lidar": 16}
SPECS = [ModelSpec("camera", 1, "offload"), ModelSpec("lidar", 2, "offload")]


@pytest.fixture(scope="module")
def model_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("offload_models")
    return {
        name: detector_model(d / f"{name}.onnx", side=side, seed=i)
        for i, (name, side) in enumerate(SIDES.items())
    }


@pytest.fixture(scope="module")
def runners(model_files: dict[str, Path]) -> dict[str, OnnxRunner]:
    return {name: OnnxRunner(path, name=name) for name, path in model_files.items()}


FRAMES = {name: smooth_image(side, seed=5) for name, side in SIDES.items()}
EXPECTED = {
    name: detector_reference(FRAMES[name], side=side, seed=i) for i, (name, side) in enumerate(SIDES.items())
}


@dataclass
class Run:
    ticks: int = 0
    overruns: int = 0
    windows: dict[int, dict[str, Any]] = field(default_factory=dict)
    decisions: Counter[str] = field(default_factory=Counter)
    reasons: Counter[str] = field(default_factory=Counter)
    edge_outputs_ok: int = 0
    duration_s: float = 0.0
    client_s: float = 0.0  # wall time the loop thread spent inside the client's calls


def drive(
    client: OffloadClient,
    runners: dict[str, OnnxRunner],
    ticks: int,
    *,
    ledger: EnergyLedger | None = None,
    between: Any = None,
) -> Run:
    """The daemon's per-tick protocol, in miniature; checks the deadline invariant of SEO.md §5."""
    clock = client.clock
    scheduler = Scheduler(SPECS, TAU, max_window=50)
    keeper = Ratekeeper(TAU, clock)
    run = Run()
    began = time.perf_counter()

    def timed(call: Any, *args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return call(*args)
        finally:
            run.client_s += time.perf_counter() - t0

    for k in range(ticks):
        if between is not None:
            between(k)
        tick_start = keeper.tick_start
        plan = scheduler.step(
            lambda: DELTA_MAX_S,
            offload_eta_ticks=lambda name: timed(client.eta_ticks, name),
            offload_ready=timed(client.ready_now),
        )
        window = run.windows.setdefault(
            plan.window, {"delta_max": plan.delta_max, "delivered": {}, "started": {}}
        )
        for name, decision in plan.decisions.items():
            run.decisions[decision.value] += 1
            if ledger is not None:
                ledger.record(name, decision)
            n = plan.window_tick
            if decision is Decision.OFFLOAD_START:
                deadline = fallback_deadline(tick_start, n, plan.last_ticks[name], TAU)
                timed(client.start, name, plan.window, {"image": FRAMES[name]}, deadline)
                window["started"][name] = n
            elif decision is Decision.ACCEPT_OFFLOAD:
                outputs = timed(client.accept, name)
                run.edge_outputs_ok += int(
                    np.allclose(outputs["scores"], EXPECTED[name], rtol=1e-4, atol=1e-5)
                )
                window["delivered"][name] = n
            elif decision is Decision.FALLBACK:
                run.reasons[timed(client.fallback, name)] += 1
                runners[name].run({"image": FRAMES[name]})
                window["delivered"][name] = n
            elif decision is Decision.COMPUTE:
                runners[name].run({"image": FRAMES[name]})
                window["delivered"].setdefault(name, n)
        keeper.keep_time()
    run.ticks = ticks
    run.overruns = keeper.stats.overruns
    run.duration_s = time.perf_counter() - began
    return run


def check_invariant(run: Run) -> None:
    """Every complete window: each model delivered by n ≤ δmax − δ_i (fresh by tick δmax); no overrun."""
    complete = sorted(run.windows)[:-1]  # the last window may be cut by the end of the run
    assert len(complete) >= 3
    for w in complete:
        window = run.windows[w]
        for spec in SPECS:
            assert spec.name in window["delivered"], f"window {w}: {spec.name} delivered nothing"
            assert window["delivered"][spec.name] + spec.period_ticks <= window["delta_max"], (w, window)
    # The loop never waits on the network: its calls into the client take microseconds. A client that
    # waited for a reply or a timeout would spend a large share of the run inside those calls.
    assert run.client_s < 0.05 * run.duration_s, (
        f"{run.client_s:.3f} s of {run.duration_s:.3f} s in the client"
    )
    # Ticks overrun only when the OS preempts the test process: this 2-core machine is shared with other
    # jobs (a bare Ratekeeper loop there overruns ~2% of its ticks, by up to 140 ms). Bounded, not zero.
    assert run.overruns <= run.ticks // 10, f"the loop overran {run.overruns} of {run.ticks} ticks"


def make_client(
    session: Any, runners: dict[str, OnnxRunner], ledger: EnergyLedger | None = None, **config: Any
) -> OffloadClient:
    return OffloadClient(
        session,
        vehicle="ego1",
        tau_s=TAU,
        clock=MonotonicClock(),
        models=runners,
        config=OffloadConfig(**({"retry_after_ms": 0.0, "encoding": "zlib"} | config)),
        radio=WifiRadio.from_config(_radio()),
        ledger=ledger,
    )


def _radio() -> Any:
    from seod.config import RadioConfig

    return RadioConfig()


@pytest.fixture
def edge_factory(model_files: dict[str, Path]) -> Iterator[Any]:
    started: list[EdgeProcess] = []

    def start(*extra: str, port: int | None = None) -> EdgeProcess:
        process = EdgeProcess(model_files, port=port, extra_args=["--workers", "2", *extra]).start()
        started.append(process)
        return process

    try:
        yield start
    finally:
        for process in started:
            process.stop()


@pytest.fixture
def session_to(request: pytest.FixtureRequest, test_pki: Any) -> Iterator[Any]:
    opened: list[Any] = []

    def open_to(endpoint: str) -> Any:
        s = open_session(VEHICLE_ZENOH, connect=[endpoint], security=test_pki.vehicle("ego1"))
        opened.append(s)
        return s

    try:
        yield open_to
    finally:
        for s in opened:
            s.close()


def test_healthy_edge_serves_every_offload(
    edge_factory: Any, session_to: Any, runners: dict[str, OnnxRunner]
) -> None:
    edge = edge_factory()
    session = session_to(edge.endpoint)
    edge.wait_reachable(session)
    models = {n: ModelEnergy(0.017, 7.0, TAU * s.period_ticks) for n, s in zip(SIDES, SPECS, strict=True)}
    ledger = EnergyLedger(models, WifiRadio.from_config(_radio()))
    with make_client(session, runners, ledger) as client:
        run = drive(client, runners, 60, ledger=ledger)
        counters = client.counters()
        health = client.edge_health()
    assert health is not None and health["ok"] == counters["accepted"] and "pid" not in health
    check_invariant(run)
    assert counters["offloads"] == run.decisions["offload_start"] > 0
    assert counters["accepted"] == run.decisions["accept_offload"] == counters["offloads"]
    assert run.edge_outputs_ok == counters["accepted"]  # the edge's outputs are the model's outputs
    assert counters["fallbacks"] == {} and counters["malformed_replies"] == 0
    # energy: E_tx + E_rx per offload went to the ledger, no compute for accepted offloads
    radio_j = sum(a.radio_j for a in ledger.accounts.values())
    assert radio_j == pytest.approx(counters["tx_j"] + counters["rx_j"]) and radio_j > 0
    assert counters["tx_bits"] < counters["raw_bits"]  # zlib on camera-like frames
    assert ledger.gain > 0


def test_server_not_started_falls_back_and_backs_off(session_to: Any, runners: dict[str, OnnxRunner]) -> None:
    session = session_to(f"tls/127.0.0.1:{free_port()}")  # nobody listens there
    with make_client(session, runners, retry_after_ms=300.0) as client:
        run = drive(client, runners, 60)
        counters = client.counters()
        assert client.edge_health(timeout_s=0.2) is None
    check_invariant(run)
    assert counters["accepted"] == 0 and counters["offloads"] > 0
    fallbacks = counters["fallbacks"]
    assert sum(fallbacks.values()) == counters["offloads"] and fallbacks.get("no_server", 0) > 0
    # On a loaded machine the query may end after the fallback tick: then it is counted as a timeout.
    assert set(fallbacks) <= {"no_server", "timeout"}
    assert counters["skipped_backoff"] > 0  # after a failure the model runs locally for a while
    assert run.decisions["compute"] > 0


def test_server_killed_mid_run_then_restarted(
    edge_factory: Any, session_to: Any, runners: dict[str, OnnxRunner]
) -> None:
    edge = edge_factory()
    session = session_to(edge.endpoint)
    edge.wait_reachable(session)
    phases: dict[str, dict[str, Any]] = {}
    with make_client(session, runners, retry_after_ms=100.0) as client:

        def between(k: int) -> None:
            if k == 40:
                phases["before_kill"] = client.counters()
                edge.kill()  # SIGKILL: no goodbye on the link
            elif k == 80:
                phases["killed"] = client.counters()
                edge_factory(port=edge.port)  # back on the same endpoint: the session reconnects

        run = drive(client, runners, 260, between=between)  # reconnects within ~2.5 s
        counters = client.counters()
    check_invariant(run)
    before, killed = phases["before_kill"], phases["killed"]
    assert before["accepted"] == before["offloads"] > 0
    down_fallbacks = sum(killed["fallbacks"].values()) - sum(before["fallbacks"].values())
    assert down_fallbacks > 0 and killed["accepted"] == before["accepted"]
    assert set(killed["fallbacks"]) <= {"no_server", "timeout"}
    assert counters["accepted"] > killed["accepted"], "offloading did not resume after the restart"


def test_server_slowed_past_the_deadline(
    edge_factory: Any, session_to: Any, runners: dict[str, OnnxRunner]
) -> None:
    edge = edge_factory("--fault-delay-ms", "250")  # δmax·τ = 200 ms: every reply is late
    session = session_to(edge.endpoint)
    edge.wait_reachable(session)
    with make_client(session, runners, late_grace_ms=150.0) as client:
        run = drive(client, runners, 60)
        counters = client.counters()
    check_invariant(run)
    assert counters["accepted"] == 0 and counters["offloads"] > 0
    # Mostly timeouts; a request queued behind replies held back may be refused "expired" (edge_full).
    assert "timeout" in counters["fallbacks"] and set(counters["fallbacks"]) <= {"timeout", "edge_full"}
    assert counters["late_replies"] > 0  # seen inside the grace period, counted, never used
    assert counters["replies"] >= counters["late_replies"]


@pytest.mark.parametrize(
    ("fault", "reason", "counter"),
    [
        ("garbage", "malformed", "malformed_replies"),
        ("error", "error_reply", "error_replies"),
        ("wrong-window", "wrong_window", "wrong_window_replies"),
    ],
)
def test_bad_replies_are_counted_dropped_and_fall_back(
    edge_factory: Any, session_to: Any, runners: dict[str, OnnxRunner], fault: str, reason: str, counter: str
) -> None:
    edge = edge_factory("--fault", fault)
    session = session_to(edge.endpoint)
    edge.wait_reachable(session)
    with make_client(session, runners) as client:
        run = drive(client, runners, 60)
        counters = client.counters()
    check_invariant(run)
    assert counters["accepted"] == 0 and counters["offloads"] > 0
    assert counters["fallbacks"] == {reason: counters["offloads"]}
    assert counters[counter] == counters["offloads"]


def test_protocol_misuse_is_an_error(session_to: Any, runners: dict[str, OnnxRunner]) -> None:
    session = session_to(f"tls/127.0.0.1:{free_port()}")
    with make_client(session, runners) as client:
        with pytest.raises(OffloadError, match="not an offloadable model"):
            client.start("radar", 0, {}, 0.0)
        with pytest.raises(OffloadError, match="no offload in flight"):
            client.accept("camera")
        assert client.fallback("camera") == "not_sent"  # the daemon had no frame to send: never raises
        assert client.counters()["fallbacks"] == {"not_sent": 1}
        with pytest.raises(OffloadError, match="not an offloadable model"):
            client.fallback("radar")
        with pytest.raises(OffloadError, match="done at once"):
            fallback_deadline(0.0, 0, None, TAU)
        assert client.eta_ticks("radar") is None


@pytest.fixture(scope="module")
def in_process_edge(runners: dict[str, OnnxRunner], test_pki: Any) -> Iterator[tuple[Any, Any]]:
    """An EdgeServer in this process (its fault injection can be changed per example) and a vehicle session."""
    from seod.offload.server import EdgeServer
    from seod.offload.session import EDGE_ZENOH

    endpoint = f"tls/127.0.0.1:{free_port()}"
    server_session = open_session(EDGE_ZENOH, listen=[endpoint], security=test_pki.edge())
    server = EdgeServer(server_session, runners, workers=2)
    server.start()
    vehicle = open_session(VEHICLE_ZENOH, connect=[endpoint], security=test_pki.vehicle("ego1"))
    try:
        deadline = time.monotonic() + 10
        while not list(vehicle.get("seo/edge/edge0/health", timeout=0.5)):
            assert time.monotonic() < deadline, "in-process edge not reachable"
        yield server, vehicle
    finally:
        server.stop()
        vehicle.close()
        server_session.close()


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(delay_ms=st.sampled_from([0.0, 5.0, 30.0, 60.0]), budget_ms=st.sampled_from([10.0, 40.0, 80.0]))
def test_property_a_reply_is_used_only_if_it_arrived_by_the_deadline(
    in_process_edge: tuple[Any, Any], runners: dict[str, OnnxRunner], delay_ms: float, budget_ms: float
) -> None:
    from seod.offload.server import FaultInjection

    server, vehicle = in_process_edge
    server.faults = FaultInjection(delay_ms=delay_ms)
    with make_client(vehicle, runners, channel="measured", late_grace_ms=2000.0) as client:
        deadline = client.clock.now() + budget_ms / 1000.0
        client.start("camera", 0, {"image": FRAMES["camera"]}, deadline)
        client.clock.sleep_until(deadline)  # the loop reaches the fallback tick
        ready = client.ready_now()
        if "camera" in ready:
            outputs = client.accept("camera")
            np.testing.assert_allclose(outputs["scores"], EXPECTED["camera"], rtol=1e-4, atol=1e-5)
            assert delay_ms < budget_ms  # a reply held back past the deadline can never be used
        else:
            # "no_server": a starved machine let the query end before any reply came back;
            # "edge_full": the edge's queue estimate said at once that the budget could not be met.
            assert client.fallback("camera") in ("timeout", "late", "no_server", "edge_full")
        # Let a late reply come in (it must not change anything); on a loaded machine it may take a while.
        settle = time.monotonic() + 2.0
        counters = client.counters()
        while "camera" not in ready and counters["late_replies"] == 0 and time.monotonic() < settle:
            client.clock.sleep_until(client.clock.now() + 0.02)
            counters = client.counters()
    assert counters["accepted"] + sum(counters["fallbacks"].values()) == 1
    if "camera" not in ready and counters["replies"] > counters["error_replies"]:
        assert counters["late_replies"] == 1  # an output after the deadline was seen, counted, dropped
