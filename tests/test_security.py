"""Security of the links (issue 12): the fleet PKI, mutual TLS, access control from the roster, and
what a rogue local process can and cannot do — real seo-edge processes and Zenoh sessions on loopback.

A rogue here opens Zenoh with a hand-written config (it does not use the project's loader, which
would refuse what it tries); its certificates, where it has any, come from the test PKI or another CA.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from seod_drivers.frame_codec import encode_frame
from seod_drivers.zenoh_frames import (
    PEER_CONFIG,
    PLANT_CONFIG,
    ZenohFramePublisher,
    ZenohFrameSource,
    sensor_key,
)
from test_inference_models import detector_model, smooth_image

from seod import pki
from seod.clock import MonotonicClock
from seod.config import OffloadConfig
from seod.drivers import CameraFrame
from seod.offload import codec
from seod.offload.client import OffloadClient
from seod.offload.process import EdgeProcess, free_port
from seod.offload.server import health_key, offload_key
from seod.offload.session import VEHICLE_ZENOH, Security, get_as_self, open_session
from seod.roster import edge_acl, vehicle_acl

pytestmark = pytest.mark.integration

SIDE = 32


# --- the PKI ---------------------------------------------------------------------------------------------


def test_pki_writes_a_ca_and_certificates_named_by_id_with_private_keys_0600(tmp_path: Path) -> None:
    d = tmp_path / "pki"
    pki.init_ca(d)
    identity = pki.issue(d, "ego1", role="vehicle", days=30)
    assert identity.missing() == []
    for key in (d / "ca.key", identity.private_key):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    info = pki.inspect(identity.certificate)
    assert (info.name, info.role, info.issuer) == ("ego1", "vehicle", "seod fleet CA")
    assert dt.timedelta(days=29) < info.not_after - info.not_before <= dt.timedelta(days=30, minutes=5)
    with pytest.raises(pki.PkiError, match="not re-issuing"):
        pki.issue(d, "ego1", role="vehicle")
    with pytest.raises(pki.PkiError, match="already holds a CA"):
        pki.init_ca(d)
    for bad in ("*", "**", "a/b", "$x", "ca"):
        with pytest.raises(pki.PkiError):
            pki.issue(d, bad, role="vehicle")
    with pytest.raises(pki.PkiError, match="no CA"):
        pki.issue(tmp_path / "empty", "ego1", role="vehicle")


def test_seo_pki_cli(tmp_path: Path) -> None:
    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "seod_tools.pki", *args], capture_output=True, text=True, timeout=60
        )

    d = str(tmp_path / "fleet")
    assert run("init", d).returncode == 0
    assert run("issue", d, "edge0", "--role", "edge").returncode == 0
    shown = run("show", f"{d}/edge0.pem")
    assert shown.returncode == 0 and json.loads(shown.stdout)["name"] == "edge0"
    again = run("issue", d, "edge0", "--role", "edge")
    assert again.returncode == 2 and again.stderr.count("\n") == 1 and "not re-issuing" in again.stderr
    bad = run("issue", d, "a/b", "--role", "vehicle")
    assert bad.returncode == 2 and "key-expression chunk" in bad.stderr
    dev = run("dev", d)  # the shipped roster: only the missing certificates are issued
    assert dev.returncode == 0 and "edge0" not in dev.stdout and "ego1" in dev.stdout
    assert run("dev", d).stdout.strip().endswith("nothing (all present)")


# --- helpers ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return detector_model(tmp_path_factory.mktemp("sec_models") / "camera.onnx", side=SIDE, seed=0)


@pytest.fixture(scope="module")
def edge(model: Path) -> Iterator[EdgeProcess]:
    with EdgeProcess({"camera": model}, extra_args=["--workers", "2"]) as process:
        yield process


@pytest.fixture(scope="module")
def rogues(tmp_path_factory: pytest.TempPathFactory, test_pki: Any) -> dict[str, pki.Identity]:
    """Certificates a rogue might hold: another CA's, an expired one of ours, one of ours not in the roster."""
    other = tmp_path_factory.mktemp("other_ca")
    pki.init_ca(other, common_name="someone else's CA")
    past = dt.datetime.now(dt.UTC) - dt.timedelta(days=10)
    return {
        "other_ca": pki.issue(other, "ego1", role="vehicle"),
        "expired": pki.issue(test_pki.dir, "expired-ego", role="vehicle", days=1, not_before=past),
        "unlisted": pki.issue(test_pki.dir, "rogue", role="vehicle"),
    }


