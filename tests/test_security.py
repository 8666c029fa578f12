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
    assert identity.certificate.parent == d / "ego1" and not (d / "ego1" / "ca.key").exists()
    ca_key = d / "ca" / "ca.key"  # the CA key apart from every node's directory
    for key in (ca_key, identity.private_key):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
    for directory in (d, d / "ca", d / "ego1"):
        assert stat.S_IMODE(directory.stat().st_mode) == 0o700, directory
    info = pki.inspect(identity.certificate)
    assert (info.name, info.role, info.issuer) == ("ego1", "vehicle", "seod fleet CA")
    assert "seod:vehicle:ego1" in info.uris
    assert pki.check_identity(identity, "vehicle").role == "vehicle"
    with pytest.raises(pki.PkiError, match="a vehicle certificate, used as a edge"):
        pki.check_identity(identity, "edge")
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


def test_pki_bounds_validity_and_refuses_open_directories(tmp_path: Path) -> None:
    d = tmp_path / "pki"
    with pytest.raises(pki.PkiError, match="validity of 36500 days"):
        pki.init_ca(d, days=36500)
    pki.init_ca(d, days=200)
    with pytest.raises(pki.PkiError, match="validity of 36500 days"):
        pki.issue(d, "ego1", role="vehicle", days=36500)
    with pytest.raises(pki.PkiError, match="outlive the CA"):
        pki.issue(d, "ego1", role="vehicle", days=300)
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o755)
    with pytest.raises(pki.PkiError, match="mode 0755"):
        pki.init_ca(shared)
    assert stat.S_IMODE(shared.stat().st_mode) == 0o755, "an existing directory is never chmod-ed"


def test_pki_ca_key_can_be_encrypted(tmp_path: Path) -> None:
    d = tmp_path / "pki"
    pki.init_ca(d, passphrase=b"correct horse")
    assert b"ENCRYPTED" in (d / "ca" / "ca.key").read_bytes()
    with pytest.raises(pki.PkiError, match="do not load"):
        pki.issue(d, "ego1", role="vehicle")
    with pytest.raises(pki.PkiError, match="do not load"):
        pki.issue(d, "ego1", role="vehicle", passphrase=b"wrong")
    assert pki.issue(d, "ego1", role="vehicle", passphrase=b"correct horse").missing() == []


def test_a_certificate_without_its_role_or_of_another_ca_is_refused_by_the_loader(
    tmp_path: Path, test_pki: Any
) -> None:
    """Issue 23: the role is bound into the certificate and the one Zenoh loader checks it."""
    from seod.offload.session import ZenohConfigError, load_zenoh_config

    with pytest.raises(ZenohConfigError, match="a vehicle certificate, used as a edge"):
        load_zenoh_config(VEHICLE_ZENOH, security=Security(test_pki.identity("ego1"), None, "edge"))
    mixed = tmp_path / "mixed"
    mixed.mkdir(mode=0o700)
    other = tmp_path / "other"
    pki.init_ca(other, common_name="someone else's CA")
    foreign = pki.issue(other, "ego1", role="vehicle")
    for f in ("ego1.pem", "ego1.key"):
        (mixed / f).write_bytes((foreign.certificate.parent / f).read_bytes())
    (mixed / "ca.pem").write_bytes(test_pki.identity("ego1").ca.read_bytes())
    (mixed / "ego1.key").chmod(0o600)
    with pytest.raises(ZenohConfigError, match=r"not (signed by|a certificate of) the CA"):
        load_zenoh_config(VEHICLE_ZENOH, security=Security(pki.Identity(
            mixed / "ca.pem", mixed / "ego1.pem", mixed / "ego1.key", "ego1")))  # fmt: skip


