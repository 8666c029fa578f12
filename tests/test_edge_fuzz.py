"""Fuzz seo-edge with 10⁴ malformed requests: each gets an error reply, valid ones keep being served,
the process never dies."""

from __future__ import annotations

import json
import threading
import zlib
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from test_inference_models import detector_model, detector_reference, smooth_image

from seod.offload import codec
from seod.offload.process import EdgeProcess
from seod.offload.server import offload_key
from seod.offload.session import VEHICLE_ZENOH, get_as_self, open_session

pytestmark = pytest.mark.integration

SIDE = 16
MALFORMED = 10_000
IN_FLIGHT = 32  # below the queue (64) and the quota (raised for this one vehicle): none refused
VALID_EVERY = 50

# Values that are wrong for every header field (a name, a dtype, a shape, a version, an index …).
JUNK: list[Any] = [None, True, -1, 2**70, 1.5, float("nan"), "", "x" * 300, [], {}, [[1]], {"a": 1}, "|O"]


def _mutations(rng: np.random.Generator, image: np.ndarray) -> list[Callable[[], tuple[bytes, bytes | None]]]:
    good = codec.encode("request", {"image": image}, vehicle="fz", model="camera", window=1, seq=1)
    header: dict[str, Any] = json.loads(good.attachment)
    tensor = header["tensors"][0]

    def rand_bytes(n: int) -> bytes:
        return rng.bytes(int(rng.integers(0, n)))

    def junk_field() -> tuple[bytes, bytes | None]:
        key = str(rng.choice(["seod", "kind", "encoding", "window", "seq", "vehicle", "model", "tensors"]))
        value = JUNK[int(rng.integers(len(JUNK)))]
        if key in ("vehicle", "model") and isinstance(value, str) and 0 < len(value) <= 128:
            value = None  # a different but well-formed name would be "wrong_model": still an error, keep it simple
        return good.payload, json.dumps(header | {key: value}).encode()

    def junk_tensor() -> tuple[bytes, bytes | None]:
        key = str(rng.choice(["name", "dtype", "shape"]))
        value = JUNK[int(rng.integers(len(JUNK)))]
        return good.payload, json.dumps(header | {"tensors": [tensor | {key: value}]}).encode()

    def wrong_size() -> tuple[bytes, bytes | None]:
        cut = int(rng.integers(1, len(good.payload)))
        return (good.payload[:-cut] if rng.random() < 0.5 else good.payload + bytes(cut)), good.attachment

    def bad_zlib() -> tuple[bytes, bytes | None]:
        stream = zlib.compress(good.payload)
        damaged = stream[: int(rng.integers(0, len(stream) - 1))] + rand_bytes(8)
        return damaged, json.dumps(header | {"encoding": "zlib"}).encode()

    def wrong_shape() -> tuple[bytes, bytes | None]:
        shape = [1, 3, SIDE, int(rng.integers(SIDE + 1, 4 * SIDE))]
        data = np.zeros(shape, np.float32).tobytes()
        return data, json.dumps(header | {"tensors": [tensor | {"shape": shape}]}).encode()

    return [
        lambda: (rand_bytes(4096), rand_bytes(256)),
        lambda: (rand_bytes(4096), None),
        lambda: (good.payload, rand_bytes(64)),
        lambda: (good.payload, json.dumps(JUNK[int(rng.integers(len(JUNK)))]).encode()),
        junk_field,
        junk_tensor,
        wrong_size,
        bad_zlib,
        wrong_shape,
    ]


def test_fuzz_ten_thousand_malformed_requests(tmp_path: Path, test_pki: Any) -> None:
    model = detector_model(tmp_path / "camera.onnx", side=SIDE)
    image = smooth_image(SIDE)
    expected = detector_reference(image, side=SIDE)
    rng = np.random.default_rng(2026)
    mutations = _mutations(rng, image)
    key = offload_key("seo", "fz", "camera")
    outcomes: Counter[str] = Counter()
    codes: Counter[str] = Counter()
    valid_ok = 0
    valid_sent = 0
    slots = threading.BoundedSemaphore(IN_FLIGHT)
    lock = threading.Lock()

    def finish() -> None:
        slots.release()

    def on_malformed(reply: Any) -> None:
        with lock:
            if reply.ok is not None:
                outcomes["ok"] += 1
                return
            try:
                codes[json.loads(reply.err.payload.to_bytes())["error"]] += 1
                outcomes["error_reply"] += 1
            except (ValueError, KeyError, TypeError):
                outcomes["other_error"] += 1  # Zenoh's own "Timeout": the server did not answer

    with EdgeProcess({"camera": model}, extra_args=["--vehicle-quota", "64"]) as edge:  # one fuzzing vehicle
        session = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=test_pki.vehicle("fz"))
        try:
            edge.wait_reachable(session)
            querier = session.declare_querier(key, timeout=5.0)
            for i in range(MALFORMED):
                if i % VALID_EVERY == 0:  # a valid request, synchronously: it must still be served right
                    m = codec.encode(
                        "request", {"image": image}, vehicle="fz", model="camera", window=i, seq=i
                    )
                    replies = get_as_self(session, key, payload=m.payload, attachment=m.attachment, timeout=5.0)
                    valid_sent += 1
                    if replies and replies[0].ok is not None:
                        _, out = codec.decode(
                            replies[0].ok.attachment.to_bytes(),
                            replies[0].ok.payload.to_bytes(),
                            kind="reply",
                        )
                        valid_ok += int(np.allclose(out["scores"], expected, rtol=1e-4, atol=1e-5))
                payload, attachment = mutations[i % len(mutations)]()
                slots.acquire()
                querier.get(  # with source info: the edge matches the sender to its certificate
                    zenoh.handlers.Callback(on_malformed, finish, indirect=False),
                    payload=payload,
                    attachment=attachment,
                    source_info=zenoh.SourceInfo(querier.id, i),
                )
            for _ in range(IN_FLIGHT):  # holding every slot: every query has finished
                assert slots.acquire(timeout=30.0), "some fuzz queries never finished"
            assert edge.alive(), "seo-edge died under fuzzing"
            health = edge.wait_reachable(session)
        finally:
            session.close()
    assert outcomes == {"error_reply": MALFORMED}, (outcomes, codes)
    assert valid_ok == valid_sent == MALFORMED // VALID_EVERY
    assert health["errors"] == MALFORMED and health["ok"] == valid_sent
    assert "internal" not in codes and "overloaded" not in codes
    assert len(codes) >= 6  # the mutations reach many different checks
