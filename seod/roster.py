"""The fleet roster (who exists) and the Zenoh access control generated from it (who may do what).

    key_prefix: seo
    vehicles: [ego1, ego2]
    edges: [edge0]
    plants: [plant]        # simulated vehicles on a bench: they publish sensor frames to vehicles
    routers: []            # Zenoh routers (fleet topology)

Every id is a certificate common name (seod.pki) and a key-expression chunk (seod.names). Each
node's session gets an `access_control` block with `default_permission: deny`, naming peers by
`cert_common_names`; a message is let through only where a rule below allows it:

- edge E: queries from roster vehicles on `<p>/*/offload/*` and on `<p>/edge/E/health` come in; the
  edge declares its queryables to vehicles; a reply (or error reply) goes to vehicle V only on
  `<p>/V/offload/*` and on E's health key. So V never receives anything for another vehicle's key; the
  edge itself refuses such a request before any work and counts it (seod.offload.server), because its
  ACL let the query in.
- vehicle V: queries go out only on `<p>/V/offload/*` and edges' health keys; replies and queryable
  declarations come in only from edges; sensor frames and truth (`<p>/V/sensor/*`, `<p>/V/truth`) come
  in only from plants. Nothing else reaches the daemon.
- plant P: vehicle V may subscribe to V's frames only; P publishes V's frames to V only.
- router R: vehicles, edges and plants with the same per-identity key spaces (see `router_acl`).
- fleet (several edges, seo-fleet): a request may name its edge, `<p>/V/offload/<model>/E`; only edge E
  serves and answers that key. Edge E's liveliness token `<p>/edge/E/alive` goes out from E only;
  vehicles may watch (subscribe to, query) the edges' tokens, and nothing else of liveliness.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from seod.config import PROJECT_ROOT, ConfigError, load_yaml
from seod.names import NAME_RULE, name_problem

DEFAULT_ROSTER = PROJECT_ROOT / "config" / "fleet.yaml"


@dataclass(frozen=True)
class Roster:
    key_prefix: str = "seo"
    vehicles: tuple[str, ...] = ()
    edges: tuple[str, ...] = ()
    plants: tuple[str, ...] = ()
    routers: tuple[str, ...] = ()
    source: Path = field(default=Path("<memory>"), compare=False)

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

    def nodes(self) -> dict[str, str]:
        """name → role, for seod.pki.ensure."""
        out: dict[str, str] = {}
        for role, names in (("vehicle", self.vehicles), ("edge", self.edges), ("plant", self.plants),
                            ("router", self.routers)):  # fmt: skip
            out.update(dict.fromkeys(names, role))
        return out

    def require(self, name: str, role: str) -> None:
        if self.role_of(name) != role:
            raise ConfigError(self.source, f"{role}s", f"a list naming {name!r} (this node's id)")


def load_roster(path: Path | str = DEFAULT_ROSTER) -> Roster:
    path = Path(path)
    data = load_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(path, "", "a mapping with key_prefix, vehicles, edges, plants, routers", data)
    unknown = set(data) - {"key_prefix", "vehicles", "edges", "plants", "routers"}
    if unknown:
        raise ConfigError(path, sorted(unknown)[0], "one of key_prefix, vehicles, edges, plants, routers")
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
    return Roster(prefix, lists["vehicles"], lists["edges"], lists["plants"], lists["routers"], path)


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
    p = roster.key_prefix
    health = f"{p}/edge/{edge_id}/health"
    offload = [f"{p}/*/offload/*", f"{p}/*/offload/*/{edge_id}"]  # any edge's, and addressed to this one
    acl = _Acl()
    acl.allow("vehicle-queries", ["query"], ["ingress"], [*offload, health], "vehicles", roster.vehicles)
    acl.allow("serve", ["declare_queryable"], ["egress"], [*offload, health], "vehicles", roster.vehicles)
    for v in roster.vehicles:
        own = [f"{p}/{v}/offload/*", f"{p}/{v}/offload/*/{edge_id}", health]
        acl.allow(f"reply-{v}", ["reply"], ["egress"], own, f"vehicle-{v}", [v])
    acl.allow("alive", ["liveliness_token"], ["egress"], [f"{p}/edge/{edge_id}/alive"], "vehicles", roster.vehicles)
    acl.allow("alive-watch", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"],
              [f"{p}/edge/*/alive"], "vehicles", roster.vehicles)  # fmt: skip
    _router_hop(acl, roster)
    return acl.build()


def vehicle_acl(roster: Roster, vehicle: str) -> dict[str, Any]:
    p = roster.key_prefix
    offload, health = f"{p}/{vehicle}/offload/*", f"{p}/edge/*/health"
    frames = [f"{p}/{vehicle}/sensor/*", f"{p}/{vehicle}/truth"]
    servers = (*roster.edges, *roster.routers)
    publishers = (*roster.plants, *roster.routers)
    addressed = f"{p}/{vehicle}/offload/*/*"  # to one edge of a fleet
    alive = f"{p}/edge/*/alive"
    acl = _Acl()
    acl.allow("queries", ["query"], ["egress"], [offload, addressed, health], "servers", servers)
    # An edge declares one queryable for every vehicle (`<p>/*/offload/<model>`): let the declaration
    # in (it only tells where to route), but replies only on this vehicle's own keys.
    acl.allow("edge-declares", ["declare_queryable"], ["ingress"], [f"{p}/*/offload/*", f"{p}/*/offload/*/*", health],
              "servers", servers)  # fmt: skip
    acl.allow("edge-replies", ["reply"], ["ingress"], [offload, addressed, health, alive], "servers", servers)
    acl.allow("edges-watch", ["declare_liveliness_subscriber", "liveliness_query"], ["egress"], [alive],
              "servers", servers)  # fmt: skip
    acl.allow("edges-alive", ["liveliness_token"], ["ingress"], [alive], "servers", servers)
    acl.allow("subscribe", ["declare_subscriber"], ["egress"], frames, "publishers", publishers)
    acl.allow("frames", ["put"], ["ingress"], frames, "publishers", publishers)
    return acl.build()


def plant_acl(roster: Roster, plant: str) -> dict[str, Any]:
    p = roster.key_prefix
    acl = _Acl()
    for v in roster.vehicles:
        frames = [f"{p}/{v}/sensor/*", f"{p}/{v}/truth"]
        acl.allow(f"subscribe-{v}", ["declare_subscriber"], ["ingress"], frames, f"vehicle-{v}", [v])
        acl.allow(f"frames-{v}", ["put"], ["egress"], frames, f"vehicle-{v}", [v])
    _router_hop(acl, roster)
    return acl.build()


def _router_hop(acl: _Acl, roster: Roster) -> None:
    """Behind a router every peer is the router: it enforces the per-identity rules (router_acl)."""
    p = roster.key_prefix
    if roster.routers:
        acl.allow("router", ["query", "reply", "declare_queryable", "declare_subscriber", "put", "liveliness_token",
                            "declare_liveliness_subscriber", "liveliness_query"],
                  ["ingress", "egress"], [f"{p}/**"], "routers", roster.routers)  # fmt: skip


def router_acl(roster: Roster) -> dict[str, Any]:
    """A Zenoh router between vehicles, edges and plants: each identity keeps to its key space."""
    p = roster.key_prefix
    acl = _Acl()
    edge_keys = [f"{p}/*/offload/*", f"{p}/edge/*/health"]
    acl.allow("edges-serve", ["declare_queryable", "reply"], ["ingress"], edge_keys, "edges", roster.edges)
    acl.allow("to-edges", ["query", "declare_queryable"], ["egress"], [*edge_keys, f"{p}/*/offload/*/*"], "edges",
              roster.edges)  # fmt: skip
    for e in roster.edges:  # a fleet: what is addressed to edge E, only E serves; only E is E's token
        acl.allow(f"{e}-serve", ["declare_queryable", "reply"], ["ingress"], [f"{p}/*/offload/*/{e}"], f"edge-{e}", [e])
        acl.allow(f"{e}-alive", ["liveliness_token"], ["ingress"], [f"{p}/edge/{e}/alive"], f"edge-{e}", [e])
    acl.allow("edges-watched", ["declare_liveliness_subscriber", "liveliness_query"], ["egress"],
              [f"{p}/edge/*/alive"], "edges", roster.edges)  # fmt: skip
    acl.allow("plants-publish", ["put"], ["ingress"], [f"{p}/*/sensor/*", f"{p}/*/truth"], "plants", roster.plants)
    for v in roster.vehicles:
        own = [f"{p}/{v}/offload/*", f"{p}/{v}/offload/*/*", f"{p}/edge/*/health"]
        frames = [f"{p}/{v}/sensor/*", f"{p}/{v}/truth"]
        alive = [f"{p}/edge/*/alive"]
        acl.allow(f"{v}-queries", ["query"], ["ingress"], own, f"vehicle-{v}", [v])
        acl.allow(f"{v}-replies", ["reply", "declare_queryable"], ["egress"], own, f"vehicle-{v}", [v])
        acl.allow(f"{v}-watch", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"], alive,
                  f"vehicle-{v}", [v])  # fmt: skip
        acl.allow(f"{v}-alive", ["liveliness_token", "reply"], ["egress"], alive, f"vehicle-{v}", [v])
        acl.allow(f"{v}-subscribe", ["declare_subscriber"], ["ingress"], frames, f"vehicle-{v}", [v])
        acl.allow(f"{v}-frames", ["put"], ["egress"], frames, f"vehicle-{v}", [v])
    acl.allow("subs-to-plants", ["declare_subscriber"], ["egress"], [f"{p}/*/sensor/*", f"{p}/*/truth"],
              "plants", roster.plants)  # fmt: skip
    return acl.build()