def test_seo_pki_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from seod_tools import pki as pki_cli

    def run(
        *args: str,
    ) -> subprocess.CompletedProcess[str]:  # in-process: the same main() as the console script
        code = pki_cli.main(list(args))
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess(list(args), code, out, err)

    d = str(tmp_path / "fleet")
    assert run("init", d).returncode == 0
    assert run("issue", d, "edge0", "--role", "edge").returncode == 0
    shown = run("show", f"{d}/edge0/edge0.pem")
    assert shown.returncode == 0 and json.loads(shown.stdout)["name"] == "edge0"
    assert json.loads(shown.stdout)["role"] == "edge"
    again = run("issue", d, "edge0", "--role", "edge")
    assert again.returncode == 2 and again.stderr.count("\n") == 1 and "not re-issuing" in again.stderr
    bad = run("issue", d, "a/b", "--role", "vehicle")
    assert bad.returncode == 2 and "vehicles" in bad.stderr  # not in the roster
    router_as_vehicle = run("issue", d, "router", "--role", "vehicle")  # issue 23: the role is the roster's
    assert router_as_vehicle.returncode == 2 and "'router'" in router_as_vehicle.stderr
    assert not Path(d, "router").exists()
    too_long = run("issue", d, "ego2", "--role", "vehicle", "--days", "36500")
    assert too_long.returncode == 2 and "36500" in too_long.stderr
    dev = run("dev", d)  # what seo-run uses: vehicle, edge, plant; no router where none runs
    assert (
        dev.returncode == 0 and "edge0" not in dev.stdout and "ego1" in dev.stdout and "plant" in dev.stdout
    )
    assert not Path(d, "router").exists() and not Path(d, "ego2").exists()
    assert run("dev", d).stdout.strip().endswith("nothing (all present)")
    from seod.roster import DEFAULT_ROSTER

    fleet = run("dev", d, "--fleet", "--roster", str(DEFAULT_ROSTER))  # the shipped fleet has a router
    assert fleet.returncode == 0 and "router" in fleet.stdout
    revoking = tmp_path / "revoking.yaml"
    revoking.write_text("vehicles: [ego1, ego9]\nedges: [edge0]\nplants: [plant]\nrevoked: [ego9]\n")
    revoked = run("issue", d, "ego9", "--role", "vehicle", "--roster", str(revoking))
    assert revoked.returncode == 2 and "revoked" in revoked.stderr and not Path(d, "ego9").exists()


def test_a_revoked_id_is_in_no_access_rule_and_cannot_start(tmp_path: Path) -> None:
    from seod.config import ConfigError
    from seod.roster import edge_acl, load_roster, router_acl

    path = tmp_path / "fleet.yaml"
    path.write_text(
        "vehicles: [ego1, ego2]\nedges: [edge0]\nplants: [plant]\nrouters: [r1]\nrevoked: [ego2]\n"
    )
    roster = load_roster(path)
    assert roster.vehicles == ("ego1",) and roster.revoked == ("ego2",)
    for acl in (edge_acl(roster, "edge0"), vehicle_acl(roster, "ego1"), router_acl(roster)):
        assert all("ego2" not in s["cert_common_names"] for s in acl["subjects"])
    with pytest.raises(ConfigError, match="revoked"):
        roster.require("ego2", "vehicle")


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
    # A vehicle of the fleet dials at the same moment: once it is served, the rogue had as long to get a
    # link as an honest peer needs (and more: 0.2 s on top), and the edge is shown fine and serving.
    good = open_session(VEHICLE_ZENOH, connect=[endpoint], security=test_pki.vehicle("ego1"))
    try:
        assert edge.wait_reachable(good)["edge"] == edge.edge_id
        assert links_after(session, wait_s=0.2) == []
        assert list(session.get(health_key("seo", edge.edge_id), timeout=0.5)) == []
    finally:
        good.close()
        session.close()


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
    offload = open_session(
        VEHICLE_ZENOH, connect=[f"tls/127.0.0.1:{port}"], security=test_pki.vehicle("ego1")
    )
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
    impostor = open_session(
        VEHICLE_ZENOH, connect=[edge.endpoint], security=Security(test_pki.identity("ego2"))
    )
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
        # issue 23: the edge's per-vehicle ingress rules refuse it before it reaches the edge's code
        assert after["received"] == before["received"] and after["ok"] == before["ok"]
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
    rogue = rogue_session(
        edge.endpoint, rogues["unlisted"], test_pki.dir / "ca.pem"
    )  # our CA, not in the roster
    try:
        # The TLS handshake passes (our CA), then seo-edge closes every link of a certificate that is no
        # roster id as it opens (Zenoh re-dials at once): never continuously connected, nothing answered.
        samples = []
        for _ in range(10):
            samples.append([link.auth_identifier for link in rogue.info.links()])
            time.sleep(0.1)
        assert not all(samples) and all(s in ([], ["edge0"]) for s in samples), samples
        assert list(rogue.get(key, timeout=1.0)) == []  # refused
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
    attackers = [
        rogue_session(endpoint, rogues["unlisted"], ca),
        rogue_session(endpoint, test_pki.identity("ego2"), ca),
    ]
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