def rogue_session(
    endpoint: str, identity: pki.Identity | None, ca: Path | None, *, listen: list[str] | None = None
) -> Any:
    """A session as an attacker writes it: no access control, whatever certificate it has (or none)."""
    tls: dict[str, Any] = {}
    if ca is not None:
        tls["root_ca_certificate"] = str(ca)
    if identity is not None:
        tls |= {
            "connect_certificate": str(identity.certificate), "connect_private_key": str(identity.private_key),
            "listen_certificate": str(identity.certificate), "listen_private_key": str(identity.private_key),
            "enable_mtls": True,
        }  # fmt: skip
    conf = {
        "mode": "peer",
        "listen": {"endpoints": listen or []},
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": tls}},
    }
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def links_after(session: Any, wait_s: float = 1.0) -> list[Any]:
    time.sleep(wait_s)
    return list(session.info.links())


def camera_client(session: Any, vehicle: str, runner_inputs: Any = None) -> OffloadClient:
    from seod.inference import OnnxRunner

    return OffloadClient(
        session,
        vehicle=vehicle,
        tau_s=0.02,
        clock=MonotonicClock(),
        models={"camera": OnnxRunner(runner_inputs, name="camera")},
        config=OffloadConfig(encoding="raw", channel="measured", retry_after_ms=0.0),
    )


def offload_once(client: OffloadClient) -> str:
    """One offload with a 1.5 s deadline: "accepted" or the fallback reason."""
    client.start("camera", 0, {"image": smooth_image(SIDE)}, client.clock.now() + 1.5)
    if client.wait_ready("camera", 3.0):
        client.accept("camera")
        return "accepted"
    return client.fallback("camera")


# --- mutual TLS: who may connect at all --------------------------------------------------------------------


@pytest.mark.parametrize("who", ["no_certificate", "other_ca", "expired", "plain_tcp"])
def test_without_a_valid_certificate_of_the_fleet_ca_there_is_no_connection(
    edge: EdgeProcess, test_pki: Any, rogues: dict[str, pki.Identity], who: str
) -> None:
    ours = test_pki.dir / "ca.pem"
    endpoint = edge.endpoint
    if who == "no_certificate":
        session = rogue_session(endpoint, None, ours)
    elif who == "plain_tcp":
        session = rogue_session(endpoint.replace("tls/", "tcp/"), None, None)
    else:
        session = rogue_session(endpoint, rogues[who], ours if who == "expired" else rogues[who].ca)
    try:
        assert links_after(session) == []
        assert list(session.get(health_key("seo", edge.edge_id), timeout=0.5)) == []
    finally:
        session.close()
    # the edge itself is fine and serves the fleet
    good = open_session(VEHICLE_ZENOH, connect=[endpoint], security=test_pki.vehicle("ego1"))
    try:
        assert edge.wait_reachable(good)["edge"] == edge.edge_id
    finally:
        good.close()


