"""The project's one Zenoh config loader: every session (seod, seo-edge, seo-plant, tools, tests) opens here.

Whatever the JSON5 file says:

- multicast scouting and gossip are off (peers are named explicitly, nothing is discovered);
- every listen and connect endpoint is parsed (seod.endpoints) and must be loopback: `tcp/0:7999`,
  `tcp/[::0]:7998` and host names are refused, not string-matched — or one the caller's site config
  opted in (`remote`, from `security.remote_endpoints`);
- links are mutual TLS: `tls/` endpoints, with the node's certificate, key and the fleet CA
  (seod.pki) filled into `transport/link/tls`; a plain `tcp/` endpoint is refused unless the caller
  asks for plaintext explicitly (the benchmark's baseline);
- access control (default deny) from the fleet roster (seod.roster) when given;
- `max_message_size` must be set below `MAX_MESSAGE_CAP` (Zenoh's default, 1 GiB, is reassembled in
  memory before any check of ours can run);
- shared memory is off (Zenoh's default is on: same-host payloads would bypass TLS and the size cap,
  and every peer's 16 MiB pool stays mapped here) unless the caller passes `allow_shared_memory=True`
  knowingly (then the file's `transport.shared_memory` applies); every shipped file says `enabled: false`.

`listen` / `connect` override the file's endpoints (tests: a free port on 127.0.0.1).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from seod import resources
from seod.config import Config, ConfigError
from seod.endpoints import EndpointError, check_endpoint
from seod.pki import Identity, PkiError, check_identity
from seod.roster import Roster, edge_acl, load_roster, plant_acl, router_acl, vehicle_acl

ZENOH_CONFIG_DIR = resources.zenoh_dir()
EDGE_ZENOH = ZENOH_CONFIG_DIR / "edge.json5"
VEHICLE_ZENOH = ZENOH_CONFIG_DIR / "vehicle.json5"
PLANT_ZENOH = ZENOH_CONFIG_DIR / "plant.json5"
FRAMES_ZENOH = ZENOH_CONFIG_DIR / "plant_peer.json5"
MAX_MESSAGE_CAP = 16 * 1024 * 1024
#: Environment overrides of the config's `security:` section (tests, a packaged install).
PKI_ENV, ROSTER_ENV = "SEOD_PKI", "SEOD_ROSTER"


class ZenohConfigError(ValueError):
    pass


@dataclass(frozen=True)
class Security:
    """How a session authenticates (its identity) and what it lets through (access control)."""

    identity: Identity
    access_control: Mapping[str, Any] | None = None
    role: str | None = None  # checked against the certificate's SAN URI (None: any one role)


def _endpoints(config: Any, section: str) -> list[str]:
    raw = json.loads(config.get_json(f"{section}/endpoints") or "[]") or []
    if isinstance(raw, dict):  # per-mode form: {router: [...], peer: [...]}
        raw = [e for v in raw.values() for e in (v or [])]
    return [str(e) for e in raw]


def load_zenoh_config(
    path: Path | str,
    *,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    security: Security | None = None,
    allow_plaintext: bool = False,
    remote: Sequence[str] = (),
    allow_shared_memory: bool = False,
) -> Any:
    """A checked `zenoh.Config` from `path` (see the module docstring); `remote`: the endpoints beyond
    loopback a site config opted in (`security.remote_endpoints`)."""
    path = Path(path)
    try:
        config = zenoh.Config.from_json5(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ZenohConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except zenoh.ZError as exc:
        raise ZenohConfigError(f"{path}: not a valid Zenoh JSON5 config: {exc}") from None
    if listen is not None:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect is not None:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    if not allow_shared_memory:
        config.insert_json5("transport/shared_memory/enabled", "false")
    protocols = set()
    for section in ("listen", "connect"):
        for endpoint in _endpoints(config, section):
            try:
                protocols.add(check_endpoint(endpoint, remote).protocol)
            except EndpointError as exc:
                raise ZenohConfigError(f"{path}: {section}/endpoints: {exc}") from None
    if "tcp" in protocols and not allow_plaintext:
        raise ZenohConfigError(
            f"{path}: plain tcp/ endpoints are not authenticated; use tls/127.0.0.1:PORT (mutual TLS)"
        )
    max_message = json.loads(config.get_json("transport/link/rx/max_message_size"))
    if not isinstance(max_message, int) or max_message > MAX_MESSAGE_CAP:
        raise ZenohConfigError(
            f"{path}: transport.link.rx.max_message_size: expected at most {MAX_MESSAGE_CAP} bytes "
            f"(what the models need), got {max_message}"
        )
    if security is None:
        if "tls" in protocols:
            raise ZenohConfigError(f"{path}: tls/ endpoints need this node's certificate (seo-pki)")
        return config
    identity = security.identity
    missing = identity.missing()
    if missing:
        raise ZenohConfigError(
            f"{path}: {identity.name}'s TLS files are missing: {', '.join(map(str, missing))} "
            f"(create them with `seo-pki issue {identity.ca.parent.parent} {identity.name} --role …`)"
        )
    try:  # the certificate's own role binding (SAN URI seod:ROLE:NAME), chain and validity
        check_identity(identity, security.role)
    except PkiError as exc:
        raise ZenohConfigError(f"{path}: {exc}") from None
    tls = {
        "root_ca_certificate": str(identity.ca),
        "listen_certificate": str(identity.certificate),
        "listen_private_key": str(identity.private_key),
        "connect_certificate": str(identity.certificate),
        "connect_private_key": str(identity.private_key),
        "enable_mtls": True,
        "verify_name_on_connect": True,
        "close_link_on_expiration": True,
    }
    for key, value in tls.items():
        config.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    if security.access_control is not None:
        config.insert_json5("access_control", json.dumps(dict(security.access_control)))
    return config


def direct_callback(callback: Callable[[Any], Any], drop: Callable[[], Any] | None = None) -> Any:
    """A Zenoh callback handler run on Zenoh's own thread (indirect=False).

    Measured in bench/offload_rtt.py: about 0.2 ms less per round trip and a far shorter p99 tail than
    the default (a hop through a helper Python thread). Only for callbacks that return at once (queue,
    decode, set a flag). `indirect` is marked unstable in eclipse-zenoh: without it, fall back to the
    default handler rather than fail.
    """
    try:
        return zenoh.handlers.Callback(callback, drop, indirect=False)
    except TypeError:
        return zenoh.handlers.Callback(callback, drop)


def open_session(
    path: Path | str,
    *,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    security: Security | None = None,
    allow_plaintext: bool = False,
    remote: Sequence[str] = (),
    allow_shared_memory: bool = False,
) -> Any:
    """Open a `zenoh.Session` (see `load_zenoh_config`)."""
    config = load_zenoh_config(
        path, listen=listen, connect=connect, security=security, allow_plaintext=allow_plaintext, remote=remote,
        allow_shared_memory=allow_shared_memory,
    )  # fmt: skip
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise ZenohConfigError(f"{path}: cannot open a Zenoh session: {exc}") from None


# --- a node's security from the vehicle config --------------------------------------------------------


def pki_dir(config: Config) -> Path:
    """The PKI directory: $SEOD_PKI, else the config's `security.pki`."""
    env = os.environ.get(PKI_ENV)
    return Path(env) if env else config.security.pki


