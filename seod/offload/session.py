"""Zenoh sessions for offloading, opened from a JSON5 file with the project's network rules enforced.

Whatever the file says, multicast scouting and gossip are switched off (peers are named explicitly,
nothing is discovered on the network) and a wildcard listen address (0.0.0.0, [::]) is refused.
`listen` / `connect` override the file's endpoints (tests: a free port on 127.0.0.1).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import zenoh

from seod import resources

ZENOH_CONFIG_DIR = resources.zenoh_dir()
EDGE_ZENOH = ZENOH_CONFIG_DIR / "edge.json5"
VEHICLE_ZENOH = ZENOH_CONFIG_DIR / "vehicle.json5"
_WILDCARDS = ("0.0.0.0", "[::]", "::")


class ZenohConfigError(ValueError):
    pass


def _host(endpoint: str) -> str:
    # "tcp/127.0.0.1:7447" → "127.0.0.1"; "tcp/[::1]:7447" → "[::1]"
    address = endpoint.split("/", 1)[-1].split("#", 1)[0]
    return address.rsplit(":", 1)[0] if ":" in address else address


def load_zenoh_config(
    path: Path | str, *, listen: Sequence[str] | None = None, connect: Sequence[str] | None = None
) -> Any:
    """A `zenoh.Config` from `path` with scouting off and the given endpoint overrides."""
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
    endpoints = json.loads(config.get_json("listen/endpoints") or "[]")
    if isinstance(endpoints, dict):  # per-mode form: {router: [...], peer: [...]}
        endpoints = [e for v in endpoints.values() for e in (v or [])]
    for endpoint in endpoints:
        if _host(str(endpoint)) in _WILDCARDS:
            raise ZenohConfigError(
                f"{path}: listen endpoint {endpoint} binds every interface; name an address"
            )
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
    path: Path | str, *, listen: Sequence[str] | None = None, connect: Sequence[str] | None = None
) -> Any:
    """Open a `zenoh.Session` (see `load_zenoh_config`)."""
    config = load_zenoh_config(path, listen=listen, connect=connect)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise ZenohConfigError(f"{path}: cannot open a Zenoh session: {exc}") from None