def test_the_vehicle_opens_no_listener(test_pki: Any) -> None:
    def listening_inodes() -> set[str]:
        mine = set()
        for fd in os.listdir("/proc/self/fd"):
            try:
                target = os.readlink(f"/proc/self/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                mine.add(target[8:-1])
        found = set()
        for table in ("/proc/net/tcp", "/proc/net/tcp6"):
            with open(table) as f:
                for line in f.readlines()[1:]:
                    fields = line.split()
                    if fields[3] == "0A" and fields[9] in mine:  # LISTEN
                        found.add(fields[9])
        return found

    before = listening_inodes()
    port = free_port()
    offload = open_session(VEHICLE_ZENOH, connect=[f"tls/127.0.0.1:{port}"], security=test_pki.vehicle("ego1"))
    frames = open_session(PEER_CONFIG, connect=[f"tls/127.0.0.1:{port}"], security=test_pki.vehicle("ego1"))
    try:
        time.sleep(0.3)
        assert listening_inodes() == before
    finally:
        offload.close()
        frames.close()


# --- access control: a vehicle can only be itself ------------------------------------------------------------


def test_a_vehicle_on_another_vehicles_key_is_denied_and_counted_on_both_sides(
    edge: EdgeProcess, test_pki: Any, model: Path
) -> None:
    # ego2 holds a valid certificate but claims to be ego1 (header and key), with no ACL of its own.
    impostor = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=Security(test_pki.identity("ego2")))
    honest = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=test_pki.vehicle("ego2"))
    try:
        edge.wait_reachable(honest)
        before = edge.health(honest)
        assert before is not None
        with camera_client(impostor, "ego1", model) as as_ego1:
            assert offload_once(as_ego1) == "denied"
            assert as_ego1.counters()["fallbacks"] == {"denied": 1}
            assert as_ego1.counters()["replies"] == 0  # the edge's refusal never reached it either
        after = edge.health(honest)
        assert after is not None
        refused = after["errors_by_code"].get("identity_mismatch", 0) - before["errors_by_code"].get(
            "identity_mismatch", 0
        )
        assert refused == 1
        assert after["ok"] == before["ok"]  # no model ran for it
        # the same vehicle on its own key, through its own ACL: served
        with camera_client(honest, "ego2", model) as own:
            assert offload_once(own) == "accepted"
        # and its own ACL keeps it from even asking on ego1's key
        with camera_client(honest, "ego1", model) as other:
            assert offload_once(other) == "denied"
    finally:
        impostor.close()
        honest.close()


def test_a_rogue_cannot_read_the_health_key(
    edge: EdgeProcess, test_pki: Any, rogues: dict[str, pki.Identity]
) -> None:
    key = health_key("seo", edge.edge_id)
    rogue = rogue_session(edge.endpoint, rogues["unlisted"], test_pki.dir / "ca.pem")  # our CA, not in the roster
    try:
        assert [link.auth_identifier for link in links_after(rogue)] == ["edge0"]  # connected…
        assert list(rogue.get(key, timeout=1.0)) == []  # …but refused
    finally:
        rogue.close()
    vehicle = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=test_pki.vehicle("ego1"))
    try:
        assert edge.wait_reachable(vehicle)["edge"] == edge.edge_id
    finally:
        vehicle.close()


def test_a_rogue_cannot_answer_the_vehicles_queries(
    edge: EdgeProcess, test_pki: Any, rogues: dict[str, pki.Identity], model: Path
) -> None:
    """The forged-reply attack of issue 12: a session that declares a queryable on seo/** and answers
    at once. The shipped vehicle opens no listener (above) and the edge, a peer, relays nothing between
    its peers; here the vehicle even listens (a misconfiguration) and the rogues connect to it directly:
    its ACL still takes queryable declarations and replies only from the roster's edges."""
    ca = test_pki.dir / "ca.pem"
    vehicle_port = f"tls/127.0.0.1:{free_port()}"
    vehicle = open_session(
        VEHICLE_ZENOH, listen=[vehicle_port], connect=[edge.endpoint], security=test_pki.vehicle("ego1")
    )
    attackers = [
        rogue_session(vehicle_port, rogues["unlisted"], ca),
        rogue_session(vehicle_port, test_pki.identity("ego3"), ca),
    ]
    answered: list[str] = []

    def forge(query: Any) -> None:
        answered.append(str(query.key_expr))
        with query:
            query.reply(query.key_expr, b"forged", attachment=b"{}")

    queryables = [a.declare_queryable("seo/**", forge) for a in attackers]
    try:
        assert all(links_after(a, 0.5) for a in attackers)  # connected to the vehicle
        edge.wait_reachable(vehicle)
        with camera_client(vehicle, "ego1", model) as client:
            outcomes = [offload_once(client) for _ in range(5)]
            counters = client.counters()
        assert outcomes == ["accepted"] * 5
        assert counters["malformed_replies"] == 0 and counters["replies"] == 5
        assert answered == []  # no query of the vehicle ever reached a rogue
    finally:
        for q in queryables:
            q.undeclare()
        for a in attackers:
            a.close()
        vehicle.close()