def roster_of(config: Config) -> Roster:
    """The fleet roster: $SEOD_ROSTER, else the config's `security.roster`."""
    env = os.environ.get(ROSTER_ENV)
    return load_roster(Path(env) if env else config.security.roster)


def node_security(config: Config, role: str, name: str, roster: Roster | None = None) -> Security:
    """The identity (DIR/NAME.pem) and the roster's access control for node `name` in `role`."""
    roster = roster if roster is not None else roster_of(config)
    roster.require(name, role)
    if roster.key_prefix != config.offload.key_prefix:
        raise ConfigError(
            roster.source,
            "key_prefix",
            f"the vehicle config's offload.key_prefix {config.offload.key_prefix!r}",
            roster.key_prefix,
        )
    acl = {
        "vehicle": lambda: vehicle_acl(roster, name),
        "edge": lambda: edge_acl(roster, name),
        "plant": lambda: plant_acl(roster, name),
        "router": lambda: router_acl(roster),
    }[role]()
    return Security(Identity.of(pki_dir(config), name), acl, role)


class Sender:
    """This session's identity in a request's source info: an edge matches the id to the certificate of
    the link it came over (seod.offload.server). Zenoh gives an entity id only to declared entities:
    a querier on `key` (never used to query) provides one."""

    def __init__(self, session: Any, key: str = "seo/sender") -> None:
        self._querier = session.declare_querier(key)
        self.id = self._querier.id

    def info(self, sn: int = 0) -> Any:
        return zenoh.SourceInfo(self.id, sn)

    def close(self) -> None:
        self._querier.undeclare()


def get_as_self(session: Any, key: str, **kwargs: Any) -> list[Any]:
    """`session.get(key, …)` carrying this session's source info, so that an edge can match the request
    to the sender's certificate (OffloadClient does the same on every request). Blocking; for tools
    and tests."""
    sender = Sender(session, key)
    try:
        return list(session.get(key, source_info=sender.info(), **kwargs))
    finally:
        sender.close()
