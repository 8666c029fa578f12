"""Offload round trip through seod's client vs a bare `get` of the same payload, same server; over
mutual TLS (what ships) and over plain TCP (the baseline of the security cost), in the same run.

Two seo-edge processes on free loopback ports serve a camera-sized detector (models/camera_detector.onnx
if present, else a stand-in built with onnx.helper: float32[1, 3, 64, 64] → [1, 10]): one on mTLS with
access control (a throw-away PKI), one with `--allow-plaintext` on tcp/. Per transport both sides send
the same bytes (raw encoding, measured channel: no emulated hold-back) alternately:

- bare:   `querier.get(payload, attachment, source_info)` on the calling thread, waiting for the reply
          (the source info is what lets the edge match the request to the sender's certificate);
- client: `OffloadClient.start()` + `wait_ready()` (sender thread, callback decode and validation).

Connection set-up: from `open_session` to the first answer of the health key, per transport.
Last-line keys: `ratio_p50` (client / bare over mTLS), `tls_over_tcp_p50` (client over mTLS / client
over TCP), plus the p50/p99 figures and the set-up times.

Also: the loop thread's cost of handing a request over (`start()`) vs calling `session.get` itself
with a callback (what the loop would pay inline), and per encoding the bits on the wire, the encode
time and E_tx (WifiRadio at Rayleigh(20 Mbps) rates, seeded; same draws for each encoding).
Last line: one JSON object.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from seod import pki, resources
from seod.clock import MonotonicClock
from seod.config import OffloadConfig, RadioConfig
from seod.energy import WifiRadio
from seod.inference import OnnxRunner
from seod.offload import codec
from seod.offload.channel import EmulatedChannel, MeasuredChannel
from seod.offload.client import OffloadClient
from seod.offload.process import EdgeProcess
from seod.offload.server import offload_key
from seod.offload.session import PKI_ENV, ROSTER_ENV, VEHICLE_ZENOH, Security, open_session
from seod.roster import Roster, vehicle_acl

ROUNDS = 600
WARMUP = 50


def stand_in_model(path: Path, side: int = 64, classes: int = 10) -> Path:
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    weight = (rng.standard_normal((3 * side * side, classes)) / side).astype(np.float32)
    graph = helper.make_graph(
        [
            helper.make_node("Flatten", ["image"], ["flat"], axis=1),
            helper.make_node("MatMul", ["flat", "W"], ["mm"]),
            helper.make_node("Relu", ["mm"], ["scores"]),
        ],
        "stand_in_detector",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, side, side])],
        [helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, classes])],
        [numpy_helper.from_array(weight, "W")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8)
    onnx.save(model, str(path))
    return path


def camera_frame(shape: tuple[int, ...], dtype: np.dtype[Any]) -> np.ndarray:
    """A sensor-like frame: smooth content, 8-bit levels, a little noise (real frames compress; noise does not)."""
    rng = np.random.default_rng(1)
    index = np.indices(shape, dtype=np.float64)
    smooth = sum(np.sin(index[d] / (5.0 + 2 * d)) for d in range(len(shape)))
    frame = np.clip(0.5 + 0.45 * smooth / len(shape) + 0.02 * rng.standard_normal(shape), 0.0, 1.0)
    levels = np.round(frame * 255)
    return levels.astype(dtype) if np.issubdtype(dtype, np.integer) else (levels / 255).astype(dtype)


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))] * 1000.0


def bench_pki(tmp: Path) -> Security:
    """A throw-away PKI and roster (vehicle `bench`, edge `edge0`) for the edge child and this session."""
    roster = Roster("seo", ("bench",), ("edge0",), (), (), tmp / "fleet.yaml")
    roster.source.write_text("key_prefix: seo\nvehicles: [bench]\nedges: [edge0]\n")
    pki.ensure(tmp / "pki", {"bench": "vehicle", "edge0": "edge"})
    os.environ[PKI_ENV], os.environ[ROSTER_ENV] = str(tmp / "pki"), str(roster.source)
    return Security(pki.Identity.of(tmp / "pki", "bench"), vehicle_acl(roster, "bench"))


def setup_time_s(edge: EdgeProcess, open_it: Any, rounds: int = 5) -> float:
    """Median time from opening a session to the edge's first health answer through it."""
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        session = open_it()
        try:
            edge.wait_reachable(session, timeout_s=10.0)
            times.append(time.perf_counter() - t0)
        finally:
            session.close()
    return statistics.median(times)


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        model_path = resources.model("camera_detector.onnx")
        if not model_path.is_file():
            model_path = stand_in_model(Path(tmp) / "camera_stand_in.onnx")
        runner = OnnxRunner(model_path, name="camera")
        spec = runner.inputs[0]
        frame = camera_frame(spec.concrete_shape(), spec.dtype)
        feeds = {spec.name: frame}
        print(f"model {model_path.name}: {runner}; request {frame.nbytes} bytes raw")

        security = bench_pki(Path(tmp))
        results: dict[str, dict[str, Any]] = {}
        setup: dict[str, float] = {}
        with EdgeProcess({"camera": model_path}) as edge, EdgeProcess(
            {"camera": model_path}, plaintext=True
        ) as plain_edge:
            openers = {
                "mtls": (edge, lambda: open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=security)),
                "tcp": (plain_edge, lambda: open_session(
                    VEHICLE_ZENOH, connect=[plain_edge.endpoint], allow_plaintext=True)),
            }  # fmt: skip
            for name, (server, open_it) in openers.items():
                setup[name] = setup_time_s(server, open_it)
                session = open_it()
                try:
                    server.wait_reachable(session)
                    print(f"== {name}")
                    results[name] = measure(session, runner, feeds)
                finally:
                    session.close()
    tls, tcp = results["mtls"], results["tcp"]
    print(f"mTLS / TCP, client p50: {tls['client_p50_ms'] / tcp['client_p50_ms']:.2f}x; "
          f"bare p50: {tls['bare_p50_ms'] / tcp['bare_p50_ms']:.2f}x")  # fmt: skip
    print(f"connection set-up (open → first health answer, median of 5): mTLS {setup['mtls'] * 1000:.1f} ms, "
          f"TCP {setup['tcp'] * 1000:.1f} ms")  # fmt: skip
    summary = {
        "client_p50_ms": tls["client_p50_ms"],
        "bare_p50_ms": tls["bare_p50_ms"],
        "client_p99_ms": tls["client_p99_ms"],
        "bare_p99_ms": tls["bare_p99_ms"],
        "ratio_p50": tls["ratio_p50"],
        "tcp_client_p50_ms": tcp["client_p50_ms"],
        "tcp_bare_p50_ms": tcp["bare_p50_ms"],
        "tcp_ratio_p50": tcp["ratio_p50"],
        "tls_over_tcp_p50": round(tls["client_p50_ms"] / tcp["client_p50_ms"], 3),
        "setup_ms": {k: round(v * 1000, 2) for k, v in setup.items()},
        "etx_j": tls["etx_j"],
    }
    print(json.dumps(summary))
    return 0


