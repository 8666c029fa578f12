"""Attacks by a valid-but-malicious fleet member on the same host (issue 23): shared memory that would
bypass TLS and the 1 MiB cap. Real Zenoh sessions; the attacker is its own process and writes its own
config (shared memory on), as the red team did.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import threading
from pathlib import Path
from typing import Any

import pytest
import zenoh

from seod.offload.session import (
    FRAMES_ZENOH,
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
    results: dict[bool, list[int]] = {}

    def case(allow: bool) -> None:  # the two cases are independent (own ports, own attacker): at once
        results[allow] = received_sizes(test_pki, on, allow_shared_memory=allow, seconds=2.5)

    threads = [threading.Thread(target=case, args=(allow,)) for allow in (False, True)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    guarded, allowed = results[False], results[True]
    assert SMALL in guarded, "the control frames under the cap must arrive"
    assert max(guarded) < 1 << 20, f"a {max(guarded)} B payload passed the 1 MiB cap"
    assert BIG in allowed, (
        "with shared memory on, the attack is expected to get through (else this test shows nothing)"
    )


# Connection churn (issue 23, item 3): tests/test_security_churn.py.
