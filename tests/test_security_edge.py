"""Attacks by a valid-but-malicious fleet member on the same host (issue 23): shared memory that would
bypass TLS and the 1 MiB cap. Real Zenoh sessions; the attacker is its own process and writes its own
config (shared memory on), as the red team did.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh
from test_inference_models import detector_model

from seod.offload.process import EdgeProcess
from seod.offload.session import (
    FRAMES_ZENOH,
    VEHICLE_ZENOH,
    ZENOH_CONFIG_DIR,
    Security,
    load_zenoh_config,
    open_session,
)
from seod.ports import free_port

pytestmark = pytest.mark.integration

SMALL, BIG = 600_000, 12 * 1024 * 1024

ATTACKER = textwrap.dedent(
    """
    import json, sys, time, zenoh
    endpoint, cert, key, ca, seconds = sys.argv[1:6]
    tls = {"root_ca_certificate": ca, "listen_certificate": cert, "listen_private_key": key,
           "connect_certificate": cert, "connect_private_key": key, "enable_mtls": True}
    conf = {"mode": "peer", "listen": {"endpoints": [endpoint]}, "connect": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"shared_memory": {"enabled": True}, "link": {"tls": tls}}}
    s = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    print("ready", flush=True)
    pub = s.declare_publisher("seo/ego1/sensor/camera")
    end = time.monotonic() + float(seconds)
    while time.monotonic() < end:
        pub.put(bytes(600_000))
        pub.put(bytes(12 * 1024 * 1024))
        time.sleep(0.2)
    s.close()
    """
)


def shm(config: Any) -> object:
    return json.loads(config.get_json("transport/shared_memory/enabled"))


def test_shipped_zenoh_configs_and_the_loader_turn_shared_memory_off(test_pki: Any, tmp_path: Path) -> None:
    ego1 = Security(test_pki.identity("ego1"))
    for path in sorted(ZENOH_CONFIG_DIR.glob("*.json5")):
        assert shm(zenoh.Config.from_json5(path.read_text())) is False, path  # parsed, not string-matched
        assert shm(load_zenoh_config(path, security=ego1)) is False, path
    on = shm_on(tmp_path)
    assert shm(zenoh.Config.from_json5(on.read_text())) is True
    assert shm(load_zenoh_config(on, security=ego1)) is False, "the loader forces it off"
    assert shm(load_zenoh_config(on, security=ego1, allow_shared_memory=True)) is True


def shm_on(tmp_path: Path) -> Path:
    on = tmp_path / "on.json5"
    on.write_text(
        FRAMES_ZENOH.read_text().replace(
            "shared_memory: { enabled: false }", "shared_memory: { enabled: true }"
        )
    )
    return on


def received_sizes(test_pki: Any, config: Path, *, allow_shared_memory: bool, seconds: float) -> list[int]:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    plant = test_pki.plant().identity
    attacker = subprocess.Popen(
        [sys.executable, "-c", ATTACKER, endpoint, str(plant.certificate), str(plant.private_key), str(plant.ca),
         str(seconds)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    sizes: list[int] = []
    lock = threading.Lock()

    def on_sample(sample: Any) -> None:
        with lock:
            sizes.append(len(sample.payload.to_bytes()))

    try:
        assert attacker.stdout is not None and attacker.stdout.readline().strip() == "ready"
        session = open_session(
            config,
            connect=[endpoint],
            security=test_pki.vehicle("ego1"),
            allow_shared_memory=allow_shared_memory,
        )
        try:
            session.declare_subscriber("seo/ego1/sensor/camera", on_sample)
            attacker.wait(seconds + 30)
        finally:
            session.close()
    finally:
        if attacker.poll() is None:
            attacker.kill()
        attacker.communicate()
    return sizes


def test_a_same_host_peer_cannot_pass_the_size_cap_through_shared_memory(
    test_pki: Any, tmp_path: Path
) -> None:
    """The red team's 12 MiB request reached Python past the 1 MiB cap over shared memory. With the
    loader's default (shared memory off) only the frames under the cap arrive; with shared memory
    allowed knowingly, the same attack gets through — the test can tell the two apart."""
    on = shm_on(tmp_path)  # even a file that asks for it: the loader turns it off
    guarded = received_sizes(test_pki, on, allow_shared_memory=False, seconds=2.5)
    assert SMALL in guarded, "the control frames under the cap must arrive"
    assert max(guarded) < 1 << 20, f"a {max(guarded)} B payload passed the 1 MiB cap"
    allowed = received_sizes(test_pki, on, allow_shared_memory=True, seconds=2.5)
    assert BIG in allowed, (
        "with shared memory on, the attack is expected to get through (else this test shows nothing)"
    )


# --- connection churn (issue 23, item 3) ------------------------------------------------------------


@pytest.fixture(scope="module")
def model_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return detector_model(tmp_path_factory.mktemp("sec_edge_models") / "camera.onnx", side=32, seed=0)


class LimitedEdge(EdgeProcess):
    """seo-edge started with the soft file limit most hosts give a service (1,024), as in the red-team run."""

    def command(self) -> list[str]:
        return ["prlimit", f"--nofile={SOFT_NOFILE}:", "--", *super().command()]


SOFT_NOFILE = 1024
CHURN = 1500


def open_fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def fresh_session_answers(edge: EdgeProcess, test_pki: Any, timeout_s: float) -> float | None:
    """Seconds until a new vehicle session opens and gets the edge's health answer (None: not within timeout_s)."""
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        try:
            session = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=test_pki.vehicle("ego1"))
        except Exception:
            time.sleep(0.2)
            continue
        try:
            if edge.health(session, timeout_s=1.0) is not None:
                return time.monotonic() - start
        finally:
            session.close()
    return None