def measure(session: object, runner: OnnxRunner, feeds: dict[str, np.ndarray]) -> dict[str, object]:
    clock = MonotonicClock()
    config = OffloadConfig(encoding="raw", channel="measured", retry_after_ms=0.0)
    client = OffloadClient(
        session,
        vehicle="bench",
        tau_s=0.02,
        clock=clock,
        models={"camera": runner},
        config=config,
        channel=MeasuredChannel(),
    )
    key = offload_key("seo", "bench", "camera")
    # The bare baseline: a querier with the session's source info (the edge matches it to the certificate)
    querier = session.declare_querier(key, timeout=1.0)  # type: ignore[attr-defined]
    bare_times: list[float] = []
    client_times: list[float] = []
    start_call: list[float] = []
    inline_call: list[float] = []
    failures = 0
    try:
        for i in range(ROUNDS + WARMUP):
            # bare: the same bytes the client sends (raw encoding), pre-encoded
            message = codec.encode(
                "request", feeds, vehicle="bench", model="camera", window=i, seq=10**9 + i, encoding="raw"
            )
            t0 = time.perf_counter()
            replies = list(
                querier.get(payload=message.payload, attachment=message.attachment, source_info=zenoh.SourceInfo(querier.id, i))
            )
            t1 = time.perf_counter()
            if not replies or replies[0].ok is None:
                failures += 1
            # client
            t2 = time.perf_counter()
            client.start("camera", i, feeds, clock.now() + 1.0)
            t3 = time.perf_counter()
            ok = client.wait_ready("camera", 1.0)
            t4 = time.perf_counter()
            if ok:
                client.accept("camera")
            else:
                client.fallback("camera")
                failures += 1
            # inline: what the loop thread would pay calling session.get with a callback itself
            done = threading.Event()
            t5 = time.perf_counter()
            querier.get(
                zenoh.handlers.Callback(lambda _r: None, done.set),
                payload=message.payload,
                attachment=message.attachment,
                source_info=zenoh.SourceInfo(querier.id, i),
            )
            t6 = time.perf_counter()
            done.wait(1.0)
            if i >= WARMUP:
                bare_times.append(t1 - t0)
                client_times.append(t4 - t2)
                start_call.append(t3 - t2)
                inline_call.append(t6 - t5)
        counters = client.counters()
    finally:
        client.close()

    bare_p50, bare_p99 = pct(bare_times, 50), pct(bare_times, 99)
    client_p50, client_p99 = pct(client_times, 50), pct(client_times, 99)
    print(f"{ROUNDS} round trips each ({failures} failures); client counters {counters}")
    print(f"bare session.get   p50 {bare_p50:7.3f} ms   p99 {bare_p99:7.3f} ms")
    print(f"seod OffloadClient p50 {client_p50:7.3f} ms   p99 {client_p99:7.3f} ms")
    print(f"ratio p50 {client_p50 / bare_p50:.2f}x  p99 {client_p99 / bare_p99:.2f}x  (goal p50 <= 1.5x)")
    print(
        f"loop-thread cost: client.start() p50 {pct(start_call, 50) * 1000:.0f} us p99 {pct(start_call, 99) * 1000:.0f} us"
        f" vs inline session.get(callback) p50 {pct(inline_call, 50) * 1000:.0f} us"
        f" p99 {pct(inline_call, 99) * 1000:.0f} us"
    )

    radio = WifiRadio.from_config(RadioConfig())
    etx: dict[str, float] = {}
    for encoding in codec.ENCODINGS:
        channel = EmulatedChannel(20e6, seed=7)  # the same rate draws for every encoding
        times, energies = [], []
        for _ in range(200):
            t0 = time.perf_counter()
            m = codec.encode(
                "request", feeds, vehicle="bench", model="camera", window=0, seq=0, encoding=encoding
            )
            times.append(time.perf_counter() - t0)
            energies.append(radio.tx_energy_j(m.wire_bits, channel.draw_rate_bps()))
        etx[encoding] = statistics.fmean(energies)
        print(
            f"encoding {encoding:<5} {m.wire_bytes:>7} bytes on the wire ({m.wire_bytes / m.raw_bytes:.1%} of raw), "
            f"encode p50 {pct(times, 50):.3f} ms, mean E_tx {etx[encoding] * 1000:.3f} mJ"
        )
    return {
        "client_p50_ms": round(client_p50, 4),
        "bare_p50_ms": round(bare_p50, 4),
        "client_p99_ms": round(client_p99, 4),
        "bare_p99_ms": round(bare_p99, 4),
        "ratio_p50": round(client_p50 / bare_p50, 3),
        "etx_j": {k: round(v, 6) for k, v in etx.items()},
    }


if __name__ == "__main__":
    sys.exit(main())
