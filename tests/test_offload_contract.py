"""The offload contract: one policy, three links, the same answers.

The same scripted edge — a reply timeline per request: a reply in time, an error, a `would_miss`
refusal with its backlog, silence, garbage, a reply for another window, a reply after the deadline —
is played to

- the real `OffloadClient`, through a real Zenoh session on 127.0.0.1 (mutual TLS, the roster's ACL)
  to a real queryable that answers with those bytes after those delays, in real time (τ = 100 ms);
- the `VirtualEdge` of evaluation and replay, on a virtual clock;
- the virtual fleet (`VirtualFleet`, one vehicle, one edge), on its own virtual clock;

each driven by the real `Scheduler` over the same Δmax sequence, with the same seeded channel. They
must make the same decisions at every tick, give the same fallback reasons and counters, and charge
the same energy. The delays sit ≥ 50 ms from every tick boundary, so a loaded machine does not change
a decision of the real-time run; energy compares with a tolerance derived from the one thing that
differs — the digits of each request's budget in its header (a few bytes of E_tx per request).
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from seod_experiments.fleet_drives import DriveTrace
from seod_experiments.fleet_sim import FleetSpec, VirtualFleet
from seod_experiments.virtual_edge import Answer, VirtualEdge
from test_inference_models import detector_model, smooth_image

from seod.clock import Clock, MonotonicClock, VirtualClock
from seod.config import Config, load_config
from seod.energy import EnergyLedger, WifiRadio
from seod.inference import OnnxRunner
from seod.offload import codec
from seod.offload.client import OffloadClient
from seod.offload.policy import Request, raw_bits
from seod.offload.session import EDGE_ZENOH, VEHICLE_ZENOH, open_session
from seod.ports import free_port
from seod.scheduler import Decision, Scheduler

pytestmark = pytest.mark.integration

TAU = 0.1
WINDOW_S = 0.45  # δmax = 4 ticks: offload at n = 0, accept or fall back at n = 3 (deadline 300 ms on)
SIDE = 32
VEHICLE = "ego1"
BUDGET_DIGITS_BITS = 8 * 8  # the budget's digits in a request header: at most 8 bytes apart

#: The edge's answer to each request, by its seq: (what, how long after the request left).
SCRIPT: list[tuple[str, float]] = [
    ("ok", 0.030),  # window 0: accepted
    ("error", 0.010),  # window 1: error_reply; backs off 250 ms → window 2 gated
    ("ok", 0.030),  # window 3
    ("would_miss", 0.005),  # window 4: edge_full, backlog 500 ms → window 5 gated (every edge full)
    ("ok", 0.030),  # window 6
    ("silence", 0.0),  # window 7: timeout; backs off → window 8 gated
    ("garbage", 0.010),  # window 9: malformed; backs off → window 10 gated
    ("wrong_window", 0.010),  # window 11: wrong_window; backs off → window 12 gated
    ("ok", 0.030),  # window 13
    ("ok", 0.350),  # window 14: after the deadline: timeout at the fallback tick, then a late reply
]
WINDOWS = 15
TAIL_TICKS = 8  # Δmax 0 (full processing): the late reply and the last query's timeout come in
DELTA_MAX = [WINDOW_S] * (4 * WINDOWS) + [0.0] * TAIL_TICKS


def contract_config() -> Config:
    base = load_config()
    camera = next(p for p in base.pipelines if p.name == "camera")
    pipelines = [p for p in base.pipelines if p.subset == "critical"]
    pipelines.append(dataclasses.replace(camera, optimization="offload", period_ms=TAU * 1000.0))
    return base.replace(
        vehicle=VEHICLE,
        runtime=dataclasses.replace(base.runtime, tau_ms=TAU * 1000.0, max_window=10),
        pipelines=pipelines,
        offload=dataclasses.replace(
            base.offload,
            retry_after_ms=250.0,
            late_grace_ms=200.0,
            margin_ms=2.0,
            seed=0,
            channel="emulated",
            encoding="zlib",
        ),
    )


def scripted_answer(seq: int, window: int, model: str, outputs: dict[str, np.ndarray]) -> list[Answer]:
    """The bytes the scripted edge sends for request `seq` (none: silence)."""
    what, after = SCRIPT[seq] if seq < len(SCRIPT) else ("silence", 0.0)
    tag = {"vehicle": VEHICLE, "model": model, "window": window, "seq": seq}
    if what == "silence":
        return []
    if what == "garbage":
        return [Answer(after, b"\x00not a reply" * 4, b"\xffjunk")]
    if what in ("error", "would_miss"):
        body: dict[str, Any] = {
            "error": "internal" if what == "error" else "would_miss",
            "detail": what,
        } | tag
        if what == "would_miss":
            body |= {"backlog_ms": 500.0, "service_ms": 20.0}
        return [Answer(after, json.dumps(body).encode(), error=True)]
    reply = codec.encode(
        "reply", outputs, vehicle=VEHICLE, model=model, window=window + (what == "wrong_window"), seq=seq,
        encoding="zlib", server_ms=20.0, queue_ms=0.0, backlog_ms=0.0,
    )  # fmt: skip
    return [Answer(after, reply.payload, reply.attachment)]


class _Detector:
    def __init__(self, runner: OnnxRunner) -> None:
        self.runner = runner

    def infer(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return self.runner.run(feeds)


@dataclasses.dataclass
class Outcome:
    decisions: list[dict[str, str]]
    stats: dict[str, Any]
    ledger: EnergyLedger


def drive(config: Config, port: Any, clock: Clock, ledger: EnergyLedger, feeds: dict[str, np.ndarray],
          wait_until: Callable[[float], None]) -> list[dict[str, str]]:  # fmt: skip
    """The loop's offload protocol over `port`, tick k at k·τ on `clock` (as seod.loop does it)."""
    scheduler = Scheduler.from_config(config)
    decisions = []
    t0 = clock.now()
    for k, delta in enumerate(DELTA_MAX):
        wait_until(t0 + k * TAU)
        plan = scheduler.step(
            lambda d=delta: d, offload_eta_ticks=port.eta_ticks, offload_ready=port.ready_now()
        )
        for name, decision in plan.decisions.items():
            ledger.record(name, decision)
            if decision is Decision.OFFLOAD_START:
                last = plan.last_ticks[name]
                assert last is not None
                port.start(name, plan.window, feeds, t0 + (k + last - plan.window_tick) * TAU)
            elif decision is Decision.ACCEPT_OFFLOAD:
                port.accept(name)
            elif decision is Decision.FALLBACK:
                port.fallback(name)
        decisions.append({n: d.value for n, d in plan.decisions.items()})
    return decisions


