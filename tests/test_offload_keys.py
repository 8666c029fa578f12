"""The one key space (seod.keyspace): builders and parsers agree, and the roster's ACL admits exactly the
keys the builders make for each role — checked with Zenoh's own key-expression matching."""

from __future__ import annotations

import itertools
import subprocess
import sys
from typing import Any

import zenoh
from hypothesis import given
from hypothesis import strategies as st

from seod.keyspace import KeySpace, OffloadKey
from seod.roster import Roster, edge_acl, plant_acl, router_acl, vehicle_acl

ROSTER = Roster("seo", vehicles=("ego1", "ego2"), edges=("edge0", "edge1"), plants=("plant",), routers=())
ROUTED = Roster(
    "seo", vehicles=("ego1", "ego2"), edges=("edge0", "edge1"), plants=("plant",), routers=("r1",)
)
KEYS = KeySpace("seo")
MODELS = ("camera", "lidar")
SENSORS = ("camera", "lidar", "radar")

chunk = st.from_regex(r"[a-z][a-z0-9_-]{0,11}", fullmatch=True)


def offload_keys(vehicle: str) -> set[str]:
    return {KEYS.offload(vehicle, m, e) for m in MODELS for e in (None, *ROSTER.edges)}


def frame_keys(vehicle: str) -> set[str]:
    return {KEYS.sensor(vehicle, s) for s in SENSORS} | {KEYS.truth(vehicle)}


HEALTH = {KEYS.health(e) for e in ROSTER.edges}
ALIVE = {KEYS.alive(e) for e in ROSTER.edges}
#: Every key the builders make for this roster, and keys no builder makes (another prefix, other chunks).
BUILT = set().union(*(offload_keys(v) | frame_keys(v) for v in ROSTER.vehicles)) | HEALTH | ALIVE
FOREIGN = {
    "other/ego1/offload/camera", "seo/ego1/control/camera", "seo/ego1/offload", "seo/edge/edge0/config",
    "seo/ego1/sensor/camera/raw", "seo/ego1/truth/x", "seo/ego3x/secret",
}  # fmt: skip
UNIVERSE = BUILT | FOREIGN


def admitted(acl: dict[str, Any], rule_id: str) -> set[str]:
    """The keys of UNIVERSE that rule `rule_id` of `acl` lets through (Zenoh's `includes`)."""
    (rule,) = [r for r in acl["rules"] if r["id"] == rule_id]
    patterns = [zenoh.KeyExpr(p) for p in rule["key_exprs"]]
    return {k for k in UNIVERSE if any(p.includes(zenoh.KeyExpr(k)) for p in patterns)}


@given(prefix=st.lists(chunk, min_size=1, max_size=3).map("/".join), vehicle=chunk, model=chunk,
       edge=st.none() | chunk)  # fmt: skip
def test_every_built_key_parses_back_to_what_built_it(
    prefix: str, vehicle: str, model: str, edge: str | None
) -> None:
    keys = KeySpace(prefix)
    assert keys.parse_offload(keys.offload(vehicle, model, edge)) == OffloadKey(vehicle, model, edge)
    if edge is not None:
        assert keys.edge_of_alive(keys.alive(edge)) == edge
        assert keys.edge_of_health(keys.health(edge)) == edge
        assert keys.parse_offload(keys.offload(vehicle, model, edge), edge=edge) == OffloadKey(
            vehicle, model, edge
        )
        assert keys.parse_offload(keys.offload(vehicle, model, edge), edge=edge + "x") is None
        assert keys.edge_of_alive(keys.health(edge)) is None
    assert KeySpace(prefix + "x").parse_offload(keys.offload(vehicle, model, edge)) is None
    assert keys.edge_of_alive(keys.offload(vehicle, model, edge)) is None


def test_an_edge_serves_every_vehicles_plain_key_and_only_the_keys_addressed_to_itself() -> None:
    for model in MODELS:
        plain, addressed = (zenoh.KeyExpr(k) for k in KEYS.served(model, "edge0"))
        for key in BUILT:
            parsed = KEYS.parse_offload(key)
            served = plain.intersects(zenoh.KeyExpr(key)) or addressed.intersects(zenoh.KeyExpr(key))
            expected = parsed is not None and parsed.model == model and parsed.edge in (None, "edge0")
            assert served == expected, key