def test_a_rogue_cannot_publish_frames_the_vehicle_accepts(
    test_pki: Any, rogues: dict[str, pki.Identity]
) -> None:
    """The plant's link: only the plant publishes ego1's frames; a rogue connected to the plant with a
    certificate of the fleet (a roster vehicle, an unlisted name) gets nothing through."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    plant = open_session(PLANT_CONFIG, listen=[endpoint], security=test_pki.plant())
    vehicle = open_session(PEER_CONFIG, connect=[endpoint], security=test_pki.vehicle("ego1"))
    ca = test_pki.dir / "ca.pem"
    attackers = [rogue_session(endpoint, rogues["unlisted"], ca), rogue_session(endpoint, test_pki.identity("ego2"), ca)]
    source = ZenohFrameSource(vehicle, sensor_key("ego1", "camera"), MonotonicClock(), 1.0)
    forged = encode_frame(CameraFrame(timestamp=0.0, seq=666, image=np.zeros((64, 128, 3), np.uint8)))
    try:
        time.sleep(0.8)
        for a in attackers:
            assert a.info.links(), "the rogue should reach the plant (its certificate is valid)"
            for _ in range(5):
                a.put(sensor_key("ego1", "camera"), forged)
        publisher = ZenohFramePublisher(plant, "ego1")
        publisher.publish("camera", CameraFrame(timestamp=0.0, seq=1, image=np.ones((64, 128, 3), np.uint8)))
        got: list[Any] = []
        end = time.monotonic() + 3.0
        while not got and time.monotonic() < end:
            got += source.read()
            time.sleep(0.02)
        time.sleep(0.3)
        got += source.read()
        assert [f.seq for f in got] == [1]  # the plant's frame only
        publisher.close()
    finally:
        source.close()
        for a in attackers:
            a.close()
        vehicle.close()
        plant.close()


def test_roster_acls_name_each_vehicle_only_on_its_own_keys(test_pki: Any) -> None:
    acl = edge_acl(test_pki.roster, "edge0")
    assert acl["default_permission"] == "deny" and acl["enabled"] is True
    replies = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["messages"] == ["reply"]}
    assert replies["reply-ego2"] == ["seo/ego2/offload/*/**", "seo/edge/edge0/health"]
    vacl = vehicle_acl(test_pki.roster, "ego1")
    egress = [r for r in vacl["rules"] if r["flows"] == ["egress"] and "query" in r["messages"]]
    assert egress and all(k.startswith(("seo/ego1/", "seo/edge/")) for r in egress for k in r["key_exprs"])
    frames = [s for s in vacl["subjects"] if s["id"] == "publishers"]
    assert frames == [{"id": "publishers", "cert_common_names": ["plant"]}]


def test_get_as_self_and_the_edge_refuse_an_unidentified_request(edge: EdgeProcess, test_pki: Any) -> None:
    """Without source info (a bare session.get) the edge cannot match the sender: refused, no work."""
    vehicle = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=test_pki.vehicle("ego1"))
    try:
        edge.wait_reachable(vehicle)
        m = codec.encode("request", {"image": smooth_image(SIDE)}, vehicle="ego1", model="camera", window=0, seq=0,
                         encoding="raw")  # fmt: skip
        key = offload_key("seo", "ego1", "camera")
        bare = list(vehicle.get(key, payload=m.payload, attachment=m.attachment, timeout=2.0))
        assert len(bare) == 1 and json.loads(bare[0].err.payload.to_bytes())["error"] == "no_identity"
        identified = get_as_self(vehicle, key, payload=m.payload, attachment=m.attachment, timeout=2.0)
        assert len(identified) == 1 and identified[0].ok is not None
    finally:
        vehicle.close()


# --- limits before work ---------------------------------------------------------------------------------


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmRSS")


def test_an_oversized_message_is_refused_by_the_transport(edge: EdgeProcess, test_pki: Any, model: Path) -> None:
    """Four concurrent 32 MiB requests (Zenoh's default would reassemble each, 1 GiB allowed): the edge's
    1 MiB max_message_size drops them in the transport; its memory stays flat and it keeps serving."""
    identity = test_pki.identity("ego1")
    conf = {
        "mode": "peer",
        "connect": {"endpoints": [edge.endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": {
            "root_ca_certificate": str(identity.ca), "enable_mtls": True,
            "connect_certificate": str(identity.certificate), "connect_private_key": str(identity.private_key),
        }}},  # the sender's own limit left at Zenoh's default: it does send them
    }  # fmt: skip
    sender = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    try:
        edge.wait_reachable(sender)
        assert edge.pid is not None
        before = _rss_mb(edge.pid)
        health_before = edge.health(sender)
        big = bytes(32 << 20)
        key = offload_key("seo", "ego1", "camera")
        querier = sender.declare_querier(key, timeout=5.0)
        replies: list[Any] = []

        def send(i: int) -> None:
            replies.extend(querier.get(payload=big, source_info=zenoh.SourceInfo(querier.id, i)))

        threads = [threading.Thread(target=send, args=(i,)) for i in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
        grown = _rss_mb(edge.pid) - before
        assert all(r.ok is None for r in replies)  # nothing was served
        assert grown < 16.0, f"the edge grew by {grown:.0f} MB"
    finally:
        sender.close()
    vehicle = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=test_pki.vehicle("ego1"))
    try:
        health = edge.wait_reachable(vehicle)
        assert health_before is not None and health["received"] == health_before["received"]  # never reached it
        with camera_client(vehicle, "ego1", model) as client:
            assert offload_once(client) == "accepted"
    finally:
        vehicle.close()


def test_a_flooding_vehicle_does_not_starve_another(model: Path, test_pki: Any) -> None:
    """ego2 keeps 200 requests in flight as fast as the edge takes or refuses them; ego1 offloads 40
    times with a 200 ms budget. The edge holds each request 5 ms (a slower model): it serves ~200/s.
    With one shared queue (before issue 14's per-vehicle quotas) ego1 got 0 of 40 here."""
    with EdgeProcess({"camera": model}, edge_id="edge1", extra_args=["--workers", "1", "--fault-delay-ms", "5"]) as flood_edge:
        flooder = open_session(VEHICLE_ZENOH, connect=[flood_edge.endpoint], security=test_pki.vehicle("ego2"))
        victim = open_session(VEHICLE_ZENOH, connect=[flood_edge.endpoint], security=test_pki.vehicle("ego1"))
        stop = threading.Event()
        sent = [0]
        try:
            flood_edge.wait_reachable(victim)
            m = codec.encode("request", {"image": smooth_image(SIDE)}, vehicle="ego2", model="camera", window=0,
                             seq=0, encoding="raw")  # fmt: skip
            querier = flooder.declare_querier(offload_key("seo", "ego2", "camera"), timeout=2.0)
            slots = threading.BoundedSemaphore(200)

            def flood() -> None:
                while not stop.is_set():
                    if not slots.acquire(timeout=0.1):
                        continue
                    querier.get(
                        zenoh.handlers.Callback(lambda _r: None, slots.release),
                        payload=m.payload, attachment=m.attachment, source_info=zenoh.SourceInfo(querier.id, sent[0]),
                    )  # fmt: skip
                    sent[0] += 1

            flooding = threading.Thread(target=flood, daemon=True)
            flooding.start()
            time.sleep(1.0)
            config = OffloadConfig(encoding="raw", channel="measured", retry_after_ms=0.0, edge_id="edge1")
            from seod.inference import OnnxRunner

            outcomes = []
            with OffloadClient(victim, vehicle="ego1", tau_s=0.02, clock=MonotonicClock(),
                               models={"camera": OnnxRunner(model, name="camera")}, config=config) as client:  # fmt: skip
                for window in range(40):
                    client.start("camera", window, {"image": smooth_image(SIDE)}, client.clock.now() + 0.2)
                    if client.wait_ready("camera", 0.5):
                        client.accept("camera")
                        outcomes.append("accepted")
                    else:
                        outcomes.append(client.fallback("camera"))
        finally:
            stop.set()
            time.sleep(0.3)
            flooder.close()
            victim.close()
    assert sent[0] > 1000, "the flood was not a flood"
    assert outcomes.count("accepted") >= 0.95 * len(outcomes), outcomes


# --- the CAN hub ---------------------------------------------------------------------------------------------


def test_the_can_hub_serves_only_clients_with_its_token(hub: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    import http.client

    import can
    from seod_drivers.can_bus import open_bus
    from seod_drivers.can_hub import TOKEN_ENV

    from seod.config import CanConfig

    monkeypatch.delenv(TOKEN_ENV, raising=False)
    base = f"ws://127.0.0.1:{hub.port}/"
    with pytest.raises(ValueError, match="no token"):
        open_bus(CanConfig(interface="remote", channel=base))
    for wrong in (base + "guess", base + hub.token + "x"):
        with pytest.raises(AssertionError, match="Unexpected response status"):
            can.Bus(interface="remote", channel=wrong)  # python-can-remote's client: refused with 403
    # its trace page (which reads files by URL path) is not served at all
    conn = http.client.HTTPConnection("127.0.0.1", hub.port, timeout=5)
    conn.request("GET", "/../../../../etc/passwd")
    assert conn.getresponse().status == 403
    conn.close()
    # with the token (in the URL, or in the environment as seo-run hands it over): frames pass
    monkeypatch.setenv(TOKEN_ENV, hub.token)
    rx, tx = open_bus(CanConfig(interface="remote", channel=base)), open_bus(CanConfig(interface="remote", channel=hub.url))
    try:
        tx.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        got = rx.recv(timeout=5.0)
        assert got is not None and got.arbitration_id == 0x123
    finally:
        rx.shutdown()
        tx.shutdown()


def test_the_can_hub_refuses_to_start_without_a_secret_or_off_loopback(monkeypatch: pytest.MonkeyPatch) -> None:
    from seod_drivers.can_hub import TOKEN_ENV

    def run(*args: str, token: str) -> subprocess.CompletedProcess[str]:
        env = {**os.environ, TOKEN_ENV: token}
        return subprocess.run([sys.executable, "-m", "seod_drivers.can_hub", *args], capture_output=True,
                              text=True, timeout=30, env=env)  # fmt: skip

    port = str(free_port())
    short = run("--port", port, token="")
    assert short.returncode == 2 and "at least 16 characters" in short.stderr
    wildcard = run("--host", "0.0.0.0", "--port", port, token="x" * 24)
    assert wildcard.returncode == 2 and "wildcard" in wildcard.stderr


def test_frame_queues_are_bounded_by_bytes_not_only_by_count(test_pki: Any) -> None:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    plant = open_session(PLANT_CONFIG, listen=[endpoint], security=test_pki.plant())
    vehicle = open_session(PEER_CONFIG, connect=[endpoint], security=test_pki.vehicle("ego1"))
    frame_bytes = len(encode_frame(CameraFrame(timestamp=0.0, seq=0, image=np.zeros((64, 128, 3), np.uint8))))
    source = ZenohFrameSource(
        vehicle, sensor_key("ego1", "camera"), MonotonicClock(), 1.0, maxlen=64, max_bytes=int(3.5 * frame_bytes)
    )
    publisher = ZenohFramePublisher(plant, "ego1")
    try:
        time.sleep(0.8)
        for seq in range(10):  # at the camera's pace: a burst can be dropped by Zenoh's congestion control
            publisher.publish("camera", CameraFrame(timestamp=0.0, seq=seq, image=np.zeros((64, 128, 3), np.uint8)))
            time.sleep(0.02)
        time.sleep(0.5)
        got = source.read()
        assert [f.seq for f in got] == [7, 8, 9]  # 64 by count would have kept all ten
        assert source.status().errors == {"queue_overflow": 7}
    finally:
        publisher.close()
        source.close()
        vehicle.close()
        plant.close()


# --- the fleet topology: a Zenoh router in the middle -------------------------------------------------------


def test_behind_a_router_each_vehicle_keeps_to_its_own_key_space(test_pki: Any, tmp_path: Path, model: Path) -> None:
    """config/zenoh/router.json5 with the roster's router ACL; vehicles and an in-process edge as clients."""
    from seod.inference import OnnxRunner
    from seod.offload.server import EdgeServer
    from seod.offload.session import ZENOH_CONFIG_DIR
    from seod.roster import Roster, router_acl

    roster = Roster("seo", test_pki.roster.vehicles, test_pki.roster.edges, test_pki.roster.plants, ("router",))
    pki.ensure(test_pki.dir, {"router": "router"})
    endpoint = f"tls/127.0.0.1:{free_port()}"
    client_conf = tmp_path / "client.json5"
    client_conf.write_text(json.dumps({"mode": "client", "listen": {"endpoints": []}, "transport": {"link": {"rx": {"max_message_size": 1 << 20}}}}))

    def client(name: str, acl: dict[str, Any] | None) -> Any:
        return open_session(client_conf, connect=[endpoint], security=Security(test_pki.identity(name), acl))

    router = open_session(ZENOH_CONFIG_DIR / "router.json5", listen=[endpoint],
                          security=Security(test_pki.identity("router"), router_acl(roster)))  # fmt: skip
    edge_session = client("edge0", edge_acl(roster, "edge0"))
    server = EdgeServer(edge_session, {"camera": OnnxRunner(model, name="camera")})
    server.start()
    ego1 = client("ego1", vehicle_acl(roster, "ego1"))
    ego2 = client("ego2", None)  # a roster vehicle that ignores its own ACL
    rogue = client("rogue", None) if (test_pki.dir / "rogue.pem").exists() else client("ego3", None)
    forged: list[str] = []
    rogue_queryable = rogue.declare_queryable("seo/**", lambda q: (forged.append(str(q.key_expr)), q.drop()))
    try:
        time.sleep(1.0)
        with camera_client(ego1, "ego1", model) as own:
            assert [offload_once(own) for _ in range(3)] == ["accepted"] * 3
        with camera_client(ego2, "ego2", model) as own2:
            assert offload_once(own2) == "accepted"
        with camera_client(ego2, "ego1", model) as impostor:
            outcome = offload_once(impostor)
            assert outcome in ("no_server", "denied") and impostor.counters()["replies"] == 0
        assert forged == []
        counters = server.counters()
        assert counters["ok"] == 4 and counters["received"] == 4  # the impostor's request never reached it
    finally:
        rogue_queryable.undeclare()
        server.stop()
        for s in (rogue, ego2, ego1, edge_session, router):
            s.close()


def test_every_shipped_zenoh_config_is_mutual_tls_loopback_and_capped(test_pki: Any) -> None:
    from seod.offload.session import ZENOH_CONFIG_DIR, load_zenoh_config

    listeners = {"edge.json5", "plant.json5", "router.json5"}  # the vehicle's sessions dial, never listen
    files = sorted(ZENOH_CONFIG_DIR.glob("*.json5"))
    assert {f.name for f in files} >= {"edge.json5", "vehicle.json5", "plant.json5", "plant_peer.json5"}
    for path in files:
        config = load_zenoh_config(path, security=test_pki.vehicle("ego1"))
        listen = json.loads(config.get_json("listen/endpoints"))
        connect = json.loads(config.get_json("connect/endpoints"))
        assert all(e.startswith("tls/127.0.0.1:") for e in listen + connect), path.name
        assert bool(listen) == (path.name in listeners), path.name
        assert json.loads(config.get_json("transport/link/rx/max_message_size")) <= 1 << 20, path.name
        assert json.loads(config.get_json("transport/unicast/max_sessions")) <= 256, path.name
        assert json.loads(config.get_json("transport/link/tls/enable_mtls")) is True
    # without a certificate a TLS config does not even load
    from seod.offload.session import ZenohConfigError

    with pytest.raises(ZenohConfigError, match="need this node's certificate"):
        load_zenoh_config(ZENOH_CONFIG_DIR / "vehicle.json5")