def router_mode_session(endpoint: str, identity: pki.Identity) -> Any:
    """A roster vehicle's certificate, its session opened as a Zenoh *router* (the red team's trick)."""
    tls = {
        "root_ca_certificate": str(identity.ca), "connect_certificate": str(identity.certificate),
        "connect_private_key": str(identity.private_key), "enable_mtls": True,
    }  # fmt: skip
    conf = {
        "mode": "router", "listen": {"endpoints": []}, "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": tls}, "shared_memory": {"enabled": False}},
    }  # fmt: skip
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def test_a_vehicle_that_declares_itself_a_router_is_still_only_itself(
    edge: EdgeProcess, test_pki: Any, model: Path
) -> None:
    """Issue 23, item 2: ego2 opening its session with mode "router" was served on ego1's key and on
    invented names (ghost001), and while it was connected even a peer-mode vehicle was. Now "routed" is
    trusted only on a roster router's certificate, the edge's ingress rules are per vehicle, and only
    roster names get state; the health reply shows ego1 its own figures only."""
    rogue = router_mode_session(edge.endpoint, test_pki.identity("ego2"))
    other = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=Security(test_pki.identity("ego3")))
    honest = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=test_pki.vehicle("ego1"))

    def health_as_ego1() -> dict[str, Any] | None:  # with ego1's source info: its own figures
        for reply in get_as_self(honest, health_key("seo", edge.edge_id), timeout=2.0):
            if reply.ok is not None:
                body: dict[str, Any] = json.loads(reply.ok.payload.to_bytes())
                return body
        return None

    try:
        edge.wait_reachable(honest)
        time.sleep(0.5)  # the rogue's and the other's sessions are up
        before = health_as_ego1()
        assert before is not None
        for session, vehicle in ((rogue, "ego1"), (rogue, "ghost001"), (other, "ego1")):
            with camera_client(session, vehicle, model) as client:
                assert offload_once(client) in ("denied", "no_server"), (vehicle, session is rogue)
        after = health_as_ego1()
        assert after is not None
        assert after["received"] == before["received"], "a request on someone else's key reached the edge"
        assert after["served_to_you"] == before["served_to_you"]  # (the module's edge served ego1 before)
        text = json.dumps(after)
        assert "pid" not in after and "served_by_vehicle" not in after
        assert all(name not in text for name in ("ego2", "ego3", "ghost001"))
        with camera_client(honest, "ego1", model) as own:
            assert offload_once(own) == "accepted"
        assert (health_as_ego1() or {})["served_to_you"] == after["served_to_you"] + 1
        anonymous = [json.loads(r.ok.payload.to_bytes()) for r in honest.get(health_key("seo", edge.edge_id), timeout=2.0)
                     if r.ok is not None]  # fmt: skip
        assert anonymous and anonymous[0]["served_to_you"] is None  # no source info: nobody's figures
    finally:
        for s in (rogue, other, honest):
            s.close()


def test_the_edge_identity_check_trusts_routing_only_on_a_router_certificate() -> None:
    """The check itself (seod.offload.edge_identity) on Zenoh's session info as 1.10 exposes it."""
    from types import SimpleNamespace as NS

    from seod.offload.codec import CodecError
    from seod.offload.edge_identity import check_identity

    def session(*links: tuple[str, str, str]) -> Any:  # (zid, certificate CN, declared whatami)
        return NS(info=NS(links=lambda: [NS(zid=z, auth_identifier=cn) for z, cn, _ in links],
                          transports=lambda: [NS(zid=z, whatami=w) for z, _, w in links]))  # fmt: skip

    unsourced = NS(source_info=None)
    from_ego2 = NS(source_info=NS(source_id=NS(zid="b")))
    self_declared = session(("b", "ego2", "router"))  # ego2 opened its session as a router
    for query in (unsourced, from_ego2):
        with pytest.raises(CodecError) as refused:
            check_identity(self_declared, query, "ego1", {"ego1", "ego2"}, {"r1"})
        assert refused.value.code in ("no_identity", "identity_mismatch")
    with pytest.raises(CodecError, match="unknown_vehicle"):
        check_identity(session(("r", "r1", "router")), unsourced, "ghost001", {"ego1", "ego2"}, {"r1"})
    check_identity(
        session(("r", "r1", "router")), unsourced, "ego1", {"ego1", "ego2"}, {"r1"}
    )  # routed: the router's ACL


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