def test_the_vehicle_acl_admits_exactly_its_own_keys() -> None:
    acl = vehicle_acl(ROSTER, "ego1")
    assert admitted(acl, "queries") == offload_keys("ego1") | HEALTH
    assert admitted(acl, "edge-replies") == offload_keys("ego1") | HEALTH
    assert admitted(acl, "edge-declares") == offload_keys("ego1") | offload_keys("ego2") | HEALTH
    assert admitted(acl, "edges-alive") == ALIVE
    assert admitted(acl, "watch-edges") == ALIVE
    assert admitted(acl, "frames") == frame_keys("ego1")
    assert admitted(acl, "subscribe") == frame_keys("ego1")


def test_the_edge_acl_admits_each_vehicles_requests_only_on_its_keys_and_replies_likewise() -> None:
    acl = edge_acl(ROSTER, "edge0")
    requests = offload_keys("ego1") | offload_keys("ego2")
    assert admitted(acl, "serve") == requests | {KEYS.health("edge0")}
    assert admitted(acl, "liveliness") == {KEYS.alive("edge0")}
    for v in ROSTER.vehicles:  # issue 23: per-vehicle ingress, bound to that vehicle's certificate
        assert admitted(acl, f"queries-{v}") == offload_keys(v) | {KEYS.health("edge0")}
        assert admitted(acl, f"reply-{v}") == offload_keys(v) | {KEYS.health("edge0")}
        subjects = {sub["id"]: sub["cert_common_names"] for sub in acl["subjects"]}
        assert subjects[f"vehicle-{v}"] == [v]


def test_the_plant_and_router_acls_keep_each_identity_to_its_key_space() -> None:
    plant = plant_acl(ROSTER, "plant")
    for v in ROSTER.vehicles:
        assert admitted(plant, f"frames-{v}") == frame_keys(v)
    router = router_acl(ROUTED)
    assert admitted(router, "edges-serve") == offload_keys("ego1") | offload_keys("ego2") | HEALTH
    assert admitted(router, "edges-alive") == ALIVE
    assert admitted(router, "plants-publish") == frame_keys("ego1") | frame_keys("ego2")
    for v in ROSTER.vehicles:
        assert admitted(router, f"{v}-queries") == offload_keys(v) | HEALTH
        assert admitted(router, f"{v}-frames") == frame_keys(v)
    assert admitted(edge_acl(ROUTED, "edge0"), "router") == BUILT | {
        k for k in FOREIGN if k.startswith("seo/")
    }


def test_every_key_pattern_of_every_acl_is_one_the_key_space_makes() -> None:
    """No ACL spells a key by hand: each pattern is a KeySpace pattern for some id (or `*`)."""
    ids = (*ROUTED.vehicles, *ROUTED.edges, "*")
    made = {KEYS.offload_of(i) for i in ids} | {KEYS.health(i) for i in ids} | {KEYS.alive(i) for i in ids}
    made |= set(itertools.chain.from_iterable(KEYS.frames_of(i) for i in ids)) | {KEYS.everything()}
    acls = [
        vehicle_acl(ROUTED, "ego1"),
        edge_acl(ROUTED, "edge0"),
        plant_acl(ROUTED, "plant"),
        router_acl(ROUTED),
    ]
    patterns = {p for acl in acls for rule in acl["rules"] for p in rule["key_exprs"]}
    assert patterns <= made, patterns - made


def test_no_module_spells_a_zenoh_key_outside_the_key_space() -> None:
    """The key scheme lives in seod/keyspace.py only (a grep: an f-string building `…/offload/…`,
    `…/edge/…`, `…/sensor/…` or `…/truth` anywhere else in the shipped code is a second spelling)."""
    found = subprocess.run(
        ["git", "grep", "-nE", r"f\"\{([a-z_.]*prefix[a-z_.]*|p)\}/[^\"]*(offload|edge|sensor|truth|health|alive)",
         "--", "seod", "drivers", "sim", "tools", "experiments"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert found.returncode in (0, 1), found.stderr
    lines = [line for line in found.stdout.splitlines() if not line.startswith("seod/keyspace.py")]
    assert lines == [], "\n".join(lines) + f"\n({sys.executable})"
