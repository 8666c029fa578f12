"""The fleet roster (who exists) and the Zenoh access control generated from it (who may do what).

    key_prefix: seo
    vehicles: [ego1, ego2]
    edges: [edge0]
    plants: [plant]        # simulated vehicles on a bench: they publish sensor frames to vehicles
    routers: []            # Zenoh routers (fleet topology)
    revoked: [ego9]        # ids whose certificates must no longer be accepted (seod.pki: revocation)

A revoked id is dropped from every list at load, so it is in no access rule of any session (edge, vehicle,
plant, router: the certificate still verifies, but it is allowed nothing) and no node starts as it.
Every id is a certificate common name (seod.pki) and a key-expression chunk (seod.names). Each
node's session gets an `access_control` block with `default_permission: deny`, naming peers by
`cert_common_names`; a message is let through only where a rule below allows it:

- edge E: queries from vehicle V only on `<p>/V/offload/*` and on `<p>/edge/E/health` come in; the
  edge declares its queryables to vehicles; a reply (or error reply) goes to vehicle V only on
  `<p>/V/offload/*` and on E's health key. So V never receives anything for another vehicle's key; the
  edge itself refuses such a request before any work and counts it (seod.offload.server), because its
  ACL let the query in.
- vehicle V: queries go out only on `<p>/V/offload/*` and edges' health keys; replies and queryable
  declarations come in only from edges; sensor frames and truth (`<p>/V/sensor/*`, `<p>/V/truth`) come
  in only from plants. Nothing else reaches the daemon.
- plant P: vehicle V may subscribe to V's frames only; P publishes V's frames to V only.
- router R: vehicles, edges and plants with the same per-identity key spaces (see `router_acl`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from seod import resources
from seod.config import ConfigError, load_yaml
from seod.keyspace import KeySpace
from seod.names import NAME_RULE, name_problem
from seod.pki import Role

DEFAULT_ROSTER = resources.config_dir() / "fleet.yaml"


@dataclass(frozen=True)
class Roster:
    key_prefix: str = "seo"
    vehicles: tuple[str, ...] = ()
    edges: tuple[str, ...] = ()
    plants: tuple[str, ...] = ()
    routers: tuple[str, ...] = ()
    source: Path = field(default=Path("<memory>"), compare=False)
    revoked: tuple[str, ...] = ()

    def role_of(self, name: str) -> str | None:
        for role, names in (
            ("vehicle", self.vehicles),
            ("edge", self.edges),
            ("plant", self.plants),
            ("router", self.routers),
        ):
            if name in names:
                return role
        return None

    def nodes(self) -> dict[str, Role]:
        """name → role, for seod.pki.ensure."""
        out: dict[str, Role] = {}
        roles: tuple[tuple[Role, tuple[str, ...]], ...] = (
            ("vehicle", self.vehicles), ("edge", self.edges), ("plant", self.plants), ("router", self.routers),
        )  # fmt: skip
        for role, names in roles:
            out.update(dict.fromkeys(names, role))
        return out

    def require(self, name: str, role: str) -> None:
        if name in self.revoked:
            raise ConfigError(self.source, "revoked", f"a list without {name!r} (this node's id is revoked)")
        if self.role_of(name) != role:
            raise ConfigError(self.source, f"{role}s", f"a list naming {name!r} (this node's id)")


def load_roster(path: Path | str = DEFAULT_ROSTER) -> Roster:
    path = Path(path)
    data = load_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(
            path, "", "a mapping with key_prefix, vehicles, edges, plants, routers, revoked", data
        )
    unknown = set(data) - {"key_prefix", "vehicles", "edges", "plants", "routers", "revoked"}
    if unknown:
        raise ConfigError(
            path, sorted(unknown)[0], "one of key_prefix, vehicles, edges, plants, routers, revoked"
        )
    prefix = data.get("key_prefix", "seo")
    if name_problem(prefix):
        raise ConfigError(path, "key_prefix", NAME_RULE, prefix)
    lists: dict[str, tuple[str, ...]] = {}
    seen: dict[str, str] = {}
    for key in ("vehicles", "edges", "plants", "routers"):
        names = data.get(key) or []
        if not isinstance(names, list):
            raise ConfigError(path, key, "a list of ids", names)
        for i, name in enumerate(names):
            if name_problem(name):
                raise ConfigError(path, f"{key}[{i}]", NAME_RULE, name)
            if name in seen:
                raise ConfigError(path, f"{key}[{i}]", f"an id used once (already in {seen[name]})", name)
            seen[name] = key
        lists[key] = tuple(names)
    revoked = data.get("revoked") or []
    if not isinstance(revoked, list) or any(name_problem(n) for n in revoked):
        raise ConfigError(path, "revoked", f"a list of ids ({NAME_RULE})", revoked)
    kept = {k: tuple(n for n in v if n not in revoked) for k, v in lists.items()}
    return Roster(
        prefix, kept["vehicles"], kept["edges"], kept["plants"], kept["routers"], path, tuple(revoked)
    )


# --- access control -----------------------------------------------------------------------------------


class _Acl:
    def __init__(self) -> None:
        self.rules: list[dict[str, Any]] = []
        self.subjects: dict[str, list[str]] = {}  # subject id → common names
        self.policies: list[dict[str, Any]] = []

    def allow(
        self, rule_id: str, messages: list[str], flows: list[str], keys: list[str], subject: str,
        names: tuple[str, ...] | list[str],
    ) -> None:  # fmt: skip
        if not names:
            return  # nobody in that role: no rule (an empty subject matches nothing but is refused)
        self.rules.append(
            {"id": rule_id, "messages": messages, "flows": flows, "key_exprs": keys, "permission": "allow"}
        )
        self.subjects.setdefault(subject, list(names))
        self.policies.append({"id": f"{rule_id}-policy", "rules": [rule_id], "subjects": [subject]})

    def build(self) -> dict[str, Any]:
        return {
            "enabled": True,
            "default_permission": "deny",
            "rules": self.rules,
            "subjects": [{"id": s, "cert_common_names": names} for s, names in self.subjects.items()],
            "policies": self.policies,
        }


def edge_acl(roster: Roster, edge_id: str) -> dict[str, Any]:
    keys = KeySpace(roster.key_prefix)
    health, alive = keys.health(edge_id), keys.alive(edge_id)
    served = [keys.offload_any(), health]  # `…/offload/<model>` and `…/offload/<model>/<edge>` (a fleet)
    acl = _Acl()
    for v in roster.vehicles:  # issue 23: vehicle V's certificate may ask only on V's keys
        acl.allow(f"queries-{v}", ["query"], ["ingress"], [keys.offload_of(v), health], f"vehicle-{v}", [v])
    acl.allow("serve", ["declare_queryable"], ["egress"], served, "vehicles", roster.vehicles)
    acl.allow("liveliness-watch", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"], [alive],
              "vehicles", roster.vehicles)  # fmt: skip
    acl.allow("liveliness", ["liveliness_token"], ["egress"], [alive], "vehicles", roster.vehicles)
    for v in roster.vehicles:
        acl.allow(f"reply-{v}", ["reply"], ["egress"], [keys.offload_of(v), health], f"vehicle-{v}", [v])
    _router_hop(acl, roster)
    return acl.build()


def vehicle_acl(roster: Roster, vehicle: str) -> dict[str, Any]:
    keys = KeySpace(roster.key_prefix)
    offload, health, alive = keys.offload_of(vehicle), keys.health_any(), keys.alive_any()
    frames = keys.frames_of(vehicle)
    servers = (*roster.edges, *roster.routers)
    publishers = (*roster.plants, *roster.routers)
    acl = _Acl()
    acl.allow("queries", ["query"], ["egress"], [offload, health], "servers", servers)
    # An edge declares one queryable for every vehicle (`<p>/*/offload/<model>`): let the declaration
    # in (it only tells where to route), but replies only on this vehicle's own keys.
    acl.allow(
        "edge-declares", ["declare_queryable"], ["ingress"], [keys.offload_any(), health], "servers", servers
    )
    acl.allow("edge-replies", ["reply"], ["ingress"], [offload, health], "servers", servers)
    acl.allow("edges-alive", ["liveliness_token"], ["ingress"], [alive], "servers", servers)
    acl.allow("watch-edges", ["declare_liveliness_subscriber", "liveliness_query"], ["egress"], [alive],
              "servers", servers)  # fmt: skip
    acl.allow("subscribe", ["declare_subscriber"], ["egress"], frames, "publishers", publishers)
    acl.allow("frames", ["put"], ["ingress"], frames, "publishers", publishers)
    return acl.build()


def plant_acl(roster: Roster, plant: str) -> dict[str, Any]:
    keys = KeySpace(roster.key_prefix)
    acl = _Acl()
    for v in roster.vehicles:
        frames = keys.frames_of(v)
        acl.allow(f"subscribe-{v}", ["declare_subscriber"], ["ingress"], frames, f"vehicle-{v}", [v])
        acl.allow(f"frames-{v}", ["put"], ["egress"], frames, f"vehicle-{v}", [v])
    _router_hop(acl, roster)
    return acl.build()


def _router_hop(acl: _Acl, roster: Roster) -> None:
    """Behind a router every peer is the router: it enforces the per-identity rules (router_acl)."""
    if roster.routers:
        acl.allow("router", ["query", "reply", "declare_queryable", "declare_subscriber", "put", "liveliness_token",
                             "declare_liveliness_subscriber", "liveliness_query"],
                  ["ingress", "egress"], [KeySpace(roster.key_prefix).everything()], "routers",
                  roster.routers)  # fmt: skip


def router_acl(roster: Roster) -> dict[str, Any]:
    """A Zenoh router between vehicles, edges and plants: each identity keeps to its key space."""
    keys = KeySpace(roster.key_prefix)
    acl = _Acl()
    edge_keys = [keys.offload_any(), keys.health_any()]
    alive = [keys.alive_any()]
    watch = ["declare_liveliness_subscriber", "liveliness_query"]
    acl.allow("edges-serve", ["declare_queryable", "reply"], ["ingress"], edge_keys, "edges", roster.edges)
    acl.allow("edges-alive", ["liveliness_token"], ["ingress"], alive, "edges", roster.edges)
    acl.allow("to-edges", ["query", "declare_queryable"], ["egress"], edge_keys, "edges", roster.edges)
    acl.allow("watch-to-edges", watch, ["egress"], alive, "edges", roster.edges)
    # Edges declare one queryable for all vehicles: the declaration reaches every vehicle (routing only).
    acl.allow(
        "declare-to-vehicles", ["declare_queryable"], ["egress"], edge_keys, "vehicles", roster.vehicles
    )
    acl.allow("alive-to-vehicles", ["liveliness_token"], ["egress"], alive, "vehicles", roster.vehicles)
    acl.allow("vehicles-watch", watch, ["ingress"], alive, "vehicles", roster.vehicles)
    acl.allow("plants-publish", ["put"], ["ingress"], keys.frames_any(), "plants", roster.plants)
    for v in roster.vehicles:
        own = [keys.offload_of(v), keys.health_any()]
        frames = keys.frames_of(v)
        acl.allow(f"{v}-queries", ["query"], ["ingress"], own, f"vehicle-{v}", [v])
        acl.allow(f"{v}-replies", ["reply"], ["egress"], own, f"vehicle-{v}", [v])
        acl.allow(f"{v}-subscribe", ["declare_subscriber"], ["ingress"], frames, f"vehicle-{v}", [v])
        acl.allow(f"{v}-frames", ["put"], ["egress"], frames, f"vehicle-{v}", [v])
    acl.allow(
        "subs-to-plants", ["declare_subscriber"], ["egress"], keys.frames_any(), "plants", roster.plants
    )
    return acl.build()
