"""seo-fleet and seo-router as real processes: a router, edges and vehicle daemons on loopback, one edge
killed mid-run; and the pieces of seod.fleet on their own."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from seod.config import load_config
from seod.fleet import FleetError, aggregate, config_document, parse_kill, vehicle_config, vehicle_entry

INPROCESS = Path(__file__).resolve().parents[1] / "config" / "inprocess.yaml"


def test_a_vehicle_config_is_self_contained_and_only_differs_where_asked(tmp_path: Path) -> None:
    base = load_config(INPROCESS)
    zenoh = tmp_path / "veh7.json5"
    zenoh.write_text("{}")
    path = tmp_path / "veh7.yaml"
    path.write_text(yaml.safe_dump(vehicle_config(base, "veh7", seed=7, zenoh=zenoh)))
    derived = load_config(path)  # every path absolute: it loads from anywhere
    assert derived.vehicle == "veh7" and derived.offload.zenoh == zenoh
    assert derived.offload.discovery == "liveliness" and derived.offload.seed == 7
    assert all(p.driver_options.get("seed") == 7 for p in derived.pipelines if p.driver.startswith("sim_"))
    a, b = config_document(base), config_document(derived)
    assert {k for k in a if a[k] != b[k]} == {"vehicle", "pipelines", "offload", "actuator", "ground_truth"}
    assert [p["model"] for p in a["pipelines"]] == [p["model"] for p in b["pipelines"]]


def test_kill_edge_is_parsed_and_checked() -> None:
    assert parse_kill("edge2@3.5", ["edge1", "edge2"]) == ("edge2", 3.5)
    for bad in ("edge2", "edge2@", "@3", "edge2@-1", "edge2@nan", "edge9@1"):
        with pytest.raises(FleetError, match="--kill-edge"):
            parse_kill(bad, ["edge1", "edge2"])


def test_the_aggregate_is_fleet_wide_and_a_silent_daemon_is_not_counted_as_on_time() -> None:
    a = {"energy_j": {"baseline": 10.0, "seo": 2.0}, "accepted_offloads": 4, "offload_opportunities": 5, "late_outputs": 0}
    b = {"energy_j": {"baseline": 30.0, "seo": 10.0}, "accepted_offloads": 4, "offload_opportunities": 5, "late_outputs": 0}
    agg = aggregate([vehicle_entry("v1", a), vehicle_entry("v2", b)])
    assert agg["gain"] == pytest.approx(1 - 12 / 40) and agg["acceptance"] == pytest.approx(0.8)
    assert agg["fairness"] == pytest.approx(1.0) and agg["late_outputs"] == 0
    agg = aggregate([vehicle_entry("v1", a), vehicle_entry("v2", None)])
    assert agg["failed_vehicles"] == 1 and agg["late_outputs"] is None


@pytest.mark.integration
def test_a_fleet_with_an_edge_killed_mid_run(tmp_path: Path) -> None:
    out = tmp_path / "fleet"
    cmd = [sys.executable, "-m", "seod_tools.fleet", "--vehicles", "2", "--edges", "2", "--duration-s", "5",
           "--kill-edge", "edge1@2", "--out", str(out)]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads((out / "fleet.json").read_text())
    vehicles, edges, agg = report["vehicles"], report["edges"], report["aggregate"]
    assert [v["vehicle"] for v in vehicles] == ["veh1", "veh2"]
    assert [e["edge"] for e in edges] == ["edge1", "edge2"]
    for key in ("gain", "acceptance", "late_outputs", "fairness"):
        assert key in agg
    for v in vehicles:
        assert {"vehicle", "late_outputs", "edges_used", "energy_j", "offload_client"} <= set(v)
        assert v["offload_client"]["edges_lost"] == 1  # everyone saw edge1 go
        assert "edge2" in v["edges_used"]
    for e in edges:
        assert {"edge", "served", "would_miss", "overloaded", "utilisation"} <= set(e)
    assert edges[0]["killed_at_s"] is not None and edges[1]["killed_at_s"] is None
    assert agg["accepted"] > 0 and edges[1]["served"] > 0
    # On this shared 2-core machine a tick can stall past a window's promise: honest, and rare.
    assert agg["late_outputs"] <= 0.05 * agg["opportunities"], agg
    assert sorted(p.name for p in (out / "logs").iterdir()) == ["edge1.log", "edge2.log", "seo-router.log", "veh1.log", "veh2.log"]


def test_seo_fleet_refuses_a_bad_kill_in_one_line(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "seod_tools.fleet", "--edges", "1", "--kill-edge", "edge3@1", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2 and done.stderr.strip().count("\n") == 0 and "edge3" in done.stderr


def _router_pki(tmp_path: Path) -> dict[str, str]:
    """A PKI and roster with a router (the session's test roster has none): the env for seo-router."""
    from seod import pki
    from seod.offload.session import PKI_ENV, ROSTER_ENV
    from seod.roster import load_roster

    roster = tmp_path / "fleet.yaml"
    roster.write_text(yaml.safe_dump({"key_prefix": "seo", "vehicles": ["veh1", "veh2"], "edges": ["edge1"],
                                      "routers": ["router"]}))  # fmt: skip
    pki.ensure(tmp_path / "pki", load_roster(roster).nodes())  # type: ignore[arg-type]
    return {PKI_ENV: str(tmp_path / "pki"), ROSTER_ENV: str(roster)}


@pytest.mark.integration
def test_seo_router_serves_on_loopback_tls_and_stops_on_sigterm(tmp_path: Path) -> None:
    import os

    from seod.offload.process import free_port

    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "seod_tools.router", "--zenoh-listen", f"tls/127.0.0.1:{port}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, **_router_pki(tmp_path)},
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("seo-router: ready") and f"tls/127.0.0.1:{port}" in line, line
        proc.terminate()
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize("endpoint", ["tls/0.0.0.0:7999", "tls/[::]:7998", "tcp/127.0.0.1:7997"])
def test_seo_router_refuses_a_wildcard_or_plaintext_listener(endpoint: str, tmp_path: Path) -> None:
    import os

    done = subprocess.run(
        [sys.executable, "-m", "seod_tools.router", "--zenoh-listen", endpoint],
        capture_output=True, text=True, timeout=30, env={**os.environ, **_router_pki(tmp_path)},
    )  # fmt: skip
    assert done.returncode == 2 and done.stderr.startswith("seo-router: error:") and done.stderr.strip().count("\n") == 0


@pytest.mark.integration
def test_through_the_router_a_vehicle_keeps_to_its_own_keys(tmp_path: Path) -> None:
    """veh2, even with its own access control switched off, is not served on veh1's key, and cannot
    answer veh1's requests in place of the edge: the router's access control (from the roster) stops
    both. veh1 is served by the edge it addresses."""
    import os
    import time

    import numpy as np

    from seod import pki
    from seod.fleet import client_zenoh
    from seod.offload import codec
    from seod.offload.process import free_port
    from seod.offload.server import health_key, offload_key
    from seod.offload.session import Security, get_as_self, open_session
    from seod.roster import load_roster, vehicle_acl

    env = {**os.environ, **_router_pki(tmp_path)}
    port = free_port()
    client = tmp_path / "client.json5"
    client.write_text(client_zenoh(f"tls/127.0.0.1:{port}"))
    router = subprocess.Popen([sys.executable, "-m", "seod_tools.router", "--zenoh-listen", f"tls/127.0.0.1:{port}"],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)  # fmt: skip
    procs = [router]
    sessions: list[object] = []
    try:
        assert router.stdout is not None and router.stdout.readline().startswith("seo-router: ready")
        edge = subprocess.Popen([sys.executable, "-m", "seod_tools.edge", "--config", str(INPROCESS), "--zenoh-config",
                                 str(client), "--id", "edge1"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, env=env)  # fmt: skip
        procs.append(edge)
        assert edge.stdout is not None
        for line in edge.stdout:
            if line.startswith("seo-edge: ready"):
                break
        roster = load_roster(env["SEOD_ROSTER"])
        directory = Path(env["SEOD_PKI"])
        veh1 = open_session(client, security=Security(pki.Identity.of(directory, "veh1"), vehicle_acl(roster, "veh1")))
        rogue = open_session(client, security=Security(pki.Identity.of(directory, "veh2"), None))  # no ACL of its own
        sessions += [veh1, rogue]
        seen_by_rogue: list[str] = []

        def impersonate(query: object) -> None:
            seen_by_rogue.append(str(query.key_expr))  # type: ignore[attr-defined]
            query.reply(query.key_expr, b"forged")  # type: ignore[attr-defined]
            query.drop()  # type: ignore[attr-defined]

        forged = rogue.declare_queryable("seo/*/offload/camera/edge1", impersonate)  # pretends to be edge1
        deadline = time.monotonic() + 15
        while not get_as_self(veh1, health_key("seo", "edge1"), timeout=0.5):
            assert time.monotonic() < deadline, "edge1 not reachable through the router"
        image = np.zeros((1, 64, 128, 3), dtype=np.uint8)

        def ask(session: object, vehicle: str) -> list[object]:
            m = codec.encode("request", {"image": image}, vehicle=vehicle, model="camera", window=0, seq=1,
                             budget_ms=2000.0)  # fmt: skip
            return get_as_self(session, offload_key("seo", vehicle, "camera", "edge1"), payload=m.payload,
                               attachment=m.attachment, timeout=2.0)  # fmt: skip

        mine = ask(veh1, "veh1")
        while not mine and time.monotonic() < deadline:  # the addressed queryable may still be propagating
            mine = ask(veh1, "veh1")
        assert len(mine) == 1, (mine, seen_by_rogue)
        assert mine[0].ok is not None  # type: ignore[attr-defined]
        header, _ = codec.decode(mine[0].ok.attachment.to_bytes(), mine[0].ok.payload.to_bytes(), kind="reply")  # type: ignore[attr-defined]
        assert header.vehicle == "veh1"  # the edge's reply, not the forged one
        assert seen_by_rogue == []  # the router never routed veh1's request to the impostor
        forged.undeclare()  # (else the rogue's own query below would be answered by itself, locally)
        assert ask(rogue, "veh1") == []  # the router refuses veh2's query on veh1's key
    finally:
        for s in sessions:
            s.close()  # type: ignore[attr-defined]
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