def test_an_oversized_message_is_refused_by_the_transport(
    edge: EdgeProcess, test_pki: Any, model: Path
) -> None:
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
        assert (
            health_before is not None and health["received"] == health_before["received"]
        )  # never reached it
        with camera_client(vehicle, "ego1", model) as client:
            assert offload_once(client) == "accepted"
    finally:
        vehicle.close()


def test_a_flooding_vehicle_does_not_starve_another(model: Path, test_pki: Any) -> None:
    """ego2 keeps 200 requests in flight as fast as the edge takes or refuses them; ego1 offloads 40
    times with a 200 ms budget. The edge holds each request 5 ms (a slower model): it serves ~200/s.
    With one shared queue (before issue 14's per-vehicle quotas) ego1 got 0 of 40 here."""
    with EdgeProcess(
        {"camera": model}, edge_id="edge1", extra_args=["--workers", "1", "--fault-delay-ms", "5"]
    ) as flood_edge:
        flooder = open_session(
            VEHICLE_ZENOH, connect=[flood_edge.endpoint], security=test_pki.vehicle("ego2")
        )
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
            # A flood is more than the edge serves (~200/s): under CPU load the flooder itself may be slow
            # to get there (985 of 1,000 in one run), so ego1's measurement starts once it has.
            deadline = time.monotonic() + 15.0
            while sent[0] <= 1000 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert sent[0] > 1000, "the flood was not a flood"
            before = sent[0]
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
    assert sent[0] - before > 5 * len(outcomes), "the flood did not go on while ego1 offloaded"
    assert outcomes.count("accepted") >= 0.95 * len(outcomes), outcomes


def test_frame_queues_are_bounded_by_bytes_not_only_by_count(test_pki: Any) -> None:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    plant = open_session(PLANT_CONFIG, listen=[endpoint], security=test_pki.plant())
    vehicle = open_session(PEER_CONFIG, connect=[endpoint], security=test_pki.vehicle("ego1"))
    frame_bytes = len(encode_frame(CameraFrame(timestamp=0.0, seq=0, image=np.zeros((64, 128, 3), np.uint8))))
    source = ZenohFrameSource(
        vehicle,
        sensor_key("ego1", "camera"),
        MonotonicClock(),
        1.0,
        maxlen=64,
        max_bytes=int(3.5 * frame_bytes),
    )
    publisher = ZenohFramePublisher(plant, "ego1")
    try:
        time.sleep(0.8)
        for seq in range(10):  # at the camera's pace: a burst can be dropped by Zenoh's congestion control
            publisher.publish(
                "camera", CameraFrame(timestamp=0.0, seq=seq, image=np.zeros((64, 128, 3), np.uint8))
            )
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


def test_behind_a_router_each_vehicle_keeps_to_its_own_key_space(
    test_pki: Any, tmp_path: Path, model: Path
) -> None:
    """config/zenoh/router.json5 with the roster's router ACL; vehicles and an in-process edge as clients."""
    from seod.inference import OnnxRunner
    from seod.offload.server import EdgeServer
    from seod.offload.session import ZENOH_CONFIG_DIR
    from seod.roster import Roster, router_acl

    roster = Roster(
        "seo", test_pki.roster.vehicles, test_pki.roster.edges, test_pki.roster.plants, ("router",)
    )
    pki.ensure(test_pki.dir, {"router": "router"})
    endpoint = f"tls/127.0.0.1:{free_port()}"
    client_conf = tmp_path / "client.json5"
    client_conf.write_text(
        json.dumps(
            {
                "mode": "client",
                "listen": {"endpoints": []},
                "transport": {"link": {"rx": {"max_message_size": 1 << 20}}},
            }
        )
    )

    def client(name: str, acl: dict[str, Any] | None) -> Any:
        return open_session(client_conf, connect=[endpoint], security=Security(test_pki.identity(name), acl))

    router = open_session(ZENOH_CONFIG_DIR / "router.json5", listen=[endpoint],
                          security=Security(test_pki.identity("router"), router_acl(roster)))  # fmt: skip
    edge_session = client("edge0", edge_acl(roster, "edge0"))
    server = EdgeServer(edge_session, {"camera": OnnxRunner(model, name="camera")}, roster=roster)
    server.start()
    ego1 = client("ego1", vehicle_acl(roster, "ego1"))
    ego2 = client("ego2", None)  # a roster vehicle that ignores its own ACL
    rogue = client("rogue", None) if (test_pki.dir / "rogue" / "rogue.pem").exists() else client("ego3", None)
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
