"""Network addresses parsed, not string-matched: Zenoh locators and the CAN hub's ws:// URL.

Loopback means an IP literal in 127.0.0.0/8 or ::1. Host names are refused (`127.example.com`
resolves wherever its owner wants, and even `localhost` is whatever /etc/hosts says), and so are
`0` and `[::0]` (the wildcard address written another way: `tcp/0:7999` bound every interface).

Beyond loopback only by explicit opt-in: a site config lists each remote endpoint it means under
`security.remote_endpoints` (an edge beside the road, on another host). Such an entry must be mutual
TLS (`tls/`), a unicast IP literal written in full (no host name, wildcard, multicast or broadcast);
every shipped config leaves the list empty, so the shipped defaults stay loopback-only.
"""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Collection
from dataclasses import dataclass
from urllib.parse import urlsplit

ZENOH_PROTOCOLS = ("tls", "tcp")


class EndpointError(ValueError):
    pass


@dataclass(frozen=True)
class Locator:
    protocol: str
    host: str  # without brackets
    port: int

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.protocol}/{host}:{self.port}"


def loopback_problem(host: str) -> str | None:
    """None if `host` is a loopback IP literal, else why not."""
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        try:  # a short form the C library still accepts: "0" is 0.0.0.0, "127.1" is 127.0.0.1
            expanded = socket.inet_ntoa(socket.inet_aton(host))
        except OSError:
            return f"{host!r} is not an IP address (host names are not accepted: write 127.0.0.1)"
        kind = "the wildcard address (every interface)" if expanded == "0.0.0.0" else f"a short form of {expanded}"
        return f"{host!r} is {kind}; write the address in full"
    if address.is_unspecified:
        return f"{host!r} is the wildcard address (every interface)"
    if not address.is_loopback:
        return f"{host!r} is not a loopback address"
    return None


def parse_locator(endpoint: str) -> Locator:
    """`tls/127.0.0.1:7447`, `tcp/[::1]:0` → Locator; anything else → EndpointError."""
    if not isinstance(endpoint, str):
        raise EndpointError(f"endpoint {endpoint!r}: expected a string such as tls/127.0.0.1:7447")
    text = endpoint.split("#", 1)[0].split("?", 1)[0]  # Zenoh locator config / metadata
    protocol, sep, address = text.partition("/")
    if not sep or protocol not in ZENOH_PROTOCOLS:
        raise EndpointError(
            f"endpoint {endpoint!r}: expected {' or '.join(ZENOH_PROTOCOLS)}/ADDRESS:PORT"
        )
    if address.startswith("["):
        host, close, rest = address[1:].partition("]")
        if not close or not rest.startswith(":"):
            raise EndpointError(f"endpoint {endpoint!r}: expected [IPv6]:PORT")
        port_text = rest[1:]
    else:
        host, colon, port_text = address.rpartition(":")
        if not colon or ":" in host:
            raise EndpointError(f"endpoint {endpoint!r}: expected ADDRESS:PORT (IPv6 in brackets)")
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise EndpointError(f"endpoint {endpoint!r}: port {port_text!r} is not in 0..65535")
    return Locator(protocol, host, int(port_text))


def require_loopback(endpoint: str) -> Locator:
    locator = parse_locator(endpoint)
    problem = loopback_problem(locator.host)
    if problem is not None:
        raise EndpointError(f"endpoint {endpoint!r}: {problem}; only loopback is allowed")
    return locator


def remote_problem(host: str) -> str | None:
    """None if `host` may be opted in as a remote endpoint (a unicast IP literal), else why not."""
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        return f"{host!r} is not an IP address written in full (host names are not accepted)"
    if address.is_unspecified:
        return f"{host!r} is the wildcard address (every interface)"
    if address.is_multicast or (isinstance(address, ipaddress.IPv4Address) and host == "255.255.255.255"):
        return f"{host!r} is not a unicast address"
    if address.is_loopback:
        return f"{host!r} is loopback: it needs no opt-in"
    return None


def parse_remote_endpoint(endpoint: str) -> Locator:
    """An opt-in entry of `security.remote_endpoints`: `tls/192.0.2.10:7447` → Locator, else EndpointError."""
    locator = parse_locator(endpoint)
    if locator.protocol != "tls":
        raise EndpointError(f"endpoint {endpoint!r}: a remote endpoint must be tls/ (mutual TLS)")
    problem = remote_problem(locator.host)
    if problem is not None:
        raise EndpointError(f"endpoint {endpoint!r}: {problem}")
    if locator.port == 0:
        raise EndpointError(f"endpoint {endpoint!r}: a remote endpoint needs an explicit port")
    return locator


def check_endpoint(endpoint: str, remote: Collection[str] = ()) -> Locator:
    """A loopback endpoint, or one of the opted-in `remote` endpoints (compared parsed, not as text)."""
    locator = parse_locator(endpoint)
    if loopback_problem(locator.host) is None:
        return locator
    allowed = {_normal(parse_remote_endpoint(e)) for e in remote}
    if _normal(locator) in allowed:
        return locator
    problem = loopback_problem(locator.host)
    hint = "; only loopback is allowed" if not remote else "; not one of security.remote_endpoints"
    raise EndpointError(
        f"endpoint {endpoint!r}: {problem}{hint} (a site config opts a remote endpoint in under "
        "security.remote_endpoints)"
    )


def _normal(locator: Locator) -> tuple[str, str, int]:
    try:
        host = str(ipaddress.ip_address(locator.host))
    except ValueError:  # not an IP literal (`0`, a host name): it can match no opted-in endpoint
        host = locator.host
    return locator.protocol, host, locator.port


@dataclass(frozen=True)
class HubUrl:
    host: str
    port: int
    token: str | None

    @property
    def url(self) -> str:
        path = f"/{self.token}" if self.token else "/"
        return f"ws://{self.host}:{self.port}{path}"


def parse_hub_url(url: str) -> HubUrl:
    """The python-can-remote hub's `ws://127.0.0.1:PORT/[TOKEN]`: loopback IP literal, explicit port."""
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as exc:
        raise EndpointError(f"CAN hub URL {url!r}: {exc}") from None
    if parts.scheme != "ws" or not parts.hostname or port is None:
        raise EndpointError(f"CAN hub URL {url!r}: expected ws://127.0.0.1:PORT/")
    if parts.username or parts.password or parts.query or parts.fragment:
        raise EndpointError(f"CAN hub URL {url!r}: expected ws://127.0.0.1:PORT/[TOKEN] (nothing else)")
    problem = loopback_problem(parts.hostname)
    if problem is not None:
        raise EndpointError(f"CAN hub URL {url!r}: {problem}; the hub is loopback only")
    token = parts.path.strip("/") or None
    return HubUrl(parts.hostname, port, token)
