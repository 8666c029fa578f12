"""seo-edge as a real process on a free loopback port, queried through real Zenoh sessions."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from seod_tools.edge import parse_args, served_models
from test_inference_models import detector_model, detector_reference, reshape_model, smooth_image

from seod.offload import codec
from seod.offload.process import EdgeProcess
from seod.offload.server import health_key, offload_key
from seod.offload.session import VEHICLE_ZENOH, get_as_self, open_session
from seod.ports import free_port

pytestmark = pytest.mark.integration

CAMERA_SIDE, LIDAR_SIDE = 32, 16


@pytest.fixture(scope="module")
def model_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("edge_models")
    return {
        "camera": detector_model(d / "camera.onnx", side=CAMERA_SIDE, seed=0),
        "lidar": detector_model(d / "lidar.onnx", side=LIDAR_SIDE, classes=5, seed=1),
    }


@pytest.fixture(scope="module")
def edge(model_files: dict[str, Path]) -> Iterator[EdgeProcess]:
    with EdgeProcess(model_files, extra_args=["--workers", "2"]) as process:
        yield process


@pytest.fixture(scope="module")
def session(edge: EdgeProcess, test_pki: Any) -> Iterator[Any]:
    s = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=test_pki.vehicle("ego1"))
    try:
        edge.wait_reachable(s)
        yield s
    finally:
        s.close()


def _request(model: str, image: np.ndarray, **kw: Any) -> codec.Message:
    options: dict[str, Any] = {
        "vehicle": "ego1",
        "model": model,
        "window": 4,
        "seq": 11,
        "encoding": "raw",
    } | kw
    return codec.encode("request", {"image": image}, **options)


def _get(session: Any, key: str, payload: bytes, attachment: bytes | None) -> Any:
    replies = get_as_self(session, key, payload=payload, attachment=attachment, timeout=2.0)
    assert len(replies) == 1, f"expected exactly one reply on {key}, got {len(replies)}"
    return replies[0]


def _health(session: Any, edge_id: str = "edge0") -> dict[str, Any]:
    replies = [r for r in session.get(health_key("seo", edge_id), timeout=2.0) if r.ok is not None]
    assert replies, "the health key did not answer"
    body: dict[str, Any] = json.loads(replies[0].ok.payload.to_bytes())
    return body


def _error_code(reply: Any) -> str:
    assert reply.err is not None, "expected an error reply"
    body = json.loads(reply.err.payload.to_bytes())
    return str(body["error"])


@pytest.mark.parametrize("encoding", codec.ENCODINGS)
def test_replies_with_the_models_output_its_time_and_the_requests_tag(
    session: Any, encoding: codec.Encoding
) -> None:
    image = smooth_image(CAMERA_SIDE, seed=3)
    m = _request("camera", image, encoding=encoding)
    reply = _get(session, offload_key("seo", "ego1", "camera"), m.payload, m.attachment)
    assert reply.ok is not None
    header, outputs = codec.decode(reply.ok.attachment.to_bytes(), reply.ok.payload.to_bytes(), kind="reply")
    assert header.tag == ("ego1", "camera", 4, 11) and header.encoding == encoding
    assert header.server_ms is not None and 0 < header.server_ms < 1000
    np.testing.assert_allclose(
        outputs["scores"], detector_reference(image, side=CAMERA_SIDE), rtol=1e-4, atol=1e-5
    )


def test_serves_any_roster_vehicle_under_the_wildcard(edge: EdgeProcess, test_pki: Any) -> None:
    image = smooth_image(LIDAR_SIDE)
    m = _request("lidar", image, vehicle="truck-7")
    truck = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=test_pki.vehicle("truck-7"))
    try:
        edge.wait_reachable(truck)
        reply = _get(truck, offload_key("seo", "truck-7", "lidar"), m.payload, m.attachment)
    finally:
        truck.close()
    header, outputs = codec.decode(reply.ok.attachment.to_bytes(), reply.ok.payload.to_bytes(), kind="reply")
    assert header.vehicle == "truck-7"
    expected = detector_reference(image, side=LIDAR_SIDE, classes=5, seed=1)
    np.testing.assert_allclose(outputs["scores"], expected, rtol=1e-4, atol=1e-5)


def _bad_requests() -> list[tuple[str, str, bytes, bytes | None, str]]:
    image = smooth_image(CAMERA_SIDE)
    good = _request("camera", image)
    key = offload_key("seo", "ego1", "camera")
    header = json.loads(good.attachment)

    def with_header(**changes: Any) -> bytes:
        return json.dumps(header | changes).encode()

    return [
        ("no header", key, good.payload, None, "no_header"),
        ("not json", key, good.payload, b"{nope", "bad_header"),
        ("unknown encoding", key, good.payload, with_header(encoding="brotli"), "bad_encoding"),
        (
            "object dtype",
            key,
            good.payload,
            with_header(tensors=[{"name": "image", "dtype": "|O", "shape": [1]}]),
            "bad_dtype",
        ),
        (
            "float64 input",
            key,
            image.astype(np.float64).tobytes(),
            _request("camera", image.astype(np.float64)).attachment,
            "bad_dtype",
        ),
        (
            "wrong shape",
            key,
            np.zeros((1, 3, 8, 8), np.float32).tobytes(),
            _request("camera", np.zeros((1, 3, 8, 8), np.float32)).attachment,
            "bad_shape",
        ),
        (
            "wrong input name",
            key,
            good.payload,
            with_header(tensors=[header["tensors"][0] | {"name": "img"}]),
            "bad_tensors",
        ),
        ("short payload", key, good.payload[:-4], good.attachment, "bad_payload"),
        ("zlib bomb", key, zlib.compress(bytes(32 << 20), 9), with_header(encoding="zlib"), "bad_payload"),
        ("model name mismatch", key, good.payload, with_header(model="lidar"), "wrong_model"),
        ("vehicle mismatch", key, good.payload, with_header(vehicle="ego2"), "wrong_vehicle"),
        ("a reply, not a request", key, good.payload, with_header(kind="reply"), "bad_header"),
        # Larger than the transport's max_message_size (1 MiB): refused by Zenoh before the server,
        # see test_security.py::test_an_oversized_message_is_refused_by_the_transport.
    ]


@pytest.mark.parametrize(
    ("what", "key", "payload", "attachment", "code"),
    _bad_requests(),
    ids=lambda v: v if isinstance(v, str) and " " in v else "",
)
def test_a_bad_request_gets_an_error_reply_naming_the_problem(
    session: Any, what: str, key: str, payload: bytes, attachment: bytes | None, code: str
) -> None:
    assert _error_code(_get(session, key, payload, attachment)) == code, what


def test_health_counts_requests_and_errors_by_code(session: Any, edge: EdgeProcess) -> None:
    before = edge.health(session)
    assert before is not None
    m = _request("camera", smooth_image(CAMERA_SIDE))
    key = offload_key("seo", "ego1", "camera")
    _get(session, key, m.payload, m.attachment)
    _get(session, key, m.payload, b"{nope")
    after = edge.health(session)
    assert after is not None
    assert after["received"] - before["received"] == 2
    assert after["ok"] - before["ok"] == 1
    assert after["errors_by_code"].get("bad_header", 0) - before["errors_by_code"].get("bad_header", 0) == 1
    assert after["models"]["camera"]["mean_server_ms"] > 0
    assert "pid" not in after and after["faults"] == {"delay_ms": 0.0, "mode": "none"}  # issue 23: no PID to vehicles


def test_a_request_the_queue_cannot_serve_in_time_is_refused_at_once(session: Any) -> None:
    # budget 0 ms: no queue can meet it; the edge says so at once, with its backlog, and runs nothing
    before = _health(session)
    m = _request("camera", smooth_image(CAMERA_SIDE), budget_ms=0.0)
    reply = _get(session, offload_key("seo", "ego1", "camera"), m.payload, m.attachment)
    body = json.loads(reply.err.payload.to_bytes())
    assert body["error"] == "would_miss" and body["backlog_ms"] >= 0
    after = _health(session)
    assert after["would_miss"] == before["would_miss"] + 1 and after["served"] == before["served"]


def test_several_vehicles_and_models_are_served_concurrently(
    model_files: dict[str, Path], test_pki: Any
) -> None:
    delay_ms = 200.0
    with EdgeProcess(model_files, extra_args=["--workers", "2", "--fault-delay-ms", str(delay_ms)]) as edge:
        sessions = [
            open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=test_pki.vehicle(v))
            for v in ("ego1", "ego2")
        ]
        try:
            for s in sessions:
                edge.wait_reachable(s)
            results: dict[tuple[str, str], Any] = {}

            def ask(s: Any, vehicle: str, model: str, side: int) -> None:
                m = _request(model, smooth_image(side), vehicle=vehicle)
                results[(vehicle, model)] = _get(
                    s, offload_key("seo", vehicle, model), m.payload, m.attachment
                )

            threads = [
                threading.Thread(target=ask, args=(s, vehicle, model, side))
                for s, vehicle in zip(sessions, ("ego1", "ego2"), strict=True)
                for model, side in (("camera", CAMERA_SIDE), ("lidar", LIDAR_SIDE))
            ]
            start = time.monotonic()
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            elapsed = time.monotonic() - start
        finally:
            for s in sessions:
                s.close()
    assert len(results) == 4
    for (vehicle, model), reply in results.items():
        header, _ = codec.decode(reply.ok.attachment.to_bytes(), reply.ok.payload.to_bytes(), kind="reply")
        assert (header.vehicle, header.model) == (vehicle, model)
    # four requests each held 200 ms: one after another they would take 800 ms
    assert elapsed < 3 * delay_ms / 1000.0


def test_sigterm_stops_it_cleanly_and_answers_what_was_queued(
    model_files: dict[str, Path], test_pki: Any
) -> None:
    edge = EdgeProcess({"camera": model_files["camera"]}, extra_args=["--fault-delay-ms", "300"]).start()
    try:
        s = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=test_pki.vehicle("ego1"))
        edge.wait_reachable(s)
        m = _request("camera", smooth_image(CAMERA_SIDE))
        replies: list[Any] = []

        def ask() -> None:
            replies.extend(
                get_as_self(
                    s,
                    offload_key("seo", "ego1", "camera"),
                    payload=m.payload,
                    attachment=m.attachment,
                    timeout=3.0,
                )
            )

        askers = [threading.Thread(target=ask) for _ in range(3)]
        for t in askers:
            t.start()
        time.sleep(0.15)  # the first is being served (held 300 ms), the others are queued
        code = edge.terminate()
        for t in askers:
            t.join(5)
        s.close()
    finally:
        edge.stop()
    assert code == 0
    assert any(line.startswith("seo-edge: stopped") for line in edge.lines)
    assert len(replies) == 3  # every query was answered: the one in service, the queued ones refused
    codes = sorted(
        "ok" if r.ok is not None else json.loads(r.err.payload.to_bytes())["error"] for r in replies
    )
    assert codes.count("shutting_down") >= 1 and set(codes) <= {"ok", "shutting_down"}


def test_cli_errors_are_clear(tmp_path: Path, model_files: dict[str, Path]) -> None:
    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "seod_tools.edge", *args], capture_output=True, text=True, timeout=30
        )

    missing = run(
        "--model", f"camera={tmp_path / 'absent.onnx'}", "--zenoh-listen", f"tls/127.0.0.1:{free_port()}"
    )
    assert missing.returncode == 2 and "absent.onnx: no such model file" in missing.stderr
    wildcard = run("--model", f"camera={model_files['camera']}", "--zenoh-listen", "tls/0.0.0.0:7447")
    assert wildcard.returncode == 2 and "wildcard address" in wildcard.stderr
    plain = run(
        "--model", f"camera={model_files['camera']}", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"
    )
    assert plain.returncode == 2 and "not authenticated" in plain.stderr
    malformed = run("--model", "camera")
    assert malformed.returncode == 2 and "NAME=PATH" in malformed.stderr


def test_models_come_from_the_vehicle_config_and_model_args(model_files: dict[str, Path]) -> None:
    from seod.config import load_config

    config = load_config()
    from_config = served_models(parse_args([]), config)  # the default config's offload pipelines
    assert set(from_config) == {"camera", "lidar"}
    assert from_config["camera"].name == "camera_detector.onnx"
    only_args = served_models(parse_args(["--model", f"radar2={model_files['lidar']}"]), config)
    assert only_args == {"radar2": model_files["lidar"]}
    both = served_models(
        parse_args(["--config", "config/default.yaml", "--model", f"camera={model_files['camera']}"]), config
    )
    assert both["camera"] == model_files["camera"] and both["lidar"].name == "lidar_detector.onnx"


def test_under_systemd_it_notifies_ready_pets_the_watchdog_and_says_stopping(
    tmp_path: Path, model_files: dict[str, Path]
) -> None:
    address = str(tmp_path / "notify.sock")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    listener.bind(address)
    listener.settimeout(5.0)
    env = dict(os.environ, NOTIFY_SOCKET=address, WATCHDOG_USEC="200000")  # pet every 0.1 s
    messages: list[str] = []
    try:
        edge = EdgeProcess({"camera": model_files["camera"]}, env=env).start()
        try:
            while sum("WATCHDOG=1" in m for m in messages) < 3:
                messages.append(listener.recv(4096).decode())
            assert edge.terminate() == 0
            while not any("STOPPING=1" in m for m in messages):
                messages.append(listener.recv(4096).decode())
        finally:
            edge.stop()
    finally:
        listener.close()
    assert messages[0].startswith("READY=1") and "serving camera" in messages[0]
    assert any(m.startswith("STATUS=") and "requests" in m for m in messages)


def test_in_process_server_survives_a_model_that_fails_at_run_time(tmp_path: Path, test_pki: Any) -> None:
    from seod.inference import OnnxRunner
    from seod.offload.server import EdgeServer
    from seod.offload.session import EDGE_ZENOH

    endpoint = f"tls/127.0.0.1:{free_port()}"
    server_session = open_session(EDGE_ZENOH, listen=[endpoint], security=test_pki.edge())
    server = EdgeServer(
        server_session, {"split": OnnxRunner(reshape_model(tmp_path / "r.onnx"), name="split")}
    )
    client = open_session(VEHICLE_ZENOH, connect=[endpoint], security=test_pki.vehicle("ego1"))
    try:
        assert not server.healthy()
        server.start()
        assert server.healthy()
        key = offload_key("seo", "ego1", "split")

        def ask(n: int) -> Any:
            m = codec.encode(
                "request",
                {"x": np.arange(n, dtype=np.float32)},
                vehicle="ego1",
                model="split",
                window=0,
                seq=n,
            )
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:  # the queryable may take a moment to be seen
                replies = get_as_self(client, key, payload=m.payload, attachment=m.attachment, timeout=2.0)
                if replies:
                    return replies[0]
                time.sleep(0.05)
            raise AssertionError("no reply")

        assert _error_code(ask(5)) == "inference_failed"
        ok = ask(6)
        _, out = codec.decode(ok.ok.attachment.to_bytes(), ok.ok.payload.to_bytes(), kind="reply")
        np.testing.assert_array_equal(out["y"], np.arange(6, dtype=np.float32).reshape(2, 3))
        assert server.healthy() and server.counters()["errors_by_code"] == {"inference_failed": 1}
    finally:
        server.stop()
        assert not server.healthy()
        client.close()
        server_session.close()