@pytest.fixture(scope="module")
def runner(tmp_path_factory: pytest.TempPathFactory) -> OnnxRunner:
    path = detector_model(tmp_path_factory.mktemp("contract") / "camera.onnx", side=SIDE, seed=0)
    return OnnxRunner(path, name="camera")


@pytest.fixture(scope="module")
def feeds(runner: OnnxRunner) -> dict[str, np.ndarray]:
    return {runner.inputs[0].name: smooth_image(SIDE, seed=3)}


@pytest.fixture(scope="module")
def outputs(runner: OnnxRunner, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return runner.run(feeds)


@pytest.fixture(scope="module")
def real(
    runner: OnnxRunner, feeds: dict[str, np.ndarray], outputs: dict[str, np.ndarray], test_pki: Any
) -> Outcome:
    """The real client, a real Zenoh session over mutual TLS, a real queryable playing the script."""
    config = contract_config()
    endpoint = f"tls/127.0.0.1:{free_port()}"
    edge = open_session(EDGE_ZENOH, listen=[endpoint], security=test_pki.edge())
    held: list[Any] = []  # silenced queries: answered by nobody until the test ends
    timers: list[threading.Timer] = []

    def on_query(query: Any) -> None:
        header = codec.parse_header(query.attachment.to_bytes())
        answers = scripted_answer(header.seq, header.window, header.model, outputs)
        if not answers:
            held.append(query)
            return

        def answer() -> None:
            try:
                for a in answers:
                    if a.error:
                        query.reply_err(a.payload)
                    else:
                        query.reply(
                            query.key_expr, a.payload, attachment=a.attachment, encoding=codec.ZENOH_ENCODING
                        )
            finally:
                query.drop()

        timer = threading.Timer(answers[0].after_s, answer)
        timers.append(timer)
        timer.start()

    queryable = edge.declare_queryable(f"seo/{VEHICLE}/offload/camera", on_query)
    vehicle = open_session(VEHICLE_ZENOH, connect=[endpoint], security=test_pki.vehicle(VEHICLE))
    clock = MonotonicClock()
    ledger = EnergyLedger.from_config(config)
    client = OffloadClient(
        vehicle, vehicle=VEHICLE, tau_s=TAU, clock=clock, models={"camera": runner}, config=config.offload,
        radio=WifiRadio.from_config(config.radio), ledger=ledger,
    )  # fmt: skip
    try:
        matcher = vehicle.declare_querier(f"seo/{VEHICLE}/offload/camera")
        deadline = time.monotonic() + 10.0
        while not matcher.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        assert matcher.matching_status.matching, "the vehicle never saw the edge's queryable"
        matcher.undeclare()

        def wait_until(t: float) -> None:
            time.sleep(max(0.0, t - clock.now()))

        decisions = drive(config, client, clock, ledger, feeds, wait_until)
        time.sleep(0.3)  # the last query's timeout (deadline + 200 ms grace) is behind us already
        stats = client.counters()
    finally:
        client.close()
        for timer in timers:
            timer.cancel()
        for query in held:
            query.drop()
        queryable.undeclare()
        vehicle.close()
        edge.close()
    return Outcome(decisions, stats, ledger)


@pytest.fixture(scope="module")
def virtual_edge(runner: OnnxRunner, feeds: dict[str, np.ndarray], outputs: dict[str, np.ndarray]) -> Outcome:
    config = contract_config()
    clock = VirtualClock()
    ledger = EnergyLedger.from_config(config)

    def responder(request: Request) -> list[Answer]:
        return scripted_answer(request.seq, request.window, request.name, outputs)

    edge = VirtualEdge(
        config, clock, {"camera": _Detector(runner)}, ledger, network_rtt_s=0.0, responder=responder
    )
    decisions = drive(config, edge, clock, ledger, feeds, lambda t: clock.advance(max(0.0, t - clock.now())))
    clock.advance(TAU)
    return Outcome(decisions, edge.counters(), ledger)


@pytest.fixture(scope="module")
def virtual_fleet(
    runner: OnnxRunner, feeds: dict[str, np.ndarray], outputs: dict[str, np.ndarray]
) -> Outcome:
    config = contract_config()
    request = codec.with_budget(
        codec.encode("request", feeds, vehicle=VEHICLE, model="camera", window=0, seq=0, encoding="zlib"),
        250.123,
    )
    trace = DriveTrace(
        seed=0, tau_s=TAU, delta_max_s=tuple(DELTA_MAX), request_bits={"camera": request.wire_bits},
        reply_bits={"camera": 0}, raw_bits={"camera": raw_bits(runner.inputs)},
    )  # fmt: skip

    def responder(r: Request) -> list[Answer]:
        return scripted_answer(r.seq, r.window, r.name, outputs)

    spec = FleetSpec(1, 1, duration_s=len(DELTA_MAX) * TAU, seed=0, network_rtt_s=0.0, aligned=True)
    fleet = VirtualFleet(config, [trace], spec, responder=responder, record_decisions=True)
    fleet.run()
    assert fleet.decisions is not None
    vehicle = fleet.vehicles[0]
    return Outcome(fleet.decisions[0], vehicle.policy.stats.as_dict(), vehicle.ledger)


COUNTERS = ("offloads", "sent", "accepted", "fallbacks", "replies", "error_replies", "malformed_replies",
            "wrong_window_replies", "late_replies", "timeouts", "skipped_backoff", "skipped_full")  # fmt: skip


def test_the_script_exercises_every_answer_and_the_real_run_made_the_expected_decisions(
    real: Outcome,
) -> None:
    camera = Counter(d["camera"] for d in real.decisions)
    assert camera["offload_start"] == len(SCRIPT)
    assert real.stats["fallbacks"] == {
        "error_reply": 1, "edge_full": 1, "timeout": 2, "malformed": 1, "wrong_window": 1,
    }  # fmt: skip
    assert real.stats["accepted"] == 4 and real.stats["late_replies"] == 1
    assert real.stats["skipped_backoff"] == 4 and real.stats["skipped_full"] == 1


@pytest.mark.parametrize("other", ["virtual_edge", "virtual_fleet"])
def test_the_modelled_links_decide_like_the_real_client(real: Outcome, other: str, request: Any) -> None:
    modelled: Outcome = request.getfixturevalue(other)
    for tick, (a, b) in enumerate(zip(real.decisions, modelled.decisions, strict=True)):
        assert a == b, f"tick {tick}: real {a}, {other} {b}"
    assert {k: modelled.stats[k] for k in COUNTERS} == {k: real.stats[k] for k in COUNTERS}


@pytest.mark.parametrize("other", ["virtual_edge", "virtual_fleet"])
def test_the_modelled_links_charge_the_energy_of_the_real_client(
    real: Outcome, other: str, request: Any
) -> None:
    modelled: Outcome = request.getfixturevalue(other)
    a, b = real.ledger.accounts["camera"], modelled.ledger.accounts["camera"]
    assert a.baseline_j == pytest.approx(b.baseline_j, rel=1e-12)
    assert a.radio_j > 0
    # E_tx is linear in the bits at a given rate: the budget's digits move it by at most this share.
    share = BUDGET_DIGITS_BITS / min(
        real.stats["tx_bits"] / real.stats["sent"], modelled.stats["tx_bits"] / modelled.stats["sent"]
    )
    assert abs(a.radio_j - b.radio_j) <= share * a.radio_j + 1e-12
    assert abs(real.stats["tx_bits"] - modelled.stats["tx_bits"]) <= BUDGET_DIGITS_BITS * real.stats["sent"]
    assert real.stats["rx_bits"] == modelled.stats["rx_bits"]  # the same answers' bytes
    compute_a, compute_b = a.seo_j - a.radio_j, b.seo_j - b.radio_j
    assert compute_a == pytest.approx(compute_b, rel=1e-12)