def close_wait(port: int) -> int:
    out = subprocess.run(
        ["ss", "-Htan", "state", "close-wait", f"( sport = :{port} )"], capture_output=True, text=True
    )
    return len(out.stdout.splitlines())


@pytest.mark.skipif(
    shutil.which("prlimit") is None or shutil.which("ss") is None, reason="needs prlimit and ss"
)
def test_connect_close_churn_is_bounded_and_drains(test_pki: Any, model_path: Path) -> None:
    """1,500 TCP connect+close on the edge's port in about a second, no certificate needed (the red team:
    the edge stuck at 1,024 descriptors, no vehicle session for over 4 minutes). seo-edge now raises its
    soft file limit to the hard one at start, so the churn no longer exhausts descriptors: the sockets
    drain from CLOSE-WAIT and the edge lives. Zenoh's TLS acceptor still works through them at ~10 per
    second (upstream eclipse-zenoh/zenoh#2685, #2734), so new sessions wait until it is through: the
    README gives the figure (`SEOD_CHURN_WAIT_S=200 pytest -s -k churn`)."""
    wait_s = float(os.environ.get("SEOD_CHURN_WAIT_S", "0"))
    with LimitedEdge({"camera": model_path}) as edge:
        assert edge.pid is not None
        port = int(edge.endpoint.rpartition(":")[2])
        start = time.monotonic()
        for _ in range(CHURN):
            with socket.create_connection(("127.0.0.1", port), timeout=2):
                pass
        churn_s = time.monotonic() - start
        time.sleep(0.5)
        before, held = close_wait(port), open_fds(edge.pid)
        time.sleep(4.0)
        after = close_wait(port)
        rate = (before - after) / 4.0
        recovered = fresh_session_answers(edge, test_pki, timeout_s=wait_s) if wait_s else None
        print(f"\nchurn: {CHURN} connect+close in {churn_s:.2f} s; {before} in CLOSE-WAIT, edge holds {held} "
              f"descriptors (soft limit given {SOFT_NOFILE}, raised by seo-edge); drains {rate:.1f}/s; a fresh "
              f"vehicle session answered after {'(not measured)' if not wait_s else recovered}")  # fmt: skip
        assert rate > 2.0, "the half-open connections do not drain"
        assert edge.alive()
        if wait_s:
            assert recovered is not None, f"no fresh session within {wait_s} s"
